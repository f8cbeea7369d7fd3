"""No LAPACK kernel on the public resection (also by patches), correction, refinement, affine
factorization and planar SfM paths: the forward pass, JVP and VJP under ``jit(vmap)``
hold no LAPACK custom call.

Batched LAPACK kernels are slow on tiny matrices, and jaxlib 0.10.x runs them on the
CPU's shared intra-op pool, where they can deadlock the backend under sharding or the
concurrent scheduler (docs/scaling.md). The check reads the lowered program (StableHLO):
LAPACK calls come from the lowering of JAX's linear-algebra primitives and XLA adds none,
so this is at least as strict as the optimized HLO, and needs no compile. It fails on
the first-wave implicit derivatives (``jnp.linalg.eigh``) and on the first-wave planar SfM
(``svd``, ``qr``, ``eigh``, ``cholesky``).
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
    text = jax.jit(fn).lower(*args).as_text()
    targets = set(re.findall(r"custom_call @([\w.]+)", text)) | set(re.findall(r'custom_call_target="([^"]+)"', text))
    return sorted(t for t in targets if re.search(r"lapack|potrf|gesdd|gesvd|syevd|geqrf|getrf", t.lower()))


def _programs(f, args):
    """Forward, JVP and VJP of ``f`` (outputs: a tuple of arrays) under vmap."""
    fwd = jax.vmap(f)
    jvp = jax.vmap(lambda *a: jax.jvp(f, a, a))
    outs = jax.eval_shape(fwd, *args)
    cts = jax.tree.map(lambda s: jnp.ones(s.shape, s.dtype), outs)
    vjp = jax.vmap(lambda a, c: jax.vjp(f, *a)[1](c))
    return {"forward": (fwd, args), "jvp": (jvp, args), "vjp": (vjp, (args, cts))}


def _resection_case(name):
    pb = synth.batch(
        synth.resection_problem, jax.random.key(0), B, m=M, model="paraperspective", sigma=0.5, general_plane=True
    )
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


def _psfm_case(name):
    keys = jax.random.split(jax.random.key(4), B)
    M3 = 3 if name == "psfm_orthographic_exact" else 4
    sc = jax.vmap(lambda k: synth.planar_sfm_scene(k, N=8, M=M3, sigma_n=0.5, missing=0.2))(keys)
    K = jnp.asarray([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    best = lambda r: (r.S[0], r.R[0], r.t[0], r.cost[0])  # noqa: E731
    f = {
        "affine_factorization": lambda Y, V: (lambda a: (a.MA, a.SA, a.t, a.residual))(ja.affine_factorization(Y)),
        "affine_factorization_missing": lambda Y, V: (lambda a: (a.MA, a.SA, a.t, a.residual))(
            ja.affine_factorization(Y, V)
        ),
        "psfm_orthographic": lambda Y, V: best(ja.psfm_orthographic(Y)),
        "psfm_orthographic_missing": lambda Y, V: best(ja.psfm_orthographic(Y, V)),
        "psfm_orthographic_exact": lambda Y, V: best(ja.psfm_orthographic(Y, method="exact")),
        "psfm_mova": lambda Y, V: best(ja.psfm_mova(Y)),
        "psfm_tk_factor": lambda Y, V: best(ja.psfm_tk_factor(Y)),
        "psfm_paraperspective": lambda Y, V: best(ja.psfm_paraperspective(100 * Y + 300, K, V)),
        "sfm_degeneracy": lambda Y, V: (
            ja.sfm_degeneracy(Y[0], jnp.tile(jnp.eye(3), (M3, 1, 1))).rank_B.astype(Y.dtype),
        ),
    }[name]
    # visibility travels as a float (jvp/vjp take float tangents for every argument)
    return (lambda Y, Vf: f(Y, Vf > 0.5)), (sc.Y, sc.visible.astype(sc.Y.dtype))


def _patches_case(_):
    sh = jax.vmap(lambda k: synth.deformed_sheet(k, grid=(3, 3), m=M, sigma=0.3))(
        jax.random.split(jax.random.key(5), B)
    )

    def f(X, Y):
        r = ja.resect_patches(X, Y, neighbors=synth._grid_neighbors(3, 3))
        return r.R, r.t, r.scale

    return f, (sh.X, sh.Y)


def _perspective_case(_):
    pb = synth.batch(synth.perspective_resection_problem, jax.random.key(6), B, m=M, sigma=0.5)

    def f(X, Y, K):
        r = ja.resect_perspective(X, Y, K)
        return r.R, r.t, r.cost

    return f, (pb.X, pb.Y, pb.camera.K)


CASES = {
    "resect_patches": _patches_case,
    "resect_perspective": _perspective_case,
    **{n: _resection_case for n in ("resect_weak_perspective", "resect_paraperspective", "resect_orthographic")},
    **{n: _correction_case for n in ("correct_orthographic", "correct_weak_perspective", "correct_paraperspective")},
    "refine_resection": _refine_case,
    **{
        n: _psfm_case
        for n in (
            "affine_factorization",
            "affine_factorization_missing",
            "psfm_orthographic",
            "psfm_orthographic_missing",
            "psfm_orthographic_exact",
            "psfm_mova",
            "psfm_tk_factor",
            "psfm_paraperspective",
            "sfm_degeneracy",
        )
    },
}


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_programs_hold_no_lapack_call(name):
    f, args = CASES[name](name)
    found = {kind: _lapack_calls(prog, *a) for kind, (prog, a) in _programs(f, args).items()}
    assert not any(found.values()), found


def test_the_check_detects_lapack():
    # the same check on a LAPACK-based function must fire (the test can fail)
    x = jnp.asarray(np.eye(3)[None].repeat(2, 0))
    for f in (jnp.linalg.eigh, jnp.linalg.svd, jnp.linalg.cholesky, jnp.linalg.qr):
        assert _lapack_calls(jax.vmap(f), x), f
