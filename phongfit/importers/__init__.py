"""Importers: real captures in other layouts, written as phongfit datasets."""

from ._diligent import import_diligent as import_diligent
from ._diligent import select_images as select_images
from ._mesh import import_mesh as import_mesh
from ._mesh import mesh_capture as mesh_capture
