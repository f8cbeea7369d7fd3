"""``throw=True`` on every solver that returns a result module.

The wrapper decides from the return type's fields (a ``result`` field), not from its
name; each solver is called on an input it must fail on, and the error must name the
code. The inputs are tiny (3-6 points, 3 views) so that each program compiles quickly.
"""

import dataclasses
import inspect

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja

_rng = np.random.default_rng(0)
_X = _rng.normal(size=(6, 2))
_COLINEAR = np.stack([_X[:, 0], 2 * _X[:, 0]], -1)  # (6, 2) on one line
_Y = 0.5 * _X + 1.0
_K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])
_YS = np.broadcast_to(_X[:4], (3, 4, 2)).copy()  # 3 identical views: critical motion
_ZERO_P = np.zeros((2, 3))


def _wp_camera():
    R = np.eye(3)
    return ja.WeakPerspectiveCamera(R, np.zeros(2), np.asarray(1.0))


# name -> (call, the result code the failure must name)
CASES = {
    "correct_orthographic": (lambda: ja.correct_orthographic(_ZERO_P, throw=True), "rank"),
    "correct_weak_perspective": (lambda: ja.correct_weak_perspective(_ZERO_P, throw=True), "rank"),
    "correct_paraperspective": (lambda: ja.correct_paraperspective(_ZERO_P, np.zeros(2), throw=True), "rank"),
    "resect_orthographic": (lambda: ja.resect_orthographic(_COLINEAR, _Y, throw=True), "colinear"),
    "resect_weak_perspective": (lambda: ja.resect_weak_perspective(_COLINEAR, _Y, throw=True), "colinear"),
    "resect_paraperspective": (lambda: ja.resect_paraperspective(_COLINEAR, _Y, np.zeros(2), throw=True), "colinear"),
    "resect": (lambda: ja.resect(_COLINEAR, _Y, model="weak_perspective", throw=True), "colinear"),
    "resect_perspective": (lambda: ja.resect_perspective(_COLINEAR, _Y, _K, throw=True), "colinear"),
    "pose_covariance": (
        lambda: ja.pose_covariance(_COLINEAR, _Y, model="weak_perspective", sigma=1.0, throw=True),
        "colinear",
    ),
    "ransac_resection": (
        lambda: ja.ransac_resection(
            _COLINEAR, _Y, jax.random.key(0), model="weak_perspective", threshold=1.0, hypotheses=4, throw=True
        ),
        "colinear",
    ),
    "resect_patches": (
        lambda: ja.resect_patches(np.stack([_X, _X]), np.stack([_Y, _Y]), neighbors=np.array([[1], [7]]), throw=True),
        "out of range",
    ),
    "refine_resection": (
        lambda: ja.refine_resection(_wp_camera(), _X, _Y + np.nan, throw=True),
        "diverged|non-finite|maximum",
    ),
    "bundle_adjust": (
        lambda: ja.bundle_adjust(_X[:4], jax.vmap(lambda _: _wp_camera())(jnp.arange(3)), _YS + np.nan, throw=True),
        "NaN or infinite",
    ),
    "affine_factorization": (lambda: ja.affine_factorization(np.zeros((3, 4, 2)), throw=True), "rank|colinear"),
    "psfm_orthographic": (lambda: ja.psfm_orthographic(_YS, throw=True), "Critical motion"),
    "psfm_weak_perspective": (lambda: ja.psfm_weak_perspective(_YS, _K, throw=True), "Critical motion"),
    "psfm_paraperspective": (lambda: ja.psfm_paraperspective(_YS, _K, throw=True), "Critical motion"),
    "psfm_mova": (lambda: ja.psfm_mova(np.zeros((3, 4, 2)), throw=True), "rank|colinear|admissible"),
    "psfm_tk_factor": (lambda: ja.psfm_tk_factor(_YS[:, :3], throw=True), "admissible|rank|colinear"),
    "select_lowest_reprojection": (
        lambda: ja.select_lowest_reprojection(ja.psfm_orthographic(_YS), throw=True),
        "Critical motion",
    ),
}


def _returns_result(fn) -> bool:
    ann = inspect.signature(inspect.unwrap(fn)).return_annotation
    return (
        isinstance(ann, type) and issubclass(ann, eqx.Module) and "result" in {f.name for f in dataclasses.fields(ann)}
    )


def _public_solvers():
    return {
        name: obj
        for name in ja.__dir__()
        if not name.startswith("_")
        and callable(obj := getattr(ja, name))
        and getattr(obj, "__jaxaffine_public__", False)
    }


def test_throw_keyword_follows_the_result_type():
    solvers = _public_solvers()
    assert len(solvers) >= 25 and "resect_patches" in solvers
    with_result = {name for name, fn in solvers.items() if _returns_result(fn)}
    with_throw = {name for name, fn in solvers.items() if "throw" in inspect.signature(fn).parameters}
    assert with_result == with_throw
    assert "pose_covariance" in with_throw  # a result type whose name does not end in "Result"
    assert with_throw == set(CASES), "every result-returning solver has a failing case below"
    for name in set(solvers) - with_throw:
        with pytest.raises(TypeError, match="throw"):
            solvers[name](throw=True)


@pytest.mark.parametrize("name", sorted(CASES))
def test_throw_raises_on_a_failing_input(name):
    call, code = CASES[name]
    with pytest.raises(eqx.EquinoxRuntimeError, match=code):
        jax.block_until_ready(call())
