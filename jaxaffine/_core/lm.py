"""The solver engine: one Levenberg–Marquardt driver, one implicit-function derivative,
and optimistix's Levenberg–Marquardt with a LAPACK-free linear solver as the reference.

`levenberg_marquardt` is the loop of the structured refinements (the missing-data affine
refinement, the block-sparse bundle adjustment, the polish of the optimistix solution):
a caller contributes its cost, its damped normal-equation solve and its parameter
update; the driver owns the damping policy, the acceptance test, the stopping tests and
the undamped polish, in one loop body compiled once (the polish in a second loop where
the caller's Newton step has another structure than its damped one).

The perspective pose runs its own fixed loop of closed-form steps with its own damping
schedule (`jaxaffine._resection.perspective`): written through this driver it ran slower
under ``vmap`` and compiled to a larger program.

`implicit_minimizer` attaches to a minimizer the tangent of the implicit function
theorem, ``H dθ = -∂_data ∇_θ E · d(data)``, from the caller's stationarity condition
and Hessian solve: the minimum does not depend on how it was reached, so no derivative
flows through the iterations.

`least_squares` runs optimistix's Levenberg–Marquardt (the reference of the structured
solvers, with its implicit adjoint for the derivatives), then the driver's polish.
Every linear solve goes through `ClosedCholesky`: the matrices are tiny (5–7 parameters
for a resection), and a Cholesky factorization written as a fixed loop of elementwise
updates replaces LAPACK's ``potrf`` / ``geqrf``. Batched LAPACK kernels are slow on tiny
matrices, and jaxlib 0.10.x runs them on the CPU's shared intra-op pool where, under
sharding or the concurrent scheduler, they can deadlock the backend.
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.flatten_util as jfu
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array

from .._numerics import tolerances as tol
from .._numerics.linalg import cho_solve, cholesky
from .results import RESULTS

POLISH_STEPS = 2
"""Undamped Newton steps after the damped ones (`levenberg_marquardt`): the damped loop
stops with the cost converged to `flat_decrease` and the parameters ~``eps^(5/16)`` from
the minimum; two quadratically convergent steps take them to rounding."""

MU0 = 1e-3
"""The initial damping, relative to the diagonal of the Gauss–Newton matrix
(`levenberg_marquardt`)."""

# ----------------------------------------------------------------------------------
# a LAPACK-free Cholesky solver for lineax


class ClosedCholesky(lx.AbstractLinearSolver):
    """A lineax solver for symmetric positive (semi-)definite operators by
    [`cholesky`][jaxaffine.linalg.cholesky] (fixed loops, no LAPACK). Wrap it in ``lineax.Normal`` for
    general (least-squares) systems."""

    def init(self, operator, options: dict[str, Any]):
        del options
        matrix = operator.as_matrix()
        if matrix.shape[0] != matrix.shape[1]:
            raise ValueError("ClosedCholesky needs a square operator; wrap it in lineax.Normal")
        return cholesky(matrix)

    def compute(self, state, vector, options: dict[str, Any]):
        del options
        flat, unflatten = jfu.ravel_pytree(vector)
        return unflatten(cho_solve(state, flat)), lx.RESULTS.successful, {}

    def transpose(self, state, options: dict[str, Any]):
        return state, options

    def conj(self, state, options: dict[str, Any]):
        return state, options

    def assume_full_rank(self):
        return True


def linear_solver():
    """The least-squares solver used everywhere: normal equations, `ClosedCholesky`."""
    return lx.Normal(ClosedCholesky())


# ----------------------------------------------------------------------------------
# Levenberg–Marquardt


def map_result(sol_result):
    """optimistix's result -> [`RESULTS`][jaxaffine.RESULTS]."""
    ours = RESULTS.where(sol_result == optx.RESULTS.successful, RESULTS.successful, RESULTS.solver_failed)
    return RESULTS.where(sol_result == optx.RESULTS.nonlinear_max_steps_reached, RESULTS.max_steps_reached, ours)


class _TrustRegion(optx.ClassicalTrustRegion):
    """optimistix's trust region with its initial step size in the parameters' dtype
    (upstream creates it with ``jnp.array(1.0)``, which is float64 when x64 is enabled
    and then breaks float32 problems with a structure mismatch in lineax)."""

    def init(self, y, f_info_struct):
        state = super().init(y, f_info_struct)
        dtype = jnp.result_type(*jax.tree.leaves(y))
        return eqx.tree_at(lambda s: s.step_size, state, jnp.ones((), dtype))


def _lm_solver(rtol, atol):
    lm = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear_solver())
    return eqx.tree_at(lambda s: s.search, lm, _TrustRegion())


def tolerances(dtype, rtol, atol):
    """``(rtol, atol)``, each `solver_tolerance` of ``dtype`` where not given."""
    default = tol.solver_tolerance(dtype)
    return (default if rtol is None else rtol), (default if atol is None else atol)


# ----------------------------------------------------------------------------------
# the Levenberg–Marquardt driver


class LMState(eqx.Module):
    """The state of the loop of `levenberg_marquardt`.

    **Fields:**

    - `x`: the parameters (the caller's pytree) of the kept point.
    - `cost`: ``()`` the cost ``E`` at `x`.
    - `mu`: ``()`` the damping.
    - `nu`: ``()`` Nielsen's factor by which a rejected step multiplies the damping.
    - `steps`: ``()`` int, the damped steps taken before a stopping test passed.
    - `converged`: ``()`` bool, a stopping test has passed (no more damped steps).
    - `i`: ``()`` int, the loop index: damped steps while ``i < steps``, then the polish.
    """

    x: Any
    cost: Array
    mu: Array
    nu: Array
    steps: Array
    converged: Array
    i: Array


class Step(NamedTuple):
    """A caller's damped step (`levenberg_marquardt`'s ``solve``).

    - `delta`: the step, a pytree that ``update`` applies.
    - `g_delta`: ``()`` ``gᵀ δ``, ``g`` the gradient of ``E / 2``.
    - `d_delta`: ``()`` ``δᵀ (diag H + floor) δ``, the damping's quadratic form.
    - `norm`: ``()`` the step's size, compared with ``atol + rtol · size(x)``.
    """

    delta: Any
    g_delta: Array
    d_delta: Array
    norm: Array


def levenberg_marquardt(
    x, cost, solve, update, size, steps: int, polish: int = POLISH_STEPS, *, rtol, atol, newton_solve=None
):
    """Minimize ``E(x) = Σ r(x)²`` from ``x``: at most ``steps`` damped steps, then
    ``polish`` undamped Newton steps, in one loop body compiled once.

    The caller supplies:

    - ``cost(x) -> E``: the cost;
    - ``solve(x, mu, newton) -> Step``: the step ``δ`` solving
      ``(H + μ (diag H_GN + floor)) δ = -g``, ``g`` the gradient of ``E / 2``, ``H`` the
      Gauss–Newton matrix ``H_GN`` in the damped steps, the full Hessian in the polish
      (where the traced bool ``newton`` is set, and ``μ = 0``);
    - ``update(x, δ) -> x``: the step applied (a vector sum, or a retraction);
    - ``size(x) -> ()``: the parameters' scale for the step-size test;
    - optionally ``newton_solve(x) -> Step``, the undamped full-Hessian step, where it has
      another structure than the damped one (which then ignores ``newton``): the polish
      then runs as a second loop after the damped one, so that neither step is computed
      where the other is used (under ``vmap`` a branch on a traced flag computes both).

    The policy (Marquardt's diagonal scaling, Nielsen's damping update): the damped steps
    use the Gauss–Newton matrix (positive semi-definite: robust far from the minimum). A
    damped step is kept where it lowers ``E``; ``μ`` then scales by
    ``max(1/3, 1 - (2ρ - 1)³)``, ``ρ`` the ratio of the actual to the predicted decrease
    ``μ δᵀDδ - gᵀδ``, else ``μ ← ν μ``, ``ν ← 2 ν``. The damped steps stop at a small step
    (``|δ| ≤ atol + rtol · size``), a flat cost (the kept decrease, or a non-negative
    predicted one, below `flat_decrease` of ``E``), a damping past `STUCK_DAMPING`, or
    ``E`` at 0: the cost has converged to rounding, the parameters only to ~``eps^(5/16)``
    (Gauss–Newton converges linearly with non-zero residuals). The undamped Newton steps
    of the polish on the full Hessian (quadratic convergence) carry them to rounding; a
    polish step is kept where ``E`` is not higher by more than `flat_decrease` (below
    that band the cost's rounding no longer tells points apart, while the steps still
    converge the stationarity condition that the derivatives need).

    Under ``vmap`` every lane runs until the slowest has finished (a finished lane
    changes nothing); a single problem leaves the loop at its own stopping test.

    **Returns:**

    The final `LMState`.
    """
    c0 = cost(x)
    dtype = c0.dtype
    tiny = tol.tiny(dtype)
    flat_tol = tol.flat_decrease(dtype)

    def body(state: LMState, solve=solve) -> LMState:
        polishing = state.i >= steps
        done = state.converged & ~polishing
        c, nu = state.cost, state.nu
        mu = jnp.where(polishing, 0, state.mu).astype(dtype)
        st = solve(state.x, mu, polishing)
        x_new = update(state.x, st.delta)
        c_new = cost(x_new)
        pred = mu * st.d_delta - st.g_delta  # the quadratic model's decrease of E
        rho = (c - c_new) / jnp.maximum(pred, tiny)
        accept = jnp.isfinite(c_new) & jnp.where(polishing, c_new <= c * (1 + flat_tol), (c_new < c) & ~done)
        mu_kept = mu * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3)
        mu = jnp.where(polishing, state.mu, jnp.where(accept, mu_kept, jnp.where(done, mu, mu * nu)))
        nu = jnp.where(polishing | done, nu, jnp.where(accept, 2.0, 2 * nu)).astype(dtype)
        small = st.norm <= atol + rtol * size(state.x)
        ftol = flat_tol * c
        flat = (accept & (c - c_new <= ftol)) | ((pred >= 0) & (pred <= ftol) & (mu < 1))
        stuck = ~(mu < tol.STUCK_DAMPING)
        pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, old)  # noqa: E731
        x, c = pick(x_new, state.x), jnp.where(accept, c_new, c)
        converged = state.converged | ((small | flat | stuck | (c <= tiny)) & ~polishing)
        taken = state.steps + jnp.where(done | polishing, 0, 1)
        i = jnp.where(converged & (state.i < steps), steps, state.i + 1)
        return LMState(x, c, mu, nu, taken, converged, i)

    mu0, nu0, zero = jnp.asarray(MU0, dtype), jnp.asarray(2.0, dtype), jnp.asarray(0)
    init = LMState(x, c0, mu0, nu0, zero, c0 <= tiny, jnp.where(c0 <= tiny, steps, zero))
    out = jax.lax.while_loop(lambda s: s.i < steps + (polish if newton_solve is None else 0), body, init)
    if newton_solve is not None:
        polish_body = lambda _, s: body(s, lambda x, mu, newton: newton_solve(x))  # noqa: E731
        out = jax.lax.fori_loop(0, polish, polish_body, out)
    return out


# ----------------------------------------------------------------------------------
# the implicit-function derivative


def implicit_minimizer(x, data, aux, gradient, solve, tangent):
    """``x``, a minimizer of ``E(·; data)``, with the tangent of the implicit function
    theorem at it: the stationarity condition ``∇_θ E(x; data) = 0`` in the caller's local
    parameters ``θ`` differentiated in ``data`` gives ``H dθ = -∂_data ∇_θ E · d(data)``.

    **Arguments:**

    - `x`: the minimizer (a pytree of arrays); its value passes through.
    - `data`: the data ``E`` depends on (a pytree of float arrays: points, weights,
      visibility, intrinsics). Every leaf's tangent counts: weights and visibility are
      data like any other.
    - `aux`: arrays that select the problem's structure without a derivative (the
      held parameters of a gauge), or None.
    - `gradient(x, data, aux)`: the stationarity residual ``∇_θ E / 2`` at ``x``.
    - `solve(x, data, aux, b)`: ``dθ`` solving ``H dθ = b``, ``H`` the full Hessian of
      ``E / 2`` in ``θ`` at ``x`` (its gradient's derivative in ``θ``).
    - `tangent(x, data, aux, dθ, ddata)`: the tangent of ``x`` itself, from the local
      one (a retraction's derivative; outputs that depend on the data directly, such as
      the cost, take ``ddata`` too).

    The derivative does not depend on how ``x`` was found (the iterations carry none).
    """

    @jax.custom_jvp
    def attach(x, data, aux):
        return x

    @attach.defjvp
    def attach_jvp(primals, tangents):
        x, data, aux = primals
        ddata = tangents[1]
        _, db = jax.jvp(lambda d: gradient(x, d, aux), (data,), (ddata,))
        dtheta = solve(x, data, aux, jax.tree.map(jnp.negative, db))
        return x, tangent(x, data, aux, dtheta, ddata)

    return attach(x, data, aux)


# ----------------------------------------------------------------------------------
# optimistix, then the polish


def _dense_polish(fn, args):
    """`levenberg_marquardt`'s pieces for the undamped polish of a dense problem
    ``r = fn(p, args)`` on the flat parameters ``p`` (``steps = 0``: ``μ`` is always 0):
    the Jacobian by forward mode (one pass per parameter, vmapped), the Gauss–Newton
    normal equations by [`cholesky`][jaxaffine.linalg.cholesky] (the full Hessian is not
    formed: from the optimistix solution the polish converges linearly, at the rate of the
    residual curvature)."""

    def cost(p):
        r = fn(p, args)
        return jnp.sum(r * r)

    def solve(p, mu, newton):
        del mu, newton
        r, pull = jax.linearize(lambda q: fn(q, args), p)
        J = jax.vmap(pull, out_axes=1)(jnp.eye(p.shape[0], dtype=p.dtype))  # (m, n)
        g = J.T @ r
        delta = cho_solve(cholesky(J.T @ J), -g)
        zero = jnp.zeros((), p.dtype)
        return Step(delta, jnp.sum(g * delta), zero, zero)

    return cost, solve


def least_squares(fn, y0, args, rtol, atol, max_steps):
    """optimistix's Levenberg–Marquardt, then ``POLISH_STEPS`` undamped Gauss–Newton
    steps of `levenberg_marquardt`; returns ``(y, num_steps, result)``.

    With non-zero residuals LM's gain-ratio test compares cost decreases that fall
    below the cost's rounding error once the parameters are within ~sqrt(eps) of the
    optimum; the damping then grows and LM stops there. The polish steps carry the
    parameters to rounding accuracy (needed for derivatives by finite differences and
    for agreement with the closed forms); each is kept only where the cost is not
    higher, to rounding. The derivatives are optimistix's implicit adjoint of the LM
    solution (the optimality conditions, with the LAPACK-free solver); the polish moves
    the value by ~sqrt(eps) relative and carries no derivative of its own."""
    # the adjoint's operator is the (symmetric) Hessian of the cost at the solution:
    # solved directly, without squaring its condition number in normal equations
    adjoint = optx.ImplicitAdjoint(linear_solver=ClosedCholesky())
    sol = optx.least_squares(
        fn, _lm_solver(rtol, atol), y0, args=args, max_steps=max_steps, throw=False, adjoint=adjoint
    )
    y_lm = sol.value
    y_fix, a_fix = jax.lax.stop_gradient((y_lm, args))
    flat, unravel = jfu.ravel_pytree(y_fix)
    cost, solve = _dense_polish(lambda p, a: fn(unravel(p), a), a_fix)
    final = levenberg_marquardt(flat, cost, solve, jnp.add, lambda p: 0.0, 0, rtol=0.0, atol=0.0)
    y_pol = unravel(final.x)
    y = jax.tree.map(lambda a, b: a + jax.lax.stop_gradient(b - a), y_lm, y_pol)
    return y, sol.stats["num_steps"], map_result(sol.result)
