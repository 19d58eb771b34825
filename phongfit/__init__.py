"""phongfit: recover Phong material and lighting parameters from images of known geometry."""

import importlib.metadata

from ._errors import InputError as InputError
from ._fit import FitResult as FitResult, fit as fit
from ._geometry import ShadingGeometry as ShadingGeometry, shading_geometry as shading_geometry
from ._identify import Identifiability as Identifiability
from ._params import PhongParams as PhongParams, param_names as param_names
from ._render import render as render, shade as shade
from ._scene import (
    DirectionalLight as DirectionalLight,
    DistantCamera as DistantCamera,
    EyeCamera as EyeCamera,
    GBuffer as GBuffer,
    PointLight as PointLight,
    Scene as Scene,
)

try:
    __version__ = importlib.metadata.version("phongfit")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+local"
