"""The Levenberg–Marquardt core shared by refinement and factorization (optimistix),
with a LAPACK-free linear solver.

`least_squares` runs optimistix's Levenberg–Marquardt, then a few undamped
Gauss–Newton steps in one compiled loop, and returns the solution with optimistix's
implicit adjoint (exact forward- and reverse-mode derivatives of the solution, not of
the iterations).

Every linear solve — the damped step ``[J; √λ I] δ = [r; 0]`` and the Gauss–Newton
step on the normal equations (``lineax.Normal``), the adjoint's symmetric ``H x = b``
directly — goes through `ClosedCholesky`: the matrices are tiny (5–7 parameters for a resection),
and a Cholesky factorization written as a fixed loop of elementwise updates replaces
LAPACK's ``potrf`` / ``geqrf``. Batched LAPACK kernels are slow on tiny matrices, and
jaxlib 0.10.x runs them on the CPU's shared intra-op pool where, under sharding or the
concurrent scheduler, they can deadlock the backend.

This module imports nothing of the package except the result codes and the fixed-loop
Cholesky of `jaxaffine._numerics.linalg`.
"""

from typing import Any

import equinox as eqx
import jax
import jax.flatten_util as jfu
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from .._numerics.linalg import cho_solve, cholesky
from .results import RESULTS

POLISH_STEPS = 3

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
    """Default tolerances: 1e-12 in float64, 1e-5 in float32."""
    default = 1e-12 if jnp.finfo(dtype).bits == 64 else 1e-5
    return (default if rtol is None else rtol), (default if atol is None else atol)


def _gauss_newton_polish(fn, y, args, steps):
    """``steps`` undamped Gauss–Newton steps from ``y`` in one compiled loop body: the
    Jacobian by forward mode (one pass per parameter, vmapped), the normal equations by
    [`cholesky`][jaxaffine.linalg.cholesky]. Primal only: the caller attaches the derivatives."""
    flat, unravel = jfu.ravel_pytree(y)

    def res(p):
        return fn(unravel(p), args)

    def step(_, p):
        r, pull = jax.linearize(res, p)
        J = jax.vmap(pull, out_axes=1)(jnp.eye(p.shape[0], dtype=p.dtype))  # (m, n)
        A = J.T @ J
        L = cholesky(A)
        d = cho_solve(L, -(J.T @ r))
        return jnp.where(jnp.all(jnp.isfinite(d)), p + d, p)

    return unravel(jax.lax.fori_loop(0, steps, step, flat))


def least_squares(fn, y0, args, rtol, atol, max_steps):
    """LM, then up to ``POLISH_STEPS`` undamped Gauss–Newton steps; returns
    ``(y, num_steps, result)``.

    With non-zero residuals LM's gain-ratio test compares cost decreases that fall
    below the cost's rounding error once the parameters are within ~sqrt(eps) of the
    optimum; the damping then grows and LM stops there. Gauss–Newton steps do not test
    the cost, so they carry the parameters to rounding accuracy (needed for
    derivatives by finite differences and for agreement with the closed forms). The
    polished point is kept only if its cost is not higher (to rounding) than LM's.
    The derivatives are optimistix's implicit adjoint of the LM solution (the
    optimality conditions, with the LAPACK-free solver); the polish moves the value by
    ~sqrt(eps) relative and carries no derivative of its own."""
    # the adjoint's operator is the (symmetric) Hessian of the cost at the solution:
    # solved directly, without squaring its condition number in normal equations
    adjoint = optx.ImplicitAdjoint(linear_solver=ClosedCholesky())
    sol = optx.least_squares(
        fn, _lm_solver(rtol, atol), y0, args=args, max_steps=max_steps, throw=False, adjoint=adjoint
    )
    y_lm = sol.value
    y_fix, a_fix = jax.lax.stop_gradient((y_lm, args))
    y_pol = _gauss_newton_polish(fn, y_fix, a_fix, POLISH_STEPS)

    def cost(y):
        r = fn(y, a_fix)
        return jnp.sum(r * r)

    c0, c1 = cost(y_fix), cost(y_pol)
    ok = jnp.isfinite(c1) & (c1 <= c0 * (1 + 64 * jnp.finfo(c0.dtype).eps))
    y = jax.tree.map(lambda a, b: a + jax.lax.stop_gradient(jnp.where(ok, b - a, 0)), y_lm, y_pol)
    return y, sol.stats["num_steps"], map_result(sol.result)
