"""jaxaffine: differentiable geometry of metric affine cameras in JAX.

Orthographic, weak-perspective and paraperspective cameras: metric affine correction
(Bartoli, Collins & Pizarro, CVIU 2015), plane-based resection (Bartoli & Collins, JMIV
2018) and planar structure-from-motion (Collins & Bartoli, TPAMI). Every solver solves
one problem, is jit / vmap clean and differentiable; batch with ``jax.vmap``.
"""

__version__ = "0.1.0"

from . import linalg as linalg
from . import metrics as metrics
from . import synth as synth
from ._cameras import AffineCamera as AffineCamera
from ._cameras import OrthographicCamera as OrthographicCamera
from ._cameras import ParaperspectiveCamera as ParaperspectiveCamera
from ._cameras import PerspectiveCamera as PerspectiveCamera
from ._cameras import WeakPerspectiveCamera as WeakPerspectiveCamera
from ._cameras import paraperspective_direction as paraperspective_direction
from ._correction import CorrectionResult as CorrectionResult
from ._correction import correct_orthographic as correct_orthographic
from ._correction import correct_paraperspective as correct_paraperspective
from ._correction import correct_weak_perspective as correct_weak_perspective
from ._correction import correction_family as correction_family
from ._covariance import PoseCovariance as PoseCovariance
from ._covariance import pose_covariance as pose_covariance
from ._factorization import AffineFactorization as AffineFactorization
from ._factorization import affine_factorization as affine_factorization
from ._patches import PatchResult as PatchResult
from ._patches import resect_patches as resect_patches
from ._pose_loss import ambiguity_loss as ambiguity_loss
from ._psfm import PSfMResult as PSfMResult
from ._psfm import PSfMSolution as PSfMSolution
from ._psfm import SfMDegeneracy as SfMDegeneracy
from ._psfm import approximate_upgrade as approximate_upgrade
from ._psfm import constraint_rows as constraint_rows
from ._psfm import exact_upgrade as exact_upgrade
from ._psfm import mova_upgrade as mova_upgrade
from ._psfm import psfm_mova as psfm_mova
from ._psfm import psfm_orthographic as psfm_orthographic
from ._psfm import psfm_paraperspective as psfm_paraperspective
from ._psfm import psfm_tk_factor as psfm_tk_factor
from ._psfm import psfm_weak_perspective as psfm_weak_perspective
from ._psfm import select_lowest_reprojection as select_lowest_reprojection
from ._psfm import sfm_degeneracy as sfm_degeneracy
from ._psfm import upgrade_cost as upgrade_cost
from ._ransac import RansacResult as RansacResult
from ._ransac import ransac_resection as ransac_resection
from ._refine import BundleResult as BundleResult
from ._refine import RefineResult as RefineResult
from ._refine import bundle_adjust as bundle_adjust
from ._refine import refine_resection as refine_resection
from ._resection import resect_paraperspective as resect_paraperspective
from ._resection import resect_weak_perspective as resect_weak_perspective
from ._resection_core import ResectionResult as ResectionResult
from ._resection_or import resect_orthographic as resect_orthographic
from ._results import RESULTS as RESULTS
from ._results import error_if_failed as error_if_failed
from ._results import result_name as result_name
from ._results import result_names as result_names
from ._rotations import complete_rotation as complete_rotation
from ._rotations import complete_rotation_2x2 as complete_rotation_2x2
from ._rotations import euler_zyx as euler_zyx
from ._rotations import random_rotation as random_rotation
from ._rotations import random_rotation_with_tilt as random_rotation_with_tilt
from ._rotations import rotation_angle as rotation_angle
from ._rotations import rotation_angle_deg as rotation_angle_deg
from ._rotations import rotation_with_tilt as rotation_with_tilt
from ._rotations import so3_exp as so3_exp
from ._rotations import so3_log as so3_log
from ._rotations import tilt_angle as tilt_angle
