"""Implicit-function derivatives of argmin solutions (used through ``custom_jvp``).

For a solution ``θ* = argmin_θ f(θ, data)`` with ``∇_θ f(θ*, data) = 0``, the implicit
function theorem gives ``dθ = -H⁻¹ (∂²f / ∂θ ∂data) d(data)`` with ``H = ∇²_θθ f``. The
solvers parameterise the pose locally around their algebraic solution (a rotation
increment ``ω`` with ``R = R* exp([ω]×)``, translation and scale increments), so ``θ* = 0``.

``H`` is regularised by a relative ``1e-12 · max(1, tr H)`` (and its eigenvalue
directions of zero curvature contribute zero): at degenerate points where the minimum
is not strict to second order — the fronto-parallel view, where the tilt enters the
cost only at fourth order and two solution branches meet — the true derivative does
not exist, and this gives a finite, conventional one instead of NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def implicit_tangent(loss, theta0, data, ddata):
    """``dθ = -H⁻¹ ∂_data(∇_θ loss) · ddata`` at ``theta0`` (a 1-D array).

    ``loss(theta, data)`` is a scalar; ``data`` / ``ddata`` are matching pytrees (use
    symbolic zeros-free tangents: pass zeros for inputs without tangent).
    """
    grad = jax.grad(loss, argnums=0)
    H = jax.jacfwd(grad, argnums=0)(theta0, data)
    H = 0.5 * (H + H.T)
    _, b = jax.jvp(lambda dat: grad(theta0, dat), (data,), (ddata,))
    scale = jnp.maximum(1.0, jnp.trace(jnp.abs(H)))
    lam = 1e-12 * scale
    # symmetric eigen-decomposition: a pseudo-inverse that is exact where H is definite
    w, V = jnp.linalg.eigh(H)
    wr = jnp.where(jnp.abs(w) > lam, w, jnp.inf)
    return -(V @ ((V.T @ b) / wr))
