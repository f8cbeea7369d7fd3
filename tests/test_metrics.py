"""Metrics: ABSOR alignment, E_S / E_R / E_T, reprojection errors.

One program computes every metric this file reads (tests/_programs/core.py `metrics`,
called once by the module fixture); the NumPy references of tests/_reference.py agree."""

import numpy as np
import pytest
from _programs import core
from _programs import psfm as PF
from _reference import np_absor_2d, np_rot_z, np_structure_error

from jaxaffine._core.rotations import FLIP


def _similarity(rng, reflect):
    a = rng.uniform(0, 2 * np.pi)
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if reflect:
        Q = Q @ np.diag([1.0, -1.0])
    return rng.uniform(0.5, 2.0), Q, rng.normal(size=2)


@pytest.fixture(scope="module")
def computed():
    rng = np.random.default_rng(20261212)
    inputs, facts = {}, {}
    # ABSOR with a reflection; a reflected copy without reflections
    S = rng.normal(size=(12, 2))
    s, Q, t = _similarity(rng, True)
    inputs["S"], inputs["T"] = S, s * S @ Q.T + t
    facts["absor"] = (s, Q, t)
    s2, Q2, t2 = _similarity(rng, True)
    inputs["Tr"] = s2 * S @ Q2.T + t2
    # E_S: the best valid slot
    S12 = rng.normal(size=(10, 2)) * 100
    s3, Q3, t3 = _similarity(rng, True)
    good = s3 * S12 @ Q3.T + t3
    bad = good + rng.normal(size=good.shape) * 10
    inputs["cands"], inputs["S12"] = np.stack([bad, good]), S12
    # weights leave points out
    Sw = rng.normal(size=(10, 2)) * 100
    s4, Q4, t4 = _similarity(rng, True)
    est = (Sw - t4) @ Q4 / s4 + rng.normal(size=Sw.shape)
    w = np.ones(10)
    w[:3] = 0
    wrong = est.copy()
    wrong[:3] = 1e4 * rng.normal(size=(3, 2))
    inputs.update(Sw=Sw, wrong12=wrong, est12=est, S12_sub=Sw[3:], est_sub=est[3:], w12=w)
    # pose errors in a transformed gauge
    sc = {k: v[0] for k, v in vars(PF.scenes(3, 1, PF.M, PF.N, sigma_n=0.0)).items()}
    s5, Q5, t5 = _similarity(rng, True)
    Sg = sc["S"]
    S_est = ((Sg - t5) @ Q5) / s5
    L = np.eye(3)
    L[:2, :2] = Q5
    L[2, 2] = np.linalg.det(Q5)
    R_est = sc["R"] @ L  # R_est L^T = R_true
    k_est = s5 * sc["k"]
    t_est = sc["t"] + np.einsum("mij,j->mi", sc["R"][:, :2, :], np.r_[t5, 0.0]) * sc["k"][:, None]
    facts["gauge"] = (k_est, R_est, S_est, t_est, sc)
    inputs.update(
        sc_S=Sg,
        S_est=S_est,
        pairs=np.stack([R_est * FLIP, R_est], axis=1),
        t_est=t_est,
        sc_R=sc["R"],
        sc_t=sc["t"],
        k_est=k_est,
    )
    # reprojection errors
    R = np_rot_z(0.3)
    X8 = np.c_[rng.normal(size=(8, 2)) * 50, np.zeros(8)]
    Yc8 = 0.8 * X8 @ R[:2].T + np.asarray([1.0, 2.0])
    Y8 = Yc8 + rng.normal(size=Yc8.shape)
    inputs.update(
        cam_R=R,
        cam_t=np.asarray([1.0, 2.0]),
        cam_s=np.asarray(0.8),
        X8=X8,
        Y8=Y8,
        Yc8=Yc8,
        w8=np.r_[np.ones(4), np.zeros(4)],
    )
    scn = {k: v[0] for k, v in vars(PF.scenes(2, 1, PF.M, PF.N, sigma_n=1.0)).items()}
    facts["sfm"] = scn
    # rotation errors
    R5 = np.stack([np_rot_z(0.1 * i) @ np.eye(3) for i in range(5)])
    Rz = np.stack([np_rot_z(np.deg2rad(a)) for a in (1.0, 2.0, 3.0, 4.0, 5.0)])
    inputs.update(R5=R5, Rz=Rz, sfm=(scn["R"], scn["t"], scn["S"], scn["Y"], scn["visible"], scn["k"]))
    return inputs, facts, core.metrics_program()(**inputs)


def test_absor_recovers_similarity_with_and_without_reflection(computed):
    i, facts, out = computed
    s, Q, t = facts["absor"]
    scale, Qe, applied, lift = out["absor"]
    np.testing.assert_allclose(scale, s, rtol=1e-12)
    np.testing.assert_allclose(Qe, Q, atol=1e-12)
    np.testing.assert_allclose(applied, i["T"], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(lift), 1.0, atol=1e-12)
    # the NumPy reference agrees
    ref = np_absor_2d(i["S"], i["T"])
    np.testing.assert_allclose(ref[1], Q, atol=1e-12)
    # without reflections a reflected copy cannot be aligned exactly
    Qr, applied_r = out["absor_rotation_only"]
    assert np.linalg.det(Qr) > 0.999
    assert np.abs(applied_r - i["Tr"]).max() > 1e-3


def test_structure_error_picks_best_valid_slot(computed):
    _, _, out = computed
    e, idx, all_e = out["structure_error"]
    assert int(idx) == 1 and float(e) < 1e-10 and float(all_e[0]) > 1
    e, idx, _ = out["structure_error_valid"]
    assert int(idx) == 0 and float(e) > 1
    e, _, _ = out["structure_error_none"]
    assert np.isinf(float(e))


def test_structure_error_weights_leave_out_points(computed):
    """Zero weights leave points out of the alignment and of the mean: the error equals the
    error on the other points alone, however wrong the left-out points are."""
    i, facts, out = computed
    np.testing.assert_allclose(float(out["weighted"]), float(out["subset"]), rtol=1e-10)
    assert float(out["unweighted"]) > 20 * float(out["subset"])
    ref = np_structure_error(i["est_sub"][None], i["S12_sub"])[0]
    np.testing.assert_allclose(float(out["subset"]), ref, rtol=1e-10)


def test_pose_errors_zero_in_a_transformed_gauge(computed):
    _, facts, out = computed
    k_est, R_est, S_est, t_est, sc = facts["gauge"]
    Y = k_est[:, None, None] * np.einsum("mij,nj->mni", R_est[:, :2, :2], S_est) + t_est[:, None, :]
    np.testing.assert_allclose(Y, sc["Y"], atol=1e-9)
    E_R, E_T, per_view = out["pose_errors"]
    assert float(E_R) < 1e-6 and float(E_T) < 1e-9
    assert per_view.shape == (PF.M,)


def test_reprojection_errors(computed):
    i, facts, out = computed
    r = i["Y8"] - i["Yc8"]
    np.testing.assert_allclose(out["reprojection"], np.sum(r**2), rtol=1e-12)
    ew = np.sum(r[:4] ** 2)
    np.testing.assert_allclose(out["reprojection_weighted"], ew, rtol=1e-12)
    np.testing.assert_allclose(out["rms"], np.sqrt(ew / 4), rtol=1e-12)
    sc = facts["sfm"]
    np.testing.assert_allclose(out["sfm_reprojection"], np.sum((sc["Y"] - sc["Y_clean"]) ** 2), rtol=1e-12)


def test_rotation_error_deg_batched(computed):
    _, _, out = computed
    np.testing.assert_allclose(out["rotation_error_deg"], [1, 2, 3, 4, 5], rtol=1e-12)


def test_success_rate(computed):
    _, _, out = computed
    assert float(out["success_rate"]) == 75.0
