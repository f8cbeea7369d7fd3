"""Metrics: ABSOR alignment, E_S / E_R / E_T, reprojection errors."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxaffine as ja
from jaxaffine import metrics, synth


def _similarity(rng, reflect):
    a = rng.uniform(0, 2 * np.pi)
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if reflect:
        Q = Q @ np.diag([1.0, -1.0])
    return rng.uniform(0.5, 2.0), Q, rng.normal(size=2)


def test_absor_recovers_similarity_with_and_without_reflection(rng):
    S = rng.normal(size=(12, 2))
    for reflect in (False, True):
        s, Q, t = _similarity(rng, reflect)
        T = s * S @ Q.T + t
        sim = jax.jit(metrics.absor_2d)(jnp.asarray(S), jnp.asarray(T))
        np.testing.assert_allclose(sim.scale, s, rtol=1e-12)
        np.testing.assert_allclose(sim.Q, Q, atol=1e-12)
        np.testing.assert_allclose(sim.apply(jnp.asarray(S)), T, atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(np.asarray(sim.lift)), 1.0, atol=1e-12)
    # without reflections a reflected copy cannot be aligned exactly
    s, Q, t = _similarity(rng, True)
    T = s * S @ Q.T + t
    rot_only = metrics.absor_2d(jnp.asarray(S), jnp.asarray(T), reflection=False)
    assert np.linalg.det(np.asarray(rot_only.Q)) > 0.999
    assert np.abs(np.asarray(rot_only.apply(jnp.asarray(S))) - T).max() > 1e-3


def test_structure_error_picks_best_valid_slot(rng):
    S = rng.normal(size=(10, 2)) * 100
    s, Q, t = _similarity(rng, True)
    good = s * S @ Q.T + t
    bad = good + rng.normal(size=good.shape) * 10
    cands = jnp.stack([jnp.asarray(bad), jnp.asarray(good)])
    e, idx, all_e = metrics.structure_error(cands, jnp.asarray(S))
    assert int(idx) == 1 and float(e) < 1e-10 and float(all_e[0]) > 1
    e, idx, _ = metrics.structure_error(cands, jnp.asarray(S), valid=jnp.asarray([True, False]))
    assert int(idx) == 0 and float(e) > 1
    e, _, _ = metrics.structure_error(cands, jnp.asarray(S), valid=jnp.asarray([False, False]))
    assert np.isinf(float(e))


def test_structure_error_weights_leave_out_points(rng):
    """Zero weights leave points out of the alignment and of the mean: the error equals the
    error on the other points alone, however wrong the left-out points are."""
    S = rng.normal(size=(12, 2)) * 100
    s, Q, t = _similarity(rng, True)
    est = (S - t) @ Q / s + rng.normal(size=S.shape)
    w = np.ones(12)
    w[:3] = 0
    wrong = est.copy()
    wrong[:3] = 1e4 * rng.normal(size=(3, 2))
    e_w, _, _ = metrics.structure_error(jnp.asarray(wrong), jnp.asarray(S), weights=jnp.asarray(w))
    e_sub, _, _ = metrics.structure_error(jnp.asarray(est[3:]), jnp.asarray(S[3:]))
    e_all, _, _ = metrics.structure_error(jnp.asarray(wrong), jnp.asarray(S))
    np.testing.assert_allclose(float(e_w), float(e_sub), rtol=1e-10)
    assert float(e_all) > 20 * float(e_sub)


def test_pose_errors_zero_in_a_transformed_gauge(rng):
    sc = synth.planar_sfm_scene(jax.random.key(3), N=10, M=4, sigma_n=0.0)
    # an estimate in another gauge: S_est = Qᵀ (S - t) / s, cameras adjusted to match
    s, Q, t = _similarity(rng, True)
    S = np.asarray(sc.S)
    S_est = ((S - t) @ Q) / s
    L = np.eye(3)
    L[:2, :2] = Q
    L[2, 2] = np.linalg.det(Q)
    R_est = np.asarray(sc.R) @ L  # R_est L^T = R_true
    t3 = np.concatenate([t, [0.0]])
    k_est = s * np.asarray(sc.k)  # y = k_est R_est[:2] (s_est, 0) + t_est
    t_est = np.asarray(sc.t) + np.einsum("mij,j->mi", np.asarray(sc.R)[:, :2, :], t3) * np.asarray(sc.k)[:, None]
    Y = k_est[:, None, None] * np.einsum("mij,nj->mni", R_est[:, :2, :2], S_est) + t_est[:, None, :]
    np.testing.assert_allclose(Y, np.asarray(sc.Y), atol=1e-9)
    sim = metrics.absor_2d(jnp.asarray(S_est), sc.S)
    wrong = R_est * np.asarray(ja._core.rotations.FLIP)
    pairs = jnp.stack([jnp.asarray(wrong), jnp.asarray(R_est)], axis=1)
    E_R, E_T, per_view = metrics.pose_errors(pairs, jnp.asarray(t_est), sc.R, sc.t, sim, k_est=jnp.asarray(k_est))
    assert float(E_R) < 1e-6 and float(E_T) < 1e-9
    assert per_view.shape == (4,)


def test_reprojection_errors(rng):
    pb = synth.resection_problem(jax.random.key(1), m=8, model="weak_perspective", sigma=1.0)
    e = metrics.reprojection_error(pb.camera, pb.X, pb.Y)
    np.testing.assert_allclose(e, np.sum((np.asarray(pb.Y_clean) - np.asarray(pb.Y)) ** 2), rtol=1e-12)
    w = jnp.asarray([1.0] * 4 + [0.0] * 4)
    ew = metrics.reprojection_error(pb.camera, pb.X, pb.Y, w)
    np.testing.assert_allclose(ew, np.sum((np.asarray(pb.Y_clean) - np.asarray(pb.Y))[:4] ** 2), rtol=1e-12)
    np.testing.assert_allclose(metrics.rms_reprojection_error(pb.camera, pb.X, pb.Y, w), np.sqrt(ew / 4), rtol=1e-12)
    sc = synth.planar_sfm_scene(jax.random.key(2), N=6, M=3, sigma_n=1.0)
    e_sfm = metrics.sfm_reprojection_error(sc.R, sc.t, sc.S, sc.Y, sc.visible, sc.k)
    np.testing.assert_allclose(e_sfm, np.sum((np.asarray(sc.Y) - np.asarray(sc.Y_clean)) ** 2), rtol=1e-12)


def test_rotation_error_deg_batched():
    R = ja.random_rotation(jax.random.key(0), shape=(5,))
    Rz = ja._core.rotations.rot_z(jnp.deg2rad(jnp.asarray([1.0, 2.0, 3.0, 4.0, 5.0])))
    np.testing.assert_allclose(metrics.rotation_error_deg(R, R @ Rz), [1, 2, 3, 4, 5], rtol=1e-12)
