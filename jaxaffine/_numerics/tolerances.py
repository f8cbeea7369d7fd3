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
    """``64 eps``: a candidate cost at most ``(1 + cost_rounding) × cost`` is *not higher*.

    A cost is a sum of squared residuals; near a minimum the decrease of a step falls below
    the rounding of that sum (a few ``eps`` per term, accumulated over the terms and the
    residuals' own rounding), while the parameters still move by ~``sqrt(eps)``. The
    undamped polish steps, which carry the parameters to rounding accuracy, are accepted
    up to this slack."""
    return 64 * eps(dtype)


def flat_decrease(dtype) -> float:
    """``eps^(5/8)`` (1.6e-10 in float64, 4.7e-5 in float32): Levenberg–Marquardt stops when
    the accepted, or the predicted, decrease of the cost is below this fraction of it.

    At that point the parameters are ~``eps^(5/16)`` (relative) from the minimum; two
    Newton polish steps, quadratically convergent, take them from there to rounding
    (``eps^(5/8)`` after one, below ``eps`` after two). A tighter test only spends damped
    steps that the polish does better."""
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
