"""Planar structure-from-motion with affine camera models (Collins & Bartoli, TPAMI 2017), one
module per procedure:

* `.factorization` — the affine factorization with missing data (Algorithm 6) and
  [`AffineFactorization`][jaxaffine.AffineFactorization];
* `.affine_refine` — its missing-data refinement: Levenberg–Marquardt on the
  affine cameras with the points eliminated by a Schur complement;
* `.constraint` — the metric-upgrade constraint ``B (w, s) = 1`` (§III-B, eqs. 11, 15–16);
* `.exact` — Exact PSfM-O (§III-C, Algorithms 1–2, M = 3);
* `.approximate` — Approximate PSfM-O (§III-D, Algorithms 3–4, M ≥ 3);
* `.result` — [`PSfMResult`][jaxaffine.PSfMResult] and the resection of every view for each structure
  slot, shared by every method;
* `.orthographic` — [`psfm_orthographic`][jaxaffine.psfm_orthographic], the PSfM-O pipeline;
* `.baselines` — MOVA (Appendix E) and TK-Factor (§IV-A);
* `.extensions` — weak-perspective / paraperspective with known intrinsics (§III-E);
* `.degeneracy` — the predicates of Theorems 1–2;
* `.bundle` — bundle adjustment of structure and cameras ("Best+OBA/PBA", §IV);
* `.sparse_bundle` — its block-sparse Levenberg–Marquardt for affine cameras (points
  eliminated by the Schur complement);
* `.refine` — the optional bundle adjustment of every structure slot.
"""

from .approximate import approximate_upgrade as approximate_upgrade
from .baselines import mova_upgrade as mova_upgrade
from .baselines import psfm_mova as psfm_mova
from .baselines import psfm_tk_factor as psfm_tk_factor
from .bundle import BundleResult as BundleResult
from .bundle import bundle_adjust as bundle_adjust
from .constraint import constraint_rows as constraint_rows
from .constraint import upgrade_cost as upgrade_cost
from .degeneracy import SfMDegeneracy as SfMDegeneracy
from .degeneracy import sfm_degeneracy as sfm_degeneracy
from .exact import exact_upgrade as exact_upgrade
from .extensions import psfm_paraperspective as psfm_paraperspective
from .extensions import psfm_weak_perspective as psfm_weak_perspective
from .factorization import AffineFactorization as AffineFactorization
from .factorization import affine_factorization as affine_factorization
from .orthographic import psfm_orthographic as psfm_orthographic
from .orthographic import select_lowest_reprojection as select_lowest_reprojection
from .result import PSfMResult as PSfMResult
from .result import PSfMSolution as PSfMSolution
