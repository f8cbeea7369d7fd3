"""Joint refinement of a missing-data affine reconstruction — Collins & Bartoli (TPAMI 2017) Algorithm 6, last
step (Appendix F).

Minimizes the masked affine reprojection error over the affine cameras ``F_i = [A_i | b_i]``
(2 × 3) and the planar points ``s_j``:

    E(F, S) = Σ_ij w_ij² ||A_i s_j + b_i - y_ij||²        (w_ij = 1 seen, 0 missing)

by the package's Levenberg–Marquardt driver (`jaxaffine._core.lm.levenberg_marquardt`:
Marquardt's diagonal scaling, Nielsen's damping update). The Jacobian is block-sparse
(views × points), so the dense ``2MN × (6M + 2N)`` system is never formed: the 2 × 2
point blocks are eliminated and the reduced camera system (6M × 6M, the Schur complement
``U - W V⁻¹ Wᵀ``) is factorized by a fixed-loop Cholesky (no LAPACK). One step costs
``O(M² N)``.

The problem has the 6-dof affine gauge of the plane (``s → T s + c``, the cameras
compensating). It acts freely on any camera with invertible ``A_i``, so one camera (the
used view with the largest ``|det A_i|``) is held fixed, and so are padding views; the
reduced system is then positive definite without a ridge. Outputs of planar SfM are
invariant to the gauge.

The damped steps use the Gauss–Newton blocks (their Kronecker structure halves the
work); the driver's undamped Newton steps on the full Hessian then carry the parameters
from LM's stopping point (the cost converged to rounding, the parameters to ~sqrt(eps))
to rounding accuracy.

Derivatives (`jaxaffine._core.lm.implicit_minimizer`): the implicit-function tangent at the
minimum, ``H (dF, dS) = -∂_(Y, w) ∇E · (dY, dw)``, with the full Hessian ``H`` (Gauss–Newton blocks plus the
residual terms ``r_ija ∂²r/∂F_i∂s_j``), solved by the same Schur complement with the
same camera held; exact for every gauge-invariant output (for the affine cameras and
points themselves it is the tangent in that gauge).
"""

import jax
import jax.numpy as jnp

from .._core.lm import Step, implicit_minimizer, levenberg_marquardt
from .._numerics import tolerances as tol
from .._numerics.linalg import cho_solve, cholesky, inv2


def _h(S):
    return jnp.concatenate([S, jnp.ones_like(S[:, :1])], axis=1)  # (N, 3)


def residuals(F, S, Y, w):
    """``(M, N, 2)``: ``w_ij (A_i s_j + b_i - y_ij)``."""
    return w[..., None] * (jnp.einsum("mab,nb->mna", F[:, :, :2], S) + F[:, None, :, 2] - Y)


def _gradient(F, S, Y, w):
    r = residuals(F, S, Y, w)
    h = _h(S)
    gF = jnp.einsum("mn,mna,np->map", w, r, h)  # (M, 2, 3)
    gS = jnp.einsum("mn,mab,mna->nb", w, F[:, :, :2], r)  # (N, 2)
    return gF, gS, r


def _blocks(F, S, w, r=None):
    """Hessian blocks: camera ``C`` (M, 3, 3) (the block of each camera row), point
    ``P`` (N, 2, 2) and coupling ``W`` (M, N, 2, 3, 2) [view, point, row a, column p,
    point coordinate b]; ``r`` given adds the residual terms (full Hessian)."""
    h = _h(S)
    w2 = w * w
    A = F[:, :, :2]
    C = jnp.einsum("mn,np,nq->mpq", w2, h, h)
    P = jnp.einsum("mn,mab,mac->nbc", w2, A, A)
    W = jnp.einsum("mn,np,mab->mnapb", w2, h, A)
    if r is not None:
        e = jnp.eye(3, 2, dtype=F.dtype)  # [p, b] = δ_pb for p < 2
        W = W + jnp.einsum("mn,mna,pb->mnapb", w, r, e)
    return C, P, W


def _floor(F, S, w):
    """The damping floor: ``eps`` × the mean diagonal of the Gauss–Newton Hessian (so
    padding views and points, whose blocks are 0, stay invertible)."""
    w2 = w * w
    h = _h(S)
    diag = jnp.sum(w2 * jnp.sum(h * h, axis=1)[None, :]) * 2 + jnp.sum(
        w2 * jnp.sum(F[:, :, :2] ** 2, axis=(1, 2))[:, None]
    )
    n = 6 * F.shape[0] + 2 * S.shape[0]
    return tol.damping_floor(F.dtype) * diag / n + tol.tiny(F.dtype)


def _fix(Sc, rhs, fixed):
    """Hold the cameras ``fixed`` (M,) bool at their values in the reduced system (the
    reference camera that fixes the gauge, and padding views)."""
    keep = jnp.repeat(~fixed, 6)
    Sc = jnp.where(keep[:, None] & keep[None, :], Sc, 0) + jnp.diag(jnp.where(keep, 0, 1).astype(Sc.dtype))
    return Sc, jnp.where(keep, rhs, 0)


def _points_inverse(P, w):
    used = jnp.any(w > 0, axis=0)
    eye = jnp.eye(2, dtype=P.dtype)
    return jnp.where(used[:, None, None], jax.vmap(inv2)(jnp.where(used[:, None, None], P, eye)), 0)


def _schur_solve(C, P, W, gF, gS, mu, floor, fixed, w):
    """Solve ``(H + μ (diag H + floor)) δ = -g`` by the Schur complement on the points,
    with the cameras ``fixed`` held."""
    M, N = W.shape[:2]
    dtype = C.dtype
    dC = jnp.diagonal(C, axis1=1, axis2=2)  # (M, 3)
    dP = jnp.diagonal(P, axis1=1, axis2=2)  # (N, 2)
    Cd = C + mu * jax.vmap(jnp.diag)(dC + floor)
    Pd = P + mu * jax.vmap(jnp.diag)(dP + floor)
    Pinv = _points_inverse(Pd, w)  # (N, 2, 2)
    X = jnp.einsum("mnapc,ncd->mnapd", W, Pinv)
    eye2 = jnp.eye(2, dtype=dtype)
    eyeM = jnp.eye(M, dtype=dtype)
    U = jnp.einsum("mk,ab,mpq->mapkbq", eyeM, eye2, Cd)
    Sc = (U - jnp.einsum("mnapd,knbqd->mapkbq", X, W)).reshape(6 * M, 6 * M)
    rhs = (-gF + jnp.einsum("mnapd,nd->map", X, gS)).reshape(6 * M)
    Sc, rhs = _fix(Sc, rhs, fixed)
    dF = cho_solve(cholesky(Sc), rhs).reshape(M, 2, 3)
    dS = jnp.einsum("nbc,nc->nb", Pinv, -gS - jnp.einsum("mnapb,map->nb", W, dF))
    return dF, dS, dC, dP


def _solve_gn(F, S, w, gF, gS, mu, floor, fixed):
    """`_schur_solve` for the Gauss–Newton blocks, using their Kronecker structure
    ``W_ij = w_ij² h_j ⊗ A_i`` (half the work of the generic form):
    ``(W P⁻¹ Wᵀ)_(i,a,p),(k,b,q) = Σ_j w_ij² w_kj² h_jp h_jq (A_i P_j⁻¹ A_kᵀ)_ab``."""
    M = F.shape[0]
    dtype = F.dtype
    h = _h(S)
    w2 = w * w
    A = F[:, :, :2]
    C = jnp.einsum("mn,np,nq->mpq", w2, h, h)
    P = jnp.einsum("mn,mab,mac->nbc", w2, A, A)
    dC = jnp.diagonal(C, axis1=1, axis2=2)
    dP = jnp.diagonal(P, axis1=1, axis2=2)
    Cd = C + mu * jax.vmap(jnp.diag)(dC + floor)
    Pinv = _points_inverse(P + mu * jax.vmap(jnp.diag)(dP + floor), w)
    AP = jnp.einsum("mab,nbc->mnac", A, Pinv)  # A_i P_j⁻¹
    wh = w2[:, :, None] * h[None]  # (M, N, 3)
    # Z[i,p,c,d,k,q] = Σ_j wh_ijp (P_j⁻¹)_cd wh_kjq as one (12M × N) @ (N × 3M) product,
    # then off = A_i Z A_kᵀ over (c, d)
    X = (wh[:, :, :, None, None] * Pinv[None, :, None, :, :]).transpose(0, 2, 3, 4, 1).reshape(12 * M, -1)
    Z = (X @ wh.transpose(1, 0, 2).reshape(-1, 3 * M)).reshape(M, 3, 2, 2, M, 3)
    off = jnp.einsum("mac,mpcdkq->mapdkq", A, Z)
    off = jnp.einsum("mapdkq,kbd->mapkbq", off, A)
    eye2 = jnp.eye(2, dtype=dtype)
    U = jnp.einsum("mk,ab,mpq->mapkbq", jnp.eye(M, dtype=dtype), eye2, Cd)
    Sc = (U - off).reshape(6 * M, 6 * M)
    rhs = (-gF + jnp.einsum("mnp,mnac,nc->map", wh, AP, gS)).reshape(6 * M)
    Sc, rhs = _fix(Sc, rhs, fixed)
    dF = cho_solve(cholesky(Sc), rhs).reshape(M, 2, 3)
    back = jnp.einsum("mn,mab,map,np->nb", w2, A, dF, h)  # Σ_i w² A_iᵀ (dF_i h_j)
    dS = jnp.einsum("nbc,nc->nb", Pinv, -gS - back)
    return dF, dS, dC, dP


def fixed_cameras(F, w):
    """The gauge: the used view with the largest ``|det A_i|`` is held fixed (the affine
    gauge of the plane acts freely on one camera with invertible ``A_i``), and so are
    the padding views. ``(M,)`` bool."""
    used = jnp.any(w > 0, axis=1)
    ref = jnp.argmax(jnp.where(used, jnp.abs(F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]), -1))
    return ~used | (jnp.arange(F.shape[0]) == ref)


def _lm(F, S, Y, w, max_steps: int, rtol):
    """`levenberg_marquardt` on ``(F, S)``: the damped steps on the Gauss–Newton blocks
    (`_solve_gn`), then the Newton polish on the full Hessian (`_schur_solve`)."""
    fixed = fixed_cameras(F, w)

    def cost(x):
        r = residuals(*x, Y, w)
        return jnp.sum(r * r)

    def step(dF, dS, dC, dP, floor, gF, gS):
        # δᵀ (diag H + floor) δ for the model's predicted decrease μ δᵀDδ - gᵀδ
        Dd = jnp.sum(dF * dF * (dC[:, None, :] + floor)) + jnp.sum(dS * dS * (dP + floor))
        norm = jnp.sqrt(jnp.sum(dF * dF) + jnp.sum(dS * dS))
        return Step((dF, dS), jnp.sum(dF * gF) + jnp.sum(dS * gS), Dd, norm)

    def solve(x, mu, newton):
        del newton  # the damped steps stay on the Gauss–Newton blocks
        gF, gS, _ = _gradient(*x, Y, w)
        floor = _floor(*x, w)
        return step(*_solve_gn(*x, w, gF, gS, mu, floor, fixed), floor, gF, gS)

    def newton_solve(x):
        F, S = x
        gF, gS, r = _gradient(F, S, Y, w)
        floor = _floor(F, S, w)
        return step(*_schur_solve(*_blocks(F, S, w, r), gF, gS, 0.0, floor, fixed, w), floor, gF, gS)

    def size(x):
        return jnp.sqrt(jnp.sum(x[0] * x[0]) + jnp.sum(x[1] * x[1]))

    update = lambda x, d: (x[0] + d[0], x[1] + d[1])  # noqa: E731
    final = levenberg_marquardt(
        (F, S), cost, solve, update, size, max_steps, rtol=rtol, atol=rtol * rtol, newton_solve=newton_solve
    )
    return final.x[0], final.x[1], final.steps, final.converged


def refine_affine(F0, S0, Y, w, max_steps: int, rtol):
    """LM from ``(F0 (M, 2, 3), S0 (N, 2))`` on ``Y`` (M, N, 2) with weights ``w`` (M, N).
    Returns ``(F, S, steps, converged)``; differentiable w.r.t. ``Y`` and ``w`` (implicit
    JVP)."""
    return _refine(F0, S0, Y, w, max_steps, rtol)


def _refine(F0, S0, Y, w, max_steps, rtol):
    F, S, k, converged = _lm(*jax.lax.stop_gradient((F0, S0, Y, w)), max_steps, rtol)
    F, S = implicit_minimizer((F, S), (Y, w), None, _stationarity, _hessian_solve, _identity)
    return F, S, k, converged


def _stationarity(x, data, aux):
    del aux
    gF, gS, _ = _gradient(x[0], x[1], *data)
    return gF, gS


def _hessian_solve(x, data, aux, b):
    """``H (dF, dS) = b`` with the full Hessian, by the Schur complement on the points,
    the gauge's camera held."""
    del aux
    (F, S), (Y, w) = x, data
    r = residuals(F, S, Y, w)
    C, P, W = _blocks(F, S, w, r)
    dF, dS, _, _ = _schur_solve(C, P, W, -b[0], -b[1], 0.0, _floor(F, S, w), fixed_cameras(F, w), w)
    return dF, dS


def _identity(x, data, aux, dtheta, ddata):
    del x, data, aux, ddata
    return dtheta
