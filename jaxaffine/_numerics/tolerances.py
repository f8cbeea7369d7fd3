"""Named tolerances, each derived from the dtype and documented once.

Every threshold a solver compares against is a function of the working dtype's machine
epsilon ``eps`` (``jnp.finfo(dtype).eps``: 2.2e-16 in float64, 1.2e-7 in float32) or its
smallest normal number, written here under a name that says what it guards and why it
has that power of ``eps``. Solver bodies use the names; no solver module writes an
``eps`` multiple or power of its own (``tests/test_tolerances.py`` reads the sources).

All functions take a dtype (or anything ``jnp.finfo`` accepts) and return a Python
float, so they fold into the program as constants of that dtype.

This module imports nothing of the package.
"""

import jax.numpy as jnp


def eps(dtype) -> float:
    """Machine epsilon of ``dtype``."""
    return float(jnp.finfo(dtype).eps)


def tiny(dtype) -> float:
    """Smallest positive normal number of ``dtype``."""
    return float(jnp.finfo(dtype).tiny)


# ----------------------------------------------------------------------------------
# the Levenberg–Marquardt driver


def cost_rounding(dtype) -> float:
    """``64 eps``: the perspective pose's damped steps keep a candidate whose cost is at
    most ``(1 + cost_rounding) ×`` the current one. Near the minimum the decrease of a step
    falls below the rounding of the cost while the parameters still move by
    ~``sqrt(eps)``; taking such steps lets the Newton steps of its loop converge the
    parameters (the derivatives need them converged)."""
    return 64 * eps(dtype)


def flat_decrease(dtype) -> float:
    """``eps^(5/8)`` (1.6e-10 in float64, 4.7e-5 in float32): Levenberg–Marquardt stops when
    the accepted, or the predicted, decrease of the cost is below this fraction of it.

    At that point the parameters are ~``eps^(5/16)`` (relative) from the minimum; two
    Newton polish steps, quadratically convergent, take them from there to rounding
    (``eps^(5/8)`` after one, below ``eps`` after two). A tighter test only spends damped
    steps that the polish does better.

    The same band is the polish's acceptance: a polish step is kept where the cost is not
    higher than ``(1 + flat_decrease) ×`` the current one. Below the band the cost no
    longer tells points apart (the rounding of a sum of squared differences grows with
    the size of the terms differenced, a few hundred to thousands of ``eps`` of the cost
    for pixel residuals of normalized coordinates), while the Newton steps still move
    the parameters to the stationary point that the derivatives need."""
    return eps(dtype) ** 0.625


def damping_floor(dtype) -> float:
    """``eps``: the damping ``μ (diag H + floor)`` adds ``floor = damping_floor × tr(H) / n``
    to every diagonal entry, so that parameters without data (padding views and points,
    whose Hessian blocks are 0) keep an invertible system without moving the others (one
    ``eps`` of the mean curvature is below the rounding of any used diagonal entry)."""
    return eps(dtype)


STUCK_DAMPING = 1e20
"""The damping above which no damped direction decreases the cost: the point is a minimum
to rounding and the loop stops (``μ`` grows by at least 2 per rejected step, so this is
reached after ~70 rejections from ``μ = 1e-3``; a dtype-free count, not a tolerance)."""


def solver_tolerance(dtype) -> float:
    """The default relative and absolute step tolerances of the optimistix
    Levenberg–Marquardt runs (``rtol``, ``atol``): ``1e-12`` in float64, ``1e-5`` in float32
    — a step below it no longer changes the cost to the dtype's rounding on the
    problems' scales (a few hundred ``eps`` in float32, a few thousand in float64: the
    polish that follows takes the rest)."""
    return 1e-12 if jnp.finfo(dtype).bits == 64 else 1e-5


def implicit_ridge(dtype) -> float:
    """``24 eps``: the relative ridge ``implicit_ridge × tr(H) / n`` added to a closed-form
    Hessian before the implicit-function solve (``n`` parameters), so that a minimum
    where ``H`` is singular to rounding (the two planar poses merging) keeps finite
    tangents; ``4 n eps`` for the 6 pose parameters, the ridge of the fixed-loop Cholesky."""
    return 24 * eps(dtype)
