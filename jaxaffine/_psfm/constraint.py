"""The metric-upgrade constraint of planar SfM — Collins & Bartoli (TPAMI 2017) §III-B, eqs. 11, 15–16, 34.

Given the affine reconstruction ``Q̂ ≈ M^A S^A``, the upgrade is a 2×2 ``X`` with
``M^A_i X ∈ SS(2,2)`` (top-left blocks of 2×3 Stiefel matrices) for every view. With
``W = X Xᵀ = f(w) = [[w1, w2], [w2, w3]]`` and ``E_i = M^A_iᵀ M^A_i`` the constraint
``λ₁(M^A_i W M^A_iᵀ) = 1`` (eq. 11) becomes, with ``s = w1 w3 - w2²`` (eqs. 15–16),

    b_i · (w, s) = 1,   b_i = [E_11, 2 E_12, E_22, -det E_i]
    (and det(M^A_i W M^A_iᵀ) ≤ 1)
"""

import jax.numpy as jnp
import numpy as np

from .._core.jit import public
from .._numerics.linalg import det2, eps, safe_sqrt

# ----------------------------------------------------------------------------------
# the upgrade constraint


@public
def constraint_rows(MA):
    """The constraint matrix ``B`` of the metric upgrade: rows
    ``b_i = [E_11, 2 E_12, E_22, -det E_i]``, ``E_i = M^A_iᵀ M^A_i`` (Collins & Bartoli,
    TPAMI 2017, eqs. 15–16, 34).

    **Arguments:**

    - `MA`: the affine cameras ``M^A`` ``(M, 2, 2)``.

    **Returns:**

    ``B`` ``(M, 4)``.
    """
    E = jnp.einsum("mki,mkj->mij", MA, MA)
    d = det2(MA)
    return jnp.stack([E[:, 0, 0], 2 * E[:, 0, 1], E[:, 1, 1], -d * d], axis=-1)


def _lift_w(w):
    return jnp.concatenate([w, (w[..., 0] * w[..., 2] - w[..., 1] ** 2)[..., None]], axis=-1)


@public
def upgrade_cost(w, B):
    """The upgrade cost ``C(w) = ||B (w, w1 w3 - w2²) - 1||²`` (eq. 17).

    **Arguments:**

    - `w`: the upgrade ``(3,)``, ``W = f(w) = [[w1, w2], [w2, w3]]``.
    - `B`: the constraint matrix ``(M, 4)`` ([`constraint_rows`][jaxaffine.constraint_rows]).

    **Returns:**

    ``C(w)``, a scalar.
    """
    r = B @ _lift_w(w) - 1
    return jnp.sum(r * r)


_HPHI = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0]])  # numpy: no backend start on import


def grad_hess(w, B):
    r = B @ _lift_w(w) - 1
    gphi = jnp.stack([w[2], -2 * w[1], w[0]])
    J = B[:, :3] + B[:, 3:4] * gphi[None, :]
    g = 2 * J.T @ r
    H = 2 * (J.T @ J + jnp.dot(B[:, 3], r) * _HPHI.astype(w.dtype))
    return g, H, jnp.sum(r * r)


def gram(B):
    """``(BᵀB (4, 4), Bᵀ1 (4,))``: `grad_hess` in O(1) per evaluation."""
    return B.T @ B, B.T @ jnp.ones(B.shape[:1], B.dtype)


def grad_hess_gram(w, G, b):
    """``(∇C, ∇²C)`` from ``gram(B)``: with ``x = (w, w1 w3 - w2²)`` and ``J = ∂x/∂w``,
    ``∇C = 2 Jᵀ (G x - b)``, ``∇²C = 2 (Jᵀ G J + (G x - b)₄ ∂²x₄)`` — the same as
    `grad_hess` to rounding (``G x - b`` cancels to ``~eps ||G|| ||x||``)."""
    x = _lift_w(w)
    gphi = jnp.stack([w[2], -2 * w[1], w[0]])
    J = jnp.concatenate([jnp.eye(3, dtype=w.dtype), gphi[None, :]], axis=0)  # (4, 3)
    e = G @ x - b
    GJ = G @ J
    return 2 * J.T @ e, 2 * (J.T @ GJ + e[3] * _HPHI.astype(w.dtype))


def w_to_X(w):
    """Eq. (13): upper-triangular ``X`` with ``X Xᵀ = f(w)`` (for positive-definite f(w))."""
    w3 = jnp.where(w[2] > 0, w[2], 1)
    r3 = safe_sqrt(w3)
    x11 = safe_sqrt(jnp.maximum(w[0] - w[1] * w[1] / w3, 0))
    zero = jnp.zeros_like(r3)
    return jnp.stack([jnp.stack([x11, w[1] / r3]), jnp.stack([zero, r3])])


def is_pd(w, dtype):
    s = w[0] * w[2] - w[1] * w[1]
    return (w[0] > 0) & (w[2] > 0) & (s > 16 * eps(dtype) * w[0] * w[2])


def physical(w, MA, used, dtype):
    """``det(M^A_i f(w) M^A_iᵀ) ≤ 1`` for every used view (the second half of λ₁ = 1)."""
    s = w[0] * w[2] - w[1] * w[1]
    d = det2(MA) ** 2 * s
    return jnp.all(jnp.where(used, d <= 1 + 1e3 * eps(dtype) ** 0.5, True))
