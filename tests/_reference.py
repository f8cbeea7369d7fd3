"""Reference implementations used only by the tests: the reprojection loss as a function
of a local pose increment, and the implicit-function derivative of a solution computed
by autodiff (``jacfwd`` of ``grad``) and a LAPACK eigen-decomposition — the first-wave
method, which the closed forms of ``jaxaffine._resection.implicit`` replace."""

import jax
import jax.numpy as jnp

from jaxaffine._core.rotations import hat, so3_exp
from jaxaffine._numerics.linalg import eigh_sym3


def lift_points(X):
    if X.shape[-1] == 3:
        return X
    return jnp.concatenate([X, jnp.zeros(X.shape[:-1] + (1,), X.dtype)], axis=-1)


def project_to_plane(X, w):
    """Orthogonal projection of ``X`` (m, 3) onto its weighted least-squares plane."""
    W = jnp.sum(w)
    x_mean = jnp.sum(w[:, None] * X, axis=0) / jnp.where(W > 0, W, 1)
    Xc = X - x_mean
    _, V = eigh_sym3(jnp.einsum("m,mi,mj->ij", w, Xc, Xc))
    n = V[:, 2]
    return X - (Xc @ n)[:, None] * n[None, :]


def pose_loss(model):
    """Weighted reprojection cost, on the points projected onto their least-squares plane
    (the problem the algebraic solvers solve), as a function of a local pose increment
    ``θ = (ω, δt, δγ)`` around a solution, ``R = R₀ exp([ω]×)``."""

    def loss(theta, data):
        R0, t0, g0, X, Y, w, d, s_known = data
        present = (w > 0)[:, None]
        X = jnp.where(present & jnp.isfinite(X), X, 0)
        Y = jnp.where(present & jnp.isfinite(Y), Y, 0)
        X = project_to_plane(X, w) if X.shape[-1] == 3 else lift_points(X)
        R = R0 @ so3_exp(theta[:3])
        t = t0 + theta[3:5]
        gamma = s_known if model == "orthographic" else g0 + theta[5]
        Pm = gamma * (R[:2, :] + d[:, None] * R[None, 2, :])
        r = X @ Pm.T + t - Y
        return jnp.sum(w * jnp.sum(r * r, axis=-1))

    return loss


def implicit_tangent(loss, theta0, data, ddata):
    """``dθ = -H⁺ ∂_data(∇_θ loss) · ddata`` by autodiff, with an eigen pseudo-inverse."""
    grad = jax.grad(loss, argnums=0)
    H = jax.jacfwd(grad, argnums=0)(theta0, data)
    H = 0.5 * (H + H.T)
    _, b = jax.jvp(lambda dat: grad(theta0, dat), (data,), (ddata,))
    lam = 1e-12 * jnp.maximum(1.0, jnp.trace(jnp.abs(H)))
    w, V = jnp.linalg.eigh(H)
    wr = jnp.where(jnp.abs(w) > lam, w, jnp.inf)
    return -(V @ ((V.T @ b) / wr))


def reference_tangents(model, res, X, Y, w, d, s, dX, dY, dw, dd, ds):
    """Tangents ``(dR (2, 3, 3), dt (2, 2), dγ (2,))`` of both solutions of ``res`` by the
    autodiff implicit function theorem."""
    loss = pose_loss(model)
    k = 5 if model == "orthographic" else 6
    out = []
    for i in range(2):
        data = (res.R[i], res.t[i], res.scale[i], X, Y, w, d, s)
        ddata = (jnp.zeros_like(res.R[i]), jnp.zeros_like(res.t[i]), jnp.zeros_like(res.scale[i]), dX, dY, dw, dd, ds)
        th = implicit_tangent(loss, jnp.zeros((k,), Y.dtype), data, ddata)
        dg = ds if model == "orthographic" else th[5]
        out.append((res.R[i] @ hat(th[:3]), th[3:5], dg))
    return tuple(jnp.stack(z) for z in zip(*out))


def table8(d):
    """The change of basis of the paraperspective resection, as arrays (Bartoli & Collins
    (JMIV 2018) Appendices B–C, Table 8); the solver uses its scalar form
    ``jaxaffine._resection.weak_para._table8_lists``.

    **Arguments:**

    - `d`: (2,) the paraperspective direction.

    **Returns:**

    ``(H, H⁻¹, R_d)``: ``H`` (2, 2) lower triangular with ``H Hᵀ = I + d dᵀ``, its
    inverse, and ``R_d ∈ SO(3)`` (3, 3) with ``[I d] R_d = [H 0]``. No singularity at
    ``d = 0``.
    """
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
