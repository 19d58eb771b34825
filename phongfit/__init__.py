"""phongfit: recover material and lighting parameters (Phong, Strauss, GGX, ...) from images of
known geometry."""

import importlib.metadata

from ._check import CheckReport as CheckReport
from ._check import check as check
from ._dataset import Dataset as Dataset
from ._dataset import ImageEntry as ImageEntry
from ._dataset import load_dataset as load_dataset
from ._dataset import save_dataset as save_dataset
from ._distributed import initialize_distributed as initialize_distributed
from ._errors import InputError as InputError
from ._evaluate import Evaluation as Evaluation
from ._evaluate import evaluate as evaluate
from ._export import export_material as export_material
from ._export import read_gltf_material as read_gltf_material
from ._fit import fit as fit
from ._geometry import ShadingGeometry as ShadingGeometry
from ._geometry import shading_geometry as shading_geometry
from ._identify import Identifiability as Identifiability
from ._imageio import read_image as read_image
from ._imageio import read_image_and_range as read_image_and_range
from ._imageio import write_image as write_image
from ._information import cramer_rao_bound as cramer_rao_bound
from ._params import PhongParams as PhongParams
from ._params import param_names as param_names
from ._plan import Plan as Plan
from ._plan import hemisphere as hemisphere
from ._plan import plan as plan
from ._plan import prior_samples as prior_samples
from ._plan import ring as ring
from ._render import render as render
from ._result import FitResult as FitResult
from ._scene import DirectionalLight as DirectionalLight
from ._scene import DistantCamera as DistantCamera
from ._scene import EyeCamera as EyeCamera
from ._scene import GBuffer as GBuffer
from ._scene import PointLight as PointLight
from ._scene import Scene as Scene
from ._scene import ViewsCamera as ViewsCamera
from ._select import ModelChoice as ModelChoice
from ._select import select_model as select_model
from ._srgb import srgb_decode as srgb_decode
from ._srgb import srgb_encode as srgb_encode
from ._strauss import StraussParams as StraussParams
from ._texture import fit_textured as fit_textured
from .models import MODELS as MODELS
from .models import AbstractReflectanceModel as AbstractReflectanceModel
from .models import GGXParams as GGXParams
from .models import get_model as get_model
from .models._phong import shade as shade

try:
    __version__ = importlib.metadata.version("phongfit")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+local"
