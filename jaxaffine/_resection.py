"""Plane-based resection of metric affine cameras (paper 000: Bartoli & Collins, JMIV 2018).

Given m ≥ 3 coplanar model points ``X`` and their images ``Y``, find the pose minimising
the weighted reprojection error (eq. 1)

    ``min Σ_j w_j ||P x_j + t - y_j||²``  over  ``P = s R[:2]`` (orthographic, s known),
    ``P = γ R[:2]`` (weak-perspective), ``P = γ [I d] R`` (paraperspective, d known),

``R ∈ SO(3)``, ``t ∈ R²``, ``γ > 0``. Every model has a two-fold ambiguity (§3.4): the
plane reflected about the camera's projection plane gives the same cost, so solvers
always return two solutions (they coincide for fronto-parallel planes).

This module holds PrepareData (Table 1) in a closed form suited to fixed-size batches,
the weak-perspective and paraperspective solvers (§5, Tables 4, 8, 9) and the shared
result type; the orthographic solver (§4) is in ``_resection_or.py``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._cameras import OrthographicCamera, ParaperspectiveCamera, WeakPerspectiveCamera
from ._check import check_points, check_shape, check_weights, float_dtype, sanitize
from ._implicit import implicit_tangent
from ._linalg import eigh_sym2, eigh_sym3, eps, hypot, mm, safe_sqrt, svd2
from ._results import RESULTS, first_failure
from ._rotations import FLIP, complete_rotation, hat, so3_exp

# ----------------------------------------------------------------------------------
# result type


class ResectionResult(eqx.Module):
    """The two solutions of a planar resection problem (paper 000 §3.4).

    Fields:
        R: (2, 3, 3) rotations, model to camera.
        t: (2, 2) translations.
        scale: (2,) the scale γ of each solution (equal for the two; the known
            magnification for orthographic).
        cost: (2,) ``Σ_j w_j ||P x_j + t - y_j||²`` of each solution, evaluated on the
            given (3D) points. The two are equal (the ambiguity preserves the cost).
        valid: (2,) bool; both slots are always filled (they may coincide).
        d: (2,) the paraperspective direction (zeros for the other models).
        result: ``successful``, ``degenerate_points`` (fewer than 3 effective points,
            colinear or coincident model points), ``nonfinite_input``.
        model: "orthographic", "weak_perspective" or "paraperspective" (static).

    Slot order: the costs are equal, so slot 0 is the solution whose out-of-plane
    component ``+ũ`` follows a fixed convention (the second left singular vector of the
    normalised 2×2 block); this keeps each slot a smooth branch away from frontal views.
    """

    R: Float[Array, "2 3 3"]
    t: Float[Array, "2 2"]
    scale: Float[Array, "2"]
    cost: Float[Array, "2"]
    valid: Bool[Array, "2"]
    d: Float[Array, "2"]
    result: RESULTS
    model: str = eqx.field(static=True)

    def camera(self, i: int = 0):
        """Solution ``i`` as a camera module."""
        R, t, s = self.R[..., i, :, :], self.t[..., i, :], self.scale[..., i]
        if self.model == "orthographic":
            return OrthographicCamera(R, t, s)
        if self.model == "weak_perspective":
            return WeakPerspectiveCamera(R, t, s)
        return ParaperspectiveCamera(R, t, s, self.d)

    def best(self):
        """The first (lowest-cost) solution as a camera."""
        return self.camera(0)


# ----------------------------------------------------------------------------------
# PrepareData (Table 1)


class PreparedData(eqx.Module):
    """Closed-form PrepareData (paper 000 Table 1, §3.2–3.3) for weighted points.

    ``x_mean``, ``y_mean`` weighted centroids (``x_mean`` lifted to 3D); ``U`` (3, 3) the
    eigenvectors of the weighted, centred 3×3 scatter (columns: two in-plane directions
    with eigenvalues ``σ₁² ≥ σ₂²``, then the normal) — from its closed-form 3×3 eigen-
    decomposition instead of an SVD of the 3×m matrix, or of the 2×2 scatter for points
    on ``z = 0`` ((m, 2) input); ``detU``; ``sigma`` (σ₁, σ₂); ``Zraw = Σ w y' x'ᵀ U[:, :2]``
    (2, 2), so that the paper's ``Z = det(U) Zraw diag(σ)⁻¹`` and
    ``B = Z W⁻¹ = det(U) Zraw diag(σ)⁻²``; ``degenerate``: fewer than 3 effective
    points, or colinear / coincident ones (``σ₂ ≤ 100 eps σ₁``); ``finite``: every
    present point is finite.

    Everything comes from two weighted passes over the points (centroids, then centred
    second moments); the constant cost term O of eq. (4) is not needed by the solvers
    (their costs are evaluated per point, see :func:`constant_cost`).
    """

    x_mean: Float[Array, "3"]
    y_mean: Float[Array, "2"]
    U: Float[Array, "3 3"]
    detU: Float[Array, ""]
    sigma: Float[Array, "2"]
    Zraw: Float[Array, "2 2"]
    degenerate: Bool[Array, ""]
    finite: Bool[Array, ""]


def _det3(U):
    return (
        U[0, 0] * (U[1, 1] * U[2, 2] - U[1, 2] * U[2, 1])
        - U[0, 1] * (U[1, 0] * U[2, 2] - U[1, 2] * U[2, 0])
        + U[0, 2] * (U[1, 0] * U[2, 1] - U[1, 1] * U[2, 0])
    )


def _variadic_sum(ops):
    zero = jnp.zeros((), ops[0].dtype)
    axis = ops[0].ndim - 1
    return jax.lax.reduce(ops, (zero,) * len(ops), lambda a, b: tuple(x + y for x, y in zip(a, b)), (axis,))


@jax.custom_jvp
def _sums(ops):
    return list(_variadic_sum(tuple(ops)))


@_sums.defjvp
def _sums_jvp(primals, tangents):
    (ops,), (dops,) = primals, tangents
    # the generic variadic reduce has no transpose rule: tangents use plain sums
    return _sums(ops), [jnp.sum(d, axis=-1) for d in dops]


def _weighted_sums(w, cols):
    """``Σ_j w_j c_j`` for a list of (m,) columns in one pass over the points: a single
    variadic ``lax.reduce``, into which XLA fuses the columns' elementwise expressions.
    (Separate ``jnp.sum`` calls re-read the points once per column; stacking the columns
    first materialises an (m, k) array per problem — each several times slower for
    batches of 10⁶ problems.) Differentiable (the derivative uses plain sums)."""
    return _sums([w * c for c in cols])


def prepare_data(X, Y, w) -> PreparedData:
    """PrepareData for ``X`` (m, 3) or (m, 2), ``Y`` (m, 2), weights ``w`` (m,) ≥ 0."""
    dtype = Y.dtype
    k = X.shape[-1]
    xs, ys = _masked(X, Y, w)
    # x * 0 is NaN exactly for non-finite x: a probe column, summed in the same pass as
    # the centroids (unweighted); the coordinates themselves are sanitised first so that
    # neither values nor derivatives see the non-finite entries
    probe = sum(x * 0 for x in xs + ys)
    xs = [jnp.where(jnp.isfinite(x), x, 0) for x in xs]
    ys = [jnp.where(jnp.isfinite(y), y, 0) for y in ys]
    sums = _sums([w * c for c in [jnp.ones_like(w)] + xs + ys] + [probe])
    finite = jnp.isfinite(jax.lax.stop_gradient(sums.pop()))
    W = sums[0]
    inv_W = 1 / jnp.where(W > 0, W, 1)
    xm = [v * inv_W for v in sums[1 : 1 + k]]
    ym = [v * inv_W for v in sums[1 + k :]]
    xc = [x - m for x, m in zip(xs, xm)]
    yc = [y - m for y, m in zip(ys, ym)]
    pairs = [(i, j) for i in range(k) for j in range(i, k)]
    mom = _weighted_sums(w, [xc[i] * xc[j] for i, j in pairs] + [yc[a] * xc[i] for a in range(2) for i in range(k)])
    C = {p: v for p, v in zip(pairs, mom[: len(pairs)])}
    Syx = [[mom[len(pairs) + a * k + i] for i in range(k)] for a in range(2)]
    if k == 2:
        lam, U2 = eigh_sym2(jnp.stack([jnp.stack([C[0, 0], C[0, 1]]), jnp.stack([C[0, 1], C[1, 1]])]))
        z, o = jnp.zeros((), dtype), jnp.ones((), dtype)
        U = jnp.stack([jnp.stack([U2[0, 0], U2[0, 1], z]), jnp.stack([U2[1, 0], U2[1, 1], z]), jnp.stack([z, z, o])])
        detU = U2[0, 0] * U2[1, 1] - U2[0, 1] * U2[1, 0]
        x_mean = jnp.stack(xm + [jnp.zeros((), dtype)])
    else:
        Cm = jnp.stack([jnp.stack([C[min(i, j), max(i, j)] for j in range(3)]) for i in range(3)])
        lam3, U = eigh_sym3(Cm)
        lam = lam3[:2]
        detU = _det3(U)
        x_mean = jnp.stack(xm)
    Zraw = jnp.stack([jnp.stack([sum(Syx[a][i] * U[i, c] for i in range(k)) for c in range(2)]) for a in range(2)])
    sigma = jnp.sqrt(jnp.maximum(lam, 0))
    n_eff = jnp.sum(w > 0)
    degenerate = (n_eff < 3) | (sigma[0] <= 0) | (sigma[1] <= 100 * eps(dtype) * sigma[0])
    degenerate = degenerate & finite
    return PreparedData(x_mean, jnp.stack(ym), U, detU, sigma, Zraw, degenerate, finite)


def constant_cost(pd: PreparedData, X, Y, w):
    """The constant term ``O`` of eq. (4): the residual of the least-squares affine fit
    of the image to the in-plane coordinates, summed per point (no ``||Y'||² - ||Z||²``
    cancellation). Not needed by the solvers; exposed for tests and diagnostics."""
    k = X.shape[-1]
    coords = (_lift(X) - pd.x_mean) @ pd.U[:, :2] if k == 3 else (X - pd.x_mean[:2]) @ pd.U[:2, :2]
    sig2 = jnp.where(pd.degenerate, jnp.ones_like(pd.sigma), pd.sigma**2)
    res = (Y - pd.y_mean) - coords @ (pd.Zraw / sig2[None, :]).T
    return jnp.sum(w * jnp.sum(res * res, axis=-1))


# ----------------------------------------------------------------------------------
# weak-perspective / paraperspective (§5)


def _table8(d):
    """Appendix B / C / Table 8: ``H`` (lower triangular, ``H Hᵀ = I + d dᵀ``), ``H⁻¹``
    and ``R_d ∈ SO(3)`` with ``[I d] R_d = [H 0]``. No singularity at ``d = 0``."""
    d1, d2 = d[0], d[1]
    a = 1 + d1 * d1
    b = a + d2 * d2
    ap, bp = jnp.sqrt(a), jnp.sqrt(b)
    app, bpp = 1 / ap, 1 / bp
    c = app * d1
    de = bpp * d2
    z = jnp.zeros_like(d1)
    H = jnp.stack([jnp.stack([ap, z]), jnp.stack([c * d2, app * bp])])
    Hinv = jnp.stack([jnp.stack([app, z]), jnp.stack([-c * de, ap * bpp])])
    RdT = jnp.stack(
        [jnp.stack([app, z, c]), jnp.stack([-c * de, ap * bpp, app * de]), jnp.stack([-bpp * d1, -de, bpp])]
    )
    return H, Hinv, RdT.T


def _rotations_from_block(pd: PreparedData, Rd, Bt, gamma, ut):
    """``R± = det(U) R_d [B̃/γ, ±ũ; row₁ × row₂] Uᵀ`` (paper Table 4 steps 4–5);
    ``Rd = None`` for the identity (weak-perspective). The second solution is
    ``Q₋ = Q₊ ⊙ FLIP``."""
    Qbar = jnp.concatenate([Bt / gamma, ut[:, None]], axis=1)
    Qp = complete_rotation(Qbar)
    Rs = []
    for Q in (Qp, Qp * FLIP.astype(Qp.dtype)):
        if Rd is not None:
            Q = mm(Rd, Q)
        Rs.append(pd.detU * mm(Q, pd.U.T))
    return jnp.stack(Rs)


def _wp_pp_from_prepared(pd: PreparedData, d, para: bool):
    """Table 4 (ALGPP) / Table 9 (ALGWP): both rotations and the scale."""
    dtype = pd.Zraw.dtype
    sig2 = jnp.where(pd.degenerate, jnp.ones_like(pd.sigma), pd.sigma**2)
    B = pd.detU * pd.Zraw / sig2[None, :]  # = Z W⁻¹, the leading 2×2 block of γ Π_d R U'
    if para:
        _, Hinv, Rd = _table8(d)
        Bt = mm(Hinv, B)
    else:
        Rd = None
        Bt = B
    # 𝒜 = B̃B̃ᵀ = λ₁ e₁e₁ᵀ + λ₂ e₂e₂ᵀ: γ² = λ₁ and I - 𝒜/γ² = (λ₁ - λ₂)/λ₁ e₂e₂ᵀ with
    # λ₁ - λ₂ = 2 hypot((a - c)/2, b) formed without cancellation (accurate near frontal
    # views, where ũ → 0 and the two solutions merge).
    a = Bt[0, 0] * Bt[0, 0] + Bt[0, 1] * Bt[0, 1]
    b = Bt[0, 0] * Bt[1, 0] + Bt[0, 1] * Bt[1, 1]
    c = Bt[1, 0] * Bt[1, 0] + Bt[1, 1] * Bt[1, 1]
    l1 = 0.5 * (a + c) + hypot(0.5 * (a - c), b)
    gap = 2 * hypot(0.5 * (a - c), b)
    pos = l1 > 0
    gamma = jnp.where(pos, jnp.sqrt(jnp.where(pos, l1, 1)), 1)
    mag = safe_sqrt(gap / jnp.where(pos, l1, 1))
    # direction e₂ from the closed-form SVD, whose sign convention is continuous in
    # general position (it labels the two solution branches)
    UB, _, _ = svd2(Bt)
    ut = UB[:, 1] * mag
    R = _rotations_from_block(pd, Rd, Bt, gamma, ut)
    return R, jnp.where(pd.degenerate, jnp.ones_like(gamma), gamma)


def _projection(R, gamma, d):
    """``P = γ [I d] R`` (2, 3)."""
    return gamma * (R[:2, :] + d[:, None] * R[None, 2, :])


def _translation(R, gamma, d, x_mean, y_mean):
    """Eq. (3): ``t = ȳ - P x̄`` for ``P = γ [I d] R``."""
    Pm = _projection(R, gamma, d)
    return y_mean - (Pm[:, 0] * x_mean[0] + Pm[:, 1] * x_mean[1] + Pm[:, 2] * x_mean[2])


def project_to_plane(X, w):
    """Orthogonal projection of ``X`` (m, 3) onto its weighted least-squares plane
    (what PrepareData does implicitly; identity for coplanar points)."""
    W = jnp.sum(w)
    x_mean = jnp.sum(w[:, None] * X, axis=0) / jnp.where(W > 0, W, 1)
    Xc = X - x_mean
    _, V = eigh_sym3(jnp.einsum("m,mi,mj->ij", w, Xc, Xc))
    n = V[:, 2]
    return X - (Xc @ n)[:, None] * n[None, :]


def _pose_loss(model):
    """Weighted reprojection cost, on the points projected onto their least-squares plane
    (the problem the algebraic solvers solve), as a function of a local pose increment
    ``θ = (ω, δt, δγ)`` around a solution (for the implicit derivative)."""

    def loss(theta, data):
        R0, t0, g0, X, Y, w, d, s_known = data
        present = (w > 0)[:, None]
        X = jnp.where(present & jnp.isfinite(X), X, 0)
        Y = jnp.where(present & jnp.isfinite(Y), Y, 0)
        X = project_to_plane(X, w) if X.shape[-1] == 3 else _lift(X)
        R = R0 @ so3_exp(theta[:3])
        t = t0 + theta[3:5]
        if model == "orthographic":
            gamma = s_known
        else:
            gamma = g0 + theta[5]
        Pm = gamma * (R[:2, :] + d[:, None] * R[None, 2, :])
        r = X @ Pm.T + t - Y
        return jnp.sum(w * jnp.sum(r * r, axis=-1))

    return loss


def _n_params(model):
    return 5 if model == "orthographic" else 6


def _zero_tangent(x):
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, dtype=jax.dtypes.float0)


def _attach_implicit_jvp(solve, model):
    """Wrap ``solve(X3, Y, w, d, s) -> (R (2,3,3), t (2,2), gamma (2,), aux)`` so that its
    derivatives are those of the optimality conditions of each branch."""

    @jax.custom_jvp
    def wrapped(X, Y, w, d, s):
        return solve(X, Y, w, d, s)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        X, Y, w, d, s = primals
        out = wrapped(*primals)
        R, t, gamma, aux = out
        loss = _pose_loss(model)
        k = _n_params(model)
        dR, dt, dg = [], [], []
        for i in range(2):
            data = (R[i], t[i], gamma[i], X, Y, w, d, s)
            ddata = (jnp.zeros_like(R[i]), jnp.zeros_like(t[i]), jnp.zeros_like(gamma[i])) + tuple(tangents)
            th = implicit_tangent(loss, jnp.zeros((k,), Y.dtype), data, ddata)
            dR.append(R[i] @ hat(th[:3]))
            dt.append(th[3:5])
            dg.append(th[5] if model != "orthographic" else jnp.zeros_like(gamma[i]))
        # the model's own scale tangent for orthographic is the input's
        dgamma = jnp.stack(dg) if model != "orthographic" else jnp.broadcast_to(tangents[4], gamma.shape)
        return out, (jnp.stack(dR), jnp.stack(dt), dgamma, jax.tree.map(_zero_tangent, aux))

    return wrapped


def _solve_wp_pp(X, Y, w, d, s, para):
    pd = prepare_data(X, Y, w)
    R, gamma = _wp_pp_from_prepared(pd, d, para)
    t = jnp.stack([_translation(R[i], gamma, d, pd.x_mean, pd.y_mean) for i in range(2)])
    return R, t, jnp.stack([gamma, gamma]), (pd.degenerate, pd.finite)


_solve_wp = _attach_implicit_jvp(lambda X, Y, w, d, s: _solve_wp_pp(X, Y, w, d, s, False), "weak_perspective")
_solve_pp = _attach_implicit_jvp(lambda X, Y, w, d, s: _solve_wp_pp(X, Y, w, d, s, True), "paraperspective")


# ----------------------------------------------------------------------------------
# shared front end


def _lift(X):
    if X.shape[-1] == 3:
        return X
    return jnp.concatenate([X, jnp.zeros(X.shape[:-1] + (1,), X.dtype)], axis=-1)


def _inputs(X, Y, weights, d, scale, need_d):
    """Check shapes / dtypes eagerly. Points with zero (or negative / non-finite) weight
    are absent and may hold anything; the points themselves are not copied — the solvers
    mask them inside their (fused) passes, and PrepareData reports non-finite present
    points."""
    dtype = float_dtype(X, Y, weights, d if need_d else None)
    X = check_points(X, "X", (2, 3), dtype)
    m = X.shape[0]
    Y = check_shape(Y, "Y", (m, 2), dtype)
    w = check_weights(weights, m, dtype)
    d = check_shape(d, "d", (2,), dtype) if need_d else jnp.zeros((2,), dtype)
    s = check_shape(jnp.asarray(scale, dtype), "scale", (), dtype)
    w_finite = jnp.isfinite(w)
    w = jnp.where(w_finite, jnp.maximum(w, 0), 0)
    finite = jnp.all(w_finite) & jnp.all(jnp.isfinite(d)) & jnp.isfinite(s)
    return X, Y, w, sanitize(d), jnp.where(jnp.isfinite(s), s, 1), finite


def _masked(X, Y, w, finite_only=False):
    """Point coordinates with absent points (w = 0) set to 0, as column lists; with
    ``finite_only`` non-finite entries are zeroed too (the problem is flagged anyway)."""
    present = w > 0
    xs = [jnp.where(present, X[:, i], 0) for i in range(X.shape[-1])]
    ys = [jnp.where(present, Y[:, i], 0) for i in range(2)]
    if finite_only:
        xs = [jnp.where(jnp.isfinite(x), x, 0) for x in xs]
        ys = [jnp.where(jnp.isfinite(y), y, 0) for y in ys]
    return xs, ys


def _costs(X, Y, w, R, t, gamma, d):
    """``Σ_j w_j ||P_k x_j + t_k - y_j||²`` for both solutions in one pass over the points."""
    xs, ys = _masked(X, Y, w, finite_only=True)
    cols = []
    for i in range(2):
        Pm = _projection(R[i], gamma[i], d)
        for a in range(2):
            r = t[i, a] - ys[a]
            for c, x in enumerate(xs):
                r = r + Pm[a, c] * x
            cols.append(r * r)
    return jnp.stack(_weighted_sums(w, [cols[0] + cols[1], cols[2] + cols[3]]))


def _finish(X, Y, w, d, R, t, gamma, aux, finite, model, s=None):
    degenerate, finite_data = aux
    finite = finite & finite_data
    cost = _costs(X, Y, w, R, t, gamma, d)
    bad = degenerate | ~finite
    eye = jnp.broadcast_to(jnp.eye(3, dtype=R.dtype), R.shape)
    R = jnp.where(bad, eye, R)
    t = jnp.where(bad, jnp.zeros_like(t), t)
    gamma = jnp.where(bad, jnp.ones_like(gamma) if s is None else jnp.broadcast_to(s, gamma.shape), gamma)
    cost = jnp.where(bad, jnp.zeros_like(cost), cost)
    result = first_failure((~finite, RESULTS.nonfinite_input), (degenerate, RESULTS.degenerate_points))
    valid = jnp.broadcast_to(~bad, (2,))
    return ResectionResult(R, t, gamma, cost, valid, d, result, model)


def resect_weak_perspective(X, Y, weights=None) -> ResectionResult:
    """Optimal planar resection of the weak-perspective camera — paper 000 §5, Table 9.

    Solves ``min_{γ>0, R, t} Σ_j w_j ||γ R[:2] x_j + t - y_j||²`` in closed form:
    PrepareData, ``B = Z W⁻¹``, ``γ = μ₊(B)``, ``u = rank₁(I - BBᵀ/γ²)``,
    ``R± = det(U) [B/γ, ±u; ·] Uᵀ`` (third row a cross product), ``t = ȳ - γ R[:2] x̄``
    (eq. 3). The optimal cost is the part of the image the plane cannot explain (eq. 5);
    for m = 3 it is 0.

    Args:
        X: (m, 3) coplanar model points (any plane), or (m, 2) points on ``z = 0``.
        Y: (m, 2) image points. Units are arbitrary (pixels in the papers).
        weights: optional (m,) ≥ 0; zero-weight points are ignored (padding).

    Returns a :class:`ResectionResult` (two solutions). Non-coplanar 3D points are
    implicitly projected onto their least-squares plane; ``cost`` is always the true
    reprojection cost. Derivatives: implicit differentiation of each branch's optimality
    conditions (finite at frontal views, where the branches meet).
    """
    X, Y, w, d, s, finite = _inputs(X, Y, weights, None, 1.0, False)
    R, t, gamma, aux = _solve_wp(X, Y, w, d, s)
    return _finish(X, Y, w, d, R, t, gamma, aux, finite, "weak_perspective")


def resect_paraperspective(X, Y, d, weights=None) -> ResectionResult:
    """Optimal planar resection of the paraperspective camera — paper 000 §5, Table 4.

    Solves ``min_{γ>0, R, t} Σ_j w_j ||γ [I d] R x_j + t - y_j||²`` with the known
    direction ``d`` (2,) (see :func:`jaxaffine.paraperspective_direction`): as the
    weak-perspective solver after the change of basis ``H⁻¹`` of Table 8
    (``H Hᵀ = I + d dᵀ``, ``[I d] R_d = [H 0]``): ``B̃ = H⁻¹ B``, ``γ = μ₊(B̃)``,
    ``R± = det(U) R_d [B̃/γ, ±ũ; ·] Uᵀ``. Shapes as :func:`resect_weak_perspective`.
    """
    X, Y, w, d, s, finite = _inputs(X, Y, weights, d, 1.0, True)
    R, t, gamma, aux = _solve_pp(X, Y, w, d, s)
    return _finish(X, Y, w, d, R, t, gamma, aux, finite, "paraperspective")
