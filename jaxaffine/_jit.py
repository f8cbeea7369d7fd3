"""Compiled public entry points.

Every public solver is wrapped in :func:`public`: ``equinox.filter_jit`` (as optimistix
does), so that an *eager* call — in a notebook, a script — compiles once per shape and
dtype and then dispatches the compiled program in well under a millisecond, instead of
re-tracing hundreds of small operations on every call. Inside a user's ``jax.jit`` /
``jax.vmap`` the wrapper is an inner ``jit`` that XLA inlines: it changes nothing there.

Arrays are traced; every other argument (strings, ``None``, ints such as
``max_steps``) is static. Arguments named in ``arrays`` are converted from Python
numbers to (weakly typed) arrays first, so that a new value — ``scale=0.8`` after
``scale=1.0`` — does not compile again. Shape and dtype checks run at trace time and
raise with the argument's name.

This module imports nothing of the package.
"""

from __future__ import annotations

import functools
import inspect

import equinox as eqx
import jax.numpy as jnp


def public(fn=None, *, arrays: tuple[str, ...] = ()):
    """Decorator: ``eqx.filter_jit(fn)``, with the Python-number arguments named in
    ``arrays`` turned into arrays before the call."""
    if fn is None:
        return functools.partial(public, arrays=arrays)
    jitted = eqx.filter_jit(fn)
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if arrays:
            bound = sig.bind(*args, **kwargs)
            for name in arrays:
                v = bound.arguments.get(name)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    bound.arguments[name] = jnp.asarray(v)
            args, kwargs = bound.args, bound.kwargs
        return jitted(*args, **kwargs)

    return wrapper
