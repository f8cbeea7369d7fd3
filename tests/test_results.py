"""Result codes and the trace-time argument checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja
from jaxaffine import _check
from jaxaffine._results import first_failure


def test_results_members():
    for name in ["successful", "degenerate_points", "rank_deficient", "ambiguous",
                 "nonfinite_input", "max_steps_reached"]:
        assert ja.result_name(getattr(ja.RESULTS, name)) == name


def test_first_failure_priority_under_vmap():
    def f(a, b):
        return first_failure((a, ja.RESULTS.nonfinite_input), (b, ja.RESULTS.degenerate_points))

    out = jax.vmap(f)(jnp.asarray([True, False, False, True]), jnp.asarray([True, True, False, False]))
    names = [ja.result_name(jax.tree.map(lambda x: x[i], out)) for i in range(4)]
    assert names == ["nonfinite_input", "degenerate_points", "successful", "nonfinite_input"]
    with pytest.raises(RuntimeError, match="degenerate_points"):
        ja.error_if_failed(out)
    ok = jax.vmap(f)(jnp.asarray([False]), jnp.asarray([False]))
    ja.error_if_failed(ok)
    amb = jax.vmap(lambda x: ja.RESULTS.where(x, ja.RESULTS.ambiguous, ja.RESULTS.successful))(jnp.asarray([True]))
    ja.error_if_failed(amb, allowed=(ja.RESULTS.ambiguous,))
    with pytest.raises(RuntimeError, match="ambiguous"):
        ja.error_if_failed(amb)


def test_checks():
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
