"""Levenberg–Marquardt refinement and bundle adjustment (optimistix)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxaffine as ja
from jaxaffine import metrics, synth

MODELS = ("orthographic", "weak_perspective", "paraperspective")


def _closed_form(model, pb):
    if model == "orthographic":
        return jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y))(pb.X, pb.Y)
    if model == "weak_perspective":
        return jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y))(pb.X, pb.Y)
    return jax.vmap(lambda X, Y, d: ja.resect_paraperspective(X, Y, d))(pb.X, pb.Y, pb.camera.d)


def _perturb(cam, key, deg=3.0):
    k1, k2 = jax.random.split(key)
    dtype = cam.R.dtype
    w = jnp.deg2rad(deg) * jax.random.normal(k1, (3,), dtype) / jnp.sqrt(3.0)
    cam = eqx.tree_at(lambda c: c.R, cam, cam.R @ ja.so3_exp(w))
    cam = eqx.tree_at(lambda c: c.t, cam, cam.t + jax.random.normal(k2, cam.t.shape, dtype))
    if isinstance(cam, (ja.WeakPerspectiveCamera, ja.ParaperspectiveCamera)):
        cam = eqx.tree_at(lambda c: c.scale, cam, cam.scale * 1.05)
    return cam


@pytest.mark.parametrize("model", MODELS)
def test_refinement_reaches_the_closed_form_optimum(model):
    n = 64
    pb = synth.batch(synth.resection_problem, jax.random.key(1), n, m=8, model=model, sigma=1.0, min_tilt_deg=10.0)
    alg = jax.jit(lambda pb: _closed_form(model, pb))(pb)
    keys = jax.random.split(jax.random.key(2), n)
    start = jax.vmap(_perturb)(pb.camera, keys)
    ref = jax.jit(jax.vmap(lambda c, X, Y: ja.refine_resection(c, X, Y)))(start, pb.X, pb.Y)
    c_alg = np.asarray(alg.cost[:, 0])
    c_ref = np.asarray(ref.cost)
    assert np.all(np.asarray(ref.result == ja.RESULTS.successful))
    np.testing.assert_allclose(c_ref, c_alg, rtol=1e-10, atol=1e-12)


def test_perspective_refinement_recovers_ground_truth():
    n = 32
    pb = synth.batch(synth.perspective_resection_problem, jax.random.key(3), n, m=8)
    keys = jax.random.split(jax.random.key(4), n)

    def start(cam, k):
        w = jnp.deg2rad(2.0) * jax.random.normal(k, (3,))
        return ja.PerspectiveCamera(cam.R @ ja.so3_exp(w), cam.t * 1.02, cam.K)

    cams = jax.vmap(start)(pb.camera, keys)
    ref = jax.jit(jax.vmap(lambda c, X, Y: ja.refine_resection(c, X, Y, max_steps=200)))(cams, pb.X, pb.Y)
    err = np.asarray(ja.rotation_angle_deg(ref.camera.R, pb.camera.R))
    assert np.max(err) < 1e-6
    np.testing.assert_allclose(np.asarray(ref.camera.t), np.asarray(pb.camera.t), rtol=1e-8)


def test_vmap_with_different_initial_guesses_matches_a_loop():
    pb = synth.batch(synth.resection_problem, jax.random.key(5), 6, m=6, model="weak_perspective", sigma=0.5)
    starts = jax.vmap(_perturb)(pb.camera, jax.random.split(jax.random.key(6), 6))
    f = jax.jit(lambda c, X, Y: ja.refine_resection(c, X, Y))
    batched = jax.jit(jax.vmap(f))(starts, pb.X, pb.Y)
    for i in range(6):
        one = f(jax.tree.map(lambda x: x[i], starts), pb.X[i], pb.Y[i])  # noqa: B023
        np.testing.assert_allclose(np.asarray(one.camera.R), np.asarray(batched.camera.R[i]), atol=1e-9)
        np.testing.assert_allclose(float(one.cost), float(batched.cost[i]), rtol=1e-9)


def test_max_steps_reached_is_a_result_code():
    pb = synth.resection_problem(jax.random.key(7), m=6, model="weak_perspective", sigma=1.0)
    res = ja.refine_resection(_perturb(pb.camera, jax.random.key(8), 20.0), pb.X, pb.Y, max_steps=2)
    assert ja.result_name(res.result) == "max_steps_reached"
    assert np.all(np.isfinite(np.asarray(res.camera.R)))
    with pytest.raises(TypeError, match="camera"):
        ja.refine_resection(ja.AffineCamera(jnp.zeros((2, 3)), jnp.zeros(2)), pb.X, pb.Y)


@pytest.mark.parametrize("model", MODELS)
def test_implicit_gradients_match_finite_differences_and_the_closed_form(model):
    pb = synth.resection_problem(jax.random.key(9), m=6, model=model, sigma=1.0, min_tilt_deg=20.0)
    d = pb.camera.d if model == "paraperspective" else jnp.zeros(2)
    alg = _closed_form(model, jax.tree.map(lambda x: x[None], pb))
    # start the refinement at the closed-form solution closest to the ground truth
    e = [float(ja.rotation_angle_deg(alg.R[0, i], pb.camera.R)) for i in range(2)]
    k = int(np.argmin(e))
    cam0 = jax.tree.map(lambda x: x[0], alg.camera(k))

    def refined(X, Y):
        r = ja.refine_resection(cam0, X, Y)
        return r.camera.R, r.camera.t, r.camera.scale

    def closed(X, Y):
        if model == "orthographic":
            r = ja.resect_orthographic(X, Y)
        elif model == "weak_perspective":
            r = ja.resect_weak_perspective(X, Y)
        else:
            r = ja.resect_paraperspective(X, Y, d)
        return r.R[k], r.t[k], r.scale[k]

    refined_j = jax.jit(refined)
    check_grads(refined_j, (pb.X, pb.Y), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5)
    # compare on in-plane coordinates: for (m, 3) input the closed forms fit the plane
    # (an out-of-plane perturbation moves the plane), the refinement does not
    X2 = pb.X[:, :2]
    Jr = jax.jit(jax.jacfwd(refined, argnums=(0, 1)))(X2, pb.Y)
    Jc = jax.jit(jax.jacfwd(closed, argnums=(0, 1)))(X2, pb.Y)
    for a, b in zip(jax.tree.leaves(Jr), jax.tree.leaves(Jc)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-6 * max(1.0, np.max(np.abs(b)))


# ---------------------------------------------------------------------------------
# bundle adjustment


def _ba_start(sc, key, perturb):
    k1, k2 = jax.random.split(key)
    M = sc.R.shape[0]
    cams = jax.vmap(lambda R, t: ja.OrthographicCamera(R, t, jnp.ones(())))(sc.R, sc.t)
    if perturb:
        ws = jnp.deg2rad(1.0) * jax.random.normal(k1, (M, 3))
        cams = eqx.tree_at(lambda c: c.R, cams, jnp.einsum("mij,mjk->mik", cams.R, jax.vmap(ja.so3_exp)(ws)))
        S0 = sc.S + 1.0 * jax.random.normal(k2, sc.S.shape)
    else:
        S0 = sc.S
    return S0, cams


@pytest.mark.parametrize("missing", [0.0, 0.3])
def test_bundle_adjustment_recovers_noise_free_scenes(missing):
    sc = synth.planar_sfm_scene(jax.random.key(10), N=12, M=4, sigma_n=0.0, missing=missing)
    S0, cams = _ba_start(sc, jax.random.key(11), True)
    res = jax.jit(lambda S0, c, Y, V: ja.bundle_adjust(S0, c, Y, V, max_steps=200))(S0, cams, sc.Y, sc.visible)
    assert float(res.cost) < 1e-18 * float(jnp.sum(sc.Y**2))
    e_s, _, _ = metrics.structure_error(res.S, sc.S)
    assert float(e_s) < 1e-8 * 100
    sim = metrics.absor_2d(res.S, sc.S)
    E_R, _, _ = metrics.pose_errors(res.cameras.R, res.cameras.t, sc.R, sc.t, sim)
    assert float(E_R) < 1e-6


def test_bundle_adjustment_from_ground_truth_does_not_increase_the_cost():
    scs = synth.batch(synth.planar_sfm_scene, jax.random.key(12), 4, N=15, M=5, sigma_n=2.0, missing=0.2)

    def one(sc):
        S0, cams = _ba_start(sc, jax.random.key(0), False)
        start = metrics.sfm_reprojection_error(sc.R, sc.t, sc.S, sc.Y, sc.visible)
        res = ja.bundle_adjust(S0, cams, sc.Y, sc.visible, max_steps=100)
        return start, res.cost

    start, end = jax.jit(jax.vmap(one))(scs)
    assert np.all(np.asarray(end) <= np.asarray(start) * (1 + 1e-12))
    assert np.all(np.asarray(end) < np.asarray(start))


def test_float32_refinement_keeps_the_dtype_under_x64():
    # optimistix's trust region starts in float64 under x64; the solver must still work
    pb = synth.batch(
        synth.resection_problem,
        jax.random.key(13),
        16,
        m=8,
        model="weak_perspective",
        sigma=1.0,
        min_tilt_deg=10.0,
        dtype=jnp.float32,
    )
    alg = jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y))(pb.X, pb.Y)
    start = jax.vmap(_perturb)(alg.camera(0), jax.random.split(jax.random.key(14), 16))
    start = jax.tree.map(lambda x: x.astype(jnp.float32), start)
    ref = jax.jit(jax.vmap(lambda c, X, Y: ja.refine_resection(c, X, Y)))(start, pb.X, pb.Y)
    assert ref.cost.dtype == jnp.float32 and ref.camera.R.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(ref.cost), np.asarray(alg.cost[:, 0]), rtol=1e-3)
