"""Result codes and the trace-time argument checks.

The helpers under ``vmap`` run in one program (tests/_programs/core.py `results`); the
solvers are the canonical eager calls of tests/_programs/eager.py."""

import equinox as eqx
import jax
import numpy as np
import pytest
from _programs import core, eager, names
from _programs import psfm as PF
from _programs import resection as RS

import jaxaffine as ja
from jaxaffine._core import check as _check
from jaxaffine._core.results import NAMES


@pytest.fixture(scope="module")
def computed():
    return core.results()(
        np.arange(3),
        np.asarray([True, False, False, True]),
        np.asarray([True, True, False, False]),
        np.ones(3),
        np.asarray([1.0, np.inf, np.nan]),
    )


def test_results_members(computed):
    assert len(NAMES) == len(ja.RESULTS) == len(set(NAMES))  # every item has its name
    for name in NAMES:
        assert ja.result_name(getattr(ja.RESULTS, name)) == name
    batch = computed["where"]
    assert ja.result_names(batch) == ["successful", "no_solution", "no_solution"]
    assert names(batch) == ja.result_names(batch)  # the tests' NumPy reading agrees
    with pytest.raises(ValueError, match="result_names"):
        ja.result_name(batch)


def test_first_failure_priority_under_vmap(computed):
    out = computed["first_failure"]
    assert ja.result_names(out) == ["nonfinite_input", "degenerate_points", "successful", "nonfinite_input"]
    with pytest.raises(RuntimeError, match="degenerate_points"):
        ja.error_if_failed(out)
    ja.error_if_failed(computed["successful"])
    amb = computed["ambiguous"]
    ja.error_if_failed(amb, allowed=(ja.RESULTS.ambiguous,))
    with pytest.raises(RuntimeError, match="ambiguous"):
        ja.error_if_failed(amb)


def test_checks(without_jaxtyping, computed):
    assert _check.float_dtype(np.zeros(2, np.float32)) == np.float32
    assert _check.float_dtype(np.zeros(2, np.float64)) == np.float64
    assert _check.float_dtype(np.zeros(2, np.int32), np.zeros(2, np.float32)) == np.float32
    with pytest.raises(TypeError, match="complex"):
        _check.float_dtype(np.zeros(2, np.complex64))
    with pytest.raises(TypeError, match="float32 and float64"):
        _check.float_dtype(np.zeros(2, np.float16))
    with pytest.raises(ValueError, match=r"`P` must have shape \(2, 3\), got \(3, 2\)"):
        _check.check_shape(np.zeros((3, 2)), "P", (2, 3))
    with pytest.raises(ValueError, match=r"`X` must have shape \(m, 2\) or \(m, 3\), got \(4, 5\)"):
        _check.check_points(np.zeros((4, 5)), "X", (2, 3), np.float64)
    with pytest.raises(ValueError, match="at least 3 points"):
        _check.check_points(np.zeros((2, 3)), "X", (2, 3), np.float64, min_points=3)
    with pytest.raises(ValueError, match="`weights`"):
        _check.check_weights(np.ones(3), 4, np.float64)
    finite, not_finite = computed["all_finite"]
    assert bool(finite) and not bool(not_finite)
    np.testing.assert_array_equal(computed["sanitize"], [1.0, 0.0, 0.0])


@pytest.mark.xdist_group("affine_resection")  # the family of the eager programs it calls
def test_throw_is_opt_in_and_raises_on_failures_only():
    e = eager.entries()["resect_weak_perspective"]
    X, Y, w = e.args
    colinear, _, _ = e.failing
    assert names(e(colinear, Y, w).result) == ["degenerate_points"]  # no raise
    assert names(e(X, Y, w, throw=True).result) == ["successful"]
    with pytest.raises(eqx.EquinoxRuntimeError, match="colinear"):
        jax.block_until_ready(e(colinear, Y, w, throw=True))
    # under vmap the check is traced (equinox.error_if): it raises if any problem failed
    batched = jax.vmap(lambda X, Y, w: ja.resect_weak_perspective(X, Y, w, throw=True))
    jax.block_until_ready(batched(np.stack([X, X]), np.stack([Y, Y]), np.stack([w, w])))
    with pytest.raises(eqx.EquinoxRuntimeError, match="colinear"):
        jax.block_until_ready(batched(np.stack([X, colinear]), np.stack([Y, Y]), np.stack([w, w])))
    with pytest.raises(TypeError, match="throw"):
        ja.constraint_rows(np.ones((3, 2, 2)), throw=True)


@pytest.mark.xdist_group("correction")
def test_ambiguous_is_an_answer_not_a_failure():
    # a rank-1 camera's closest orthographic camera is a documented SO(2) family
    c = eager.entries()["correct_orthographic"]
    rank1 = np.outer(np.ones(2), [1.0, 0.0, 0.0])
    assert names(c(rank1, throw=True).result) == ["ambiguous"]


@pytest.mark.xdist_group("correction")
def test_a_public_solver_takes_constant_arrays_inside_a_users_jit():
    """Called on constant (non-traced) arrays inside a user's transformation, the public
    wrapper compiles the plain inner jit: the eager options apply to top-level calls only."""
    e = eager.entries()["correct_orthographic"]
    (P,) = e.args
    out = jax.jit(lambda s: ja.correct_orthographic(P).cost * s)(1.0)  # exception: the user's own jit is the point
    np.testing.assert_allclose(float(out), float(e(P).cost), rtol=1e-12)


@pytest.mark.xdist_group("affine_resection")
def test_best_is_the_same_convention_for_every_slotted_result():
    """``best()`` is slot 0: a resection's camera (the family's planar program)."""
    X = np.random.default_rng(3).normal(size=(1, RS.M2, 2))
    out = RS.planar(X, 0.5 * X, np.ones((1, RS.M2)), np.zeros(2), 1.0)["weak_perspective"]
    np.testing.assert_array_equal(out["best"].R[0], out["solver"].R[0, 0])


@pytest.mark.xdist_group("psfm")
def test_best_of_a_planar_sfm_result_is_its_lowest_cost_slot():
    scs = PF.scenes(1, 2, PF.M, PF.N, sigma_n=0.0)
    out = PF.complete(scs.Y)
    b, sfm = out["best"], out["plain"]
    assert type(b) is ja.PSfMSolution
    assert b.S.shape == (2, PF.N, 2) and b.R.shape == (2, PF.M, 2, 3, 3) and b.cost.shape == (2,)
    np.testing.assert_array_equal(b.cost, np.min(sfm.cost, axis=1))
    np.testing.assert_array_equal(b.S, sfm.S[:, 0])
