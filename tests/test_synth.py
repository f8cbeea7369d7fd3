"""Synthetic generators: determinism, exact camera equations, protocol statistics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull

import jaxaffine as ja
from jaxaffine import synth

KEY = jax.random.key(0)


def _leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.mark.parametrize("model", ["orthographic", "weak_perspective", "paraperspective"])
@pytest.mark.parametrize("general_plane", [False, True])
def test_resection_problem_exact_camera_equations(model, general_plane):
    pb = synth.batch(synth.resection_problem, KEY, 200, m=7, model=model, general_plane=general_plane)
    assert pb.X.shape == (200, 7, 3) and pb.Y.shape == (200, 7, 2)
    proj = jax.vmap(lambda c, X: c.project(X))(pb.camera, pb.X)
    np.testing.assert_allclose(proj, pb.Y_clean, atol=1e-10)
    np.testing.assert_array_equal(pb.Y, pb.Y_clean)  # sigma = 0
    # points coplanar, mean distance 50√2 to the centroid
    Xc = np.asarray(pb.X) - np.asarray(pb.X).mean(1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(Xc, axis=-1).mean(1), synth.MEAN_CENTROID_DISTANCE, rtol=1e-12)
    assert np.max(np.linalg.svd(Xc, compute_uv=False)[:, 2]) < 1e-9
    R = np.asarray(pb.camera.R)
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-13
    if model == "orthographic":
        np.testing.assert_array_equal(pb.camera.scale, 1.0)
    else:
        assert np.all((pb.camera.scale >= 0.3) & (pb.camera.scale <= 2.0))
    tilt = np.rad2deg(np.asarray(pb.tilt))
    assert tilt.max() <= 80.0


def test_generators_deterministic_and_jit_vmap_clean():
    for gen, kw in [
        (synth.resection_problem, dict(m=5, model="paraperspective", sigma=1.0)),
        (synth.perspective_resection_problem, dict(m=5, sigma=0.5)),
        (synth.affine_camera_problem, dict(model="paraperspective", noise=0.3)),
        (synth.planar_sfm_scene, dict(N=6, M=3, sigma_n=1.0, sigma_k=5.0, missing=0.3)),
    ]:
        a = synth.batch(gen, KEY, 5, **kw)
        b = synth.batch(gen, KEY, 5, **kw)
        assert _leaves_equal(a, b)
        c = synth.batch(gen, jax.random.key(1), 5, **kw)
        assert not _leaves_equal(a, c)
        eager = gen(jax.random.split(KEY, 5)[2], **kw)
        jitted = jax.jit(lambda k: gen(k, **kw))(jax.random.split(KEY, 5)[2])  # noqa: B023
        for x, y, z in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), jax.tree.leaves(a)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-9)
            np.testing.assert_allclose(np.asarray(x), np.asarray(z)[2], atol=1e-9)


def test_noise_level():
    pb = synth.batch(synth.resection_problem, KEY, 2000, m=10, sigma=2.0)
    r = np.asarray(pb.Y - pb.Y_clean)
    assert abs(r.std() - 2.0) < 0.05


def _sqrt_hull(P):
    return np.sqrt(np.array([ConvexHull(p).volume for p in np.asarray(P)]))


@pytest.mark.parametrize(
    "m, model_stat, image_stat",
    # the numbers documented in jaxaffine/synth.py (benchmarks/synth_statistics.py)
    [(3, (57.8, 18.3), (47.6, 18.1)), (5, (96.2, 12.7), (79.3, 19.0)), (20, (150.4, 9.3), (123.9, 26.1))],
)
def test_documented_hull_statistics(m, model_stat, image_stat):
    n = 3000
    pb = synth.batch(synth.resection_problem, jax.random.key(100 + m), n, m=m)
    for vals, (mean, std) in [(_sqrt_hull(pb.X[:, :, :2]), model_stat), (_sqrt_hull(pb.Y), image_stat)]:
        assert abs(vals.mean() - mean) < 4 * std / np.sqrt(n)
        assert abs(vals.std() - std) < 0.1 * std


def test_perspective_problem():
    pb = synth.batch(synth.perspective_resection_problem, KEY, 500, m=8)
    Y = np.asarray(pb.Y)
    assert Y.min() > 0 and Y.max() < 500  # inside the 500 × 500 image
    Xc = jax.vmap(lambda c, X: c.to_camera(X))(pb.camera, pb.X)
    depth = np.asarray(Xc[..., 2]).mean(1)
    np.testing.assert_allclose(depth, 8000.0, rtol=0.02)
    np.testing.assert_allclose(np.asarray(pb.scale), 0.5)

    # the paraperspective camera with the helper's d is the first-order approximation:
    # it predicts the perspective image far better than weak perspective does
    def affine_err(c, X, Y, d, s):
        Xcam = c.to_camera(X)
        cent = Xcam.mean(0)
        t_img = c.K[:2, :2] @ (cent[:2] / cent[2]) + c.K[:2, 2]
        Xm = X - X.mean(0)

        def err(cam):
            return jnp.abs(cam.project(Xm) + t_img - Y).max()

        return (
            err(ja.ParaperspectiveCamera(c.R, jnp.zeros(2), s, d)),
            err(ja.ParaperspectiveCamera(c.R, jnp.zeros(2), s, -d)),
            err(ja.WeakPerspectiveCamera(c.R, jnp.zeros(2), s)),
        )

    e_pp, e_flipped, e_wp = map(np.asarray, jax.vmap(affine_err)(pb.camera, pb.X, pb.Y_clean, pb.d, pb.scale))
    assert np.median(e_pp) < 0.6 * np.median(e_wp)
    assert np.median(e_flipped) > np.median(e_wp)  # the opposite sign convention is wrong


def test_affine_camera_problem():
    for model in ["orthographic", "weak_perspective", "paraperspective"]:
        pb = synth.batch(synth.affine_camera_problem, KEY, 300, model=model, noise=0.0)
        cam = jax.vmap(lambda R, s, d: ja.ParaperspectiveCamera(R, jnp.zeros(2), s, d).matrix)(pb.R, pb.scale, pb.d)
        np.testing.assert_allclose(cam, pb.P, atol=1e-12)
        if model != "paraperspective":
            np.testing.assert_array_equal(pb.d, 0.0)
    pb = synth.batch(synth.affine_camera_problem, KEY, 300, noise=0.25)
    rel = np.linalg.norm(np.asarray(pb.P - pb.P_clean), axis=(1, 2)) / np.linalg.norm(
        np.asarray(pb.P_clean), axis=(1, 2)
    )
    np.testing.assert_allclose(rel, 0.25, rtol=1e-12)


def test_sfm_scene():
    sc = synth.batch(synth.planar_sfm_scene, KEY, 50, N=20, M=4, sigma_n=0.0, missing=0.3)
    S = np.asarray(sc.S)
    np.testing.assert_allclose(S.mean(1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(S, axis=-1).mean(1), 100.0, rtol=1e-12)
    Y = np.einsum("bmij,bnj->bmni", np.asarray(sc.R)[:, :, :2, :2], S)
    np.testing.assert_allclose(Y, np.asarray(sc.Y), atol=1e-12)
    vis = np.asarray(sc.visible)
    np.testing.assert_array_equal(vis.sum(-1), 20 - 6)
    with pytest.raises(ValueError, match="missing"):
        synth.planar_sfm_scene(KEY, N=5, M=3, missing=1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="model"):
        synth.resection_problem(KEY, m=5, model="perspective")
    with pytest.raises(ValueError, match="model"):
        synth.affine_camera_problem(KEY, model="projective")
    with pytest.raises(ValueError, match="positive"):
        synth.resection_problem(KEY, m=0)


def test_float32_generation():
    pb = synth.resection_problem(KEY, m=6, model="paraperspective", dtype=jnp.float32)
    assert pb.X.dtype == jnp.float32 and pb.Y.dtype == jnp.float32 and pb.camera.R.dtype == jnp.float32
    np.testing.assert_allclose(pb.camera.project(pb.X), pb.Y_clean, atol=1e-3)
