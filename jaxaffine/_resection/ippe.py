"""The closed-form start of planar perspective resection: infinitesimal plane-based pose
estimation (IPPE; Collins & Bartoli, IJCV 2014, Algorithm 1) from a homography fitted in
normalized coordinates.

1. **Plane frame.** Plane coordinates ``(a_j, b_j) = U₁₂ᵀ (x_j - x̄)``: for points on
   ``z = 0`` ``U = I``; for coplanar (m, 3) points ``U₁, U₂`` are the top eigenvectors
   of the centered scatter (its closed-form eigen-decomposition, as in PrepareData of
   Bartoli & Collins, JMIV 2018, §3.2).
2. **Homography.** ``H`` (``h₃₃ = 1``) from the plane coordinates to the normalized image
   points ``ŷ_j``, both centered and scaled to unit RMS radius (Hartley's
   normalization), by weighted linear least squares on the 2m equations
   ``h₁ᵀx̃ - u h₃ᵀx̃ = 0``, ``h₂ᵀx̃ - v h₃ᵀx̃ = 0``: the affine rows eliminated in
   closed form, a 2×2 solve for the projective row. With fewer than 4 points the
   projective row is held at 0 (an affine fit).
3. **IPPE.** At the model centroid, the image point ``v = H(0)`` and the Jacobian ``J =
   ∂H/∂(a, b)(0)`` determine the rotation up to the planar two-fold ambiguity in closed
   form: ``R_v`` turns the optical axis onto the sightline of ``v``; ``A = B⁻¹ J`` with
   ``B = [I, -v] R_v[:, :2]``; ``γ`` the largest singular value of ``A``; ``R̃₂₂ = A / γ``
   completed to the two rotations ``R_v [R̃₂₂, ±c; ±bᵀ, a]``.
4. **Translation.** For each rotation, the ``t`` minimizing the algebraic error
   ``Σ_j w_j ||(p₁ - u p₃, p₂ - v p₃)||²`` (``p = R x + t``), a 3×3 arrowhead system
   solved in closed form; a pose that sees the plane from behind is replaced by its
   half-turn about the plane's normal with ``t' → -t'`` (the same image).

Exact on noise-free data (any number of points ≥ 4, any tilt, frontal views included) up
to the rounding of the normal equations, which ill-conditioned layouts (4 nearly colinear
points) amplify to ~1e-3 degrees; otherwise the start of the Levenberg–Marquardt
refinement (`.perspective`). Written on scalar lists (`.._numerics.lists`): two fused
passes over the points (centroids, then moments), the rest per problem.
"""

import jax
import jax.numpy as jnp

from .._numerics.linalg import eigh_sym3_lists, safe_sqrt
from .._numerics.lists import l_add, l_cross, l_lincomb, l_matmul, l_matvec, l_mul, l_transpose
from .._numerics.sums import multi_sum
from .._numerics.tolerances import cancellation, colinear, coordinate_floor, tiny
from .core import _columns


def ippe_start(X, Yn, w, affine_too: bool = False):
    """Both IPPE poses of the plane ``X`` seen at the normalized image points ``Yn``, from
    the least-squares homography and, if ``affine_too``, also from its affine part.

    **Arguments:**

    - `X`: ``(m, 3)`` coplanar model points, or ``(m, 2)`` on ``z = 0``.
    - `Yn`: ``(m, 2)`` normalized image points (``K⁻¹ y``).
    - `w`: ``(m,)`` weights ≥ 0 (0: absent; absent rows must be finite).
    - `affine_too`: static; also decompose the homography's affine part (projective row
        set to 0). With few noisy points the least-squares homography fits the noise (4
        points fit any homography exactly) and its poses can be far from the minimum; the
        affine part's poses are often nearer.

    **Returns:**

    ``(R, t, degenerate)``: ``R`` ``(h, 2, 3, 3)`` and ``t`` ``(h, 2, 3)`` (model to
    camera; ``h`` = 1, or 2 with ``affine_too`` (the least-squares homography first); the
    two branches of the planar ambiguity; ``R = I``, ``t = (0, 0, 1)`` where degenerate),
    ``degenerate`` ``()`` bool:
    fewer than 3 effective points, colinear or coincident model points, or non-finite
    present data.
    """
    dtype = X.dtype
    smallest = tiny(dtype)
    k = X.shape[-1]
    xr, yn = _columns(X), _columns(Yn)
    present = (w > 0).astype(dtype)
    # pass 1: the centroids
    s1 = multi_sum([w] + [w * x for x in xr] + [w * y for y in yn] + [present])
    W = jnp.maximum(s1[0], smallest)
    iW = 1 / W  # one division, reused (XLA:CPU does not fuse a division into many consumers)
    xbar = [x * iW for x in s1[1 : 1 + k]] + [0.0] * (3 - k)
    ybar = [y * iW for y in s1[1 + k : 3 + k]]
    n_eff = s1[3 + k]
    xc = [x - m for x, m in zip(xr, xbar)]
    uc, vc = yn[0] - ybar[0], yn[1] - ybar[1]
    if k == 2:
        U = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        a, b = xc
    else:  # the plane's in-plane directions: the centered scatter's top eigenvectors
        C = multi_sum([w * xc[i] * xc[j] for i in range(3) for j in range(i, 3)])
        _, vecs = eigh_sym3_lists(*C)
        U = l_transpose(vecs)
        a = l_add(*[l_mul(U[i][0], xc[i]) for i in range(3)])
        b = l_add(*[l_mul(U[i][1], xc[i]) for i in range(3)])
    # pass 2: the moments of plane coordinates (a, b) and centered image points (u, v)
    rr = uc * uc + vc * vc
    quad = [a * a, a * b, b * b]
    S = multi_sum(
        [w * c for c in quad]
        + [w * uc * c for c in quad + [a, b]]
        + [w * vc * c for c in quad + [a, b]]
        + [w * rr * c for c in quad + [a, b]]
        + [w * uc, w * vc, w * rr, w * a, w * b]
    )
    # Hartley's normalization, applied to the sums: coordinates / sx (plane), / sy (image)
    tr2 = S[0] + S[2]
    det_m = S[0] * S[2] - S[1] * S[1]
    floor = coordinate_floor(dtype) * W * l_add(*[l_mul(x, x) for x in xbar])
    degenerate = (n_eff < 3) | (det_m <= (colinear(dtype) * tr2 + floor) * tr2) | (tr2 <= floor)
    ix = jax.lax.rsqrt(jnp.maximum(tr2, smallest) * iW)
    iy = jax.lax.rsqrt(jnp.maximum(S[20], smallest) * iW)
    sy = jnp.maximum(S[20], smallest) * iW * iy
    pw = [ix * ix, ix * ix, ix * ix]  # the scales of (a², ab, b²)
    m2 = [S[i] * pw[i] for i in range(3)]
    scale5 = pw + [ix, ix]
    Cu_ = [S[3 + i] * scale5[i] * iy for i in range(5)]
    Cv_ = [S[8 + i] * scale5[i] * iy for i in range(5)]
    Q_ = [S[13 + i] * scale5[i] * (iy * iy) for i in range(5)]
    bu = [Cu_[3], Cu_[4], S[18] * iy]
    bv = [Cv_[3], Cv_[4], S[19] * iy]
    q = Q_[3:5]

    # The homography h = (α; β; p), rows α = (h11, h12, h13), β = (h21, h22, h23), p =
    # (h31, h32), h33 = 1: the normal equations of the residuals α·x̃ - u p·x - u,
    # β·x̃ - v p·x - v (normalized x = (a, b), x̃ = (x, 1), (u, v)) with α and β
    # eliminated (their matrix M = Σ w x̃ x̃ᵀ is block-diagonal for centered x:
    # [[M₂, 0], [0, W]]): (Q - Cuᵀ M⁻¹ Cu - Cvᵀ M⁻¹ Cv) p = Cuᵀ M⁻¹ bu + Cvᵀ M⁻¹ bv - q,
    # then α = M⁻¹ (bu + Cu p), β = M⁻¹ (bv + Cv p); Cu = Σ w u x̃ xᵀ, bu = Σ w u x̃,
    # Q = Σ w (u² + v²) x xᵀ, q = Σ w (u² + v²) x.

    def cmat(c):  # Σ w c x̃ xᵀ, (3, 2), from the sums (x², xy, y², x, y)
        return [[c[0], c[1]], [c[1], c[2]], [c[3], c[4]]]

    Cu, Cv = cmat(Cu_), cmat(Cv_)
    det2 = m2[0] * m2[2] - m2[1] * m2[1]
    idet2 = 1 / jnp.maximum(det2, smallest)
    Minv = [[m2[2] * idet2, -m2[1] * idet2, 0.0], [-m2[1] * idet2, m2[0] * idet2, 0.0], [0.0, 0.0, iW]]
    MCu, MCv = l_matmul(Minv, Cu), l_matmul(Minv, Cv)
    Mbu, Mbv = l_matvec(Minv, bu), l_matvec(Minv, bv)
    CuT, CvT = l_transpose(Cu), l_transpose(Cv)
    Sc = l_lincomb((1.0, [[Q_[0], Q_[1]], [Q_[1], Q_[2]]]), (-1.0, l_matmul(CuT, MCu)), (-1.0, l_matmul(CvT, MCv)))
    rhs = [l_add(x, y, -z) for x, y, z in zip(l_matvec(CuT, Mbu), l_matvec(CvT, Mbv), q)]
    ridge = cancellation(dtype) * (Sc[0][0] + Sc[1][1]) + smallest
    s00, s11, s01 = Sc[0][0] + ridge, Sc[1][1] + ridge, Sc[0][1]
    dets = s00 * s11 - s01 * s01
    ok4 = (n_eff >= 4) & (dets > smallest)
    idets = jnp.where(ok4, 1 / jnp.where(ok4, dets, 1), 0)  # fewer than 4 points: affine
    p = [(s11 * rhs[0] - s01 * rhs[1]) * idets, (s00 * rhs[1] - s01 * rhs[0]) * idets]

    # model frame: R = R_plane [U₁ U₂ U₁×U₂]ᵀ
    u1 = [U[i][0] for i in range(3)]
    u2 = [U[i][1] for i in range(3)]
    Uf = [u1, u2, l_cross(u1, u2)]  # rows: the transpose of the frame

    # translations: the algebraic least squares, one 3x3 system for every pose, with the
    # model points centered (p = R (x - x̄) + t', t = t' - R x̄); its sums from pass 2
    # (x - x̄ = U₁ a + U₂ b on the plane; u = ū + u_c, …)
    ub, vb = ybar
    sa, sb = S[21], S[22]
    r2b = ub * ub + vb * vb
    plane = [
        (sa, sb),
        (S[6] + ub * sa, S[7] + ub * sb),  # Σ w u (a, b)
        (S[11] + vb * sa, S[12] + vb * sb),  # Σ w v (a, b)
        (
            S[16] + 2 * ub * S[6] + 2 * vb * S[11] + r2b * sa,
            S[17] + 2 * ub * S[7] + 2 * vb * S[12] + r2b * sb,
        ),  # Σ w (u² + v²) (a, b)
    ]
    S1, Su, Sv, Suv = ([l_add(l_mul(U[i][0], pa), l_mul(U[i][1], pb)) for i in range(k)] for pa, pb in plane)
    su = W * ub + S[18]
    sv = W * vb + S[19]
    suu = S[20] + 2 * ub * S[18] + 2 * vb * S[19] + W * r2b
    # the matrix [[W, 0, -su], [0, W, -sv], [-su, -sv, suu]] is an arrowhead: t'₂ from
    # its Schur complement, then t'₀, t'₁
    schur = suu - (su * su + sv * sv) * iW
    ischur = 1 / jnp.maximum(schur, cancellation(dtype) * suu + smallest)
    # the half-turn about the normal: F = I - 2 (U₁U₁ᵀ + U₂U₂ᵀ)
    P = [[l_add(l_mul(u1[i], u1[j]), l_mul(u2[i], u2[j])) for j in range(3)] for i in range(3)]
    F = [[(1.0 if i == j else 0.0) - 2 * P[i][j] for j in range(3)] for i in range(3)]

    def decompose(p0, p1):
        """Both IPPE poses (R (2, 3, 3), t (2, 3)) of the homography with projective
        row (p0, p1); the frame and the translation sums above do not depend on it."""
        p = [p0, p1]
        alpha = [x + y for x, y in zip(Mbu, l_matvec(MCu, p))]
        beta = [x + y for x, y in zip(Mbv, l_matvec(MCv, p))]
        h = alpha + beta + p

        # the image point of the centroid and the Jacobian there, in normalized coordinates
        v0 = ybar[0] + sy * h[2]
        v1 = ybar[1] + sy * h[5]
        f = sy * ix
        J = [[f * (h[0] - h[6] * h[2]), f * (h[1] - h[7] * h[2])], [f * (h[3] - h[6] * h[5]), f * (h[4] - h[7] * h[5])]]

        # IPPE: R_v = I + [k]x / s + [k]x² / (s (s + 1)), [k]x = [[0, 0, v0], [0, 0, v1], [-v0, -v1, 0]]
        c1 = jax.lax.rsqrt(1 + v0 * v0 + v1 * v1)  # 1 / s
        c2 = c1 * c1 / (1 + c1)  # 1 / (s (s + 1))
        Rv = [
            [1 - c2 * v0 * v0, -c2 * v0 * v1, c1 * v0],
            [-c2 * v0 * v1, 1 - c2 * v1 * v1, c1 * v1],
            [-c1 * v0, -c1 * v1, c1],
        ]
        vv = [v0, v1]
        B = [[Rv[i][j] - vv[i] * Rv[2][j] for j in range(2)] for i in range(2)]
        det = B[0][0] * B[1][1] - B[0][1] * B[1][0]
        idet = 1 / jnp.where(jnp.abs(det) > smallest, det, 1)
        Binv = [[B[1][1] * idet, -B[0][1] * idet], [-B[1][0] * idet, B[0][0] * idet]]
        A = l_matmul(Binv, J)
        p = A[0][0] * A[0][0] + A[0][1] * A[0][1]
        q = A[0][0] * A[1][0] + A[0][1] * A[1][1]
        r = A[1][0] * A[1][0] + A[1][1] * A[1][1]
        # 1 / γ, γ the largest singular value of A
        ig = jax.lax.rsqrt(jnp.maximum(0.5 * (p + r + safe_sqrt((p - r) ** 2 + 4 * q * q)), smallest))
        Rt = [[A[i][j] * ig for j in range(2)] for i in range(2)]
        h00 = 1 - Rt[0][0] * Rt[0][0] - Rt[1][0] * Rt[1][0]
        h01 = -Rt[0][0] * Rt[0][1] - Rt[1][0] * Rt[1][1]
        h11 = 1 - Rt[0][1] * Rt[0][1] - Rt[1][1] * Rt[1][1]
        b0 = safe_sqrt(h00)
        b1 = jnp.where(h01 < 0, -1, 1) * safe_sqrt(h11)
        c = l_cross([Rt[0][0], Rt[1][0], b0], [Rt[0][1], Rt[1][1], b1])
        Rs = []
        for sg in (1, -1):
            Rp = [[Rt[0][0], Rt[0][1], sg * c[0]], [Rt[1][0], Rt[1][1], sg * c[1]], [sg * b0, sg * b1, c[2]]]
            Rs.append(l_matmul(l_matmul(Rv, Rp), Uf))

        ts, Rs_out = [], []
        for R in Rs:
            # -Σ w Cᵀ a, a = (q₀ - u q₂, q₁ - v q₂), q = R (x - x̄), C = [[1, 0, -u], [0, 1, -v]]
            r0 = -l_add(*[R[0][i] * S1[i] - R[2][i] * Su[i] for i in range(k)])
            r1 = -l_add(*[R[1][i] * S1[i] - R[2][i] * Sv[i] for i in range(k)])
            r2 = l_add(*[R[0][i] * Su[i] + R[1][i] * Sv[i] - R[2][i] * Suv[i] for i in range(k)])
            t2 = (r2 + (su * r0 + sv * r1) * iW) * ischur
            tp = [(r0 + su * t2) * iW, (r1 + sv * t2) * iW, t2]
            # A pose that sees the plane from behind (centroid depth < 0) and its half-turn
            # about the plane's normal with t' → -t' give the same image: keep the one in front.
            behind = tp[2] < 0
            RF = l_matmul(R, F)
            R = [[jnp.where(behind, f, g) for f, g in zip(ra, rb)] for ra, rb in zip(RF, R)]
            tp = [jnp.where(behind, -x, x) for x in tp]
            Rs_out.append(R)
            ts.append([tp[i] - l_add(*[l_mul(R[i][j], xbar[j]) for j in range(3)]) for i in range(3)])
        R = jnp.stack([jnp.stack([jnp.stack(row, -1) for row in Ri], -2) for Ri in Rs_out])
        t = jnp.stack([jnp.stack(ti, -1) for ti in ts])
        return R, t

    if affine_too:
        zero = 0 * p[0]
        Rc, tc = jax.vmap(decompose)(jnp.stack([p[0], zero]), jnp.stack([p[1], zero]))
    else:
        Rc, tc = (x[None] for x in decompose(p[0], p[1]))
    ok = ~degenerate & jnp.all(jnp.isfinite(Rc), (1, 2, 3)) & jnp.all(jnp.isfinite(tc), (1, 2))
    R = jnp.where(ok[:, None, None, None], Rc, jnp.eye(3, dtype=dtype))
    t = jnp.where(ok[:, None, None], tc, jnp.asarray([0, 0, 1], dtype))
    return R, t, degenerate
