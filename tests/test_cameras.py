"""Camera models: projection equations, shapes, pytrees under jit / vmap.

One program computes every projection this file reads (tests/_programs/core.py
`cameras`, called once by the module fixture)."""

import numpy as np
import pytest
from _programs import core
from _reference import np_random_rotations

import jaxaffine as ja
from jaxaffine._core.cameras import lift_points


@pytest.fixture(scope="module")
def computed():
    rng = np.random.default_rng(20261212)
    R = np_random_rotations(np.random.default_rng(0), 1)[0]
    Rp = np_random_rotations(np.random.default_rng(1), 1)[0]
    Rb = np_random_rotations(np.random.default_rng(2), 8)
    inputs = dict(
        R=R,
        t=np.asarray([3.0, -1.0]),
        s=np.asarray(0.7),
        d=np.asarray([0.2, -0.4]),
        X=rng.normal(size=(6, 3)),
        P=rng.normal(size=(2, 3)),
        K=np.asarray([[800.0, 0.5, 320.0], [0.0, 810.0, 240.0], [0.0, 0.0, 1.0]]),
        Rb=Rb,
        tb=np.zeros((8, 2)),
        sb=np.linspace(0.5, 2.0, 8),
        db=np.ones((8, 2)) * 0.1,
        Xb=np.ones((8, 5, 3)),
        t3=np.asarray([0.1, -0.2, 5.0]),
        y=np.zeros(2),
    )
    inputs["Rp"] = Rp
    args = {k: v for k, v in inputs.items() if k != "Rp"}
    return inputs, core.cameras()(*args.values())


def test_projection_equations(computed):
    i, out = computed
    R, t, s, d, X = i["R"], i["t"], i["s"], i["d"], i["X"]
    np.testing.assert_allclose(out["orthographic"], X @ R[:2].T + t, atol=1e-14)
    np.testing.assert_allclose(out["weak_perspective"], s * X @ R[:2].T + t, atol=1e-14)
    D = np.concatenate([np.eye(2), d[:, None]], axis=1)
    np.testing.assert_allclose(out["paraperspective"], s * X @ (D @ R).T + t, atol=1e-14)
    np.testing.assert_allclose(out["paraperspective_matrix"], s * D @ R, atol=1e-15)
    np.testing.assert_allclose(out["affine"], X @ i["P"].T + t, atol=1e-14)
    # the projection direction (-d, 1) in the camera frame maps to a point
    direction = R.T @ np.concatenate([-d, np.ones(1)])
    np.testing.assert_allclose(out["paraperspective_matrix"] @ direction, 0.0, atol=1e-14)


def test_planar_points_are_lifted(computed):
    i, out = computed
    # (m, 2) points are on z = 0: the projection of X[:, :2] is that of (X[:, :2], 0)
    X0 = np.c_[i["X"][:, :2], np.zeros(6)]
    np.testing.assert_allclose(out["planar"], i["s"] * X0 @ i["R"][:2].T + i["t"], atol=1e-14)
    # project() lifts its points with lift_points, which names the argument
    with pytest.raises(ValueError, match=r"\(m, 3\) or \(m, 2\)"):
        lift_points(np.zeros((5, 4)))


def test_perspective_camera(computed):
    i, out = computed
    R, t, K, X = i["R"], i["t3"], i["K"], i["X"]
    h = (X @ R.T + t) @ K.T
    np.testing.assert_allclose(out["perspective"], h[:, :2] / h[:, 2:], atol=1e-10)
    # paraperspective direction of the image point y: the sightline through it
    c = np.linalg.solve(K, np.concatenate([i["y"], np.ones(1)]))
    np.testing.assert_allclose(out["direction"], -c[:2] / c[2], atol=1e-12)


@pytest.mark.parametrize("model", ["orthographic", "weak_perspective", "paraperspective"])
def test_cameras_are_jit_vmap_pytrees(model, computed):
    _, out = computed
    b = out["batched"][model]
    np.testing.assert_allclose(b["vmapped"], b["loop"], atol=1e-14)
    # batched cameras broadcast directly too
    np.testing.assert_allclose(b["broadcast"], b["loop"], atol=1e-14)
    assert b["matrix"].shape == (8, 2, 3)


def test_python_scalars_are_converted():
    cam = ja.OrthographicCamera(np.eye(3), [0.0, 0.0], 2.0)
    import jax

    assert isinstance(cam.scale, jax.Array)
    np.testing.assert_allclose(cam.matrix, 2.0 * np.eye(3)[:2])
