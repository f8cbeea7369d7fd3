"""Fuzzing the public solvers on adversarial inputs (hypothesis).

Every resection and correction solver, at one fixed shape per solver (so each compiles
once: the value, the result and the gradient of a random linear functional of every
output come from one program), on: coordinate scales 1e-8 … 1e8, exactly frontal views,
colinear, near-colinear and coincident model points, zero weights, NaN / inf in present
points and in padding, collapsed images, and planes far from the origin. The
properties: no output and no gradient is non-finite, and every degenerate input gets
its result code (non-degenerate ones succeed).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxaffine as ja

M = 8  # points per problem, the last two padding where a case uses padding
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

RESECTION_CASES = (
    "general",
    "frontal",
    "colinear",
    "near_colinear",
    "coincident",
    "few_weights",
    "nan_present",
    "inf_padding",
    "collapsed_image",
    "far_plane",
)
EXPECTED = {
    "colinear": "degenerate_points",
    "coincident": "degenerate_points",
    "few_weights": "degenerate_points",
    "nan_present": "nonfinite_input",
    "general": "successful",
    "frontal": "successful",
    "inf_padding": "successful",
    "far_plane": "successful",
}


def _functional(res, key):
    """A fixed random linear functional of every float output (slots of R, t, scale, cost)."""
    leaves = [res.R, res.t, res.scale, res.cost]
    keys = jax.random.split(key, len(leaves))
    return sum(jnp.sum(jax.random.normal(k, x.shape, x.dtype) * x) for k, x in zip(keys, leaves))


def _program(solve, n_diff):
    def f(*args):
        res = solve(*args)
        return _functional(res, jax.random.key(7)), res

    return jax.jit(jax.value_and_grad(f, argnums=tuple(range(n_diff)), has_aux=True))


RESECT = {
    "weak_perspective": (_program(lambda X, Y, w, d: ja.resect_weak_perspective(X, Y, w), 3)),
    "paraperspective": (_program(lambda X, Y, w, d: ja.resect_paraperspective(X, Y, d, w), 4)),
    "orthographic": (_program(lambda X, Y, w, d: ja.resect_orthographic(X, Y, w), 3)),
}


def _rotation(rng):
    q = rng.normal(size=4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array(
        [
            [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
        ]
    )


def resection_case(case, dims, log_x, log_y, seed, model):
    """(X, Y, w, d) in float64 numpy for one adversarial case."""
    rng = np.random.default_rng(seed)
    sx, sy = 10.0**log_x, 10.0**log_y
    P = rng.uniform(-1, 1, size=(M, 2))
    if case == "colinear":
        P = rng.normal(size=2) + rng.normal(size=(M, 1)) * rng.normal(size=2)
    elif case == "near_colinear":
        P = rng.normal(size=2) + rng.normal(size=(M, 1)) * rng.normal(size=2) + 1e-4 * rng.normal(size=(M, 2))
    elif case == "coincident":
        P = np.tile(rng.normal(size=2), (M, 1))
    R = np.eye(3) if case == "frontal" else _rotation(rng)
    if model == "orthographic":
        gamma, sx = 1.0, sy  # the scale is known (1): the model and image units agree
    else:
        gamma = sy / sx
    offset = (1e4 if case == "far_plane" else 1.0) * rng.normal(size=3)
    if dims == 3:
        Q = _rotation(rng)
        X = (np.c_[P, np.zeros(M)] @ Q.T + offset) * sx
        Xc = X @ Q  # in the plane's frame, to project (the plane is z = const there)
        Rc = R @ Q.T
    else:
        X = (P + offset[:2]) * sx
        Xc, Rc = np.c_[X, np.zeros(M)], R
    d = 0.3 * rng.normal(size=2) if model == "paraperspective" else np.zeros(2)
    A = gamma * (np.c_[np.eye(2), d] @ Rc)
    Y = Xc @ A.T + sy * rng.normal(size=2) + (0 if case == "frontal" else 0.01 * sy * rng.normal(size=(M, 2)))
    if case == "collapsed_image":
        Y = np.tile(Y[0], (M, 1))
    w = rng.uniform(0.5, 1.5, size=M)
    if case in ("inf_padding",):
        w[-2:] = 0
        X[-2, 0], Y[-1, 1] = np.inf, np.nan
    if case == "few_weights":
        w[2:] = 0
    if case == "nan_present":
        X[3, 1] = np.nan
    return X, Y, w, d


def _check_finite(tree, what):
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating):
            assert np.all(np.isfinite(x)), f"{what}: non-finite {jax.tree_util.keystr(path)}"


@pytest.mark.parametrize("model", sorted(RESECT))
@SETTINGS
@given(
    case=st.sampled_from(RESECTION_CASES),
    dims=st.sampled_from([2, 3]),
    log_x=st.floats(-8, 8),
    log_y=st.floats(-8, 8),
    seed=st.integers(0, 2**31 - 1),
)
def test_resection_fuzz(model, case, dims, log_x, log_y, seed):
    X, Y, w, d = resection_case(case, dims, log_x, log_y, seed, model)
    if dims == 2:  # one compiled program per solver: (m, 2) points go in as z = 0
        X = np.c_[X, np.zeros(M)]
    (_, res), grads = RESECT[model](jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w), jnp.asarray(d))
    _check_finite(res, f"{model} {case} output")
    _check_finite(grads, f"{model} {case} gradient")
    name = ja.result_name(res.result)
    if case in EXPECTED:
        assert name == EXPECTED[case], (model, case, name)
    assert name in ("successful", "degenerate_points", "nonfinite_input"), name


@SETTINGS
@given(
    case=st.sampled_from(["general", "colinear", "nan_present", "far_plane", "frontal"]),
    log_x=st.floats(-4, 4),
    log_y=st.floats(-4, 4),
    seed=st.integers(0, 2**31 - 1),
)
def test_resection_fuzz_float32(case, log_x, log_y, seed):
    X, Y, w, d = resection_case(case, 3, log_x, log_y, seed, "weak_perspective")
    args = [jnp.asarray(a, jnp.float32) for a in (X, Y, w, d)]
    (_, res), grads = RESECT["weak_perspective"](*args)
    assert res.R.dtype == jnp.float32 and all(g.dtype == jnp.float32 for g in grads)
    _check_finite(res, f"float32 {case} output")
    _check_finite(grads, f"float32 {case} gradient")
    name = ja.result_name(res.result)
    assert name == EXPECTED[case], (case, name)


def _correction_functional(res, key):
    leaves = [res.R, res.scale, res.cost]
    keys = jax.random.split(key, len(leaves))
    return sum(jnp.sum(jax.random.normal(k, x.shape, x.dtype) * x) for k, x in zip(keys, leaves))


def _cprogram(solve):
    def f(P, d):
        res = solve(P, d)
        return _correction_functional(res, jax.random.key(3)), res

    return jax.jit(jax.value_and_grad(f, argnums=(0, 1), has_aux=True))


CORRECT = {
    "orthographic": _cprogram(lambda P, d: ja.correct_orthographic(P)),
    "weak_perspective": _cprogram(lambda P, d: ja.correct_weak_perspective(P)),
    "paraperspective": _cprogram(lambda P, d: ja.correct_paraperspective(P, d)),
}
CORRECTION_CASES = ("general", "rotation", "rank1", "zero", "equal_rows", "nan")


@pytest.mark.parametrize("model", sorted(CORRECT))
@SETTINGS
@given(case=st.sampled_from(CORRECTION_CASES), log_s=st.floats(-8, 8), seed=st.integers(0, 2**31 - 1))
def test_correction_fuzz(model, case, log_s, seed):
    rng = np.random.default_rng(seed)
    s = 10.0**log_s
    P = rng.normal(size=(2, 3))
    if case == "rotation":
        P = _rotation(rng)[:2]
    elif case == "rank1":
        P = np.outer(rng.normal(size=2), rng.normal(size=3))
    elif case == "zero":
        P = np.zeros((2, 3))
    elif case == "equal_rows":
        P = np.tile(rng.normal(size=3), (2, 1))
    P = P * s
    if case == "nan":
        P[1, 2] = np.nan
    d = 0.5 * rng.normal(size=2)
    (_, res), grads = CORRECT[model](jnp.asarray(P), jnp.asarray(d))
    _check_finite(res, f"{model} {case} output")
    _check_finite(grads, f"{model} {case} gradient")
    name = ja.result_name(res.result)
    if case == "nan":
        assert name == "nonfinite_input", name
    elif case == "zero":
        assert name == "rank_deficient", name
    elif case in ("general", "rotation"):
        assert name == "successful", name


@pytest.mark.parametrize("model", sorted(RESECT))
@SETTINGS
@given(
    case=st.sampled_from(["colinear", "coincident"]),
    dims=st.sampled_from([2, 3]),
    log_x=st.floats(-8, 8),
    log_y=st.floats(-8, 8),
    seed=st.integers(0, 2**31 - 1),
)
def test_degenerate_model_points_get_their_code(model, case, dims, log_x, log_y, seed):
    """Colinear points: the first wave compared square roots of the scatter's eigenvalues
    (``σ₂ ≤ 100 eps σ₁``) and called about half of them successful."""
    X, Y, w, d = resection_case(case, dims, log_x, log_y, seed, model)
    if dims == 2:
        X = np.c_[X, np.zeros(M)]
    (_, res), grads = RESECT[model](jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w), jnp.asarray(d))
    assert ja.result_name(res.result) == "degenerate_points"
    _check_finite((res, grads), f"{model} {case}")
