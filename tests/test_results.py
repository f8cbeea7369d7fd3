"""Result codes and the trace-time argument checks."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja
from jaxaffine._core import check as _check
from jaxaffine._core.results import first_failure


def test_results_members():
    from jaxaffine._core.results import NAMES

    assert len(NAMES) == len(ja.RESULTS) == len(set(NAMES))  # every item has its name
    for name in NAMES:
        assert ja.result_name(getattr(ja.RESULTS, name)) == name
    batch = jax.vmap(lambda i: ja.RESULTS.where(i > 0, ja.RESULTS.no_solution, ja.RESULTS.successful))(jnp.arange(3))
    assert ja.result_names(batch) == ["successful", "no_solution", "no_solution"]
    with pytest.raises(ValueError, match="result_names"):
        ja.result_name(batch)


def test_first_failure_priority_under_vmap():
    def f(a, b):
        return first_failure((a, ja.RESULTS.nonfinite_input), (b, ja.RESULTS.degenerate_points))

    out = jax.vmap(f)(jnp.asarray([True, False, False, True]), jnp.asarray([True, True, False, False]))
    names = [ja.result_name(jax.tree.map(lambda x: x[i], out)) for i in range(4)]  # noqa: B023
    assert names == ["nonfinite_input", "degenerate_points", "successful", "nonfinite_input"]
    with pytest.raises(RuntimeError, match="degenerate_points"):
        ja.error_if_failed(out)
    ok = jax.vmap(f)(jnp.asarray([False]), jnp.asarray([False]))
    ja.error_if_failed(ok)
    amb = jax.vmap(lambda x: ja.RESULTS.where(x, ja.RESULTS.ambiguous, ja.RESULTS.successful))(jnp.asarray([True]))
    ja.error_if_failed(amb, allowed=(ja.RESULTS.ambiguous,))
    with pytest.raises(RuntimeError, match="ambiguous"):
        ja.error_if_failed(amb)


def test_checks(without_jaxtyping):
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
    w = _check.check_weights(None, 4, np.float64)
    np.testing.assert_array_equal(w, np.ones(4))
    with pytest.raises(ValueError, match="`weights`"):
        _check.check_weights(np.ones(3), 4, np.float64)
    assert bool(_check.all_finite(jnp.ones(3), jnp.zeros(2)))
    assert not bool(_check.all_finite(jnp.asarray([1.0, jnp.nan])))
    np.testing.assert_array_equal(_check.sanitize(jnp.asarray([1.0, jnp.inf, jnp.nan])), [1.0, 0.0, 0.0])


def test_throw_is_opt_in_and_raises_on_failures_only():
    rng = np.random.default_rng(0)
    X = jnp.asarray(rng.normal(size=(6, 2)))
    Y = 2.0 * X
    colinear = X.at[:, 1].set(0.0)
    assert ja.result_name(ja.resect_weak_perspective(colinear, Y).result) == "degenerate_points"  # no raise
    assert ja.result_name(ja.resect_weak_perspective(X, Y, throw=True).result) == "successful"
    with pytest.raises(eqx.EquinoxRuntimeError, match="colinear"):
        jax.block_until_ready(ja.resect_weak_perspective(colinear, Y, throw=True))
    batched = jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y, throw=True))
    jax.block_until_ready(batched(jnp.stack([X, X]), jnp.stack([Y, Y])))
    with pytest.raises(eqx.EquinoxRuntimeError, match="colinear"):
        jax.block_until_ready(batched(jnp.stack([X, colinear]), jnp.stack([Y, Y])))
    # ambiguous is an answer (a documented SO(2) family), not a failure
    rank1 = jnp.outer(jnp.ones(2), jnp.asarray([1.0, 0.0, 0.0]))
    assert ja.result_name(ja.correct_orthographic(rank1, throw=True).result) == "ambiguous"
    with pytest.raises(TypeError, match="throw"):
        ja.constraint_rows(jnp.ones((3, 2, 2)), throw=True)


def test_best_is_the_same_convention_for_every_slotted_result():
    from jaxaffine import synth

    pb = synth.resection_problem(jax.random.key(0), m=6, model="weak_perspective", sigma=0.0)
    res = ja.resect_weak_perspective(pb.X, pb.Y)
    cam = res.best()
    np.testing.assert_array_equal(np.asarray(cam.R), np.asarray(res.R[0]))
    sc = synth.planar_sfm_scene(jax.random.key(1), N=12, M=4, sigma_n=0.0)
    sfm = ja.psfm_orthographic(sc.Y)
    b = sfm.best()
    assert isinstance(b, ja.PSfMSolution)
    assert b.S.shape == (12, 2) and b.R.shape == (4, 2, 3, 3) and b.cost.shape == ()
    assert float(b.cost) == float(jnp.min(sfm.cost))
