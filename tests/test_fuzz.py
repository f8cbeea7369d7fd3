"""Fuzzing the public solvers on adversarial inputs (hypothesis).

Every resection and correction solver, through its family's gradient program
(tests/_programs: one compiled program gives the value, the result code and the gradient
of a random linear functional of every output, the cotangent check_grads draws), on:
coordinate scales 1e-8 … 1e8, exactly frontal views, colinear, near-colinear and
coincident model points, zero weights, NaN / inf in present points and in padding,
collapsed images, and planes far from the origin. The properties: no output and no
gradient (with respect to every argument, weights included) is non-finite, and every
degenerate input gets its result code (non-degenerate ones succeed).
"""

import jax
import numpy as np
import pytest
from _programs import correction as C
from _programs import names
from _programs import resection as RS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

M = 8  # points per problem, the last two padding where a case uses padding
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
RESECTION = pytest.mark.xdist_group("affine_resection")
CORRECTION = pytest.mark.xdist_group("correction")
MODELS = ("orthographic", "paraperspective", "weak_perspective")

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


def _resect(model, X, Y, w, d, program=None):
    """Outputs, gradients and the result name of one problem (points padded to the
    family's 50 rows; (m, 2) points go in as z = 0)."""
    program = program or RS.grads()
    out = program.evaluate({model: [RS.grad_problem(X, Y, d, w)]}).outputs(model)
    one = jax.tree.map(lambda a: a[0], out)
    return one["f"], one["vjp"], names(one["aux"])[0]


@pytest.mark.parametrize("model", [pytest.param(m, marks=RESECTION) for m in MODELS])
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
    res, grads, name = _resect(model, X, Y, w, d)
    _check_finite(res, f"{model} {case} output")
    _check_finite(grads, f"{model} {case} gradient")
    if case in EXPECTED:
        assert name == EXPECTED[case], (model, case, name)
    assert name in ("successful", "degenerate_points", "nonfinite_input"), name


@RESECTION
@SETTINGS
@given(
    case=st.sampled_from(["general", "colinear", "nan_present", "far_plane", "frontal"]),
    log_x=st.floats(-4, 4),
    log_y=st.floats(-4, 4),
    seed=st.integers(0, 2**31 - 1),
)
def test_resection_fuzz_float32(case, log_x, log_y, seed):
    X, Y, w, d = (np.asarray(a, np.float32) for a in resection_case(case, 3, log_x, log_y, seed, "weak_perspective"))
    res, grads, name = _resect("weak_perspective", X, Y, w, d, RS.grads32())
    assert res[0].dtype == np.float32 and all(g.dtype == np.float32 for g in grads)
    _check_finite(res, f"float32 {case} output")
    _check_finite(grads, f"float32 {case} gradient")
    assert name == EXPECTED[case], (case, name)


CORRECTION_CASES = ("general", "rotation", "rank1", "zero", "equal_rows", "nan")


@pytest.mark.parametrize("model", [pytest.param(m, marks=CORRECTION) for m in MODELS])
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
    out = jax.tree.map(lambda a: a[0], C.grads().evaluate({model: [(P, d)]}).outputs(model))
    _check_finite(out["f"], f"{model} {case} output")
    _check_finite(out["vjp"], f"{model} {case} gradient")
    name = names(out["aux"])[0]
    if case == "nan":
        assert name == "nonfinite_input", name
    elif case == "zero":
        assert name == "rank_deficient", name
    elif case in ("general", "rotation"):
        assert name == "successful", name


@pytest.mark.parametrize("model", [pytest.param(m, marks=RESECTION) for m in MODELS])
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
    res, grads, name = _resect(model, X, Y, w, d)
    assert name == "degenerate_points"
    _check_finite((res, grads), f"{model} {case}")
