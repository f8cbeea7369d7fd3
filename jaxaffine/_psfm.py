"""Planar structure-from-motion with orthographic cameras — paper 002 (Collins & Bartoli).

Given the affine reconstruction ``Q̂ ≈ M^A S^A`` (:func:`affine_factorization`), the
metric upgrade is a 2×2 ``X`` with ``M^A_i X ∈ SS(2,2)`` (the top-left blocks of 2×3
Stiefel matrices) for every view. With ``W = X Xᵀ = f(w) = [[w1, w2], [w2, w3]]`` and
``E_i = M^A_iᵀ M^A_i`` the constraint ``λ₁(M^A_i W M^A_iᵀ) = 1`` (eq. 11) becomes, with
``s = w1 w3 - w2²`` (eqs. 15–16),

    b_i · (w, s) = 1,   b_i = [E_11, 2 E_12, E_22, -det E_i]
    (and det(M^A_i W M^A_iᵀ) ≤ 1)

* Exact PSfM-O (§III-C, Algorithms 1–2, M = 3): the 3×4 system's one-parameter
  solution family meets the quadric ``s = w1 w3 - w2²`` in 0, 1 or 2 points.
* Approximate PSfM-O (§III-D, Algorithms 3–4, M ≥ 3): all local minima of
  ``C(w) = ||B (w, s(w)) - 1||²`` from the real roots of a degree-7 polynomial in the
  Lagrange multiplier (eq. 25), plus the zero-cost points of Algorithm 1 that the
  polynomial misses when ``rank B = 3`` (M = 3 or a Theorem 2 configuration).
* Every structure ``Ŝ = X⁻¹ S^A`` is followed by the optimal orthographic resection of
  each view (:func:`resect_orthographic`, paper 000; both poses per view).

Baselines: MOVA (Appendix E) and TK-Factor (Tomasi–Kanade + planarisation, §IV-A).
Extensions (§III-E): weak-perspective / paraperspective with known intrinsics.
Degeneracy predicates of Theorems 1–2.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._factorization import AffineFactorization, affine_factorization
from ._linalg import det2, eigh_sym3, eps, inv2, safe_div, safe_sqrt, sqrtm_psd2
from ._poly import polyval, real_roots
from ._resection import resect_paraperspective, resect_weak_perspective
from ._resection_or import resect_orthographic
from ._results import RESULTS, first_failure
from ._jit import public

APPROXIMATE_SLOTS = 4
EXACT_SLOTS = 2
NEWTON_STEPS = 24


class PSfMResult(eqx.Module):
    """Solutions of a planar SfM problem (paper 002), ``K`` fixed slots sorted by
    reprojection error (best first; invalid slots last).

    Fields:
        S: (K, N, 2) metric structure of each solution (on the plane ``z = 0``, in the
            image units for orthographic cameras with ``k = 1``), centred.
        R: (K, M, 2, 3, 3) both resection solutions of every view (plane to camera).
        t: (K, M, 2) translations (equal for the two poses of a view).
        scale: (K, M) per-view magnification (1 for orthographic).
        cost: (K,) the reprojection error of eq. (6), ``Σ_ij V_ij ||k_i R_i[:2,:2] s_j + t_i - y_ij||²``
            (``inf`` in invalid slots).
        w: (K, 3) the upgrade ``W = [[w1, w2], [w2, w3]] = X Xᵀ`` in the gauge of ``affine``.
        upgrade_cost: (K,) ``C(w)`` of eq. (17) (0 for exact solutions).
        valid: (K,) bool.
        fallback: () bool, the MOVA fall-back filled slot 0 because nothing else was found.
        affine: the :class:`AffineFactorization` used.
        result: ``successful``; ``no_solution`` (no admissible upgrade; see ``fallback``);
            ``degenerate_motion`` (Theorem 1 (ii)/(iii): ``rank B ≤ 2``);
            or the affine factorisation's code.
        method: static name.
    """

    S: Float[Array, "K N 2"]
    R: Float[Array, "K M 2 3 3"]
    t: Float[Array, "K M 2"]
    scale: Float[Array, "K M"]
    cost: Float[Array, " K"]
    w: Float[Array, "K 3"]
    upgrade_cost: Float[Array, " K"]
    valid: Bool[Array, " K"]
    fallback: Bool[Array, ""]
    affine: AffineFactorization
    result: RESULTS
    method: str = eqx.field(static=True)

    @property
    def best(self) -> int:
        """Slot of the lowest reprojection error (always 0: slots are sorted)."""
        return 0


# ----------------------------------------------------------------------------------
# the upgrade constraint


@public
def constraint_rows(MA):
    """``B`` (M, 4): rows ``b_i = [E_11, 2 E_12, E_22, -det E_i]``, ``E_i = M^A_iᵀ M^A_i``
    (paper 002 eqs. 15–16, 34), for ``MA`` (M, 2, 2)."""
    E = jnp.einsum("mki,mkj->mij", MA, MA)
    d = det2(MA)
    return jnp.stack([E[:, 0, 0], 2 * E[:, 0, 1], E[:, 1, 1], -d * d], axis=-1)


def _lift_w(w):
    return jnp.concatenate([w, (w[..., 0] * w[..., 2] - w[..., 1] ** 2)[..., None]], axis=-1)


@public
def upgrade_cost(w, B):
    """``C(w) = ||B (w, w1 w3 - w2²) - 1||²`` (eq. 17), ``w`` (3,), ``B`` (M, 4)."""
    r = B @ _lift_w(w) - 1
    return jnp.sum(r * r)


_HPHI = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0]])  # numpy: no backend start on import


def _grad_hess(w, B):
    r = B @ _lift_w(w) - 1
    gphi = jnp.stack([w[2], -2 * w[1], w[0]])
    J = B[:, :3] + B[:, 3:4] * gphi[None, :]
    g = 2 * J.T @ r
    H = 2 * (J.T @ J + jnp.dot(B[:, 3], r) * _HPHI.astype(w.dtype))
    return g, H, jnp.sum(r * r)


def _solve3(H, g):
    c0 = jnp.cross(H[1], H[2])
    c1 = jnp.cross(H[2], H[0])
    c2 = jnp.cross(H[0], H[1])
    det = jnp.dot(H[0], c0)
    inv = jnp.stack([c0, c1, c2], axis=1)
    return safe_div(inv @ g, det), det


def _w_to_X(w):
    """Eq. (13): upper-triangular ``X`` with ``X Xᵀ = f(w)`` (for positive-definite f(w))."""
    w3 = jnp.where(w[2] > 0, w[2], 1)
    r3 = safe_sqrt(w3)
    x11 = safe_sqrt(jnp.maximum(w[0] - w[1] * w[1] / w3, 0))
    zero = jnp.zeros_like(r3)
    return jnp.stack([jnp.stack([x11, w[1] / r3]), jnp.stack([zero, r3])])


def _is_pd(w, dtype):
    s = w[0] * w[2] - w[1] * w[1]
    return (w[0] > 0) & (w[2] > 0) & (s > 16 * eps(dtype) * w[0] * w[2])


def _physical(w, MA, used, dtype):
    """``det(M^A_i f(w) M^A_iᵀ) ≤ 1`` for every used view (the second half of λ₁ = 1)."""
    s = w[0] * w[2] - w[1] * w[1]
    d = det2(MA) ** 2 * s
    return jnp.all(jnp.where(used, d <= 1 + 1e3 * eps(dtype) ** 0.5, True))


# ----------------------------------------------------------------------------------
# Exact PSfM-O (Algorithm 1)


def _null4(B3):
    """Unit null vector of a 3×4 matrix by the generalised cross product."""
    cols = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]
    z = jnp.stack([(-1.0) ** k * jnp.linalg.det(B3[:, c]) for k, c in enumerate(cols)])
    n = jnp.sqrt(jnp.sum(z * z))
    return safe_div(z, n), n


def _stable_quadratic(a, b, c, dtype):
    """Real roots of ``a α² + b α + c`` (two slots + valid); linear when ``a = 0``."""
    disc = b * b - 4 * a * c
    scale = jnp.maximum(b * b, jnp.abs(4 * a * c))
    real = disc >= -64 * eps(dtype) * scale
    sq = safe_sqrt(jnp.maximum(disc, 0))
    q = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    tiny_a = jnp.abs(a) <= 64 * eps(dtype) * (jnp.abs(b) + jnp.abs(c))
    r1 = safe_div(q, jnp.where(tiny_a, 1, a))
    r2 = safe_div(c, q)
    lin = safe_div(-c, b)
    roots = jnp.where(tiny_a, jnp.stack([lin, lin]), jnp.stack([r1, r2]))
    valid = jnp.where(tiny_a, jnp.array([True, False]) & (b != 0), real & (q != 0))
    return roots, valid


def _exact_family(B, dtype):
    """Null vector z, min-norm particular solution x' and the quadratic's roots α."""
    z, zn = _null4(B)
    G = B @ B.T
    c0 = jnp.cross(G[1], G[2])
    c1 = jnp.cross(G[2], G[0])
    c2 = jnp.cross(G[0], G[1])
    det = jnp.dot(G[0], c0)
    y = safe_div(jnp.stack([c0, c1, c2], axis=1) @ jnp.ones(3, dtype), det)
    xp = B.T @ y
    a = z[1] ** 2 - z[0] * z[2]
    b = z[3] - xp[0] * z[2] + 2 * xp[1] * z[1] - xp[2] * z[0]
    c = xp[1] ** 2 + xp[3] - xp[0] * xp[2]
    alpha, ok = _stable_quadratic(a, b, c, dtype)
    rows = jnp.prod(jnp.sqrt(jnp.sum(B * B, axis=1)))
    full_rank = zn > 1e3 * eps(dtype) ** 0.75 * rows
    return z, xp, alpha, ok, full_rank


@public
def exact_upgrade(MA):
    """Exact PSfM-O upgrade (Algorithm 1) for three views ``MA`` (3, 2, 2).

    Solves ``b_i · (w, s) = 1`` (i = 1..3), ``s = w1 w3 - w2²`` exactly: ``(w, s) = x' + α z``
    with ``z`` the null vector of the 3×4 ``B`` and ``x'`` its min-norm solution; ``α`` a
    root of ``(z2² - z1 z3) α² + (z4 - x'1 z3 + 2 x'2 z2 - x'3 z1) α + (x'2² + s' - x'1 x'3)``
    (eq. 36, with ``s'`` as in Algorithm 1). A root is kept iff ``f(w) ≻ 0`` and
    ``det(M^A_i f(w) M^A_iᵀ) ≤ 1``. Returns ``(w (2, 3), valid (2,), full_rank ())``;
    ``full_rank`` False means ``rank B ≤ 2``: the scene is degenerate (Lemma 3).
    """
    dtype = MA.dtype
    B = constraint_rows(MA)
    z, xp, alpha, ok, full_rank = _exact_family(B, dtype)
    W = xp[None, :3] + alpha[:, None] * z[None, :3]
    used = jnp.ones((3,), bool)
    keep = jnp.stack([ok[k] & _is_pd(W[k], dtype) & _physical(W[k], MA, used, dtype) for k in range(2)])
    keep = keep & full_rank
    # a double root gives the same w twice
    same = jnp.sum((W[0] - W[1]) ** 2) <= eps(dtype) * jnp.sum(W[0] ** 2)
    keep = keep.at[1].set(keep[1] & ~(same & keep[0]))
    W = jnp.where(keep[:, None], W, jnp.array([1.0, 0.0, 1.0], dtype))
    return W, keep, full_rank


# ----------------------------------------------------------------------------------
# Approximate PSfM-O (Algorithm 3)


def _pmul(a, b):
    out = jnp.zeros(a.shape[:-1] + (a.shape[-1] + b.shape[-1] - 1,), jnp.result_type(a, b))
    for i in range(a.shape[-1]):
        out = out.at[..., i : i + b.shape[-1]].add(a[..., i : i + 1] * b)
    return out


def _padd(*ps):
    n = max(p.shape[-1] for p in ps)
    return sum(jnp.pad(p, [(0, 0)] * (p.ndim - 1) + [(0, n - p.shape[-1])]) for p in ps)


def lagrange_polynomial(B):
    """The degree-7 polynomial of eq. (25) in the Lagrange multiplier ``ν`` (ascending
    coefficients, (8,)) and the ingredients to map a root back to ``w``.

    The stationarity conditions of ``min ||B x - 1||²`` s.t. ``x4 = x1 x3 - x2²`` are
    ``H x - Bᵀ1 + ν (F w, 1) = 0`` with ``H = BᵀB``, ``F = [[0,0,-1],[0,2,0],[-1,0,0]]``.
    Three independent combinations of them without ``x4`` (the paper takes the first
    three rows of ``Qᵀ·`` for the QL factorisation ``H = QL``; any basis ``N`` of the
    complement of ``H e4`` gives the same roots — here a Householder reflection) give
    ``M(ν) w = r(ν)`` with ``M(ν) = N H[:, :3] + ν N [F; 0]``, ``r(ν) = N Bᵀ1 - ν N e4``,
    so ``w = adj(M) r / det M``; the fourth row ``ν = (Bᵀ1)_4 - h4 · x`` multiplied by
    ``det²`` is the polynomial (``det M`` and ``adj(M) r`` are cubic).
    """
    dtype = B.dtype
    H = B.T @ B
    rhs = B.T @ jnp.ones((B.shape[0],), dtype)
    h = H[:, 3]
    e1 = jnp.zeros((4,), dtype).at[0].set(1)
    hn = jnp.sqrt(jnp.sum(h * h))
    v = h + jnp.where(h[0] >= 0, 1.0, -1.0) * hn * e1
    P = jnp.eye(4, dtype=dtype) - 2 * jnp.outer(v, v) / jnp.where(jnp.sum(v * v) > 0, jnp.sum(v * v), 1)
    Nb = P[1:]  # (3, 4), rows orthogonal to h
    F = jnp.array([[0.0, 0.0, -1.0], [0.0, 2.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype)
    A0 = Nb @ H[:, :3]
    A1 = Nb @ F
    Mp = jnp.stack([A0, A1], axis=-1)  # (3, 3, 2) linear polynomials
    r = jnp.stack([Nb @ rhs, -Nb[:, 3]], axis=-1)  # (3, 2)
    C = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(3):
            i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
            C[i][j] = _pmul(Mp[i1, j1], Mp[i2, j2]) - _pmul(Mp[i1, j2], Mp[i2, j1])
    det = _padd(*[_pmul(Mp[0, j], C[0][j]) for j in range(3)])  # (4,)
    g = [_padd(*[_pmul(C[j][i], r[j]) for j in range(3)]) for i in range(3)]  # (4,) each
    h4 = H[3]
    a4 = rhs[3]
    nu = jnp.array([-a4, 1.0], dtype)
    p = _padd(
        _pmul(_pmul(det, det), nu),
        _pmul(det, h4[0] * g[0] + h4[1] * g[1] + h4[2] * g[2]),
        h4[3] * (_pmul(g[0], g[2]) - _pmul(g[1], g[1])),
    )
    return p, det, jnp.stack(g)


def _poly_roots_all(p, dtype):
    """Real roots of a degree-7 polynomial over R: ``|ν| ≤ 1`` directly, ``|ν| > 1``
    through ``ν = 1/μ`` (reversed coefficients)."""
    p = p / jnp.maximum(jnp.max(jnp.abs(p)), jnp.finfo(dtype).tiny)
    r1, v1, c1, cv1 = real_roots(p, -1.0, 1.0, iters=40)
    r2, v2, c2, cv2 = real_roots(p[::-1], -1.0, 1.0, iters=40)
    big = jnp.abs(r2) > 1e-12
    bigc = jnp.abs(c2) > 1e-12
    nu = jnp.concatenate([r1, safe_div(1.0, r2), c1, safe_div(1.0, c2)])
    valid = jnp.concatenate([v1, v2 & big, cv1, cv2 & bigc])
    return nu, valid


def _candidates(B, dtype):
    """Starting points for the local minima of C(w): the real roots (and critical points,
    for nearly real pairs) of the ν-polynomial, Algorithm 1's construction on the
    smallest eigenvector of H (the zero-cost minima when rank B = 3) and Lemma 4's
    relaxed least-squares solution."""
    p, det, g = lagrange_polynomial(B)
    nu, valid = _poly_roots_all(p, dtype)
    d = polyval(det, nu)
    gw = jnp.stack([polyval(g[i], nu) for i in range(3)], axis=-1)
    w_nu = safe_div(gw, d[:, None])
    v_nu = valid & (jnp.abs(d) > 0)
    # Algorithm-1 construction on the weakest direction of H
    H = B.T @ B
    lam, U = jnp.linalg.eigh(H)
    z = U[:, 0]
    rhs = B.T @ jnp.ones((B.shape[0],), dtype)
    inv = jnp.where(lam[1:] > 0, 1 / jnp.where(lam[1:] > 0, lam[1:], 1), 0)
    xp = U[:, 1:] @ (inv * (U[:, 1:].T @ rhs))
    a = z[1] ** 2 - z[0] * z[2]
    b = z[3] - xp[0] * z[2] + 2 * xp[1] * z[1] - xp[2] * z[0]
    c = xp[1] ** 2 + xp[3] - xp[0] * xp[2]
    alpha, ok = _stable_quadratic(a, b, c, dtype)
    apex = safe_div(-b, 2 * a)
    alpha = jnp.concatenate([alpha, apex[None]])
    ok = jnp.concatenate([ok, jnp.array([True])])
    w_a = xp[None, :3] + alpha[:, None] * z[None, :3]
    # Lemma 4: relaxed LS
    inv_all = jnp.where(lam > 1e3 * eps(dtype) * lam[-1], 1 / jnp.where(lam > 0, lam, 1), 0)
    w_ls = (U @ (inv_all * (U.T @ rhs)))[:3]
    W = jnp.concatenate([w_nu, w_a, w_ls[None]], axis=0)
    V = jnp.concatenate([v_nu, ok, jnp.array([True])])
    V = V & jnp.all(jnp.isfinite(W), axis=1)
    return jnp.where(V[:, None], W, jnp.array([1.0, 0.0, 1.0], dtype)), V


def _newton(W, B, steps: int = NEWTON_STEPS):
    """Newton's method on ``∇C = 0`` for every row of ``W``, with backtracking on
    ``||∇C||`` (steps 1, 1/2, 1/4, 1/8; a step is taken only if it reduces ``||∇C||``)."""

    def one(w):
        g, H, _ = _grad_hess(w, B)
        dw, _ = _solve3(H, g)
        best_w, best_g = w, jnp.sum(g * g)
        for a in (1.0, 0.5, 0.25, 0.125):
            wn = w - a * dw
            gn = jnp.sum(_grad_hess(wn, B)[0] ** 2)
            better = jnp.all(jnp.isfinite(wn)) & (gn < best_g)
            best_w = jnp.where(better, wn, best_w)
            best_g = jnp.where(better, gn, best_g)
        return best_w

    return jax.lax.fori_loop(0, steps, lambda _, W: jax.vmap(one)(W), W)


@jax.custom_jvp
def _stationary(w, B):
    """Identity on a stationary point ``w`` of C(·; B); the JVP is the implicit-function
    tangent ``dw = -(∇²C)⁻¹ ∂_B(∇C) dB`` (finite: a singular Hessian gives 0)."""
    return w


@_stationary.defjvp
def _stationary_jvp(primals, tangents):
    w, B = primals
    _, dB = tangents
    _, dg = jax.jvp(lambda B_: _grad_hess(w, B_)[0], (B,), (dB,))
    _, H, _ = _grad_hess(w, B)
    dw, _ = _solve3(H, dg)  # linear in dg; a singular H gives 0 (safe_div on the primal)
    return w, -dw


@public
def approximate_upgrade(MA, used=None, slots: int = APPROXIMATE_SLOTS):
    """Approximate PSfM-O upgrade (Algorithm 3): the positive-definite local minima of
    ``C(w) = Σ_i (b_i · (w, w1 w3 - w2²) - 1)²`` (eq. 17) for ``MA`` (M, 2, 2), M ≥ 3.

    Candidates (see :func:`lagrange_polynomial` and ``_candidates``) are polished by
    Newton's method on ``∇C = 0``; a candidate is a local minimum iff ``∇²C ≻ 0``;
    duplicates are merged. ``used`` (M,) bool masks padding views. Returns
    ``(w (slots, 3), valid (slots,), cost (slots,))`` sorted by ``C``; derivatives by
    the implicit function theorem on ``∇C = 0``.
    """
    dtype = MA.dtype
    used = jnp.ones(MA.shape[:1], bool) if used is None else used
    B = constraint_rows(MA) * used[:, None]
    Bs = jax.lax.stop_gradient(B)
    W0, V0 = _candidates(Bs, dtype)
    W = _newton(W0, Bs)
    g, H, C = jax.vmap(lambda w: _grad_hess(w, Bs))(W)
    lam, _ = eigh_sym3(H)
    hscale = jnp.max(jnp.abs(lam), axis=1)
    jscale = 2 * jnp.sqrt(jnp.sum(Bs * Bs)) * (1 + jnp.sqrt(jnp.sum(W * W, axis=1))) ** 2
    gtol = eps(dtype) ** 0.75 * jscale * (1 + jnp.sqrt(C))
    is_min = (lam[:, 2] > 1e3 * eps(dtype) * hscale) & (jnp.sqrt(jnp.sum(g * g, axis=1)) <= gtol)
    ok = V0 & is_min & jax.vmap(lambda w: _is_pd(w, dtype))(W)
    # dedupe: of a cluster of candidates at one minimum keep the best converged (smallest
    # gradient; ties by index) — along a flat direction a less converged copy can be off
    # by ||∇C|| / λ_min
    n = W.shape[0]
    tol = eps(dtype) ** (1 / 3) * (1 + jnp.sqrt(jnp.sum(W * W, axis=1)))
    dist = jnp.sqrt(jnp.sum((W[:, None] - W[None]) ** 2, axis=-1))
    gn = jnp.sqrt(jnp.sum(g * g, axis=1))
    idx = jnp.arange(n)
    better = (gn[None, :] < gn[:, None]) | ((gn[None, :] == gn[:, None]) & (idx[None, :] < idx[:, None]))
    dup = jnp.any(better & (dist <= tol[:, None]) & ok[None, :], axis=1)
    ok = ok & ~dup
    key = jnp.where(ok, C, jnp.inf)
    order = jnp.argsort(key)[:slots]
    Wk, vk, Ck = W[order], ok[order], key[order]
    Wk = jnp.where(vk[:, None], Wk, jnp.array([1.0, 0.0, 1.0], dtype))
    Wk = jax.vmap(_stationary, in_axes=(0, None))(Wk, B)
    Ck = jnp.where(vk, jax.vmap(upgrade_cost, in_axes=(0, None))(Wk, B), jnp.inf)
    return Wk, vk, Ck


@public
def mova_upgrade(MA, used=None):
    """MOVA (paper 002 Appendix E): the view with the largest ``det²(M^A_i)`` is taken as
    exactly metric, ``W = (M^A_i)⁻¹ (M^A_i)⁻ᵀ``. Returns ``(w (3,), valid ())``."""
    used = jnp.ones(MA.shape[:1], bool) if used is None else used
    d2 = jnp.where(used, det2(MA) ** 2, -1)
    i = jnp.argmax(d2)
    Ai = inv2(MA[i])
    W = Ai @ Ai.T
    return jnp.stack([W[0, 0], W[0, 1], W[1, 1]]), d2[i] > 0


# ----------------------------------------------------------------------------------
# from upgrades to structure and poses


def _resect_all(S_slots, Y, V, scale_model="orthographic", Ainv=None, d=None):
    """Resect every view for every structure slot: S_slots (K, N, 2), Y (M, N, 2)."""
    Vf = V.astype(Y.dtype)

    def one_slot(S):
        if scale_model == "orthographic":
            res = jax.vmap(lambda y, v: resect_orthographic(S, y, v))(Y, Vf)
        elif scale_model == "weak_perspective":
            res = jax.vmap(lambda y, v: resect_weak_perspective(S, y, v))(Y, Vf)
        else:
            res = jax.vmap(lambda y, v, dd: resect_paraperspective(S, y, dd, v))(Y, Vf, d)
        return res.R, res.t[:, 0], res.scale[:, 0], res.cost[:, 0], res.result

    return jax.vmap(one_slot)(S_slots)


def _structures(W, valid, SA):
    X = jax.vmap(_w_to_X)(W)
    Xinv = jax.vmap(inv2)(X)
    S = jnp.einsum("kab,nb->kna", Xinv, SA)
    return jnp.where(valid[:, None, None], S, 0.0)


def _assemble(W, valid, Cw, fac, Y, method, result, fallback, model="orthographic", d=None):
    """Structures, per-view resections and reprojection errors; slots sorted by
    reprojection error — except for the exact method, whose solutions all reach the
    affine residual (Theorem 6): ties are kept in root order (valid first), so that each
    slot stays one smooth branch."""
    V = fac.visible & fac.view_used[:, None]
    S = _structures(W, valid, fac.SA)
    R, t, k, costs, _ = _resect_all(S, Y, V, model, d=d)
    used = fac.view_used
    total = jnp.sum(jnp.where(used[None, :], costs, 0), axis=1)
    total = jnp.where(valid, total, jnp.inf)
    order = jnp.argsort(jnp.where(valid, 0, 1) if method == "exact" else total, stable=True)
    take = lambda a: a[order]  # noqa: E731
    return PSfMResult(
        take(S), take(R), take(t), take(k), take(total), take(W), take(Cw), take(valid),
        fallback, fac, result, method,
    )


def _upgrade_result(fac, full_rank, any_valid):
    return first_failure(
        (fac.result != RESULTS.successful, fac.result),
        (~full_rank, RESULTS.degenerate_motion),
        (~any_valid, RESULTS.no_solution),
    )


def _rank_b_at_least_3(MA, used, dtype):
    B = jax.lax.stop_gradient(constraint_rows(MA) * used[:, None])
    s = jnp.linalg.svd(B, compute_uv=False)
    return s[2] > 1e3 * eps(dtype) ** 0.75 * s[0]


def _with_fallback(W, valid, Cw, fac, use_fallback):
    wm, vm = mova_upgrade(fac.MA, fac.view_used)
    none = ~jnp.any(valid)
    fill = none & vm & use_fallback
    W = W.at[0].set(jnp.where(fill, wm, W[0]))
    valid = valid.at[0].set(valid[0] | fill)
    Bm = constraint_rows(fac.MA) * fac.view_used[:, None]
    Cw = Cw.at[0].set(jnp.where(fill, upgrade_cost(wm, Bm), Cw[0]))
    return W, valid, Cw, fill


@public
def psfm_orthographic(Y, visible=None, *, method: str = "approximate", fallback: bool = False,
                      max_steps: int = 100) -> PSfMResult:
    """Planar structure-from-motion with orthographic cameras — paper 002 PSfM-O.

    Model: ``y_ij = R_i[:2, :2] s_j + t_i + noise`` (eq. 4 with ``A_i = I``, ``k_i = k``;
    the common magnification is unrecoverable and fixed to 1, so the structure is in image
    units). Minimises (exactly, or approximately) the reprojection error of eq. (6)
    ``Σ_ij V_ij ||R_i[:2,:2] s_j + t_i - y_ij||²`` over structure ``s_j ∈ R²`` and poses.

    Args:
        Y: (M, N, 2) image points (view i, point j).
        visible: (M, N) bool or None (complete data). With missing data the affine
            reconstruction is Algorithm 6 (:func:`affine_factorization`).
        method: ``"approximate"`` (Algorithms 3–4, M ≥ 3, up to 4 structure slots) or
            ``"exact"`` (Algorithms 1–2, M = 3, 2 slots; a returned solution reaches the
            affine residual — Theorem 6 — so it is a global optimum of eq. 6).
        fallback: fill slot 0 with MOVA's structure when no admissible upgrade exists (the
            paper's evaluation protocol); ``fallback`` in the result records it.
        max_steps: LM steps of the missing-data affine refinement.

    Returns: a :class:`PSfMResult`; slots sorted by reprojection error, so slot 0 is the
    paper's "Approximate PSfM-O (LRE)" choice (see :func:`select_lowest_reprojection`).
    Each slot carries both poses of every view (the per-view two-fold ambiguity, §II-C).

    Derivatives: structure and poses are differentiable w.r.t. ``Y`` (SVD JVP, the
    implicit function theorem at the minimum of C, the resection's implicit tangents).
    The choice and order of slots are discrete. Batch scenes with ``jax.vmap``.
    """
    if method not in ("approximate", "exact"):
        raise ValueError(f"`method` must be 'approximate' or 'exact', got {method!r}")
    Yc = jnp.asarray(Y)
    if method == "exact" and (Yc.ndim != 3 or Yc.shape[0] != 3):
        raise ValueError(f"method='exact' needs exactly M = 3 views, got `Y` of shape {tuple(Yc.shape)}")
    if method == "approximate" and Yc.ndim == 3 and Yc.shape[0] < 3:
        raise ValueError(f"method='approximate' needs M ≥ 3 views, got {Yc.shape[0]}")
    fac = affine_factorization(Y, visible, max_steps=max_steps)
    Y = jnp.where(fac.visible[..., None], jnp.asarray(Y, fac.SA.dtype), 0)
    dtype = fac.SA.dtype
    if method == "exact":
        W, valid, full_rank = exact_upgrade(fac.MA)
        Cw = jnp.where(valid, jax.vmap(upgrade_cost, in_axes=(0, None))(W, constraint_rows(fac.MA)), jnp.inf)
    else:
        W, valid, Cw = approximate_upgrade(fac.MA, fac.view_used)
        full_rank = _rank_b_at_least_3(fac.MA, fac.view_used, dtype)
    valid = valid & full_rank & (fac.result == RESULTS.successful)
    result = _upgrade_result(fac, full_rank, jnp.any(valid))
    W, valid, Cw, fill = _with_fallback(W, valid, Cw, fac, fallback)
    return _assemble(W, valid, Cw, fac, Y, method, result, fill)


@public
def select_lowest_reprojection(res: PSfMResult) -> PSfMResult:
    """Approximate PSfM-O (LRE) (paper 002 §IV-A): keep only the solution with the lowest
    reprojection error (slot 0 of the sorted result), as a one-slot :class:`PSfMResult`."""
    one = lambda a: a[:1]  # noqa: E731
    return PSfMResult(
        one(res.S), one(res.R), one(res.t), one(res.scale), one(res.cost), one(res.w),
        one(res.upgrade_cost), one(res.valid), res.fallback, res.affine, res.result, res.method + "_lre",
    )


@public
def psfm_mova(Y, visible=None, *, max_steps: int = 100) -> PSfMResult:
    """The MOVA baseline (paper 002 Appendix E): the most fronto-parallel-looking view
    (largest ``det²(M^A_i)``) is taken as exactly metric; one structure, always valid
    unless every ``det M^A_i = 0``. Resection as in :func:`psfm_orthographic`."""
    fac = affine_factorization(Y, visible, max_steps=max_steps)
    Y = jnp.where(fac.visible[..., None], jnp.asarray(Y, fac.SA.dtype), 0)
    w, v = mova_upgrade(fac.MA, fac.view_used)
    v = v & (fac.result == RESULTS.successful)
    W, valid = w[None], v[None]
    Cw = jnp.where(valid, upgrade_cost(w, constraint_rows(fac.MA) * fac.view_used[:, None]), jnp.inf)[None]
    result = _upgrade_result(fac, jnp.asarray(True), v)
    return _assemble(W, valid, Cw, fac, Y, "mova", result, jnp.asarray(False))


@public
def psfm_tk_factor(Y) -> PSfMResult:
    """The TK-Factor baseline (paper 002 §IV-A, Appendix A): Tomasi–Kanade orthographic
    factorisation (rank-3 SVD of the centred measurements, metric upgrade ``Z = YYᵀ`` by
    linear least squares on ``m_a Z m_bᵀ = δ_ab`` per view, ``Y = chol(Z)``), the 3D
    structure made planar by projecting it on its two principal directions, then optimal
    orthographic resection of every view. Complete data only, ``Y`` (M, N, 2). Fails
    (``no_solution``) when ``Z`` is not positive definite — always for N = 3, where the
    measurement matrix has rank 2.
    """
    fac = affine_factorization(Y)
    dtype = fac.SA.dtype
    Yv = jnp.asarray(Y, dtype)
    M, N = Yv.shape[:2]
    Qc = Yv - jnp.mean(Yv, axis=1, keepdims=True)
    Q = jnp.transpose(Qc, (0, 2, 1)).reshape(2 * M, N)
    U, s, Vt = jnp.linalg.svd(Q, full_matrices=False)
    k = min(3, s.shape[0])
    s3 = jnp.zeros((3,), dtype).at[:k].set(s[:k])
    U3 = jnp.zeros((2 * M, 3), dtype).at[:, :k].set(U[:, :k])
    V3 = jnp.zeros((3, N), dtype).at[:k].set(Vt[:k])
    rank3 = s3[2] > 1e3 * eps(dtype) ** 0.75 * s3[0]
    rs = jnp.sqrt(s3)
    Ma = (U3 * rs).reshape(M, 2, 3)
    Sa = rs[:, None] * V3

    def sym_row(a, b):  # coefficients of a Z bᵀ in (Z11, Z12, Z13, Z22, Z23, Z33)
        return jnp.stack([a[0] * b[0], a[0] * b[1] + a[1] * b[0], a[0] * b[2] + a[2] * b[0],
                          a[1] * b[1], a[1] * b[2] + a[2] * b[1], a[2] * b[2]])

    rows = jnp.concatenate([jnp.stack([sym_row(m[0], m[0]), sym_row(m[1], m[1]), sym_row(m[0], m[1])])
                            for m in [Ma[i] for i in range(M)]])
    rhs = jnp.tile(jnp.array([1.0, 1.0, 0.0], dtype), M)
    A = rows.T @ rows
    lamA, UA = jnp.linalg.eigh(A)
    inv = jnp.where(lamA > 1e3 * eps(dtype) * lamA[-1], 1 / jnp.where(lamA > 0, lamA, 1), 0)
    z = UA @ (inv * (UA.T @ (rows.T @ rhs)))
    Z = jnp.array([[z[0], z[1], z[2]], [z[1], z[3], z[4]], [z[2], z[4], z[5]]])
    lz, _ = eigh_sym3(Z)
    pd = lz[2] > 1e3 * eps(dtype) * jnp.abs(lz[0])
    Zs = jnp.where(pd, Z, jnp.eye(3, dtype=dtype))
    L = jnp.linalg.cholesky(Zs)
    S3 = jax.scipy.linalg.solve_triangular(L, Sa, lower=True)  # (3, N)
    S3 = S3 - jnp.mean(S3, axis=1, keepdims=True)
    Up, _, _ = jnp.linalg.svd(S3, full_matrices=False)
    S2 = (Up[:, :2].T @ S3).T  # (N, 2)
    ok = rank3 & pd & (fac.result == RESULTS.successful)
    S2 = jnp.where(ok, S2, fac.SA)
    V = jnp.ones((M, N), bool)
    R, t, kk, costs, _ = _resect_all(S2[None], Yv, V)
    total = jnp.where(ok, jnp.sum(costs, axis=1), jnp.inf)
    result = first_failure((fac.result != RESULTS.successful, fac.result), (~ok, RESULTS.no_solution))
    return PSfMResult(S2[None], R, t, kk, total, jnp.zeros((1, 3), dtype), jnp.full((1,), jnp.inf, dtype), ok[None],
                      jnp.asarray(False), fac, result, "tk_factor")


# ----------------------------------------------------------------------------------
# extensions (§III-E): weak-perspective / paraperspective with known intrinsics


def _normalised(Y, K):
    K = jnp.asarray(K, Y.dtype)
    if K.shape != (3, 3):
        raise ValueError(f"`K` must have shape (3, 3), got {tuple(K.shape)}")
    Kinv = jnp.linalg.inv(K)
    h = jnp.concatenate([Y, jnp.ones(Y.shape[:-1] + (1,), Y.dtype)], axis=-1)
    n = jnp.einsum("ij,mnj->mni", Kinv, h)
    return n[..., :2] / n[..., 2:3]


@public
def psfm_weak_perspective(Y, K, visible=None, *, method: str = "approximate", fallback: bool = False,
                          max_steps: int = 100) -> PSfMResult:
    """Weak-perspective planar SfM with known intrinsics (paper 002 §III-E, Theorem 7
    case 1 via Theorem 8).

    Weak-perspective planar SfM has 6 unknowns per view against 6 constraints and is
    degenerate without prior knowledge (§II-D). Assumed here (Theorem 8): the perspective
    intrinsics ``K`` (3, 3) are known and every view is far from the plane at about the
    same distance, so that in normalised coordinates ``K⁻¹ y`` all cameras share one
    magnification (``A_i = [K]_{2×2}``, common ``k``). The upgrade is PSfM-O on the
    normalised points; every view is then resected with the weak-perspective solver, so
    ``scale[k, i]`` is view i's magnification relative to the common one. Structure in
    normalised-image units (the absolute scale is unrecoverable); cameras map the plane
    to normalised coordinates. ``Y`` (M, N, 2) in pixels.
    """
    Yn = _normalised(jnp.asarray(Y, jnp.result_type(Y, float)), K)
    if visible is not None:
        Yn = jnp.where(jnp.asarray(visible)[..., None], Yn, 0)
    res = psfm_orthographic(Yn, visible, method=method, fallback=fallback, max_steps=max_steps)
    return _reresect(res, Yn, "weak_perspective", None, "weak_perspective_" + method)


@public
def psfm_paraperspective(Y, K, visible=None, *, method: str = "approximate", fallback: bool = False,
                         max_steps: int = 100) -> PSfMResult:
    """Paraperspective planar SfM with known intrinsics (paper 002 §III-E, Theorem 8,
    Table IV).

    Assumed: known ``K`` and views far from the plane at about the same distance. Per
    view, with ``v_i`` the normalised centroid of its visible points, the camera is
    ``k_i Â_i R̂_i`` with ``Â_i Â_iᵀ = I + v_i v_iᵀ`` (the projection direction through the
    centroid, :func:`paraperspective_direction` ``d_i = -v_i``); the points are mapped
    by ``Â_i⁻¹`` (symmetric square root; any other root only re-rotates the image),
    PSfM-O runs on them, and every view is resected with the paraperspective solver and
    ``d_i``. Units and outputs as :func:`psfm_weak_perspective`.
    """
    Yn = _normalised(jnp.asarray(Y, jnp.result_type(Y, float)), K)
    M, N = Yn.shape[:2]
    V = jnp.ones((M, N), bool) if visible is None else jnp.asarray(visible)
    Vf = V.astype(Yn.dtype)
    Yn = jnp.where(V[..., None], Yn, 0)
    v = safe_div(jnp.einsum("mn,mnk->mk", Vf, Yn), jnp.sum(Vf, axis=1)[:, None])
    d = -v
    G = jnp.eye(2, dtype=Yn.dtype) + jnp.einsum("mi,mj->mij", d, d)
    A = jax.vmap(sqrtm_psd2)(G)
    Ainv = jax.vmap(inv2)(A)
    Yt = jnp.einsum("mab,mnb->mna", Ainv, Yn)
    res = psfm_orthographic(Yt, visible, method=method, fallback=fallback, max_steps=max_steps)
    return _reresect(res, Yn, "paraperspective", d, "paraperspective_" + method)


def _reresect(res, Yn, model, d, method):
    V = res.affine.visible & res.affine.view_used[:, None]
    R, t, k, costs, _ = _resect_all(res.S, Yn, V, model, d=d)
    used = res.affine.view_used
    total = jnp.where(res.valid, jnp.sum(jnp.where(used[None], costs, 0), axis=1), jnp.inf)
    return PSfMResult(res.S, R, t, k, total, res.w, res.upgrade_cost, res.valid, res.fallback,
                      res.affine, res.result, method)


# ----------------------------------------------------------------------------------
# degeneracy and ambiguity predicates (Theorems 1–2), on ground-truth or estimated cameras


class SfMDegeneracy(eqx.Module):
    """Theorem 1–2 predicates of a planar scene (paper 002 §II-D–E, Appendices H–J).

    Fields:
        collinear: () the structure's points are collinear (T1 (i)).
        critical_motion: () all in-plane projection directions ``ã_i`` are parallel
            (or zero), ``rank [ã_1 … ã_M] ≤ 1`` (T1 (ii), eq. 40).
        distinct_directions: () the number D of distinct ``G_i = I - ã_i ã_iᵀ`` (viewing
            directions up to sign and reflection in the plane, eq. 39).
        degenerate: () Theorem 1: collinear, critical motion or ``D < 3``.
        rank_B: () rank of the constraint matrix ``B`` built from the cameras.
        unique: () (M ≥ 4) Theorem 2: the metric structure is unique iff ``rank B = 4``
            (some view violates the affine-combination relation of eq. 7); False for
            M = 3 (two structures in general).
    """

    collinear: Bool[Array, ""]
    critical_motion: Bool[Array, ""]
    distinct_directions: Array
    degenerate: Bool[Array, ""]
    rank_B: Array
    unique: Bool[Array, ""]


@public(arrays=('tol',))
def sfm_degeneracy(S, R, tol=None) -> SfMDegeneracy:
    """Evaluate the Theorem 1–2 predicates for structure ``S`` (N, 2) and rotations ``R``
    (M, 3, 3) (ground truth, or estimates from a solver — the predicates are properties of
    a scene, not tests on measurements). ``tol`` is the relative tolerance of the rank
    and equality decisions (default ``eps**0.5``)."""
    S = jnp.asarray(S)
    R = jnp.asarray(R, S.dtype)
    dtype = S.dtype
    tol = eps(dtype) ** 0.5 if tol is None else tol
    Sc = S - jnp.mean(S, axis=0)
    sv = jnp.linalg.svd(Sc, compute_uv=False)
    collinear = sv[1] <= tol * jnp.maximum(sv[0], jnp.finfo(dtype).tiny)
    a = R[:, 2, :2]  # in-plane part of the projection direction (third row of R)
    sa = jnp.linalg.svd(a, compute_uv=False)
    critical = sa[1] <= tol * jnp.maximum(sa[0], 1.0) if sa.shape[0] >= 2 else jnp.asarray(True)
    G = jnp.eye(2, dtype=dtype) - jnp.einsum("mi,mj->mij", a, a)
    diff = jnp.sqrt(jnp.sum((G[:, None] - G[None]) ** 2, axis=(-1, -2)))
    same = diff <= tol
    M = R.shape[0]
    first = ~jnp.any(jnp.tril(same, -1), axis=1)
    D = jnp.sum(first)
    B = constraint_rows(R[:, :2, :2])
    sb = jnp.linalg.svd(B, compute_uv=False)
    rank_B = jnp.sum(sb > tol * sb[0])
    degenerate = collinear | critical | (D < 3)
    unique = (M >= 4) & (rank_B == 4) & ~degenerate
    return SfMDegeneracy(collinear, jnp.asarray(critical), D, degenerate, rank_B, unique)
