"""Camera models: projection equations, shapes, pytrees under jit / vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja


def _R(seed=0):
    return ja.random_rotation(jax.random.key(seed))


def test_projection_equations(rng):
    R, t, s, d = _R(), jnp.asarray([3.0, -1.0]), 0.7, jnp.asarray([0.2, -0.4])
    X = jnp.asarray(rng.normal(size=(6, 3)))
    np.testing.assert_allclose(ja.OrthographicCamera(R, t, 1.0).project(X), X @ R[:2].T + t, atol=1e-14)
    np.testing.assert_allclose(ja.WeakPerspectiveCamera(R, t, s).project(X), s * X @ R[:2].T + t, atol=1e-14)
    D = jnp.concatenate([jnp.eye(2), d[:, None]], axis=1)
    pp = ja.ParaperspectiveCamera(R, t, s, d)
    np.testing.assert_allclose(pp.project(X), s * X @ (D @ R).T + t, atol=1e-14)
    np.testing.assert_allclose(pp.matrix, s * D @ R, atol=1e-15)
    P = jnp.asarray(rng.normal(size=(2, 3)))
    np.testing.assert_allclose(ja.AffineCamera(P, t).project(X), X @ P.T + t, atol=1e-14)
    # the projection direction (-d, 1) in the camera frame maps to a point
    direction = R.T @ jnp.concatenate([-d, jnp.ones(1)])
    np.testing.assert_allclose(pp.matrix @ direction, 0.0, atol=1e-14)


def test_planar_points_are_lifted(rng):
    cam = ja.WeakPerspectiveCamera(_R(), jnp.zeros(2), 1.3)
    S = jnp.asarray(rng.normal(size=(5, 2)))
    X = jnp.concatenate([S, jnp.zeros((5, 1))], axis=1)
    np.testing.assert_allclose(cam.project(S), cam.project(X), atol=1e-15)
    with pytest.raises(ValueError, match=r"\(m, 3\) or \(m, 2\)"):
        cam.project(jnp.zeros((5, 4)))


def test_perspective_camera(rng):
    K = jnp.asarray([[800.0, 0.5, 320.0], [0.0, 810.0, 240.0], [0.0, 0.0, 1.0]])
    R, t = _R(1), jnp.asarray([0.1, -0.2, 5.0])
    cam = ja.PerspectiveCamera(R, t, K)
    X = jnp.asarray(rng.normal(size=(4, 3)))
    h = (X @ R.T + t) @ K.T
    np.testing.assert_allclose(cam.project(X), h[:, :2] / h[:, 2:], atol=1e-10)
    # paraperspective direction of the image of the centroid
    y = cam.project(X.mean(0, keepdims=True))[0]
    d = ja.paraperspective_direction(y, K)
    c = jnp.linalg.solve(K, jnp.concatenate([y, jnp.ones(1)]))
    np.testing.assert_allclose(d, -c[:2] / c[2], atol=1e-12)


def test_cameras_are_jit_vmap_pytrees():
    keys = jax.random.split(jax.random.key(0), 8)
    R = jax.vmap(ja.random_rotation)(keys)
    t = jnp.zeros((8, 2))
    s = jnp.linspace(0.5, 2.0, 8)
    d = jnp.ones((8, 2)) * 0.1
    X = jnp.ones((8, 5, 3))
    for cls, args in [
        (ja.OrthographicCamera, (R, t, jnp.ones(8))),
        (ja.WeakPerspectiveCamera, (R, t, s)),
        (ja.ParaperspectiveCamera, (R, t, s, d)),
    ]:
        batched = jax.vmap(cls)(*args)
        out = jax.jit(jax.vmap(lambda c, x: c.project(x)))(batched, X)
        loop = np.stack([cls(*[a[i] for a in args]).project(X[i]) for i in range(8)])
        np.testing.assert_allclose(out, loop, atol=1e-14)
        # batched cameras broadcast directly too
        np.testing.assert_allclose(batched.project(X), loop, atol=1e-14)
        assert batched.matrix.shape == (8, 2, 3)


def test_python_scalars_are_converted():
    cam = ja.OrthographicCamera(np.eye(3), [0.0, 0.0], 2.0)
    assert isinstance(cam.scale, jax.Array)
    np.testing.assert_allclose(cam.matrix, 2.0 * np.eye(3)[:2])
