"""The compiled programs of the test suite.

On this package's solvers a test pays for programs, not for assertions: every distinct
(function, shape, dtype, transformation) is one XLA compilation (1–40 s here), and every
eager ``jnp`` operation on a new shape is one more. So the tests compute in NumPy and
take every JAX computation from this package:

- one module per solver family (``_programs.resection``, ``_programs.psfm``, …), each
  holding the family's programs at one canonical padded shape (zero weights and
  ``visible`` masks pad smaller problems), built on first use and shared by every test of
  the family — the family's tests run in one worker (``xdist_group``, tests/conftest.py);
- [`Batched`][]: ``jax.jit(jax.vmap(fn))`` for a fixed chunk of problems; any number of
  problems runs as padded chunks of that one program, and the results come back as NumPy;
- [`Single`][]: ``jax.jit(fn)`` of one problem, results as NumPy;
- [`GradCheck`][]: ``jax.test_util.check_grads(f, args, order=1)`` for many problems
  from one compiled program (the value, the JVP along check_grads' tangent, the two
  finite-difference evaluations and the VJP of its cotangent), checked by JAX's own
  ``check_jvp`` / ``check_vjp``;
- [`names`][]: result codes as names, read from NumPy (``ja.result_names`` compares
  on the device).

Float parameters of the generators and the solvers are traced arguments, so one program
serves every value.
"""

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import monitoring
from jax.test_util import check_jvp, check_vjp

import jaxaffine as ja
from jaxaffine._core.results import NAMES


def numpy_tree(tree):
    """Every array leaf of ``tree`` as a NumPy array (one transfer, no device op)."""
    return jax.tree.map(np.asarray, jax.device_get(tree))


def stacked(trees):
    """Trees of the same structure, their leaves stacked on a new leading axis (NumPy)."""
    return jax.tree.map(lambda *xs: np.stack(xs), *trees)


def _leading(leaves):
    sizes = {np.shape(a)[0] for a in leaves}
    if len(sizes) != 1:
        raise ValueError(f"every batched argument needs the same leading size, got {sorted(sizes)}")
    return sizes.pop()


class Batched:
    """``jax.jit(jax.vmap(fn))`` compiled for chunks of ``chunk`` problems.

    ``program(*args)``: every leaf of ``args`` carries the problems on its leading axis
    (any number ``n``); the problems are padded to a multiple of ``chunk`` (repeating
    the first one), run chunk by chunk through the one program, and returned as NumPy
    with leading axis ``n``. The arguments' other dimensions and dtypes are the
    program's: give the family's canonical shapes (its module pads for you).
    """

    def __init__(self, fn, chunk: int):
        self.fn = fn
        self.chunk = chunk
        self.jitted = jax.jit(jax.vmap(fn))

    def __call__(self, *args):
        leaves, treedef = jax.tree.flatten(args)
        leaves = [np.asarray(a) for a in leaves]
        n = _leading(leaves)
        c = self.chunk
        k = max(1, -(-n // c))
        if k * c != n:
            leaves = [np.concatenate([a, np.repeat(a[:1], k * c - n, axis=0)]) for a in leaves]
        outs = [numpy_tree(self.jitted(*treedef.unflatten([a[i * c : (i + 1) * c] for a in leaves]))) for i in range(k)]
        if k == 1:
            return jax.tree.map(lambda x: x[:n], outs[0])
        return jax.tree.map(lambda *xs: np.concatenate(xs)[:n], *outs)

    def one(self, *args):
        """One problem (no leading axis) through the batched program."""
        return jax.tree.map(lambda x: x[0], self(*jax.tree.map(lambda a: np.asarray(a)[None], args)))


class Looped:
    """Each problem through ``fn`` called eagerly, as a user's call on one problem runs:
    ``fn`` calls the library's public entry points only (no ``jnp`` work of its own),
    which compile one program per shape and dtype with the library's eager settings
    (``jaxaffine._core.jit``) and then dispatch it per problem. ``program(*args)``:
    every leaf of ``args`` carries the problems on its leading axis; the results are
    stacked as NumPy with that leading axis. The interface of [`Batched`][]."""

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        leaves, treedef = jax.tree.flatten(args)
        leaves = [np.asarray(a) for a in leaves]
        n = _leading(leaves)
        return stacked([numpy_tree(self.fn(*treedef.unflatten([a[i] for a in leaves]))) for i in range(n)])

    def one(self, *args):
        """One problem (no leading axis)."""
        return numpy_tree(self.fn(*jax.tree.map(np.asarray, args)))


def generated(generator, seed, n, **options):
    """``n`` problems of a ``jaxaffine.synth`` generator with keys ``fold_in(key(seed), i)``,
    stacked as NumPy: eager calls (one program per shape; the float options are traced,
    so that another value reuses it)."""
    base = jax.random.key(seed)
    return stacked([numpy_tree(generator(jax.random.fold_in(base, i), **options)) for i in range(n)])


class Single:
    """``jax.jit(fn)`` of one problem, results as NumPy."""

    def __init__(self, fn):
        self.jitted = jax.jit(fn)

    def __call__(self, *args, **kwargs):
        return numpy_tree(self.jitted(*jax.tree.map(np.asarray, args), **jax.tree.map(np.asarray, kwargs)))


# ----------------------------------------------------------------------------------
# gradients: jax.test_util.check_grads from one program


def _rand_like(rng, x):
    return np.asarray(rng.randn(*np.shape(x)), dtype=np.asarray(x).dtype)


def _shifted(args, tangent, eps, op):
    """``add`` / ``sub`` of ``jax.test_util.numerical_jvp``: ``args ± eps·tangent`` in the
    arguments' dtypes, exactly as check_grads forms them."""
    out = []
    for a, t in zip(args, tangent):
        dtype = a.dtype
        delta = np.multiply(t, np.array(eps, dtype=dtype), dtype=dtype)
        out.append(np.array(op(a, delta), dtype=dtype))
    return tuple(out)


def _same(xs, ys):
    return len(xs) == len(ys) and all(
        np.shape(x) == np.shape(y) and np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(xs, ys)
    )


class _Unbatched(Looped):
    """``jax.jit(fn)`` of one problem, run problem by problem over the leading axis of
    its arguments (a gradient program compiles faster without a batch axis), results
    stacked as NumPy."""

    def __init__(self, fn):
        self.jitted = jax.jit(fn)
        super().__init__(self.jitted)


class GradCheck:
    """``jax.test_util.check_grads(f, args, order=1, modes=...)`` for batches of problems
    of several functions, from one compiled program.

    ``fns`` maps a name to ``f(*args) -> tuple of arrays``; ``examples`` gives one
    argument tuple per name (its shapes and dtypes are the program's). The program
    evaluates, for every name and problem by problem, from one linearisation
    (``jax.linearize`` and its ``jax.linear_transpose``): the JVP along ``tangent``, the
    VJP of ``cotangent`` and ``f(args ± eps·tangent)``, with
    check_grads' own tangent and cotangent (``numpy.random.RandomState(0)``, per
    problem) and step ``eps``. [`Evaluation.check`][] then runs JAX's ``check_jvp`` /
    ``check_vjp`` on them — the same comparisons, in the same order, as check_grads on
    each problem. ``nondiff`` (name -> k): the last ``k`` arguments of that function are
    data, not perturbed (check_grads of ``partial(f, data)``; the ``"vjp"`` outputs still
    hold the cotangent of every argument). ``aux`` (name -> g):
    ``g(*args)`` is evaluated too (outputs ``"aux"``), e.g. the result code. ``eager``:
    names whose ``f`` calls the library's public entry points only; their values ``f(args)``
    and ``f(args ± eps·tangent)`` come from eager calls (the library's one-problem
    programs, compiled with its eager settings), so that the gradient program holds the
    linearisation alone.
    """

    def __init__(self, fns, examples, nondiff=None, aux=None, eager=()):
        self.fns = dict(fns)
        self.eager = frozenset(eager)
        self.aux = dict(aux or {})
        self.examples = {k: tuple(np.asarray(a) for a in v) for k, v in examples.items()}
        self.nondiff = {k: (nondiff or {}).get(k, 0) for k in self.fns}
        self.shapes = {k: jax.eval_shape(f, *self.examples[k]) for k, f in self.fns.items()}

        def one(inputs):
            out = {}
            for k, (args, pos, neg, tangent, cotangent, data) in inputs.items():
                fk = self.fns[k]
                floats = [jnp.issubdtype(x.dtype, jnp.floating) for x in data]
                n = len(args)

                def g(*a, fk=fk, data=data, floats=floats, n=n):
                    it = iter(a[n:])
                    return fk(*a[:n], *[next(it) if fl else x for x, fl in zip(data, floats)])

                # one linearisation for both modes: the tangent with respect to the
                # perturbed arguments (zero on the data), its transpose with respect to
                # every floating argument (integer data: indices)
                primals = (*args, *[x for x, fl in zip(data, floats) if fl])
                primal, lin = jax.linearize(g, *primals)
                t_out = lin(*tangent, *[jnp.zeros_like(x) for x in primals[n:]])
                vjp = jax.linear_transpose(lin, *primals)(tuple(cotangent))
                out[k] = {"jvp": (primal, t_out), "f": primal, "vjp": vjp}
                if k not in self.eager:
                    # f at args ± eps·tangent: one forward body over a leading axis of two
                    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), tuple(pos), tuple(neg))
                    shifted = jax.vmap(lambda *a, fk=fk, data=data: fk(*a, *data))(*both)
                    out[k]["pos"] = jax.tree.map(lambda x: x[0], shifted)
                    out[k]["neg"] = jax.tree.map(lambda x: x[1], shifted)
                if k in self.aux:
                    out[k]["aux"] = self.aux[k](*args, *data)
            return out

        self.program = _Unbatched(one)

    def lowered(self):
        """The lowered gradient program at the examples' shapes (``.compile()`` reuses the
        executable an evaluation compiled)."""
        ev_rows = self._rows({}, 1e-4, None, None)
        return self.program.jitted.lower({k: r[0] for k, r in ev_rows.items()})

    def _rows(self, problems, eps, cotangents, tangents):
        rows = {}
        for k in self.fns:
            step = eps[k] if isinstance(eps, dict) else eps
            given = problems.get(k) or [self.examples[k]]
            rows[k] = []
            for j, p in enumerate(given):
                p = tuple(np.asarray(a) for a in p)
                cut = len(p) - self.nondiff[k]
                p, data = p[:cut], p[cut:]
                rng = np.random.RandomState(0)
                tangent = tuple(_rand_like(rng, a) for a in p)
                cot = tuple(_rand_like(rng, np.zeros(s.shape, s.dtype)) for s in self.shapes[k])
                if tangents and k in tangents and tangents[k][j] is not None:
                    tangent = tuple(np.asarray(t, a.dtype) for t, a in zip(tangents[k][j], p))
                if cotangents and k in cotangents:
                    cot = tuple(np.asarray(c, s.dtype) for c, s in zip(cotangents[k][j], self.shapes[k]))
                pos, neg = _shifted(p, tangent, step, np.add), _shifted(p, tangent, step, np.subtract)
                rows[k].append((p, pos, neg, tangent, cot, data))
        return rows

    def evaluate(self, problems, *, eps=1e-4, cotangents=None, tangents=None):
        """Run the program on ``problems`` (name -> list of argument tuples; a name left
        out gets its example). ``eps``: a step, or name -> step. ``cotangents`` /
        ``tangents``: name -> list of cotangent / tangent tuples, instead of
        check_grads' random ones (to read a gradient, or a Jacobian's columns; ``None``
        keeps check_grads' own)."""
        rows = self._rows(problems, eps, cotangents, tangents)
        n = max(len(r) for r in rows.values())
        inputs = {k: stacked(r + [r[0]] * (n - len(r))) for k, r in rows.items()}
        out = self.program(inputs)
        for k in self.eager:
            vals = {"f": [], "pos": [], "neg": []}
            for p, pos, neg, _, _, data in rows[k]:
                for key, a in (("f", p), ("pos", pos), ("neg", neg)):
                    vals[key].append(numpy_tree(self.fns[k](*a, *data)))
            for key, v in vals.items():
                out[k][key] = stacked(v)
        counts = {k: len(problems.get(k) or []) for k in self.fns}
        return Evaluation(rows, out, counts, eps)


class Evaluation:
    """The outputs of a [`GradCheck`][] program and the checks on them."""

    def __init__(self, rows, out, counts, eps):
        self.rows, self.out, self.counts, self.eps = rows, out, counts, eps

    def outputs(self, name):
        """name's per-problem outputs: ``{"f", "jvp": (primal, tangent), "pos", "neg",
        "vjp"}``, leading axis = its problems."""
        n = self.counts[name]
        return jax.tree.map(lambda x: x[:n], self.out[name])

    def check(self, name, *, atol=None, rtol=None, modes=("fwd", "rev"), only=None):
        """check_grads (order 1) on every problem of ``name`` (or those indexed by
        ``only``); raises on the first mismatch, naming the problem."""
        eps = self.eps[name] if isinstance(self.eps, dict) else self.eps
        out = self.out[name]
        for i in range(self.counts[name]) if only is None else only:
            args, pos, neg, tangent, cotangent, _ = self.rows[name][i]
            take = functools.partial(jax.tree.map, lambda x, i=i: x[i])
            values = ((args, take(out["f"])), (pos, take(out["pos"])), (neg, take(out["neg"])))
            jvp_out, ct_out = take(out["jvp"]), take(out["vjp"])[: len(args)]

            def f(*a, values=values):
                for x, y in values:
                    if _same(a, x):
                        return tuple(y)
                raise AssertionError("check_grads evaluated f at an unexpected point")

            def f_jvp(a, t, args=args, tangent=tangent, jvp_out=jvp_out):
                assert _same(a, args) and _same(t, tangent), "check_jvp drew another tangent"
                return tuple(jvp_out[0]), tuple(jvp_out[1])

            def f_vjp(*a, args=args, cotangent=cotangent, ct_out=ct_out, jvp_out=jvp_out):
                assert _same(a, args)

                def vjpfun(ct):
                    assert _same(ct, cotangent), "check_vjp drew another cotangent"
                    return tuple(ct_out)

                return tuple(jvp_out[0]), vjpfun

            try:
                if "fwd" in modes:
                    check_jvp(f, f_jvp, args, atol=atol, rtol=rtol, eps=eps, err_msg="JVP")
                if "rev" in modes:
                    check_vjp(f, f_vjp, args, atol=atol, rtol=rtol, eps=eps, err_msg="VJP")
            except AssertionError as e:
                raise AssertionError(f"{name}, problem {i}: {e}") from e


# ----------------------------------------------------------------------------------
# result codes

_BY_VALUE = {int(np.asarray(getattr(ja.RESULTS, n)._value)): n for n in NAMES}


def names(result):
    """The result codes of a (batched) result, or an array of their integer values, as a
    list of names (C order), read in NumPy."""
    return [_BY_VALUE[int(v)] for v in np.ravel(np.asarray(getattr(result, "_value", result)))]


def name(result):
    (n,) = names(result)
    return n


def code(name_):
    """The integer value of a result code, for comparisons in NumPy."""
    return int(np.asarray(getattr(ja.RESULTS, name_)._value))


# ----------------------------------------------------------------------------------
# padding


def pad_rows(*arrays, m, axis=0):
    """Zero-pad each array along ``axis`` to length ``m`` and return them with a weight
    vector (1 on the given rows, 0 on the padding)."""
    n = np.shape(arrays[0])[axis]
    if n > m:
        raise ValueError(f"{n} rows do not fit the canonical {m}")
    out = []
    for a in arrays:
        a = np.asarray(a)
        width = [(0, 0)] * a.ndim
        width[axis] = (0, m - n)
        out.append(np.pad(a, width))
    shape = list(np.shape(arrays[0])[: axis + 1])
    w = np.zeros(
        shape[:axis] + [m], arrays[0].dtype if np.issubdtype(np.asarray(arrays[0]).dtype, np.floating) else float
    )
    w[(..., slice(0, n))] = 1
    return (*out, w)


# ----------------------------------------------------------------------------------
# program size


def count_hlo(text: str) -> int:
    """Instructions of an optimized HLO module (every ``name = op(...)`` line, fused
    computations included)."""
    n = 0
    for line in text.splitlines():
        t = line.strip()
        if " = " in t and not t.startswith(("HloModule", "//")) and "{" not in t.split(" = ")[0]:
            n += 1
    return n


# ----------------------------------------------------------------------------------
# counting compilations

_COMPILES = [0]
monitoring.register_event_duration_secs_listener(
    lambda event, duration, **_: _COMPILES.__setitem__(
        0, _COMPILES[0] + (event == "/jax/core/compile/backend_compile_duration")
    )
)


@contextlib.contextmanager
def count_compiles():
    """``with count_compiles() as n: ...``; ``n[0]`` is then the number of programs the
    block compiled (or read from the persistent cache)."""
    n = [0]
    start = _COMPILES[0]
    try:
        yield n
    finally:
        n[0] = _COMPILES[0] - start
