"""No LAPACK kernel on the public resection, correction and refinement paths: the
compiled forward pass, JVP and VJP under ``jit(vmap)`` hold no LAPACK custom call.

Batched LAPACK kernels are slow on tiny matrices, and jaxlib 0.10.x runs them on the
CPU's shared intra-op pool, where they can deadlock the backend under sharding or the
concurrent scheduler (docs/scaling.md). The check reads the optimised HLO that XLA
actually runs; it fails on the first-wave implicit derivatives (``jnp.linalg.eigh``).
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja
from jaxaffine import synth

B, M = 4, 6


def _lapack_calls(fn, *args):
    text = jax.jit(fn).lower(*args).compile().as_text()
    targets = set(re.findall(r'custom_call_target="([^"]+)"', text))
    return sorted(t for t in targets if "lapack" in t.lower() or "potrf" in t or "gesdd" in t or "syevd" in t)


def _programs(f, args):
    """Forward, JVP and VJP of ``f`` (outputs: a tuple of arrays) under vmap."""
    fwd = jax.vmap(f)
    jvp = jax.vmap(lambda *a: jax.jvp(f, a, a))
    outs = jax.eval_shape(fwd, *args)
    cts = jax.tree.map(lambda s: jnp.ones(s.shape, s.dtype), outs)
    vjp = jax.vmap(lambda a, c: jax.vjp(f, *a)[1](c))
    return {"forward": (fwd, args), "jvp": (jvp, args), "vjp": (vjp, (args, cts))}


def _resection_case(name):
    pb = synth.batch(synth.resection_problem, jax.random.key(0), B, m=M, model="paraperspective", sigma=0.5,
                     general_plane=True)
    w = jnp.ones((B, M))
    f = {
        "resect_weak_perspective": lambda X, Y, w, d: ja.resect_weak_perspective(X, Y, w),
        "resect_paraperspective": lambda X, Y, w, d: ja.resect_paraperspective(X, Y, d, w),
        "resect_orthographic": lambda X, Y, w, d: ja.resect_orthographic(X, Y, w, scale=1.3 + 0 * d[0]),
    }[name]
    out = lambda X, Y, w, d: (lambda r: (r.R, r.t, r.scale, r.cost))(f(X, Y, w, d))  # noqa: E731
    return out, (pb.X, pb.Y, w, pb.camera.d)


def _correction_case(name):
    P = jax.random.normal(jax.random.key(1), (B, 2, 3))
    d = 0.3 * jax.random.normal(jax.random.key(2), (B, 2))
    f = {
        "correct_orthographic": lambda P, d: ja.correct_orthographic(P),
        "correct_weak_perspective": lambda P, d: ja.correct_weak_perspective(P),
        "correct_paraperspective": lambda P, d: ja.correct_paraperspective(P, d),
    }[name]
    return (lambda P, d: (lambda r: (r.R, r.scale, r.cost))(f(P, d))), (P, d)


def _refine_case(_):
    pb = synth.batch(synth.resection_problem, jax.random.key(3), B, m=M, model="weak_perspective", sigma=0.5)
    res = jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y))(pb.X, pb.Y)
    cam = jax.vmap(lambda r: r.camera(0))(res)

    def f(R, t, s, X, Y):
        r = ja.refine_resection(ja.WeakPerspectiveCamera(R, t, s), X, Y, max_steps=5)
        return r.camera.R, r.camera.t, r.camera.scale, r.cost

    return f, (cam.R, cam.t, cam.scale, pb.X, pb.Y)


CASES = {
    **{n: _resection_case for n in ("resect_weak_perspective", "resect_paraperspective", "resect_orthographic")},
    **{n: _correction_case for n in ("correct_orthographic", "correct_weak_perspective", "correct_paraperspective")},
    "refine_resection": _refine_case,
}


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_programs_hold_no_lapack_call(name):
    f, args = CASES[name](name)
    found = {kind: _lapack_calls(prog, *a) for kind, (prog, a) in _programs(f, args).items()}
    assert not any(found.values()), found


def test_the_check_detects_lapack():
    # the same check on a LAPACK-based function must fire (the test can fail)
    x = jnp.asarray(np.eye(3)[None].repeat(2, 0))
    assert _lapack_calls(jax.vmap(jnp.linalg.eigh), x)
