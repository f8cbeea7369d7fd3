"""Fixed-work real-root finding for small polynomials (no companion-matrix eigenvalues).

Coefficients are **ascending** (``c[0] + c[1] x + … + c[n] xⁿ``), an array whose last
axis holds them (leading axes are batch axes). Degree and iteration counts are static.

`real_roots` isolates every real root in ``[lo, hi]`` by Rolle's theorem: the
real roots of ``p'`` split the interval into pieces on which ``p`` is monotone, so each
piece holds at most one root. The roots of ``p'`` come from the same procedure one
degree lower, down to the quadratic (closed form). In each piece the root is found by a
bracketed Newton iteration whose fallback step is a *geometric* bisection (the bracket
is first split at 0): clusters of roots near 0 — the near-fronto-parallel regime of the
orthographic resection, where four roots of the sextic crowd within ~tilt² of 0 — are
resolved in relative precision, at a cost logarithmic in their scale. This never misses
a simple root that is separated from its neighbors by more than the bracket tolerance,
handles a vanishing leading coefficient, and also returns the critical points of ``p``
(the real parts of nearly real complex pairs are close to them).

This module imports only `linalg.materialize` and the tolerances.
"""

import jax
import jax.numpy as jnp

from .linalg import materialize
from .tolerances import negligible


def polyval(c, x):
    """Horner evaluation; ``c`` (..., n+1) ascending, ``x`` broadcastable to (..., k)."""
    acc = jnp.broadcast_to(c[..., -1:], jnp.broadcast_shapes(c[..., -1:].shape, jnp.shape(x)))
    for i in range(c.shape[-1] - 2, -1, -1):
        acc = acc * x + c[..., i : i + 1]
    return acc


def polyval_der(c, x):
    """``(p(x), p'(x))`` in one Horner pass; shapes as `polyval`."""
    p = jnp.broadcast_to(c[..., -1:], jnp.broadcast_shapes(c[..., -1:].shape, jnp.shape(x)))
    dp = jnp.zeros_like(p)
    for i in range(c.shape[-1] - 2, -1, -1):
        dp = dp * x + p
        p = p * x + c[..., i : i + 1]
    return p, dp


def polyder(c):
    """Ascending coefficients of the derivative."""
    n = c.shape[-1]
    return c[..., 1:] * jnp.arange(1, n, dtype=c.dtype).reshape((1,) * (c.ndim - 1) + (n - 1,))


def _quadratic_roots(c, lo, hi):
    """Real roots of ``c0 + c1 x + c2 x²`` in ``[lo, hi]`` (stable formula; linear or
    constant when ``c2 = 0``). Returns ``(roots (..., 2) sorted, valid (..., 2))``."""
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    disc = c1 * c1 - 4 * c2 * c0
    real = disc >= 0
    sq = jnp.sqrt(jnp.where(real, disc, 0))
    q = -0.5 * (c1 + jnp.where(c1 >= 0, sq, -sq))
    quad = c2 != 0
    qnz = q != 0
    r1 = jnp.where(quad, q / jnp.where(quad, c2, 1), jnp.where(c1 != 0, -c0 / jnp.where(c1 != 0, c1, 1), 0))
    r2 = jnp.where(qnz, c0 / jnp.where(qnz, q, 1), r1)
    v1 = jnp.where(quad, real, c1 != 0)
    v2 = jnp.where(quad, real, False)
    a = jnp.minimum(r1, r2)
    b = jnp.maximum(r1, r2)
    va = jnp.where(r1 <= r2, v1, v2)
    vb = jnp.where(r1 <= r2, v2, v1)
    va = va & (a >= lo) & (a <= hi)
    vb = vb & (b >= lo) & (b <= hi)
    # keep the list sorted with invalid slots at the top end
    roots = jnp.stack([jnp.where(va, a, jnp.where(vb, b, hi)), jnp.where(vb, b, hi)], axis=-1)
    valid = jnp.stack([va | vb, va & vb], axis=-1)
    return roots, valid


def _loop(n, body, state):
    return jax.lax.fori_loop(0, n, body, state)


def _solve_pieces(c, pts, iters, tiny):
    """The root of ``p`` in each monotone piece ``[pts[i], pts[i + 1]]`` with a sign
    change; bracketed Newton, geometric bisection as the fallback."""
    left, right = pts[..., :-1], pts[..., 1:]
    fp = polyval(c, pts)  # p at every piece boundary, once
    fl, fr = fp[..., :-1], fp[..., 1:]
    has = (fl * fr <= 0) & (right >= left)
    # split a bracket that straddles 0 at 0
    straddle = (left < 0) & (right > 0)
    f0 = c[..., 0:1]  # p(0)
    go_left = (fl * f0) <= 0
    a = jnp.where(straddle & ~go_left, 0.0, left)
    b = jnp.where(straddle & go_left, 0.0, right)
    fa = jnp.where(straddle & ~go_left, f0, fl)

    def gmean(a, b):
        # geometric mean of a bracket on one side of 0 (|endpoint| floored at `tiny`)
        s = jnp.where((a + b) >= 0, 1.0, -1.0)
        ma = jnp.maximum(jnp.abs(a), tiny)
        mb = jnp.maximum(jnp.abs(b), tiny)
        g = s * jnp.sqrt(ma * mb)
        return jnp.clip(g, jnp.minimum(a, b), jnp.maximum(a, b))

    def shrink(a, b, fa, x, fx):
        same = (fx * fa) > 0
        return jnp.where(same, x, a), jnp.where(same, b, x), jnp.where(same, fx, fa)

    def bisect(_, state):
        a, b, fa = state
        x, fx = materialize((lambda x: (x, polyval(c, x)))(gmean(a, b)))
        return shrink(a, b, fa, x, fx)

    def newton(_, state):
        a, b, fa, x = state
        fx, dfx = materialize(polyval_der(c, x))
        a, b, fa = shrink(a, b, fa, x, fx)
        ok = dfx != 0
        xn = x - fx / jnp.where(ok, dfx, 1)
        inside = ok & (xn >= jnp.minimum(a, b)) & (xn <= jnp.maximum(a, b))
        x = jnp.where(fx == 0, x, jnp.where(inside, xn, gmean(a, b)))
        return a, b, fa, x

    # geometric bisection first (each step halves the bracket's logarithmic width: scale-
    # free progress into clusters), then Newton (quadratic) with the bracket as safeguard
    n_bis = iters // 2
    a, b, fa = _loop(n_bis, bisect, (a, b, fa))
    _, _, _, x = _loop(iters - n_bis, newton, (a, b, fa, gmean(a, b)))
    x = jnp.where(fl == 0, left, jnp.where(fr == 0, right, x))
    return jnp.where(has, x, right), has


def real_roots(c, lo, hi, iters: int = 24, tiny=None):
    """All real roots of ``p`` (coefficients ``c`` (..., n+1), ascending) in
    ``[lo, hi]``, and the real roots of ``p'`` there.

    Returns ``(roots, valid, crit, crit_valid)`` with shapes (..., n), (..., n),
    (..., n-1), (..., n-1); ``roots`` is non-decreasing (an invalid slot holds the right
    end of its piece so the list stays sorted). A root at a piece boundary may appear
    twice. ``lo``/``hi`` are scalars or broadcast against the batch axes; ``tiny`` is
    the smallest magnitude the geometric bisection resolves (default `negligible`, ``eps²``).
    """
    n = c.shape[-1] - 1
    if n < 2:
        raise ValueError("degree must be at least 2")
    lo = jnp.asarray(lo, c.dtype)
    hi = jnp.asarray(hi, c.dtype)
    if n == 2:
        r, v = _quadratic_roots(c, lo, hi)
        crit = -c[..., 1:2] / jnp.where(c[..., 2:3] != 0, 2 * c[..., 2:3], 1)
        cv = (c[..., 2:3] != 0) & (crit >= lo) & (crit <= hi)
        return r, v, jnp.where(cv, crit, hi), cv
    crit, crit_valid, _, _ = real_roots(polyder(c), lo, hi, iters, tiny)
    shape = crit.shape[:-1] + (1,)
    pts = jnp.concatenate([jnp.broadcast_to(lo, shape), crit, jnp.broadcast_to(hi, shape)], axis=-1)
    tiny = negligible(c.dtype) if tiny is None else tiny  # closer to 0: absolute accuracy only
    roots, valid = _solve_pieces(c, pts, iters, tiny)
    return roots, valid, crit, crit_valid
