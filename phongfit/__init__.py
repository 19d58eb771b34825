"""phongfit: recover material and lighting parameters (Phong, Strauss, GGX, ...) from images of
known geometry."""

import importlib.metadata

from ._compiled import keep_compiled as keep_compiled
from ._errors import InputError as InputError
from ._geometry import ShadingGeometry as ShadingGeometry
from ._geometry import shading_geometry as shading_geometry
from ._params import PhongParams as PhongParams
from ._params import param_names as param_names
from ._render import render as render
from ._scene import DirectionalLight as DirectionalLight
from ._scene import DistantCamera as DistantCamera
from ._scene import EyeCamera as EyeCamera
from ._scene import GBuffer as GBuffer
from ._scene import PointLight as PointLight
from ._scene import Scene as Scene
from ._scene import ViewsCamera as ViewsCamera
from ._srgb import srgb_decode as srgb_decode
from ._srgb import srgb_encode as srgb_encode
from ._strauss import StraussParams as StraussParams
from .fitting._check import CheckReport as CheckReport
from .fitting._check import check as check
from .fitting._distributed import initialize_distributed as initialize_distributed
from .fitting._evaluate import Evaluation as Evaluation
from .fitting._evaluate import evaluate as evaluate
from .fitting._fit import fit as fit
from .fitting._identify import Identifiability as Identifiability
from .fitting._information import cramer_rao_bound as cramer_rao_bound
from .fitting._result import FitResult as FitResult
from .fitting._select import ModelChoice as ModelChoice
from .fitting._select import select_model as select_model
from .fitting._texture import fit_textured as fit_textured
from .io._dataset import Dataset as Dataset
from .io._dataset import ImageEntry as ImageEntry
from .io._dataset import load_dataset as load_dataset
from .io._export import export_material as export_material
from .io._export import read_gltf_material as read_gltf_material
from .io._imageio import read_image as read_image
from .io._imageio import read_image_and_range as read_image_and_range
from .io._imageio import write_image as write_image
from .io._save import save_capture_plan as save_capture_plan
from .io._save import save_dataset as save_dataset
from .models import MODELS as MODELS
from .models import AbstractReflectanceModel as AbstractReflectanceModel
from .models import GGXParams as GGXParams
from .models import get_model as get_model
from .models._phong import shade as shade
from .planning._candidates import hemisphere as hemisphere
from .planning._candidates import prior_samples as prior_samples
from .planning._candidates import ring as ring
from .planning._plan import Plan as Plan
from .planning._plan import plan as plan

try:
    __version__ = importlib.metadata.version("phongfit")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+local"
