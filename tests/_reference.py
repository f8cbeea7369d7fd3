"""Reference implementations used only by the tests: the reprojection loss as a function
of a local pose increment, and the implicit-function derivative of a solution computed
by autodiff (``jacfwd`` of ``grad``) and a LAPACK eigen-decomposition — the first-wave
method, which the closed forms of ``jaxaffine._resection.implicit`` replace."""

import jax
import jax.numpy as jnp
import numpy as np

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
    Xc = X - x_mean[None, :]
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
        r = X @ Pm.T + t[None, :] - Y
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


def table8(d, xp=jnp):
    """The change of basis of the paraperspective resection, as arrays (Bartoli & Collins
    (JMIV 2018) Appendices B–C, Table 8); the solver uses its scalar form
    ``jaxaffine._resection.weak_para._table8_lists``.

    **Arguments:**

    - `d`: (2,) the paraperspective direction.
    - `xp`: the array module (``jax.numpy``, or ``numpy`` for the tests' own arithmetic).

    **Returns:**

    ``(H, H⁻¹, R_d)``: ``H`` (2, 2) lower triangular with ``H Hᵀ = I + d dᵀ``, its
    inverse, and ``R_d ∈ SO(3)`` (3, 3) with ``[I d] R_d = [H 0]``. No singularity at
    ``d = 0``.
    """
    d1, d2 = d[0], d[1]
    a = 1 + d1 * d1
    b = a + d2 * d2
    ap, bp = xp.sqrt(a), xp.sqrt(b)
    app, bpp = 1 / ap, 1 / bp
    c = app * d1
    de = bpp * d2
    z = xp.zeros_like(d1)
    H = xp.stack([xp.stack([ap, z]), xp.stack([c * d2, app * bp])])
    Hinv = xp.stack([xp.stack([app, z]), xp.stack([-c * de, ap * bpp])])
    RdT = xp.stack([xp.stack([app, z, c]), xp.stack([-c * de, ap * bpp, app * de]), xp.stack([-bpp * d1, -de, bpp])])
    return H, Hinv, RdT.T


# ----------------------------------------------------------------------------------
# NumPy geometry for the tests' own arithmetic (no device programs)


def np_hat(w):
    w = np.asarray(w)
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def np_so3_exp(w):
    """Rodrigues' formula, ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np_hat(w)
    small = th < 1e-8
    a = np.where(small, 1.0 - th**2 / 6, np.sin(th) / np.where(small, 1, th))
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th)) / np.where(small, 1, th) ** 2)
    return np.eye(3) + a * K + b * (K @ K)


def np_random_rotations(rng, n):
    """``n`` Haar-distributed rotations (normalized Gaussian quaternions)."""
    q = rng.normal(size=(n, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def np_rotation_angle_deg(R1, R2):
    """The geodesic angle between rotations (degrees), ``atan2(|vee(M - Mᵀ)| / 2,
    (tr M - 1) / 2)`` with ``M = R1ᵀ R2``: accurate from 1e-7° to 180°."""
    M = np.swapaxes(np.asarray(R1), -1, -2) @ np.asarray(R2)
    v = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    s = np.linalg.norm(v, axis=-1) / 2
    c = (np.trace(M, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arctan2(s, c))


def np_rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def np_rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def np_rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def np_euler_zyx(yaw, pitch, roll):
    return np_rot_z(yaw) @ np_rot_y(pitch) @ np_rot_x(roll)


# ----------------------------------------------------------------------------------
# NumPy planar-SfM errors (Collins & Bartoli, TPAMI 2017, eqs. 26-28), as jaxaffine.metrics


def np_absor_2d(S_est, S_true, w=None):
    """The 2D similarity (reflections allowed) ``T ≈ scale Q S + t`` in weighted least
    squares (Umeyama): ``(scale, Q, t)``."""
    w = np.ones(len(S_est)) if w is None else np.asarray(w, float)
    W = w.sum()
    me, mt = (w[:, None] * S_est).sum(0) / W, (w[:, None] * S_true).sum(0) / W
    E, T = S_est - me, S_true - mt
    A = np.einsum("n,ni,nj->ij", w, T, E)
    U, _, Vt = np.linalg.svd(A)
    Q = U @ Vt
    var = np.sum(w[:, None] * E * E)
    scale = np.sum(Q * A) / var
    return scale, Q, mt - scale * Q @ me


def np_structure_error(S_est, S_true, valid=None, w=None):
    """E_S (eq. 26) over the slots ``S_est (K, N, 2)``: ``(E_S, slot, per-slot)``."""
    w = np.ones(len(S_true)) if w is None else np.asarray(w, float)
    valid = np.ones(len(S_est), bool) if valid is None else np.asarray(valid, bool)
    errs = []
    for S, ok in zip(S_est, valid):
        if not ok or not np.all(np.isfinite(S)) or not np.any(S - S.mean(0)):
            errs.append(np.inf)  # an invalid (or collapsed) slot is never selected
            continue
        s, Q, t = np_absor_2d(S, S_true, w)
        errs.append(np.sum(w * np.linalg.norm(s * S @ Q.T + t - S_true, axis=-1)) / w.sum())
    errs = np.asarray(errs)
    masked = np.where(valid, errs, np.inf)
    i = int(np.argmin(masked))
    return masked[i], i, errs


def np_sfm_errors(S_est, valid, R_est, t_est, S_true, R_true, t_true, w=None):
    """``(E_S, E_R, E_T, slot)`` of eqs. (26)–(28) for a result's slots (``R_est (K, M, 2,
    3, 3)``), as ``jaxaffine.metrics.sfm_errors``."""
    es, i, _ = np_structure_error(S_est, S_true, valid, w)
    if not np.any(valid):
        return np.inf, np.inf, np.inf, i
    s, Q, t = np_absor_2d(S_est[i], S_true, w)
    L = np.eye(3)
    L[:2, :2] = Q
    L[2, 2] = np.linalg.det(Q)
    Rg = R_est[i] @ L.T  # (M, 2, 3, 3)
    err = np_rotation_angle_deg(Rg, R_true[:, None])  # (M, 2)
    best = np.argmin(err, axis=1)
    M = len(R_true)
    Rb = Rg[np.arange(M), best]
    t3 = np.r_[t, 0.0]
    t_g = t_est[i] - (1 / s) * np.einsum("mij,j->mi", Rb[:, :2, :], t3)
    return es, err[np.arange(M), best].mean(), np.linalg.norm(t_g - t_true, axis=-1).mean(), i


def np_spread(Y, w):
    """Σ_j w_j ||y_j - ȳ||² of (padded) problems ``Y (n, m, 2)``, weights ``(n, m)``: the scale
    of a resection's cost."""
    c = np.sum(w[..., None] * Y, 1) / np.sum(w, 1)[:, None]
    return np.sum(w[..., None] * (Y - c[:, None]) ** 2, axis=(1, 2))
