"""Closed-form implicit derivatives of the planar resection solutions (paper 000 §3–5).

Every resection solves ``min_{R, t, γ} Σ_j w_j ||γ D R x̃_j + t - y_j||²`` with
``D = [I d]`` (``d = 0`` for orthographic and weak-perspective; ``γ = s`` known for
orthographic) on the model points ``x̃_j`` projected onto their weighted least-squares
plane. Eliminating the translation (``t = ȳ - γ D R x̄`` is linear and exact) leaves a
function of the centred second moments only,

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
singular to working precision through a damped pseudo-inverse (:func:`pinv_psd3`): a
null direction contributes zero. At fronto-parallel views the tilt enters the
cost only at fourth order, two solution branches meet and the true derivative does not
exist; this gives a finite, conventional one there (and the exact one for the in-plane
rotation, scale and translation). The two solutions of a problem are mirror images,
``R₋ = M R₊ T`` (``M`` the reflection along the projection direction ``(-d, 1)``, ``T``
the reflection about the model plane), so their reduced Hessians are ``S₋ = M S₊ M`` and
one pseudo-inverse serves both.

For model points given in 3D the plane moves with the data: its normal ``n`` (the
eigenvector of the smallest eigenvalue ``λ₃`` of the centred scatter ``C``) has the
tangent ``dn = -Σ_{i=1,2} uᵢ (uᵢᵀ dC n) / (λᵢ - λ₃)``, and ``C̃ = Π C Π = C - λ₃ n nᵀ``,
``K̃ = K Π`` with ``Π = I - n nᵀ``.

Everything is written on scalars (nested lists of batch arrays) so that XLA fuses it
into a few elementwise loops; Python zeros and ones (the structure of ``D`` for
``d = 0``, of the lifted moments for points on ``z = 0``) are folded at trace time.

This module imports only the closed-form linear algebra.
"""

import jax
import jax.numpy as jnp

from .._numerics.linalg import barrier, eps

# ----------------------------------------------------------------------------------
# scalar-list algebra with trace-time folding of Python 0 / 1 / -1


def _const(x):
    return isinstance(x, (int, float))


def _mul(a, b):
    if _const(a) and _const(b):
        return a * b
    if _const(a):
        a, b = b, a
    if _const(b):
        if b == 0:
            return 0.0
        if b == 1:
            return a
        if b == -1:
            return -a
    return a * b


def _add(*xs):
    out = 0.0
    for x in xs:
        if _const(x) and x == 0:
            continue
        out = x if (_const(out) and out == 0) else out + x
    return out


def _neg(a):
    return _mul(a, -1.0)


def _sub(a, b):
    return _add(a, _neg(b))


def mat(A, rows, cols):
    """Nested lists of the entries of ``A`` (..., rows, cols)."""
    return [[A[..., i, j] for j in range(cols)] for i in range(rows)]


def mm(A, B):
    return [[_add(*[_mul(A[i][k], B[k][j]) for k in range(len(B))]) for j in range(len(B[0]))] for i in range(len(A))]


def tr_(A):
    return [[A[j][i] for j in range(len(A))] for i in range(len(A[0]))]


def _trace(A):
    return _add(*[A[i][i] for i in range(len(A))])


def _ax(A):
    return [_sub(A[2][1], A[1][2]), _sub(A[0][2], A[2][0]), _sub(A[1][0], A[0][1])]


def _lin(*terms):
    """``Σ c_k A_k`` for pairs ``(c_k, A_k)`` of a scalar and a matrix (nested lists)."""
    rows, cols = len(terms[0][1]), len(terms[0][1][0])
    return [[_add(*[_mul(c, A[i][j]) for c, A in terms]) for j in range(cols)] for i in range(rows)]


def _eye3():
    return [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]


def _outer(a, b):
    return [[_mul(x, y) for y in b] for x in a]


def _mv(A, v):
    return [_add(*[_mul(A[i][k], v[k]) for k in range(len(v))]) for i in range(len(A))]


def _dot(a, b):
    return _add(*[_mul(x, y) for x, y in zip(a, b)])


def _recip(x, like):
    """``1 / x`` and 0 where ``x == 0`` (``x`` a batch array)."""
    nz = x != 0
    return jnp.where(nz, 1 / jnp.where(nz, x, 1), jnp.zeros_like(like))


def _freeze(tree, one):
    """:func:`~jaxaffine._linalg.barrier` on the array leaves of nested lists (Python
    constants pass): materialise them once, so that XLA does not duplicate their
    producers into every consumer (a deep, shared scalar graph duplicated into each of
    many consumer fusions costs orders of magnitude more than the graph itself)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    idx = [i for i, x in enumerate(leaves) if not _const(x)]
    for i, x in zip(idx, barrier([leaves[i] for i in idx], one)):
        leaves[i] = x
    return jax.tree_util.tree_unflatten(treedef, leaves)


def materialize(tree, one):
    """:func:`~jaxaffine._linalg.barrier` on the array leaves of nested lists (Python
    constants pass through)."""
    return _freeze(tree, one)


def _hat(v):
    return [[0.0, _neg(v[2]), v[1]], [v[2], 0.0, _neg(v[0])], [_neg(v[1]), v[0], 0.0]]


def _t_form(A, B):
    """``T(A, B)_lm = tr(A [e_l]× B [e_m]×ᵀ)`` for symmetric ``A``, ``B``."""
    ta, tb = _trace(A), _trace(B)
    AB = mm(A, B)
    BA = tr_(AB)
    return _lin((_sub(_mul(ta, tb), _trace(AB)), _eye3()), (_neg(ta), B), (_neg(tb), A), (1.0, AB), (1.0, BA))


def as_array(x, like):
    return jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape) if _const(x) else x


def stack_mat(A, like):
    """Nested lists -> array (..., rows, cols)."""
    return jnp.stack([jnp.stack([as_array(x, like) for x in row], -1) for row in A], -2)


# ----------------------------------------------------------------------------------
# the model matrices


def _d_matrices(d, dd):
    """``D = [I d]``, ``G = DᵀD`` and their tangents; ``d = None`` for ``d = 0`` (fixed)."""
    if d is None:
        D = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        return D, mm(tr_(D), D), None, None
    D = [[1.0, 0.0, d[0]], [0.0, 1.0, d[1]]]
    dD = [[0.0, 0.0, dd[0]], [0.0, 0.0, dd[1]]]
    dG = _lin((1.0, mm(tr_(dD), D)), (1.0, mm(tr_(D), dD)))
    return D, mm(tr_(D), D), dD, dG


def _mirror(d):
    """``M = I - 2 m mᵀ / |m|²``, ``m = (-d, 1)``: ``D M = D``; ``diag(1, 1, -1)`` for
    ``d = None``."""
    if d is None:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    m = [-d[0], -d[1], 1.0]
    c = -2 / (1 + d[0] * d[0] + d[1] * d[1])
    return _lin((1.0, _eye3()), (c, _outer(m, m)))


def _adj_sym3(S):
    """Adjugate and determinant of a symmetric 3×3 (nested lists)."""
    a, b, c = S[0][0], S[0][1], S[0][2]
    d, e, f = S[1][1], S[1][2], S[2][2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    return [[A, B, C], [B, D, E], [C, E, F]], a * A + b * B + c * C


def pinv_psd3(S, rel: float = 1e3):
    """Pseudo-inverse of a symmetric positive semi-definite 3×3 (nested lists of batch
    arrays), without an eigen-decomposition.

    On ``Sn = S / tr S`` (unit trace: no overflow below): where the smallest eigenvalue,
    ``≈ det Sn / tr adj Sn``, exceeds ``rel · eps``, the exact inverse
    ``adj(Sn) / det Sn``; otherwise the damped form ``(Sn² + μ² I)⁻¹ Sn``,
    ``μ = rel · eps``, in which an eigenvalue ``λ ≫ μ`` gives ``1/λ`` and a null direction
    gives 0 (as the eigen-decomposition pseudo-inverse that cuts eigenvalues below
    ``rel · eps`` of the largest does), and which stays below ``1/(2μ)`` in between:
    finite everywhere (``S = 0`` gives 0)."""
    like = S[0][0]
    e = eps(like.dtype)
    tr = S[0][0] + S[1][1] + S[2][2]
    pos = tr > 0
    inv_tr = jnp.where(pos, 1 / jnp.where(pos, tr, 1), 0)
    Sn = _freeze([[x * inv_tr for x in row] for row in S], 1 + 0 * jax.lax.stop_gradient(inv_tr))
    adj, det = _adj_sym3(Sn)
    good = det > rel * e * (adj[0][0] + adj[1][1] + adj[2][2])
    mu2 = (rel * e) ** 2
    S2 = mm(Sn, Sn)
    S2 = [[S2[r][c] + (mu2 if r == c else 0.0) for c in range(3)] for r in range(3)]
    adj2, det2 = _adj_sym3(S2)
    damped = mm(adj2, Sn)
    scale = inv_tr / jnp.where(good, det, jnp.where(det2 > 0, det2, 1))
    return [[jnp.where(good, adj[r][c], damped[r][c]) * scale for c in range(3)] for r in range(3)]


# ----------------------------------------------------------------------------------
# the linear maps from data tangents to solution tangents


class PlaneMap:
    """For 3D model points: the moments of the points projected onto their least-squares
    plane (normal ``n = U[:, 2]``), ``C̃ = C - λ₃ n nᵀ`` and ``K̃ = K Π``, and the linear
    map ``(dC, dK) -> (dC̃, dK̃)`` (module docstring). ``C`` (3, 3), ``K`` (2, 3),
    ``U`` (3, 3) and ``lam`` (3,) descending, as nested lists / lists."""

    def __init__(self, C, K, U, lam, one):
        n = [U[i][2] for i in range(3)]
        u = [[U[r][i] for r in range(3)] for i in range(2)]
        inv_gap = [_recip(lam[i] - lam[2], lam[i]) for i in range(2)]
        P = _lin((1.0, _eye3()), (-1.0, _outer(n, n)))
        Ct = _lin((1.0, C), (_neg(lam[2]), _outer(n, n)))
        # the map's coefficients, materialised once (primal values)
        (self.n, self.u, self.inv_gap, self.P, self.Ct, self.K, self.Kt, self.Kn) = _freeze(
            (n, u, inv_gap, P, Ct, K, mm(K, P), _mv(K, n)), one
        )

    def __call__(self, dC, dK):
        n, P, Ct, K = self.n, self.P, self.Ct, self.K
        dCn = _mv(dC, n)
        dn = [0.0, 0.0, 0.0]
        for u, ig in zip(self.u, self.inv_gap):
            c = _mul(_dot(u, dCn), ig)
            dn = [_sub(a, _mul(c, b)) for a, b in zip(dn, u)]
        Ctdn = _mv(Ct, dn)
        dCt = _lin((1.0, mm(mm(P, dC), P)), (-1.0, _outer(n, Ctdn)), (-1.0, _outer(Ctdn, n)))
        dKt = _lin((1.0, mm(dK, P)), (-1.0, _outer(_mv(K, dn), n)), (-1.0, _outer(self.Kn, dn)))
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
        self.D, self.Dt = D, tr_(D)
        self.G = mm(self.Dt, D)
        self.free = not known_scale
        g = gamma
        self.g, self.g2 = g, g * g
        self.one = 1 + 0 * jax.lax.stop_gradient(g)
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
            RiT = tr_(Ri)
            # materialised: read by the gradient, the Hessian and the map
            Cp, Kp = _freeze((mm(mm(Ri, Ct), RiT), mm(Kt, RiT)), self.one)
            GC = mm(self.G, Cp)
            N = mm(self.Dt, Kp)
            axGC, axN = _ax(GC), _ax(N)
            hpg = [_sub(_mul(4 * g, a), _mul(2.0, b)) for a, b in zip(axGC, axN)]
            hgg = 2 * _trace(GC)
            inv_h = _recip(hgg, hgg)
            if i == 0:
                tGC, tN = _trace(GC), _trace(N)
                g2 = self.g2
                Hpp = _lin(
                    (g2, GC),
                    (g2, tr_(GC)),
                    (-2 * g2 * tGC, _eye3()),
                    (2 * g2, _t_form(self.G, Cp)),
                    (-g, N),
                    (-g, tr_(N)),
                    (2 * g * tN, _eye3()),
                )
                if self.free:
                    Hpp = _lin((1.0, Hpp), (-inv_h, _outer(hpg, hpg)))
                self.H = Hpp  # the reduced Hessian (after the Schur step), for covariances
                S_plus = _freeze(pinv_psd3(_freeze(Hpp, self.one)), self.one)
                Sinv = S_plus
            else:
                Sinv = mm(mm(Mm, S_plus), Mm)
            hpg, inv_h = _freeze((hpg, inv_h), self.one)
            self.slots.append(dict(R=Ri, RT=RiT, Cp=Cp, Kp=Kp, hpg=hpg, inv_h=inv_h, Sinv=Sinv))

    def __call__(self, dCt, dKt, dd=None, dgamma=None):
        """``[(dφ (3 entries), dγ) for both solutions]``."""
        g, g2, G, Dt = self.g, self.g2, self.G, self.Dt
        if self.has_d and dd is not None:
            dD = [[0.0, 0.0, dd[0]], [0.0, 0.0, dd[1]]]
            dG = _lin((1.0, mm(tr_(dD), self.D)), (1.0, mm(Dt, dD)))
        else:
            dD = dG = None
        out = []
        for sl in self.slots:
            Ri, RiT = sl["R"], sl["RT"]
            dCp = mm(mm(Ri, dCt), RiT)
            dKp = mm(dKt, RiT)
            # mixed derivative: the gradient formula on the data tangents
            dGC = mm(G, dCp) if dG is None else _lin((1.0, mm(dG, sl["Cp"])), (1.0, mm(G, dCp)))
            dN = mm(Dt, dKp) if dD is None else _lin((1.0, mm(tr_(dD), sl["Kp"])), (1.0, mm(Dt, dKp)))
            b_phi = [_sub(_mul(2 * g2, a), _mul(2 * g, b)) for a, b in zip(_ax(dGC), _ax(dN))]
            b_gam = _sub(_mul(2 * g, _trace(dGC)), _mul(2.0, _trace(dN)))
            b_phi, b_gam = _freeze((b_phi, b_gam), self.one)
            hpg, inv_h, Sinv = sl["hpg"], sl["inv_h"], sl["Sinv"]
            if self.free:
                rhs = [_sub(b, _mul(h, _mul(b_gam, inv_h))) for b, h in zip(b_phi, hpg)]
                dphi = [_neg(x) for x in _mv(Sinv, rhs)]
                dg = _neg(_mul(_add(b_gam, _dot(hpg, dphi)), inv_h))
            else:
                rhs = b_phi if dgamma is None else [_add(b, _mul(h, dgamma)) for b, h in zip(b_phi, hpg)]
                dphi = [_neg(x) for x in _mv(Sinv, rhs)]
                dg = 0.0 if dgamma is None else dgamma
            out.append(_freeze((dphi, dg), self.one))
        if self.mirror:
            dphi, dg = out[0]
            out.append(([_neg(x) for x in _mv(self.M, dphi)], dg))
        return out


def rotation_tangent(dphi, R):
    """``dR = [dφ]× R`` (nested lists)."""
    return mm(_hat(dphi), R)
