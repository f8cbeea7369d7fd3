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
pass). Under ``vmap`` the batched operands (batch axes moved to the front) and the
unbatched ones are reduced by separate binds: an unbatched operand is summed once and
its sum stays unbatched, never broadcast over the batch. It lowers to one variadic
``stablehlo.reduce``; it changes no global behavior.

The primitive is built on ``jax.extend.core.Primitive``, but its rules are registered
through ``jax.interpreters`` (``ad.deflinear2``, ``batching.primitive_batchers``,
``mlir.register_lowering`` of ``mlir.lower_fun``), which is outside JAX's stable public
API and may move in a JAX upgrade. It is kept because the public alternative is slower
in forward mode: a ``jax.custom_jvp`` whose primal is the same variadic ``lax.reduce``
and whose tangent is ``jnp.sum`` of each tangent (linear, so reverse mode transposes it)
gives the same values and derivatives to rounding, but its tangent is one reduction,
and one pass over the points, per column (XLA:CPU fuses neither sibling reductions nor
a stacked sum's concatenation into one pass; a variadic ``lax.reduce`` of the tangents
would have no transpose). Measured in alternating processes (minimum of 15 runs each,
float64, m = 10, batch 10⁴, 2-core CPU): ``jax.jvp`` under ``jit(vmap(...))`` of the
weak-perspective resection took 6.1–7.1 ms with this primitive and 7.4–12.0 ms with the
``custom_jvp``; the paraperspective one and the forward solves were equal within the
machine's noise.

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
    """The batched operands in one bind (batch axes to the front, sums batched on axis
    0), the unbatched ones in another (sums unbatched): nothing is broadcast."""
    outs, out_dims = [None] * len(args), [None] * len(args)
    batched = [i for i, d in enumerate(dims) if d is not None]
    unbatched = [i for i, d in enumerate(dims) if d is None]
    sums = multi_sum_p.bind(*[jnp.moveaxis(args[i], dims[i], 0) for i in batched])
    for i, s in zip(batched, sums):
        outs[i], out_dims[i] = s, 0
    if unbatched:
        for i, s in zip(unbatched, multi_sum_p.bind(*[args[i] for i in unbatched])):
            outs[i] = s
    return outs, out_dims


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
