"""Synthetic generators: determinism, exact camera equations, protocol statistics.

Each family's generator runs in that family's program (tests/_programs/resection.py,
refine.py, correction.py, psfm.py: the test carries the family's xdist group); the API
itself (``synth.batch``, eager calls) and the protocol statistics run here."""

import jax
import numpy as np
import pytest
from _programs import correction as C
from _programs import count_compiles
from _programs import psfm as PF
from _programs import refine as RF
from _programs import resection as RS
from _programs import synth as SY
from scipy.spatial import ConvexHull

from jaxaffine import synth

RESECTION = pytest.mark.xdist_group("affine_resection")


def _leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@RESECTION
@pytest.mark.parametrize("model", ["orthographic", "weak_perspective", "paraperspective"])
@pytest.mark.parametrize("general_plane", [False, True])
def test_resection_problem_exact_camera_equations(model, general_plane):
    pb = RS.generate(0, 200, model, general_plane=general_plane)
    m = RS.M_GEN
    assert pb.X.shape == (200, m, 3) and pb.Y.shape == (200, m, 2)
    d = pb.camera.d if model == "paraperspective" else np.zeros((200, 2))
    proj = np.stack(
        [
            RS.project(model, R, t, s, di, X)
            for R, t, s, di, X in zip(pb.camera.R, pb.camera.t, pb.camera.scale, d, pb.X)
        ]
    )
    np.testing.assert_allclose(proj, pb.Y_clean, atol=1e-10)
    np.testing.assert_array_equal(pb.Y, pb.Y_clean)  # sigma = 0
    # points coplanar, mean distance 50√2 to the centroid
    Xc = pb.X - pb.X.mean(1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(Xc, axis=-1).mean(1), synth.MEAN_CENTROID_DISTANCE, rtol=1e-12)
    assert np.max(np.linalg.svd(Xc, compute_uv=False)[:, 2]) < 1e-9
    R = pb.camera.R
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-13
    if model == "orthographic":
        np.testing.assert_array_equal(pb.camera.scale, 1.0)
    else:
        assert np.all((pb.camera.scale >= 0.3) & (pb.camera.scale <= 2.0))
    assert np.rad2deg(pb.tilt).max() <= 80.0


GENERATORS = [
    (synth.resection_problem, dict(m=5, model="paraperspective", sigma=1.0)),
    (synth.perspective_resection_problem, dict(m=5, sigma=0.5)),
    (synth.affine_camera_problem, dict(model="paraperspective", noise=0.3)),
    (synth.planar_sfm_scene, dict(N=6, M=3, sigma_n=1.0, sigma_k=5.0, missing=0.3)),
]


@pytest.mark.parametrize("index", range(len(GENERATORS)), ids=[g.__name__ for g, _ in GENERATORS])
def test_generators_deterministic_and_jit_vmap_clean(index):
    """``synth.batch`` (its jit(vmap) program, the float options traced) against the eager
    program of one problem; the same key gives the same batch, another key another."""
    gen, kw = GENERATORS[index]
    key = jax.random.key(0)
    a = synth.batch(gen, key, 5, **kw)
    b = synth.batch(gen, key, 5, **kw)
    assert _leaves_equal(a, b)
    c = synth.batch(gen, jax.random.key(1), 5, **kw)
    assert not _leaves_equal(a, c)
    # another value of the float options: the same program
    other = {k: v * 0.5 if isinstance(v, float) else v for k, v in kw.items()}
    with count_compiles() as n:
        assert not _leaves_equal(a, synth.batch(gen, key, 5, **other))
    assert n[0] == 0, f"{gen.__name__}: {n[0]} new programs for another value of its float options"
    eager = gen(jax.random.split(key, 5)[2], **kw)
    for x, z in zip(jax.tree.leaves(eager), jax.tree.leaves(a)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z)[2], atol=1e-9)


@RESECTION
def test_noise_level():
    pb = RS.generate(1, 2000, "orthographic", sigma=2.0)
    r = pb.Y - pb.Y_clean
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
    pb = SY.hull_problems(100 + m, n, m)
    for vals, (mean, std) in [(_sqrt_hull(pb.X[:, :, :2]), model_stat), (_sqrt_hull(pb.Y), image_stat)]:
        assert abs(vals.mean() - mean) < 4 * std / np.sqrt(n)
        assert abs(vals.std() - std) < 0.1 * std


@RESECTION
def test_perspective_problem():
    pb = RF.perspective_problems(0, 500)
    Y = pb.Y
    assert Y.min() > 0 and Y.max() < 500  # inside the 500 × 500 image
    Xc = np.einsum("bij,bmj->bmi", pb.camera.R, pb.X) + pb.camera.t[:, None]
    np.testing.assert_allclose(Xc[..., 2].mean(1), 8000.0, rtol=0.02)
    np.testing.assert_allclose(pb.scale, 0.5)
    # the paraperspective camera with the generator's d is the first-order approximation:
    # it predicts the perspective image far better than weak perspective does
    K = pb.camera.K
    cent = Xc.mean(1)
    t_img = np.einsum("bij,bj->bi", K[:, :2, :2], cent[:, :2] / cent[:, 2:]) + K[:, :2, 2]
    Xm = pb.X - pb.X.mean(1, keepdims=True)

    def err(d):
        P = pb.scale[:, None, None] * (pb.camera.R[:, :2] + d[:, :, None] * pb.camera.R[:, None, 2])
        return np.abs(np.einsum("bij,bmj->bmi", P, Xm) + t_img[:, None] - pb.Y_clean).max((1, 2))

    e_pp, e_flipped, e_wp = err(pb.d), err(-pb.d), err(0 * pb.d)
    assert np.median(e_pp) < 0.6 * np.median(e_wp)
    assert np.median(e_flipped) > np.median(e_wp)  # the opposite sign convention is wrong


@pytest.mark.xdist_group("correction")
def test_affine_camera_problem():
    for model in ["orthographic", "weak_perspective", "paraperspective"]:
        pb = C.generate(0, 300, model)
        cam = pb.scale[:, None, None] * (pb.R[:, :2] + pb.d[:, :, None] * pb.R[:, None, 2])
        np.testing.assert_allclose(cam, pb.P, atol=1e-12)
        if model != "paraperspective":
            np.testing.assert_array_equal(pb.d, 0.0)
    pb = C.generate(0, 300, "weak_perspective", noise=0.25)
    rel = np.linalg.norm(pb.P - pb.P_clean, axis=(1, 2)) / np.linalg.norm(pb.P_clean, axis=(1, 2))
    np.testing.assert_allclose(rel, 0.25, rtol=1e-12)


@pytest.mark.xdist_group("psfm")
def test_sfm_scene():
    sc = PF.scenes(0, 50, PF.M, PF.N, sigma_n=0.0, missing=0.3)
    S = sc.S
    np.testing.assert_allclose(S.mean(1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(S, axis=-1).mean(1), 100.0, rtol=1e-12)
    Y = np.einsum("bmij,bnj->bmni", sc.R[:, :, :2, :2], S)
    np.testing.assert_allclose(Y, sc.Y, atol=1e-12)
    np.testing.assert_array_equal(sc.visible.sum(-1), PF.N - 6)
    with pytest.raises(ValueError, match="missing"):
        synth.planar_sfm_scene(None, N=5, M=3, missing=1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="model"):
        synth.resection_problem(None, m=5, model="perspective")
    with pytest.raises(ValueError, match="model"):
        synth.affine_camera_problem(None, model="projective")
    with pytest.raises(ValueError, match="positive"):
        synth.resection_problem(None, m=0)


def test_float32_generation():
    pb = synth.resection_problem(jax.random.key(0), m=6, model="paraperspective", dtype=np.float32)
    assert pb.X.dtype == np.float32 and pb.Y.dtype == np.float32 and pb.camera.R.dtype == np.float32
    X, Y = np.asarray(pb.X), np.asarray(pb.Y_clean)
    c = pb.camera
    proj = float(c.scale) * (
        X @ (np.asarray(c.R)[:2] + np.asarray(c.d)[:, None] * np.asarray(c.R)[2:3]).T
    ) + np.asarray(c.t)
    np.testing.assert_allclose(proj, Y, atol=1e-3)
