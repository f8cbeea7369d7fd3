"""Closed-form small linear algebra: 2×2, 2×3 and 3×3 decompositions without LAPACK.

Every routine is elementwise ``jnp`` that broadcasts over leading axes (batch with
``vmap`` or just pass ``(..., n, n)`` arrays), is differentiable with finite derivatives
at repeated or zero singular values / eigenvalues, and follows the input's dtype.
Singular values and eigenvalues are in **descending** order (numpy's and JAX's ``eigh`` are
ascending). Accuracy and the reasons for each closed form: ``docs/design.md``.

* [`svd2`][jaxaffine.linalg.svd2] — ``A = U diag(s) Vᵀ`` of a (…, 2, 2) matrix.
* [`polar2`][jaxaffine.linalg.polar2] — the rotation factor of a (…, 2, 2) matrix (``A = Q S``, ``Q ∈ O(2)``).
* [`svd2x3`][jaxaffine.linalg.svd2x3] — the thin SVD of a (…, 2, 3) matrix (small singular value to full
  relative accuracy via ``s₁ s₂ = ‖p₁ × p₂‖``).
* [`eigh_sym2`][jaxaffine.linalg.eigh_sym2], [`eigh_sym3`][jaxaffine.linalg.eigh_sym3] — symmetric eigen-decompositions.
* [`sqrtm_psd2`][jaxaffine.linalg.sqrtm_psd2] — the PSD square root of a (…, 2, 2) PSD matrix.
* [`rank1_factor`][jaxaffine.linalg.rank1_factor] — ``M ≈ u vᵀ``, the best rank-1 factor.
* [`det2`][jaxaffine.linalg.det2], [`inv2`][jaxaffine.linalg.inv2], [`adjugate3`][jaxaffine.linalg.adjugate3],
  [`adjugate_solve3`][jaxaffine.linalg.adjugate_solve3] — 2×2 determinant / inverse, the 3×3 adjugate and a
  guarded 3×3 solve by it.
* [`jacobi_svd`][jaxaffine.linalg.jacobi_svd], [`singular_values`][jaxaffine.linalg.singular_values] — the SVD of
  a small dense (m, n) matrix by one-sided Jacobi (fixed sweeps; singular values to absolute accuracy
  ``eps·s₁``).
* [`cholesky`][jaxaffine.linalg.cholesky], [`cho_solve`][jaxaffine.linalg.cho_solve] — a fixed-loop Cholesky
  factorization and solve.
* [`top_svd`][jaxaffine.linalg.top_svd] — the leading singular triplets of an (m, n) matrix by subspace
  iteration (planar SfM's affine factorization), with a custom JVP.
* [`safe_sqrt`][jaxaffine.linalg.safe_sqrt], [`safe_div`][jaxaffine.linalg.safe_div],
  [`safe_norm`][jaxaffine.linalg.safe_norm] — with finite derivatives at 0.
"""

from ._numerics.linalg import adjugate3 as adjugate3
from ._numerics.linalg import adjugate_solve3 as adjugate_solve3
from ._numerics.linalg import cho_solve as cho_solve
from ._numerics.linalg import cholesky as cholesky
from ._numerics.linalg import det2 as det2
from ._numerics.linalg import eigh_sym2 as eigh_sym2
from ._numerics.linalg import eigh_sym3 as eigh_sym3
from ._numerics.linalg import inv2 as inv2
from ._numerics.linalg import jacobi_svd as jacobi_svd
from ._numerics.linalg import polar2 as polar2
from ._numerics.linalg import rank1_factor as rank1_factor
from ._numerics.linalg import safe_div as safe_div
from ._numerics.linalg import safe_norm as safe_norm
from ._numerics.linalg import safe_sqrt as safe_sqrt
from ._numerics.linalg import singular_values as singular_values
from ._numerics.linalg import sqrtm_psd2 as sqrtm_psd2
from ._numerics.linalg import svd2 as svd2
from ._numerics.linalg import svd2x3 as svd2x3
from ._numerics.top_svd import top_svd as top_svd

__all__ = [
    "adjugate3",
    "adjugate_solve3",
    "cho_solve",
    "cholesky",
    "det2",
    "eigh_sym2",
    "eigh_sym3",
    "inv2",
    "jacobi_svd",
    "polar2",
    "rank1_factor",
    "safe_div",
    "safe_norm",
    "safe_sqrt",
    "singular_values",
    "sqrtm_psd2",
    "svd2",
    "svd2x3",
    "top_svd",
]
