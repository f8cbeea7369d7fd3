"""The solver engine (`jaxaffine._core.lm`): the one Levenberg–Marquardt driver that the
structured refinements run, against optimistix's Levenberg–Marquardt on stored problems
(tests/data/make_lm_reference.py), and the one implicit-function derivative, against
central differences where the weights are continuous."""

import pathlib

import numpy as np
from _programs import engine as PE
from _programs import psfm as PF
from _reference import np_euler_zyx, np_rotation_angle_deg

import jaxaffine as ja

DATA = pathlib.Path(__file__).parent / "data"
LM_REF = np.load(DATA / "lm_reference.npz")
MISSING_REF = np.load(DATA / "psfm_missing_reference.npz")


def test_perspective_refinement_reaches_the_optimistix_minima():
    """From the same two closed-form starts of 100 stored problems (m = 10, weighted, σ up
    to 2 px), the perspective refinement and optimistix's Levenberg–Marquardt (500 steps,
    tolerances 1e-14) reach the same minima: the same cost to 1e-10 relative and the same
    rotation to 1e-5 degrees, or a lower cost."""
    X, Y, w, K = (LM_REF[f"persp_{k}"] for k in ("X", "Y", "w", "K"))
    X3 = np.concatenate([X, np.zeros(X.shape[:2] + (1,))], -1)
    Ks = np.broadcast_to(K, (X.shape[0], 3, 3))
    cost, R = PE.perspective()(LM_REF["persp_R0"], LM_REF["persp_t0"], X3, Y, w, Ks)
    ref = LM_REF["persp_cost"]
    rel = (cost - ref) / ref
    assert rel.max() <= 1e-10, (rel.max(), np.unravel_index(rel.argmax(), rel.shape))
    same = rel >= -1e-10
    ang = np_rotation_angle_deg(R[same], LM_REF["persp_R"][same])
    assert ang.max() < 1e-5, ang.max()
    assert same.mean() >= 0.99, same.mean()


def test_missing_data_refinement_reaches_the_optimistix_minima():
    """The missing-data factorization (its last step, the joint refinement) on the 30 + 20
    stored scenes (30 % missing, σ = 2) reaches optimistix's minimum from the ground truth
    to 1e-10 relative."""
    for M in (8, 4):
        fac = PF.factor(MISSING_REF[f"m{M}_Y"], MISSING_REF[f"m{M}_V"])
        ref = LM_REF[f"m{M}_cost"]
        rel = np.abs(fac.residual - ref) / ref
        assert rel.max() < 1e-10, (M, rel.max())


def _scene():
    Y, V = MISSING_REF["m4_Y"][3], MISSING_REF["m4_V"][3]
    fac = PF.factor(Y[None], V[None])
    return Y, V, fac


def test_weight_tangents_of_the_missing_data_refinement_match_central_differences():
    """The implicit derivative of the joint refinement's predicted image points with
    respect to continuous weights (0.5–1.5 on the seen entries, 0 on the hidden ones),
    against a central difference along a random direction of the seen entries."""
    Y, V, fac = _scene()
    rng = np.random.default_rng(4)
    M, N = V.shape
    MA, SA, t = fac.MA[0][:M], fac.SA[0][:N], fac.t[0][:M]
    F0 = np.concatenate([MA, t[:, :, None]], axis=2)
    w = np.where(V, rng.uniform(0.5, 1.5, V.shape), 0.0)
    dw = np.where(V, rng.normal(size=V.shape), 0.0)
    out, tangent, central = PE.weight_tangents()["affine"](F0, SA, Y, w, dw, 1e-5)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(tangent))
    scale = np.abs(central).max()
    assert scale > 1e-3  # the weights move the minimum
    np.testing.assert_allclose(tangent, central, atol=1e-6 * scale)


def test_weight_tangents_of_the_bundle_adjustment_match_central_differences():
    """The block-sparse bundle adjustment's implicit derivative with respect to continuous
    visibility weights, on its predicted image points (gauge-invariant), against a central
    difference along a random direction."""
    Y, V, fac = _scene()
    M, N = V.shape
    best = ja.psfm_orthographic(np.where(V[..., None], Y, 0), V)
    rng = np.random.default_rng(5)
    w = np.where(V, rng.uniform(0.5, 1.5, V.shape), 0.0)
    dw = np.where(V, rng.normal(size=V.shape), 0.0)
    R, t, k = np.asarray(best.R[0][:, 0]), np.asarray(best.t[0]), np.asarray(best.scale[0])
    out, tangent, central = PE.weight_tangents()["bundle"](np.asarray(best.S[0]), R, t, k, Y, w, dw, 1e-5)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(tangent))
    scale = np.abs(central).max()
    assert scale > 1e-3
    np.testing.assert_allclose(tangent, central, atol=1e-6 * scale)


def test_weight_tangents_of_the_resection_refinement_match_central_differences():
    """``refine_resection``'s implicit derivative with respect to continuous weights, two
    of them zero (padding: their tangent is zero, and finite), against a central
    difference along a random direction of the positive ones (step 1e-3: the refinement
    stops ~1e-12 from the minimum, which a smaller step would amplify)."""
    rng = np.random.default_rng(6)
    X = rng.normal(size=(12, 2))
    R = np_euler_zyx(0.3, -0.4, 0.2)
    Y = X @ R[:2, :2].T + 0.05 * rng.normal(size=(12, 2))
    w = np.concatenate([rng.uniform(0.5, 1.5, 10), np.zeros(2)])
    dw = np.concatenate([rng.normal(size=10), np.zeros(2)])
    out, tangent, central = PE.weight_tangents()["refine"](R, np.zeros(2), X, Y, w, dw, 1e-3)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(tangent))
    scale = np.abs(central).max()
    assert scale > 1e-3
    np.testing.assert_allclose(tangent, central, atol=1e-6 * scale)
