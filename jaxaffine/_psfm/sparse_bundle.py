"""Block-sparse bundle adjustment of planar structure and affine cameras (orthographic,
weak-perspective, paraperspective) — Collins & Bartoli (TPAMI 2017) §IV, "Best+OBA" /
"Best+PBA", written for the problem.

Minimizes ``E = Σ_ij w_ij² ||A_i s_j + t_i - y_ij||²`` (eq. 6; ``w_ij = 1`` seen, 0
missing) over the points ``s_j ∈ R²`` on ``z = 0`` and every view's pose (and scale for
weak-/paraperspective). View ``i`` has ``p`` local parameters ``c_i`` (``p = 5``: the
Cayley rotation increment ``ω`` (3) and ``δt`` (2); ``p = 6`` with the log-scale increment;
`camera_from_increments`), through its affine matrix ``F_i(c_i) = [A_i | t_i]`` (2 × 3):
the residual ``F_i h_j - y_ij`` (``h_j = (s_j, 1)``) is bilinear in ``(F_i, s_j)``, so the
Jacobian of view ``i``'s parameters is ``D_i h_j`` with ``D_i = ∂F_i/∂c_i`` (2 × 3 × p,
by forward mode on one view).

One step of the package's Levenberg–Marquardt driver
(`jaxaffine._core.lm.levenberg_marquardt`: Marquardt's diagonal scaling, Nielsen's damping
update): the 2 × 2 point blocks ``P_j = Σ_i w_ij² A_iᵀ A_i`` are inverted in closed form, the
Schur complement ``U - W P⁻¹ Wᵀ`` is formed on the affine matrices (6M × 6M, the
Kronecker form ``W_ij = w_ij² h_j ⊗ A_i`` of `jaxaffine._psfm.affine_refine`) and
projected onto the pose parameters, ``Dᵀ (U - W P⁻¹ Wᵀ) D`` (pM × pM), which the
block elimination `jaxaffine._numerics.linalg.spd_block_solve` solves (no LAPACK); the points
follow by back-substitution. ``O(M² N)`` per step.

Gauge. Planar reconstruction is defined up to an in-plane motion of the plane for
orthographic cameras; for weak-/paraperspective cameras, whose planar matrices
``A_i = γ_i [I d_i] R_i[:, :2]`` are general 2 × 2 matrices, up to an affine map of the
plane (6 dof, the gauge of the affine factorization). The cameras compensate it exactly.
Inside the iterations it is held in one reference view (the used view with the largest
``|det A_i|``): its rotation increment about the plane normal ``ω_z`` and its ``δt``
(orthographic), or all its parameters (weak-/paraperspective); padding views are held
entirely. The reduced system is then positive definite. The minimum is finally moved, by the exact
similarity (rigid for orthographic cameras) of the plane that the cameras compensate,
into the gauge of the dense bundle adjustment: ``Gᵀ (S - S₀) = 0`` for the gauge
directions ``G`` at the initial structure ``S₀`` (centroid, in-plane rotation and scale
about it). For weak-/paraperspective cameras the two remaining (shear) directions of the
affine gauge are those of the reference view, where the dense bundle adjustment leaves
them to its damping: the costs agree, the structures up to an affine map.
With ``c⁰_j, c_j`` the centred initial and refined points, ``a = Σ c⁰·c``,
``b = Σ c⁰ × c``, the map ``s ↦ L (s - s̄) + s̄⁰`` with ``L = [[p, -q], [q, p]]`` meets
the constraints for ``(p, q) ∝ (a, -b)``, scaled to ``|(p, q)| = 1`` (orthographic) or
by ``Σ|c⁰|² / (a² + b²)``.

The driver's undamped Newton steps (the same step with ``μ = 0`` and the residual terms
``Σ r ∂²r`` of the full Hessian switched on) carry the parameters from LM's stopping
test to rounding accuracy.

Derivatives (`jaxaffine._core.lm.implicit_minimizer`, implicit function theorem at the
minimum): the tangent of
``(c, S)`` solves ``H (δc, δS) = -∂_(Y, w) ∇E · (dY, dw)`` with the full Hessian by the same
Schur complement, the reference view held; the gauge map above is differentiated as it
is, so the tangents are those of the returned gauge.
"""

import equinox as eqx
import jax
import jax.flatten_util as jfu
import jax.numpy as jnp

from .._core.cameras import OrthographicCamera, camera_from_increments, zero_increments
from .._core.lm import Step, implicit_minimizer, levenberg_marquardt
from .._numerics import tolerances as tol
from .._numerics.linalg import inv2, spd_block_solve


def _h(S):
    return jnp.concatenate([S, jnp.ones_like(S[:, :1])], axis=1)  # (N, 3)


def _unravel(cam):
    """The flat (p,) parameter vector of one view and its inverse (``ravel_pytree``)."""
    flat, unravel = jfu.ravel_pytree(zero_increments(cam))
    return flat, unravel


def _affine(cam):
    """``[A | t]`` (…, 2, 3) of planar points (the first two columns of ``matrix``)."""
    return jnp.concatenate([cam.matrix[..., :, :2], cam.t[..., :, None]], axis=-1)


def _view_F(cam, c):
    _, unravel = _unravel(cam)
    return _affine(camera_from_increments(cam, unravel(c)))


def _view_D(cam):
    """``∂F/∂c`` (2, 3, p) of one view at ``c = 0``."""
    c0, _ = _unravel(cam)
    return jax.jacfwd(lambda c: _view_F(cam, c))(c0)


def _view_D2(cam):
    """``∂²F/∂c²`` (2, 3, p, p) of one view at ``c = 0``."""
    c0, _ = _unravel(cam)
    return jax.jacfwd(jax.jacfwd(lambda c: _view_F(cam, c)))(c0)


def _held(cam, ref_mask, used):
    """(M, p) bool: the parameters held fixed — for orthographic cameras ``ω_z`` and ``δt``
    of the reference view (the rigid gauge of the plane); for weak-/paraperspective every
    parameter of the reference view (their planar matrices ``A_i`` are general 2 × 2
    matrices, so the gauge is the plane's affine group, 6 dof, as for the affine
    factorization); everything of the padding views."""
    z = zero_increments(jax.tree.map(lambda a: a[0], cam))
    mark = {k: jnp.ones_like(v) for k, v in z.items()}
    if isinstance(cam, OrthographicCamera):
        mark["w"] = jnp.asarray([0, 0, 1], z["w"].dtype)
    flat, _ = jfu.ravel_pytree(mark)
    return (ref_mask[:, None] & (flat[None] > 0)) | ~used[:, None]


def reference_view(F, w):
    """(M,) bool: the used view with the largest ``|det A_i|`` (the gauge's reference)."""
    used = jnp.any(w > 0, axis=1)
    det = F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]
    return jnp.arange(F.shape[0]) == jnp.argmax(jnp.where(used, jnp.abs(det), -1))


def residuals(F, S, Y, w):
    """``(M, N, 2)``: ``w_ij (A_i s_j + t_i - y_ij)``."""
    return w[..., None] * (jnp.einsum("mab,nb->mna", F[:, :, :2], S) + F[:, None, :, 2] - Y)


def _gradient(F, S, Y, w):
    """Gradient of ``½ E`` w.r.t. ``F`` (M, 2, 3) and ``S`` (N, 2), and the residuals."""
    r = residuals(F, S, Y, w)
    gF = jnp.einsum("mn,mna,np->map", w, r, _h(S))
    gS = jnp.einsum("mn,mab,mna->nb", w, F[:, :, :2], r)
    return gF, gS, r


def _points_inverse(P, w):
    used = jnp.any(w > 0, axis=0)
    eye = jnp.eye(2, dtype=P.dtype)
    return jnp.where(used[:, None, None], jax.vmap(inv2)(jnp.where(used[:, None, None], P, eye)), 0)


def _solve(Cc, P, Wc, gc, gS, mu, floor, held, w):
    """Solve ``(H + μ (diag H + floor)) (δc, δS) = -(gc, gS)`` by the Schur complement
    on the points. ``H`` has the camera blocks ``Cc`` (M, p, p), the point blocks ``P``
    (N, 2, 2) and the coupling ``Wc`` (M, N, p, 2); the ``held`` (M, p) parameters stay
    at 0. The reduced camera system ``U - W P⁻¹ Wᵀ`` is one (pM × 2N) @ (2N × pM)
    product, solved by `spd_block_solve` with one block per view. Also returns the damping
    diagonals and the smallest pivot of the reduced system (positive exactly when the
    system, and so ``H`` with its point blocks, is positive definite)."""
    M, N, p, _ = Wc.shape
    dtype = Cc.dtype
    dCc = jnp.diagonal(Cc, axis1=1, axis2=2)  # (M, p)
    dP = jnp.diagonal(P, axis1=1, axis2=2)  # (N, 2)
    Pinv = _points_inverse(P + mu * jax.vmap(jnp.diag)(dP + floor), w)
    Yc = Wc[..., 0, None] * Pinv[None, :, None, 0, :] + Wc[..., 1, None] * Pinv[None, :, None, 1, :]  # W_ij P_j⁻¹
    off = Yc.transpose(0, 2, 1, 3).reshape(M * p, 2 * N) @ Wc.transpose(0, 2, 1, 3).reshape(M * p, 2 * N).T
    Cd = Cc + mu * (dCc + floor)[:, :, None] * jnp.eye(p, dtype=dtype)[None]
    U = (jnp.eye(M, dtype=dtype)[:, None, :, None] * Cd[:, :, None, :]).reshape(M * p, M * p)
    Sc = U - off
    rhs = (-gc + jnp.einsum("mnkc,nc->mk", Yc, gS)).reshape(M * p)
    keep = ~held.reshape(-1)
    Sc = jnp.where(keep[:, None] & keep[None, :], Sc, 0) + jnp.diag(jnp.where(keep, 0, 1).astype(dtype))
    rhs = jnp.where(keep, rhs, 0)
    dc, pivot = spd_block_solve(Sc, rhs, p, with_pivot=True)
    dc = dc.reshape(M, p)
    dS = jnp.einsum("nbc,nc->nb", Pinv, -gS - jnp.einsum("mnkb,mk->nb", Wc, dc))
    return dc, dS, dCc, dP, pivot


def _blocks(F, D, S, w):
    """Gauss–Newton blocks: ``Cc`` (M, p, p), ``P`` (N, 2, 2), ``Wc`` (M, N, p, 2), from
    the weighted Jacobians ``w_ij D_i h_j`` (pose) and ``w_ij A_i`` (point)."""
    h = _h(S)
    w2 = w * w
    A = F[:, :, :2]
    J = D[:, None, :, 0] * h[None, :, None, 0, None]
    J = J + D[:, None, :, 1] * h[None, :, None, 1, None] + D[:, None, :, 2]  # (M, N, 2, p) = D_i h_j
    # Cc_i = Σ_j w² J_ijᵀ J_ij = Σ_ab D_iaqk D_iarl (Σ_j w² h_jq h_jr)
    Hh = jnp.einsum("mn,nq,nr->mqr", w2, h, h)
    Cc = jnp.einsum("maqk,mqr,marl->mkl", D, Hh, D)
    P = jnp.einsum("mn,mab,mac->nbc", w2, A, A)
    Wc = w2[..., None, None] * jnp.einsum("mnak,mab->mnkb", J, A)
    return Cc, P, Wc


def _with_curvature(Cc, Wc, D, w, gF, D2, r, on):
    """The Gauss–Newton blocks plus ``on`` × the residual terms of the full Hessian:
    ``∂²F_i/∂c_i²`` contracted with the F-gradient ``gF`` (camera blocks) and
    ``r_ija D_i[a, b]`` (coupling); the point blocks have none (bilinear residual)."""
    Cc = Cc + on * jnp.einsum("maq,maqkl->mkl", gF, D2)
    Wc = Wc + on * jnp.einsum("mn,mna,mabk->mnkb", w, r, D[:, :, :2, :])
    return Cc, Wc


def _gn_step(F, D, S, w, gc, gS, mu, floor_fn, held, curvature=None):
    """The damped step ``(δc (M, p), δS (N, 2))``, the damping diagonals and the floor:
    Gauss–Newton blocks, plus the residual terms of the full Hessian when ``curvature =
    (gF, D2, r, on)`` (added where the scalar ``on`` is 1)."""
    Cc, P, Wc = _blocks(F, D, S, w)
    floor = floor_fn(Cc, P)
    if curvature is not None:
        Cc, Wc = _with_curvature(Cc, Wc, D, w, *curvature)
    dc, dS, dCc, dP, _ = _solve(Cc, P, Wc, gc, gS, mu, floor, held, w)
    return dc, dS, dCc, dP, floor


def _hessian_solve(x, data, held, b):
    """Solve ``H (δc, δS) = b`` with the full Hessian ``H`` at ``x = (cams, S)``: the
    Gauss–Newton blocks plus the residual terms ``Σ_a r_ija ∂²r_ija`` (``∂²F_i/∂c_i²``
    contracted with the F-gradient; ``r_ija D_i[a, b]`` in the coupling).

    Where ``H`` is not positive definite — the loop stopped short of a minimum, where the
    implicit function theorem does not apply — the Gauss–Newton matrix (positive
    semi-definite) is used instead, so that the tangents, and the reverse-mode
    derivatives through them, stay finite. The choice is made on the primal values
    (one extra factorization), before the solve that the tangents go through."""
    (cams, S), (Y, w) = x, data
    F = _affine(cams)
    D = jax.vmap(_view_D)(cams)
    gF, _, r = _gradient(F, S, Y, w)
    curvature = (gF, jax.vmap(_view_D2)(cams), r)

    def solve(b_c, b_S, on):
        Cc, P, Wc = _blocks(F, D, S, w)
        Cc, Wc = _with_curvature(Cc, Wc, D, w, *curvature, on)
        return _solve(Cc, P, Wc, -b_c, -b_S, 0.0, tol.tiny(S.dtype), held, w)

    pivot = jax.lax.stop_gradient(solve(jnp.zeros_like(b[0]), jnp.zeros_like(b[1]), 1.0)[-1])
    dc, dS, _, _, _ = solve(*b, (pivot > 0).astype(S.dtype))
    return dc, dS


def _stationarity(x, data, held):
    """The gradient of ``E / 2`` in the local parameters: ``(Dᵀ g_F, g_S)``."""
    del held
    cams, S = x
    gF, gS, _ = _gradient(_affine(cams), S, *data)
    return jnp.einsum("maqk,maq->mk", jax.vmap(_view_D)(cams), gF), gS


def _tangent(x, data, held, dtheta, ddata):
    del data, held, ddata
    cams, _ = x
    dc, dS = dtheta
    _, dcams = jax.jvp(lambda d: _update(cams, d), (jnp.zeros_like(dc),), (dc,))
    return dcams, dS


def _update(cams, dc):
    _, unravel = _unravel(jax.tree.map(lambda a: a[0], cams))
    return jax.vmap(lambda c, d: camera_from_increments(c, unravel(d)))(cams, dc)


def _cost(cams, S, Y, w):
    r = residuals(_affine(cams), S, Y, w)
    return jnp.sum(r * r)


def _lm(cams, S, Y, w, steps: int, rtol, atol):
    """`levenberg_marquardt` on ``(cams, S)``: the damped steps on the Gauss–Newton
    blocks, the polish with the residual terms of the full Hessian switched on."""
    dtype = S.dtype
    held = _held(cams, reference_view(_affine(cams), w), jnp.any(w > 0, axis=1))
    n_par = held.size + S.size

    def floor_fn(Cc, P):
        trace = jnp.sum(jnp.diagonal(Cc, axis1=1, axis2=2)) + jnp.sum(jnp.diagonal(P, axis1=1, axis2=2))
        return tol.damping_floor(dtype) * trace / n_par + tol.tiny(dtype)

    def solve(x, mu, newton):
        cams, S = x
        F = _affine(cams)
        D = jax.vmap(_view_D)(cams)
        gF, gS, r = _gradient(F, S, Y, w)
        gc = jnp.einsum("maqk,maq->mk", D, gF)
        curvature = (gF, jax.vmap(_view_D2)(cams), r, newton.astype(dtype))
        dc, dS, dCc, dP, floor = _gn_step(F, D, S, w, gc, gS, mu, floor_fn, held, curvature)
        Dd = jnp.sum(dc * dc * (dCc + floor)) + jnp.sum(dS * dS * (dP + floor))
        dF = jnp.einsum("maqk,mk->maq", D, dc)
        return Step((dc, dS), jnp.sum(dc * gc) + jnp.sum(dS * gS), Dd, jnp.sqrt(jnp.sum(dF * dF) + jnp.sum(dS * dS)))

    def size(x):
        F = _affine(x[0])
        return jnp.sqrt(jnp.sum(F * F) + jnp.sum(x[1] * x[1]))

    def cost(x):
        return _cost(*x, Y, w)

    update = lambda x, d: (_update(x[0], d[0]), x[1] + d[1])  # noqa: E731
    final = levenberg_marquardt((cams, S), cost, solve, update, size, steps, rtol=rtol, atol=atol)
    return final.x[0], final.x[1], final.steps, final.converged, held


def _to_dense_gauge(cams, S, S0, with_scale: bool):
    """Move ``(cams, S)`` by the similarity of the plane (rigid without scale) that the
    cameras compensate exactly, to the gauge ``Gᵀ (S - S₀) = 0`` of the dense bundle
    adjustment (centroid, in-plane rotation and scale of ``S₀`` kept to first order)."""
    m0, m = jnp.mean(S0, axis=0), jnp.mean(S, axis=0)
    c0, c = S0 - m0[None], S - m[None]
    a = jnp.sum(c0 * c)
    b = jnp.sum(c0[:, 0] * c[:, 1] - c0[:, 1] * c[:, 0])
    tiny = tol.tiny(S.dtype)
    n2 = jnp.maximum(a * a + b * b, tiny)
    if with_scale:
        k = jnp.sum(c0 * c0) / n2
        p, q = k * a, -k * b
    else:
        k = 1 / jnp.sqrt(n2)
        p, q = k * a, -k * b
    L = jnp.stack([jnp.stack([p, -q]), jnp.stack([q, p])])
    S_new = c @ L.T + m0[None]
    lam = jnp.sqrt(p * p + q * q)
    cs, sn = p / lam, q / lam
    one, zero = jnp.ones_like(cs), jnp.zeros_like(cs)
    Rz = jnp.stack([jnp.stack([cs, -sn, zero]), jnp.stack([sn, cs, zero]), jnp.stack([zero, zero, one])])
    new = eqx.tree_at(lambda cm: cm.R, cams, cams.R @ Rz.T)
    if with_scale:
        new = eqx.tree_at(lambda cm: cm.scale, new, cams.scale / lam)
    shift = m0 - L @ m  # s' = L s + shift
    t = cams.t - jnp.einsum("mab,b->ma", new.matrix[:, :, :2], shift)
    return eqx.tree_at(lambda cm: cm.t, new, t), S_new


def sparse_bundle_adjust(S0, cams0, Y, w, steps: int, rtol, atol):
    """The block-sparse bundle adjustment of affine cameras from ``(S0 (N, 2), cams0)``
    on ``Y`` (M, N, 2) with weights ``w`` (M, N): at most ``steps`` LM steps and the
    driver's Newton polish. Returns ``(S, cams, cost, num_steps, converged)``;
    differentiable w.r.t. ``Y`` and ``w`` (implicit JVP), the gauge that of the dense
    bundle adjustment at ``S0``."""
    S0 = jax.lax.stop_gradient(S0)
    cams0 = jax.lax.stop_gradient(cams0)
    cams, S, k, converged, held = _lm(cams0, S0, jax.lax.stop_gradient(Y), jax.lax.stop_gradient(w), steps, rtol, atol)
    cams, S = implicit_minimizer((cams, S), (Y, w), held, _stationarity, _hessian_solve, _tangent)
    cams, S = _to_dense_gauge(cams, S, S0, not isinstance(cams0, OrthographicCamera))
    return S, cams, _cost(cams, S, Y, w), k, converged
