"""Sums over the points in one pass: a linear JAX primitive with its own transpose.

Every resection reduces its points to a handful of weighted moments (``Σ_j w_j x_j``,
``Σ_j w_j x_j x_jᵀ``, …): ten to twenty sums over the short point axis. XLA:CPU runs
them fastest as one *variadic* reduction, into which it fuses the columns'
elementwise expressions — one pass over the points instead of one per sum (separate
``jnp.sum`` calls, or a sum over a stacked array, ran 4–20× slower for batches of 10⁵
problems, see ``benchmarks/gradients.py``). But JAX's generic ``lax.reduce`` has no
transpose rule, so a custom JVP built on it cannot be differentiated in reverse mode.

`multi_sum_p` is the sum over the last axis of several arrays of one shape, as
a primitive that JAX knows to be *linear*: its JVP is itself applied to the tangents (so
forward mode keeps the single pass) and its transpose broadcasts each cotangent back
over the points (so reverse mode writes each point's cotangent in one elementwise
pass). Batching moves the batch axes to the front. It lowers to one variadic
``stablehlo.reduce``. Public JAX extension API only (``jax.extend``,
``jax.interpreters``); it changes no global behavior.

This module imports nothing of the package.
"""

import jax
import jax.numpy as jnp
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

multi_sum_p = Primitive("jaxaffine_multi_sum")
multi_sum_p.multiple_results = True


def _variadic_sum(*xs):
    zeros = tuple(jnp.zeros((), x.dtype) for x in xs)
    axis = xs[0].ndim - 1
    return list(jax.lax.reduce(tuple(xs), zeros, lambda a, b: tuple(p + q for p, q in zip(a, b)), (axis,)))


def _abstract_eval(*avals):
    shape = avals[0].shape
    for a in avals:
        if a.shape != shape:
            raise ValueError(f"multi_sum: every operand needs the shape {shape}, got {a.shape}")
    return [jax.core.ShapedArray(a.shape[:-1], a.dtype) for a in avals]


def _transpose(cts, *args):
    out = []
    for ct, x in zip(cts, args):
        if not ad.is_undefined_primal(x):
            out.append(None)
            continue
        ct = ad.instantiate_zeros(ct)
        out.append(jnp.broadcast_to(ct[..., None], x.aval.shape))
    return out


def _batch(args, dims):
    size = next(a.shape[d] for a, d in zip(args, dims) if d is not None)
    moved = []
    for a, d in zip(args, dims):
        if d is None:
            a = jnp.broadcast_to(a, (size,) + a.shape)
        else:
            a = jnp.moveaxis(a, d, 0)
        moved.append(a)
    return multi_sum_p.bind(*moved), [0] * len(moved)


multi_sum_p.def_impl(_variadic_sum)
multi_sum_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(multi_sum_p, mlir.lower_fun(_variadic_sum, multiple_results=True))
ad.deflinear2(multi_sum_p, _transpose)
batching.primitive_batchers[multi_sum_p] = _batch


def multi_sum(cols):
    """``[Σ_j c[..., j] for c in cols]``: sums over the last axis of arrays of one shape,
    in one pass (differentiable in forward and reverse mode, batchable)."""
    cols = [jnp.asarray(c) for c in cols]
    shape = jnp.broadcast_shapes(*[c.shape for c in cols])
    dtype = jnp.result_type(*cols)
    return multi_sum_p.bind(*[jnp.broadcast_to(c, shape).astype(dtype) for c in cols])
