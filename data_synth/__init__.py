"""data_synth: synthetic scenes and datasets for phongfit (it uses phongfit, never the reverse)."""

from ._diligent import write_diligent as write_diligent
from ._geometry import Cylinder as Cylinder
from ._geometry import Orthographic as Orthographic
from ._geometry import Pinhole as Pinhole
from ._geometry import Plane as Plane
from ._geometry import Sphere as Sphere
from ._geometry import Torus as Torus
from ._geometry import gbuffer_arrays as gbuffer_arrays
from ._geometry import shadow_visibility as shadow_visibility
from ._mesh import Mesh as Mesh
from ._mesh import implicit_mesh as implicit_mesh
from ._mesh import load_mesh as load_mesh
from ._mesh import rasterize as rasterize
from ._mesh import torus_function as torus_function
from ._synth import LIGHT_PRESETS as LIGHT_PRESETS
from ._synth import MATERIALS as MATERIALS
from ._synth import SHAPES as SHAPES
from ._synth import Problem as Problem
from ._synth import Sensor as Sensor
from ._synth import SynthScene as SynthScene
from ._synth import make_params as make_params
from ._synth import make_scene as make_scene
from ._synth import random_material as random_material
from ._synth import random_problem as random_problem
from ._synth import render_images as render_images
from ._write import write_dataset as write_dataset
