"""First-order pose covariance of the plane-based resections (paper 000, §4–5 solvers).

Isotropic image noise ``δy_j ~ N(0, σ²/w_j I₂)`` (weights read as inverse variances;
``weights=None``: ``σ² I₂``) propagated through the implicit Jacobian of each solution:
``Σ = J Λ Jᵀ``. The resections depend on the image only through the centred
cross-moment ``K = Σ_j w_j (y_j - ȳ)(x_j - x̄)ᵀ`` and the centroid ``ȳ``
(:mod:`jaxaffine._resection_core`), whose noise is exactly

    ``Cov(vec K) = σ² I₂ ⊗ C``,  ``Cov(ȳ) = σ²/W I₂``,  ``Cov(K, ȳ) = 0``

(``C`` the centred model scatter, ``W = Σ w``; row-major ``vec``). So

    ``Σ = σ² (J_K (I₂ ⊗ C) J_Kᵀ + J_ȳ J_ȳᵀ / W)``,

with ``J_K``, ``J_ȳ`` the forward-mode derivatives of the solver with respect to ``K``
and ``ȳ`` — 2k + 2 tangents (k = 2 or 3, the model points' dimension) of the same
closed-form implicit tangents as ``jax.jacfwd`` of the solver, independent of m.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._jit import public
from ._resection import _solve_pp, _solve_wp
from ._resection_core import (
    ResectionResult,
    _projection_l,
    _translation_l,
    _upper_to_lists,
    as_pair,
    degeneracy_floor,
    finish_resection,
    moments,
    resection_inputs,
)
from ._resection_or import _solve_or_jvp
from ._results import RESULTS

_MODELS = ("orthographic", "weak_perspective", "paraperspective")


class PoseCovariance(eqx.Module):
    """First-order covariance of both resection solutions (in the resection's slot order).

    Parameter vector (``full``): ``θ = (ω₁, ω₂, ω₃, t₁, t₂[, γ])`` with the rotation
    perturbation on the right, ``R = R* exp([ω]×)`` (radians; the model-frame rotation
    vector), the translation ``t`` in image units and, except for orthographic (known
    scale), the scale ``γ``: k = 5 (orthographic) or 6.

    Fields:
        rotation: (2, 3, 3) ``Cov(ω)`` in radians².
        translation: (2, 2, 2) ``Cov(t)`` in image units².
        scale: (2,) ``Var(γ)`` (0 for orthographic).
        full: (2, k, k) the whole covariance of ``θ``.
        solutions: the :class:`ResectionResult` the covariance is evaluated at.
        result: that of the resection. Where a slot is not valid its covariance is 0.
    """

    rotation: Float[Array, "2 3 3"]
    translation: Float[Array, "2 2 2"]
    scale: Float[Array, "2"]
    full: Float[Array, "2 k k"]
    solutions: ResectionResult
    result: RESULTS


@public(arrays=("sigma", "scale"))
def pose_covariance(X, Y, *, model: str, sigma, weights=None, d=None, scale=None) -> PoseCovariance:
    """First-order covariance of the resection pose under isotropic image noise.

    ``Σ = σ² J diag(1/w) Jᵀ`` per solution, ``J = ∂θ/∂Y`` the implicit Jacobian of the
    solver (see the module docstring for the exact reduction to the moments, and
    :class:`PoseCovariance` for ``θ``): point ``j`` has noise ``N(0, σ²/w_j I₂)``.

    Args:
        X: (m, 3) coplanar model points, or (m, 2) points on ``z = 0``.
        Y: (m, 2) image points (pixels).
        model: "orthographic", "weak_perspective" or "paraperspective".
        sigma: the image noise standard deviation, in the units of ``Y``.
        weights: optional (m,) ≥ 0, inverse variances relative to ``σ²`` (0: padding).
        d: (2,) the paraperspective direction (required for "paraperspective"; held fixed:
            its own dependence on the image centroid is not propagated).
        scale: the known magnification (orthographic only; default 1).

    Returns a :class:`PoseCovariance` evaluated at the solutions of the matching
    ``resect_*`` call (its ``solutions``).

    Fronto-parallel views: there the two branches meet and the tilt is the norm of a
    2-vector of the data, so the pose is not differentiable; the covariance is that of
    the implicit tangents (finite), which describes the in-plane rotation, translation
    and scale but under-states the out-of-plane part, whose noise distribution is folded
    onto both branches. Near frontal views (tilt within a few standard deviations of 0)
    the out-of-plane variance is only indicative; see docs/covariance.md.
    """
    if model not in _MODELS:
        raise ValueError(f"`model` must be one of {_MODELS}, got {model!r}")
    para = model == "paraperspective"
    if para and d is None:
        raise ValueError("`d` (2,) is required for model='paraperspective'")
    if not para and d is not None:
        raise ValueError(f"`d` applies to model='paraperspective' only, got model={model!r}")
    if model != "orthographic" and scale is not None:
        raise ValueError(f"`scale` applies to model='orthographic' only, got model={model!r}")
    X, Y, w, d_arr, s, finite = resection_inputs(X, Y, weights, d, 1.0 if scale is None else scale, para)
    sigma = jnp.asarray(sigma, X.dtype)
    if sigma.shape != ():
        raise ValueError(f"`sigma` must be a scalar, got shape {sigma.shape}")
    mo = moments(X, Y, w)
    floor = degeneracy_floor(mo)
    dpair = as_pair(d_arr)
    solve = {"orthographic": _solve_or_jvp, "weak_perspective": _solve_wp, "paraperspective": _solve_pp}[model]
    dl = list(dpair) if para else None
    k = X.shape[-1]
    n_dir = 2 * k + 2

    def pose(K, ym):
        Rl, gamma, fr = solve(mo.C, K, dpair, s, floor, mo.finite)
        Rn = [[list(row) for row in Ri] for Ri in Rl]
        t = [_translation_l(_projection_l(Rn[i], gamma[i], dl), mo.x_mean, list(ym)) for i in range(2)]
        return (Rn, list(gamma), t), (Rl, gamma, fr)

    # Everything below is on scalars (nested lists of batch arrays), as in the solvers:
    # XLA fuses it into elementwise loops (stacked 3×3 blocks contracted over a middle
    # axis cost ~8x more on CPU here).
    primals = (tuple(mo.K), tuple(mo.y_mean))
    (R, _, _), pose_lin, aux = jax.linearize(pose, *primals, has_aux=True)
    # one linear map applied to the 2k unit tangents of K, unrolled (a vmap over the
    # directions is ~20x slower on CPU here: it batches every residual of the tangent map)
    zero = jnp.zeros_like(mo.W)
    one = jnp.ones_like(mo.W)
    J = []  # J[n][slot]: the k_p derivatives of θ along direction n
    for j in range(2 * k):
        u = tuple(one if i == j else zero for i in range(n_dir))
        dR, dg, dt = pose_lin(u[: 2 * k], u[2 * k:])
        row = []
        for i in range(2):
            # right perturbation: dω = vee(Rᵀ dR), A = Rᵀ dR skew to first order
            A = [[sum(R[i][a][b] * dR[i][a][c] for a in range(3)) for c in range(3)] for b in range(3)]
            om = [0.5 * (A[2][1] - A[1][2]), 0.5 * (A[0][2] - A[2][0]), 0.5 * (A[1][0] - A[0][1])]
            row.append(om + list(dt[i]) + ([] if model == "orthographic" else [dg[i]]))
        J.append(row)
    kp = len(J[0][0])
    C = _upper_to_lists(mo.C, k)
    inv_W = 1 / jnp.where(mo.W > 0, mo.W, 1)
    # Λ = blockdiag(I₂ ⊗ C, I₂ / W) over the directions (vec K row-major, then ȳ);
    # the ȳ part adds I₂ / W to Cov(t)
    cov = []
    for i in range(2):
        CJ = [[sum(C[r][c] * J[a * k + r][i][q] for r in range(k)) for q in range(kp)] for a in range(2) for c in range(k)]
        Si = [[None] * kp for _ in range(kp)]
        for p in range(kp):
            for q in range(p, kp):
                v = sum(J[n][i][p] * CJ[n][q] for n in range(2 * k))
                if p == q and p in (3, 4):  # ȳ enters t only (eq. 3: t = ȳ - P x̄): ∂t/∂ȳ = I
                    v = v + inv_W
                Si[p][q] = Si[q][p] = v
        cov.append(jnp.stack([jnp.stack(r, -1) for r in Si], -2))
    cov = jnp.stack(cov, -3)
    full = sigma * sigma * cov
    Rl, gamma_l, fr = aux
    sol = finish_resection(X, Y, w, mo, d_arr if para else None, Rl, gamma_l, fr, finite, model,
                           s=s if model == "orthographic" else None)
    full = jnp.where(sol.valid[:, None, None], full, 0)
    var_scale = jnp.zeros((2,), X.dtype) if model == "orthographic" else full[:, 5, 5]
    return PoseCovariance(full[:, :3, :3], full[:, 3:5, 3:5], var_scale, full, sol, sol.result)
