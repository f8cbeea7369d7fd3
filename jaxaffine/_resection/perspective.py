"""Planar pose of a calibrated perspective camera: the paraperspective closed form in
normalized coordinates, lifted to perspective, then a fixed number of Levenberg–Marquardt
steps written for the 6-parameter pose (Bartoli & Collins, JMIV 2018, §2.2 and §6.2.3).

The problem (points as rows, ``R`` model to camera, ``t ∈ R³``):

    ``min_{R ∈ SO(3), t} E(R, t) = Σ_j w_j ||π(K (R x_j + t)) - y_j||²``      (pixels²)

with ``π(u, v, w) = (u / w, v / w)``. For upper-triangular ``K`` the pixel residual is
``A (n_j - ŷ_j)``, ``A = K[:2, :2] / K₃₃``, ``n_j = (p₁, p₂) / p₃`` the normalized
projection of ``p_j = R x_j + t`` and ``ŷ_j`` the normalized image point (``K⁻¹ y``).

1. **Start** (closed form). The paraperspective resection of ``(x_j, ŷ_j)`` with the
   direction of the weighted normalized centroid (§5, Table 4; Horaud et al. 1997), both
   solutions of the planar two-fold ambiguity, each lifted to a perspective pose (depth
   ``Z₀ = 1 / γ`` on the centroid's sightline).
2. **Refine**. From each start, ``max_steps`` Levenberg–Marquardt steps on the local
   parameters ``θ = (ω, δt)``, ``R ← cay(ω) R``, ``t ← t + δt``: the Gauss–Newton
   normal equations ``(JᵀWJ + μ D) δ = -JᵀWr`` (closed-form 6×6, ``D`` the diagonal of
   ``JᵀWJ``, Marquardt's scaling) solved by a fixed-loop Cholesky; a step is kept only if
   it lowers ``E``, and ``μ`` shrinks (kept) or grows (rejected). Every problem runs
   exactly ``max_steps`` steps, so ``vmap`` wastes no lane. The two slots are one
   vmapped body.
3. **Order**. Slots sorted by ``E`` (invalid last). Perspective resolves the two-fold
   ambiguity of the affine models except near fronto-parallel planes or for weak
   perspective effects; ``ambiguous`` flags when the second cost is within
   ``ambiguity_ratio`` of the first.

Derivatives (custom JVP) by the implicit function theorem at the refined minimum:
``H dθ = -∂_data ∇_θ E · d(data)``, ``H`` the full Hessian of ``E`` in the local
parameters, solved by the same fixed-loop Cholesky; ``dR = [dω]× R``, ``dt = dδt``. The
start carries no derivative (a minimum does not depend on its starting point). Each slot
is its own smooth branch; the sort is a discrete selection.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._core.cameras import PerspectiveCamera, lift_points, lift_to_perspective, normalized_points
from .._core.check import (
    ImagePoints,
    ModelPoints,
    PointWeights,
    check_points,
    check_shape,
    check_weights,
    float_dtype,
    sanitize,
)
from .._core.jit import public
from .._core.results import RESULTS, first_failure
from .._core.rotations import hat, so3_cayley
from .._numerics.linalg import cho_solve, cholesky
from .weak_para import resect_paraperspective

MAX_STEPS = 10
"""Default number of Levenberg–Marquardt steps per slot."""

AMBIGUITY_RATIO = 1.5
"""Default ``ambiguity_ratio``: the two solutions are ambiguous when the second cost is at
most this multiple of the first."""

_MU0 = 1e-3
_MU_DOWN = 0.1
_MU_UP = 16.0
_GN_STEPS = 2


class PerspectiveResult(eqx.Module):
    """The two solutions of a planar perspective resection
    ([`resect_perspective`][jaxaffine.resect_perspective]), best first.

    **Fields:**

    - `R`: ``(2, 3, 3)`` rotations, model to camera.
    - `t`: ``(2, 3)`` translations (camera frame, model units).
    - `K`: ``(3, 3)`` the intrinsics (pixels).
    - `cost`: ``(2,)`` the weighted reprojection cost ``Σ_j w_j ||π(K (R x_j + t)) -
        y_j||²`` (pixels²) of each slot, ascending among valid slots.
    - `valid`: ``(2,)`` bool: the slot is finite and sees every present point in front of
        the camera (positive depth). Invalid slots come last.
    - `ambiguous`: ``()`` bool: both slots are valid, distinct, and
        ``cost[1] ≤ ambiguity_ratio · cost[0]`` (the data do not clearly tell the two
        planar solutions apart; both are returned either way).
    - `result`: ``successful``, ``degenerate_points`` (fewer than 3 effective points,
        colinear or coincident model points) or ``nonfinite_input``.
    """

    R: Float[Array, "2 3 3"]
    t: Float[Array, "2 3"]
    K: Float[Array, "3 3"]
    cost: Float[Array, "2"]
    valid: Bool[Array, "2"]
    ambiguous: Bool[Array, ""]
    result: RESULTS

    def camera(self, i: int = 0) -> PerspectiveCamera:
        """One solution as a [`PerspectiveCamera`][jaxaffine.PerspectiveCamera].

        **Arguments:**

        - `i`: the slot (0: the best, or 1).

        **Returns:**

        A [`PerspectiveCamera`][jaxaffine.PerspectiveCamera] (batched results keep their
        leading axes).
        """
        return PerspectiveCamera(self.R[..., i, :, :], self.t[..., i, :], self.K)

    def cameras(self) -> PerspectiveCamera:
        """Both solutions as one [`PerspectiveCamera`][jaxaffine.PerspectiveCamera] whose
        last batch axis is the slot (2)."""
        return PerspectiveCamera(self.R, self.t, jnp.broadcast_to(self.K[..., None, :, :], self.R.shape))

    def best(self) -> PerspectiveCamera:
        """The best solution (slot 0) as a [`PerspectiveCamera`][jaxaffine.PerspectiveCamera]."""
        return self.camera(0)


# ----------------------------------------------------------------------------------
# the 6-parameter least-squares problem, in closed form


class _Data(eqx.Module):
    """A problem's data: model points ``X3`` (m, 3), normalized image points ``Yn``
    (m, 2), weights ``w`` (m,), the pixel map ``A = K[:2, :2] / K₃₃`` (as its three
    entries ``a b; 0 c``)."""

    X3: Array
    Yn: Array
    w: Array
    a: Array
    b: Array
    c: Array


def _data(X3, Y, w, K):
    A = K[:2, :2] / K[2, 2]
    return _Data(X3, normalized_points(Y, K), w, A[0, 0], A[0, 1], A[1, 1])


def _project(R, t, dt: _Data):
    """Camera-frame points ``p`` (m, 3), ``1 / p₃`` (a depth of 0 read as the smallest
    normal number), the pixel residuals ``r = A (n - ŷ)`` (m, 2)."""
    q = dt.X3 @ R.T
    p = q + t
    z = p[:, 2]
    tiny = jnp.finfo(p.dtype).tiny
    iz = 1 / jnp.where(jnp.abs(z) > tiny, z, tiny)
    e0 = p[:, 0] * iz - dt.Yn[:, 0]
    e1 = p[:, 1] * iz - dt.Yn[:, 1]
    r = jnp.stack([dt.a * e0 + dt.b * e1, dt.c * e1], -1)
    return q, p, iz, r


def _cost(R, t, dt: _Data):
    _, _, _, r = _project(R, t, dt)
    return jnp.sum(dt.w * jnp.sum(r * r, -1))


def _system(R, t, dt: _Data):
    """``E``, the Hessian ``H`` (6, 6) of ``E / 2``, its gradient ``g`` (6,) in the
    local parameters ``θ = (ω, δt)`` at ``(R, t)`` (``R ← cay(ω) R``, ``t ← t + δt``)
    and the Gauss–Newton part ``H_GN`` of ``H``, in closed form.

    With ``q = R x``, ``p = q + t``, ``n = (p₁, p₂) / p₃``, ``r = A (n - ŷ)``:
    ``∂p/∂θ = M = [-[q]×, I]``, ``V = ∂r/∂p = (1 / p₃) A [I, -n]`` (2 × 3), the point's
    gradient in ``p`` ``G = w Vᵀ r`` and ``g = Σ Mᵀ G``. With a per-point 3 × 3 ``T``,
    ``Σ Mᵀ T M`` has the blocks ``ωω = Σ [q]× T [q]×ᵀ``, ``ωt = Σ [q]× T``,
    ``tt = Σ T``: ``H_GN`` from ``T = w VᵀV``, ``H`` from ``T = w VᵀV + S`` with
    ``S = Σ_b u_b ∇²n_b`` (``u = w Aᵀ r``: ``(1 / p₃²) [[0, 0, -u₁], [0, 0, -u₂],
    [-u₁, -u₂, 2 u·n]]``), plus the chart's ``½ (G qᵀ + q Gᵀ) - (G·q) I`` on the ``ωω``
    block (``cay(ω) = I + [ω]× + [ω]×² / 2 + O(|ω|³)``). Newton's method is quadratic
    near the minimum also where the two planar minima merge, where Gauss–Newton is only
    linear."""
    q, p, iz, r = _project(R, t, dt)
    n0, n1 = p[:, 0] * iz, p[:, 1] * iz
    zero = jnp.zeros_like(iz)
    V = iz[:, None, None] * jnp.stack(
        [
            jnp.stack([dt.a + zero, dt.b + zero, -(dt.a * n0 + dt.b * n1)], -1),
            jnp.stack([zero, dt.c + zero, -dt.c * n1], -1),
        ],
        1,
    )  # (m, 2, 3)
    wV = dt.w[:, None, None] * V
    Gp = jnp.sum(wV * r[:, :, None], 1)  # (m, 3)
    Tgn = jnp.sum(wV[:, :, :, None] * V[:, :, None, :], 1)  # (m, 3, 3)
    u0 = dt.w * dt.a * r[:, 0]
    u1 = dt.w * (dt.b * r[:, 0] + dt.c * r[:, 1])
    iz2 = iz * iz
    s02, s12, s22 = -u0 * iz2, -u1 * iz2, 2 * (u0 * n0 + u1 * n1) * iz2
    S = jnp.stack(
        [jnp.stack([zero, zero, s02], -1), jnp.stack([zero, zero, s12], -1), jnp.stack([s02, s12, s22], -1)], 1
    )
    T = jnp.stack([Tgn, Tgn + S])  # (2, m, 3, 3)
    qb = jnp.broadcast_to(q[None, :, :, None], T.shape)
    QT = jnp.cross(qb, T, axisa=2, axisb=2, axisc=2)  # [q]× T
    QTQ = jnp.cross(qb, jnp.swapaxes(QT, -1, -2), axisa=2, axisb=2, axisc=2)  # [q]× ([q]× T)ᵀ
    ww, wt, tt = jnp.sum(QTQ, 1), jnp.sum(QT, 1), jnp.sum(T, 1)
    Hs = jnp.concatenate([jnp.concatenate([ww, wt], -1), jnp.concatenate([jnp.swapaxes(wt, -1, -2), tt], -1)], -2)
    g = jnp.concatenate([jnp.sum(jnp.cross(q, Gp), 0), jnp.sum(Gp, 0)])
    E = jnp.sum(dt.w * jnp.sum(r * r, -1))
    Gq = jnp.sum(Gp[:, :, None] * q[:, None, :], 0)
    chart = 0.5 * (Gq + Gq.T) - jnp.trace(Gq) * jnp.eye(3, dtype=q.dtype)
    H = Hs[1] + jnp.pad(chart, ((0, 3), (0, 3)))
    return E, H, g, Hs[0]


def _update(R, t, delta):
    return so3_cayley(delta[:3]) @ R, t + delta[3:]


def _damped_solve(H, Hgn, g, mu):
    """``(H + μ (diag H_GN + floor)) δ = -g`` by the fixed-loop Cholesky; ``floor`` a
    relative ``eps`` of the trace (so a rank-deficient ``H`` still gives a step)."""
    dtype = H.dtype
    dH = jnp.diagonal(Hgn)
    floor = jnp.finfo(dtype).eps * jnp.sum(dH) / 6 + jnp.finfo(dtype).tiny
    Hd = H + jnp.diag(mu * (dH + floor))
    return cho_solve(cholesky(Hd), -g)


def _lm(R, t, dt: _Data, max_steps: int):
    """``max_steps`` Levenberg–Marquardt steps from ``(R, t)``; returns the last kept
    point and its cost.

    The first ``_GN_STEPS`` steps use the Gauss–Newton matrix (positive semi-definite:
    robust far from the minimum), the later ones the full Hessian (quadratic
    convergence). A step is kept if it does not raise ``E`` beyond its rounding
    (``64 eps E``: near the minimum the decrease is below the cost's rounding while the
    parameters still move, and the derivatives need them converged). The damping ``μ``
    is divided by 10 when a step is kept and multiplied by 16 when it is rejected.

    From the paraperspective start, 10 steps reach the minimum to rounding on the
    problems of the tests and the benchmark (4–50 points, tilt 0–80°, 0–2 px) except for
    a few per cent of 4-point near-frontal problems, where the start that lies in the
    basin of the better minimum can need more steps (``max_steps``)."""
    dtype = t.dtype
    eps = jnp.finfo(dtype).eps

    def body(k, state):
        R, t, E, H, Hgn, g, mu = state
        Hk = jnp.where(k < _GN_STEPS, Hgn, H)
        delta = _damped_solve(Hk, Hgn, g, mu)
        Rn, tn = _update(R, t, delta)
        En, Hn, gn, Hgnn = _system(Rn, tn, dt)
        keep = jnp.isfinite(En) & (En <= E * (1 + 64 * eps))
        R = jnp.where(keep, Rn, R)
        t = jnp.where(keep, tn, t)
        E = jnp.where(keep, En, E)
        H = jnp.where(keep, Hn, H)
        Hgn = jnp.where(keep, Hgnn, Hgn)
        g = jnp.where(keep, gn, g)
        mu = jnp.where(keep, jnp.maximum(mu * _MU_DOWN, eps), mu * _MU_UP)
        return R, t, E, H, Hgn, g, mu

    E, H, g, Hgn = _system(R, t, dt)
    init = (R, t, E, H, Hgn, g, jnp.asarray(_MU0, dtype))
    R, t, E, _, _, _, _ = jax.lax.fori_loop(0, max_steps, body, init)
    return R, t, E


# ----------------------------------------------------------------------------------
# implicit derivatives at the minimum


def _half_gradient(R, t, X3, Y, w, K):
    """``∇_θ E / 2`` at ``θ = 0`` as a function of the data (closed form)."""
    return _system(R, t, _data(X3, Y, w, K))[2]


@jax.custom_jvp
def _attach(R, t, X3, Y, w, K):
    """Identity on a minimizer ``(R, t)``; its JVP is the implicit-function tangent."""
    return R, t


@_attach.defjvp
def _attach_jvp(primals, tangents):
    R, t, X3, Y, w, K = primals
    _, _, dX3, dY, dw, dK = tangents
    _, dg = jax.jvp(lambda X3_, Y_, w_, K_: _half_gradient(R, t, X3_, Y_, w_, K_), (X3, Y, w, K), (dX3, dY, dw, dK))
    _, H, _, _ = _system(R, t, _data(X3, Y, w, K))
    dtheta = cho_solve(cholesky(H), -dg)
    return (R, t), (hat(dtheta[:3]) @ R, dtheta[3:])


def refine_perspective(R0, t0, X3, Y, w, K, max_steps: int):
    """The refinement of one slot: ``max_steps`` LM steps from ``(R0, t0)`` (no
    derivative with respect to the start), the result attached to the data by its
    implicit tangent. Returns ``(R, t, E)``; ``E`` differentiable (envelope theorem)."""
    sg = jax.lax.stop_gradient
    R, t, _ = _lm(sg(R0), sg(t0), _data(sg(X3), sg(Y), sg(w), sg(K)), max_steps)
    R, t = _attach(R, t, X3, Y, w, K)
    return R, t, _cost(R, t, _data(X3, Y, w, K))


def perspective_start(X3, Yn, w):
    """Both paraperspective solutions of ``(X3, Yn)`` (normalized coordinates) with the
    direction of the weighted centroid's sightline, as a [`ResectionResult`][jaxaffine.ResectionResult]."""
    W = jnp.maximum(jnp.sum(w), jnp.finfo(w.dtype).tiny)
    d = -jnp.sum(w[:, None] * Yn, 0) / W
    return resect_paraperspective.__wrapped__(X3, Yn, d, w)


# ----------------------------------------------------------------------------------
# the public solver


def _distinct(R0, R1):
    """The two slots are different poses: their rotations differ by more than
    ``16 sqrt(eps)`` (Frobenius), the accuracy to which two refinements that reach the
    same minimum agree."""
    D = R0 - R1
    return jnp.sum(D * D) > (16 * jnp.sqrt(jnp.finfo(R0.dtype).eps)) ** 2


@public(arrays=("ambiguity_ratio",))
def resect_perspective(
    X: ModelPoints,
    Y: ImagePoints,
    K,
    weights: PointWeights = None,
    *,
    refine: bool = True,
    max_steps: int = MAX_STEPS,
    ambiguity_ratio=AMBIGUITY_RATIO,
) -> PerspectiveResult:
    """Planar pose of a calibrated perspective camera, both solutions — the
    paraperspective closed form in normalized coordinates (Bartoli & Collins, JMIV 2018,
    §5 and §6.2.3) lifted to perspective and refined by Levenberg–Marquardt (module
    docstring).

    Minimizes ``E(R, t) = Σ_j w_j ||π(K (R x_j + t)) - y_j||²`` (pixels²) over
    ``R ∈ SO(3)``, ``t ∈ R³``, ``π(u, v, w) = (u / w, v / w)``, from each of the two
    solutions of the planar ambiguity. Derivatives with respect to ``X``, ``Y``, ``K``
    and ``weights`` by the implicit function theorem at the refined minimum (each slot
    its own smooth branch; the order of the slots is a discrete selection).

    **Arguments:**

    - `X`: ``(m, 3)`` coplanar model points (any plane), or ``(m, 2)`` points on
        ``z = 0``; m ≥ 3 (4 or more for a unique pose).
    - `Y`: ``(m, 2)`` image points (pixels, undistorted).
    - `K`: ``(3, 3)`` upper-triangular intrinsics (pixels).
    - `weights`: optional ``(m,)`` ≥ 0; 0 marks absent points (padding).
    - `refine`: run the Levenberg–Marquardt refinement (static); ``False`` returns the
        lifted closed-form poses (then differentiable through the closed form). Keyword
        only.
    - `max_steps`: the number of Levenberg–Marquardt steps of each slot (static; every
        problem runs exactly this many). Keyword only.
    - `ambiguity_ratio`: the cost ratio below which ``ambiguous`` is set (default 1.5).
        Keyword only.

    **Returns:**

    A [`PerspectiveResult`][jaxaffine.PerspectiveResult] (two slots, best first; its
    [`best`][jaxaffine.PerspectiveResult.best] is a
    [`PerspectiveCamera`][jaxaffine.PerspectiveCamera]).
    """
    if not isinstance(max_steps, int) or max_steps < 0:
        raise ValueError(f"`max_steps` must be a non-negative int, got {max_steps!r}")
    dtype = float_dtype(X, Y, K, weights)
    X = check_points(X, "X", (2, 3), dtype, min_points=3)
    m = X.shape[0]
    Y = check_shape(Y, "Y", (m, 2), dtype)
    K = check_shape(K, "K", (3, 3), dtype)
    w = check_weights(weights, m, dtype)
    ratio = jnp.asarray(ambiguity_ratio, dtype)
    X3 = lift_points(X)
    # absent points (weight 0, negative or non-finite) may hold anything
    w_ok = jnp.isfinite(w)
    w = jnp.where(w_ok, jnp.maximum(w, 0), 0)
    present = w > 0
    rows_ok = jnp.all(jnp.isfinite(X3), -1) & jnp.all(jnp.isfinite(Y), -1)
    finite = jnp.all(w_ok) & jnp.all(rows_ok | ~present) & jnp.all(jnp.isfinite(K))
    K = jnp.where(finite, K, jnp.eye(3, dtype=dtype))
    X3 = jnp.where(present[:, None] & rows_ok[:, None], X3, 0)
    Y = jnp.where(present[:, None] & rows_ok[:, None], Y, 0)
    w = jnp.where(rows_ok, w, 0)

    if refine:
        sg = jax.lax.stop_gradient
        start = perspective_start(sg(X3), normalized_points(sg(Y), sg(K)), sg(w))
        cams = lift_to_perspective(start.R, start.scale, sg(X3), normalized_points(sg(Y), sg(K)), sg(w), sg(K))
        R, t, E = jax.vmap(refine_perspective, in_axes=(0, 0, None, None, None, None, None))(
            cams.R, cams.t, X3, Y, w, K, max_steps
        )
    else:
        Yn = normalized_points(Y, K)
        start = perspective_start(X3, Yn, w)
        cams = lift_to_perspective(start.R, start.scale, X3, Yn, w, K)
        R, t = cams.R, cams.t
        dt = _data(X3, Y, w, K)
        E = jax.vmap(lambda R_, t_: _cost(R_, t_, dt))(R, t)

    bad = ~finite | ~jnp.asarray(start.result == RESULTS.successful)
    depth = jnp.einsum("sij,mj->smi", R, X3)[..., 2] + t[:, 2:3]  # (2, m)
    in_front = jnp.all((depth > 0) | ~present[None], -1)
    ok = jnp.all(jnp.isfinite(R), (-1, -2)) & jnp.all(jnp.isfinite(t), -1) & jnp.isfinite(E)
    valid = ok & in_front & ~bad
    R = jnp.where(ok[:, None, None] & ~bad, R, jnp.eye(3, dtype=dtype))
    t = jnp.where(ok[:, None] & ~bad, t, jnp.asarray([0, 0, 1], dtype))
    E = jnp.where(ok & ~bad, E, 0)
    # best first: valid before invalid, then by cost (one comparison: two slots)
    key = jnp.where(valid, E, jnp.inf)
    swap = (key[1] < key[0]) | (valid[1] & ~valid[0])
    order = jnp.where(swap, jnp.asarray([1, 0]), jnp.asarray([0, 1]))
    R, t, E, valid = R[order], t[order], E[order], valid[order]
    floor = jnp.sum(w) * (jnp.finfo(dtype).eps * K[0, 0] / K[2, 2]) ** 2
    ambiguous = jnp.all(valid) & (E[1] <= ratio * E[0] + floor) & _distinct(R[0], R[1])
    result = first_failure((~finite, RESULTS.nonfinite_input), (bad, RESULTS.degenerate_points))
    return PerspectiveResult(sanitize(R), sanitize(t), K, sanitize(E), valid, ambiguous, result)
