"""Closed-form implicit derivatives of the planar resection solutions (Bartoli & Collins, JMIV 2018, §3–5).

Every resection solves ``min_{R, t, γ} Σ_j w_j ||γ D R x̃_j + t - y_j||²`` with
``D = [I d]`` (``d = 0`` for orthographic and weak-perspective; ``γ = s`` known for
orthographic) on the model points ``x̃_j`` projected onto their weighted least-squares
plane. Eliminating the translation (``t = ȳ - γ D R x̄`` is linear and exact) leaves a
function of the centered second moments only,

    ``F(R, γ) = γ² <G, R C̃ Rᵀ> - 2γ <Dᵀ K̃ Rᵀ, I>``,  ``G = DᵀD``,

with ``C̃ = Σ w (x̃ - x̄)(x̃ - x̄)ᵀ`` (3×3) and ``K̃ = Σ w (y - ȳ)(x̃ - x̄)ᵀ`` (2×3). Around a
solution ``R₀`` the rotation is ``R = exp([φ]×) R₀`` (``φ`` in the camera frame). With
``C' = R₀ C̃ R₀ᵀ``, ``K' = K̃ R₀ᵀ``, ``N = DᵀK'`` and ``ax(A) = (A₃₂ - A₂₃, A₁₃ - A₃₁,
A₂₁ - A₁₂)`` (so that ``<A, [v]×> = v · ax(A)``) the optimality conditions and their
derivatives are, in closed form (no autodiff of autodiff, no LAPACK):

    ``∇_φ F = 2γ² ax(GC') - 2γ ax(N)``,   ``∂_γ F = 2γ tr(GC') - 2 tr(N)``,
    ``∇²_φφ F = γ² [GC' + C'G - 2 tr(GC') I + 2 T(G, C')] - γ [N + Nᵀ - 2 tr(N) I]``,
    ``∂_γ ∇_φ F = 4γ ax(GC') - 2 ax(N)``,   ``∂²_γγ F = 2 tr(GC')``,

where ``T(A, B)_lm = tr(A [e_l]× B [e_m]×ᵀ) = (tr A tr B - tr AB) I - tr A·B - tr B·A + AB + BA``
for symmetric ``A``, ``B``. The implicit function theorem gives the tangent of the
solution, ``(dφ, dγ) = -H⁺ ∂_data(∇F) · d(data)``; the mixed derivative is the gradient
formula evaluated on the data tangents (it is linear in ``C'``, ``K'`` and bilinear with
``G``, ``D``).

The 4×4 system is reduced to 3×3 by the Schur complement on ``γ`` (``∂²_γγ F > 0``), and
the symmetric positive semi-definite 3×3 system through its adjugate, or where it is
singular to working precision through a damped pseudo-inverse (`pinv_psd3`): a
null direction contributes zero. At fronto-parallel views the tilt enters the
cost only at fourth order, two solution branches meet and the true derivative does not
exist; this gives a finite, conventional one there (and the exact one for the in-plane
rotation, scale and translation). The two solutions of a problem are mirror images,
``R₋ = M R₊ T`` (``M`` the reflection along the projection direction ``(-d, 1)``, ``T``
the reflection about the model plane), so their reduced Hessians are ``S₋ = M S₊ M`` and
one pseudo-inverse serves both.

For model points given in 3D the plane moves with the data: its normal ``n`` (the
eigenvector of the smallest eigenvalue ``λ₃`` of the centered scatter ``C``) has the
tangent ``dn = -Σ_{i=1,2} uᵢ (uᵢᵀ dC n) / (λᵢ - λ₃)``, and ``C̃ = Π C Π = C - λ₃ n nᵀ``,
``K̃ = K Π`` with ``Π = I - n nᵀ``.

Everything is written on scalars (nested lists of batch arrays) so that XLA fuses it
into a few elementwise loops; Python zeros and ones (the structure of ``D`` for
``d = 0``, of the lifted moments for points on ``z = 0``) are folded at trace time.

This module imports only the closed-form linear algebra and the scalar-list algebra
(`jaxaffine._numerics.lists`).
"""

import jax.numpy as jnp

from .._numerics.linalg import materialize
from .._numerics.lists import (
    l_add,
    l_adj_sym3,
    l_axial,
    l_dot,
    l_eye,
    l_hat,
    l_lincomb,
    l_matmul,
    l_matvec,
    l_mul,
    l_neg,
    l_outer,
    l_recip,
    l_sub,
    l_trace,
    l_transpose,
)
from .._numerics.tolerances import spectrum_floor

# ----------------------------------------------------------------------------------
# the Hessian's bilinear term


def _t_form(A, B):
    """``T(A, B)_lm = tr(A [e_l]× B [e_m]×ᵀ)`` for symmetric ``A``, ``B``."""
    ta, tb = l_trace(A), l_trace(B)
    AB = l_matmul(A, B)
    BA = l_transpose(AB)
    return l_lincomb(
        (l_sub(l_mul(ta, tb), l_trace(AB)), l_eye(3)), (l_neg(ta), B), (l_neg(tb), A), (1.0, AB), (1.0, BA)
    )


# ----------------------------------------------------------------------------------
# the model matrices


def _mirror(d):
    """``M = I - 2 m mᵀ / |m|²``, ``m = (-d, 1)``: ``D M = D``; ``diag(1, 1, -1)`` for
    ``d = None``."""
    if d is None:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    m = [-d[0], -d[1], 1.0]
    c = -2 / (1 + d[0] * d[0] + d[1] * d[1])
    return l_lincomb((1.0, l_eye(3)), (c, l_outer(m, m)))


def pinv_psd3(S):
    """Pseudo-inverse of a symmetric positive semi-definite 3×3 (nested lists of batch
    arrays), without an eigen-decomposition.

    On ``Sn = S / tr S`` (unit trace: no overflow below): where the smallest eigenvalue,
    ``≈ det Sn / tr adj Sn``, exceeds ``μ = spectrum_floor``, the exact inverse
    ``adj(Sn) / det Sn``; otherwise the damped form ``(Sn² + μ² I)⁻¹ Sn``, in which an
    eigenvalue ``λ ≫ μ`` gives ``1/λ`` and a null direction gives 0 (as the
    eigen-decomposition pseudo-inverse that cuts eigenvalues below ``μ`` of the largest
    does), and which stays below ``1/(2μ)`` in between: finite everywhere (``S = 0``
    gives 0)."""
    like = S[0][0]
    mu = spectrum_floor(like.dtype)
    tr = S[0][0] + S[1][1] + S[2][2]
    pos = tr > 0
    inv_tr = jnp.where(pos, 1 / jnp.where(pos, tr, 1), 0)
    Sn = materialize([[x * inv_tr for x in row] for row in S], inv_tr)
    adj, det = l_adj_sym3(Sn)
    good = det > mu * (adj[0][0] + adj[1][1] + adj[2][2])
    mu2 = mu**2
    S2 = l_matmul(Sn, Sn)
    S2 = [[S2[r][c] + (mu2 if r == c else 0.0) for c in range(3)] for r in range(3)]
    adj2, det2 = l_adj_sym3(S2)
    damped = l_matmul(adj2, Sn)
    scale = inv_tr / jnp.where(good, det, jnp.where(det2 > 0, det2, 1))
    return [[jnp.where(good, adj[r][c], damped[r][c]) * scale for c in range(3)] for r in range(3)]


# ----------------------------------------------------------------------------------
# the linear maps from data tangents to solution tangents


class PlaneMap:
    """For 3D model points: the moments of the points projected onto their least-squares
    plane (normal ``n = U[:, 2]``), ``C̃ = C - λ₃ n nᵀ`` and ``K̃ = K Π``, and the linear
    map ``(dC, dK) -> (dC̃, dK̃)`` (module docstring). ``C`` (3, 3), ``K`` (2, 3),
    ``U`` (3, 3) and ``lam`` (3,) descending, as nested lists / lists."""

    def __init__(self, C, K, U, lam):
        n = [U[i][2] for i in range(3)]
        u = [[U[r][i] for r in range(3)] for i in range(2)]
        inv_gap = [l_recip(lam[i] - lam[2], lam[i]) for i in range(2)]
        P = l_lincomb((1.0, l_eye(3)), (-1.0, l_outer(n, n)))
        Ct = l_lincomb((1.0, C), (l_neg(lam[2]), l_outer(n, n)))
        # the map's coefficients, materialized once (primal values)
        (self.n, self.u, self.inv_gap, self.P, self.Ct, self.K, self.Kt, self.Kn) = materialize(
            (n, u, inv_gap, P, Ct, K, l_matmul(K, P), l_matvec(K, n)), lam[0]
        )

    def __call__(self, dC, dK):
        n, P, Ct, K = self.n, self.P, self.Ct, self.K
        dCn = l_matvec(dC, n)
        dn = [0.0, 0.0, 0.0]
        for u, ig in zip(self.u, self.inv_gap):
            c = l_mul(l_dot(u, dCn), ig)
            dn = [l_sub(a, l_mul(c, b)) for a, b in zip(dn, u)]
        Ctdn = l_matvec(Ct, dn)
        dCt = l_lincomb((1.0, l_matmul(l_matmul(P, dC), P)), (-1.0, l_outer(n, Ctdn)), (-1.0, l_outer(Ctdn, n)))
        dKt = l_lincomb((1.0, l_matmul(dK, P)), (-1.0, l_outer(l_matvec(K, dn), n)), (-1.0, l_outer(self.Kn, dn)))
        return dCt, dKt


class PoseMap:
    """The linear map from the tangents of the plane moments (and of ``d`` / the known
    scale) to the tangents ``(dφ, dγ)`` of both solutions (module docstring).

    ``R``: two 3×3 nested lists (the solutions); ``gamma`` the scale (batch array);
    ``Ct`` (3, 3), ``Kt`` (2, 3) the plane moments (nested lists, Python zeros allowed);
    ``d``: ``[d₁, d₂]``, or ``None`` for ``d = 0``; ``known_scale``: the scale is known
    (orthographic: ``gamma = s``) instead of solved for. The Hessians and their
    pseudo-inverse are formed here, once; calling the map costs a few multiply-adds per
    tangent entry. ``mirror``: the data tangents lie in the model plane (points on
    ``z = 0``), so for a fixed ``d = 0`` the second solution's tangent is the mirror
    image of the first's.
    """

    def __init__(self, R, gamma, Ct, Kt, d, known_scale: bool, mirror: bool = False):
        D = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] if d is None else [[1.0, 0.0, d[0]], [0.0, 1.0, d[1]]]
        self.has_d = d is not None
        self.D, self.Dt = D, l_transpose(D)
        self.G = l_matmul(self.Dt, D)
        self.free = not known_scale
        g = gamma
        self.g, self.g2 = g, g * g
        self.slots = []
        S_plus = None
        Mm = _mirror(d)
        # For fixed d and data tangents in the model plane (points given on z = 0), the
        # second solution's tangent is the mirror image of the first's,
        # (dφ₋, dγ₋) = (-M dφ₊, dγ₊): its map is not formed at all.
        self.mirror = mirror and d is None
        self.M = Mm
        for i in range(1 if self.mirror else 2):
            Ri = R[i]
            RiT = l_transpose(Ri)
            # materialized: read by the gradient, the Hessian and the map
            Cp, Kp = materialize((l_matmul(l_matmul(Ri, Ct), RiT), l_matmul(Kt, RiT)), g)
            GC = l_matmul(self.G, Cp)
            N = l_matmul(self.Dt, Kp)
            axGC, axN = l_axial(GC), l_axial(N)
            hpg = [l_sub(l_mul(4 * g, a), l_mul(2.0, b)) for a, b in zip(axGC, axN)]
            hgg = 2 * l_trace(GC)
            inv_h = l_recip(hgg, hgg)
            if i == 0:
                tGC, tN = l_trace(GC), l_trace(N)
                g2 = self.g2
                Hpp = l_lincomb(
                    (g2, GC),
                    (g2, l_transpose(GC)),
                    (-2 * g2 * tGC, l_eye(3)),
                    (2 * g2, _t_form(self.G, Cp)),
                    (-g, N),
                    (-g, l_transpose(N)),
                    (2 * g * tN, l_eye(3)),
                )
                if self.free:
                    Hpp = l_lincomb((1.0, Hpp), (-inv_h, l_outer(hpg, hpg)))
                self.H = Hpp  # the reduced Hessian (after the Schur step), for covariances
                S_plus = materialize(pinv_psd3(materialize(Hpp, g)), g)
                Sinv = S_plus
            else:
                Sinv = l_matmul(l_matmul(Mm, S_plus), Mm)
            hpg, inv_h = materialize((hpg, inv_h), g)
            self.slots.append(dict(R=Ri, RT=RiT, Cp=Cp, Kp=Kp, hpg=hpg, inv_h=inv_h, Sinv=Sinv))

    def __call__(self, dCt, dKt, dd=None, dgamma=None):
        """``[(dφ (3 entries), dγ) for both solutions]``."""
        g, g2, G, Dt = self.g, self.g2, self.G, self.Dt
        if self.has_d and dd is not None:
            dD = [[0.0, 0.0, dd[0]], [0.0, 0.0, dd[1]]]
            dG = l_lincomb((1.0, l_matmul(l_transpose(dD), self.D)), (1.0, l_matmul(Dt, dD)))
        else:
            dD = dG = None
        out = []
        for sl in self.slots:
            Ri, RiT = sl["R"], sl["RT"]
            dCp = l_matmul(l_matmul(Ri, dCt), RiT)
            dKp = l_matmul(dKt, RiT)
            # mixed derivative: the gradient formula on the data tangents
            dGC = l_matmul(G, dCp) if dG is None else l_lincomb((1.0, l_matmul(dG, sl["Cp"])), (1.0, l_matmul(G, dCp)))
            dN = (
                l_matmul(Dt, dKp)
                if dD is None
                else l_lincomb((1.0, l_matmul(l_transpose(dD), sl["Kp"])), (1.0, l_matmul(Dt, dKp)))
            )
            b_phi = [l_sub(l_mul(2 * g2, a), l_mul(2 * g, b)) for a, b in zip(l_axial(dGC), l_axial(dN))]
            b_gam = l_sub(l_mul(2 * g, l_trace(dGC)), l_mul(2.0, l_trace(dN)))
            b_phi, b_gam = materialize((b_phi, b_gam), g)
            hpg, inv_h, Sinv = sl["hpg"], sl["inv_h"], sl["Sinv"]
            if self.free:
                rhs = [l_sub(b, l_mul(h, l_mul(b_gam, inv_h))) for b, h in zip(b_phi, hpg)]
                dphi = [l_neg(x) for x in l_matvec(Sinv, rhs)]
                dg = l_neg(l_mul(l_add(b_gam, l_dot(hpg, dphi)), inv_h))
            else:
                rhs = b_phi if dgamma is None else [l_add(b, l_mul(h, dgamma)) for b, h in zip(b_phi, hpg)]
                dphi = [l_neg(x) for x in l_matvec(Sinv, rhs)]
                dg = 0.0 if dgamma is None else dgamma
            out.append(materialize((dphi, dg), g))
        if self.mirror:
            dphi, dg = out[0]
            out.append(([l_neg(x) for x in l_matvec(self.M, dphi)], dg))
        return out


def rotation_tangent(dphi, R):
    """``dR = [dφ]× R`` (nested lists)."""
    return l_matmul(l_hat(dphi), R)
