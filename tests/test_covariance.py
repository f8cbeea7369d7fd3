"""Pose covariance (first-order propagation through the implicit Jacobian) and the
ambiguity-aware pose loss."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.special import logsumexp

import jaxaffine as ja
from jaxaffine import synth

REF = np.load(pathlib.Path(__file__).parent / "data" / "covariance_reference.npz")
MODELS = ("orthographic", "weak_perspective", "paraperspective")


def _solver(model, X, d=None, w=None):
    if model == "orthographic":
        return lambda Y: ja.resect_orthographic(X, Y, w)
    if model == "weak_perspective":
        return lambda Y: ja.resect_weak_perspective(X, Y, w)
    return lambda Y: ja.resect_paraperspective(X, Y, d, w)


def _kw(model, d):
    return {"d": d} if model == "paraperspective" else {}


def _nearest_slot(R_est, R_true):
    return int(np.argmin([float(ja.rotation_angle(R_est[i], R_true)) for i in range(2)]))


def test_reference_covers_the_acceptance_cases():
    assert int(REF["draws"]) >= 2000
    for model in MODELS:
        sel = REF["model"] == model
        assert sel.sum() >= 3
        assert np.all(REF["sigma"][sel] <= 0.5) and np.all(REF["m"][sel] >= 10)
        assert REF["tilt_deg"][sel].min() <= 20 and REF["tilt_deg"][sel].max() >= 60


@pytest.mark.parametrize("i", range(len(REF["model"])))
def test_covariance_matches_monte_carlo(i):
    """Trace of the rotation covariance within 10 % of 2,000-draw Monte Carlo (scipy LM on
    each draw, tests/data/make_covariance_reference.py); translation and scale too."""
    model = str(REF["model"][i])
    X, Y = jnp.asarray(REF[f"X_{i}"]), jnp.asarray(REF[f"Y_{i}"])
    cov = ja.pose_covariance(X, Y, model=model, sigma=float(REF["sigma"][i]), **_kw(model, jnp.asarray(REF["d"][i])))
    assert cov.result == ja.RESULTS.successful
    s = _nearest_slot(cov.solutions.R, REF["R"][i])
    assert float(ja.rotation_angle(cov.solutions.R[s], REF["R"][i])) < 1e-8  # noise-free data
    mc = REF[f"cov_{i}"]
    tr_lin, tr_mc = float(jnp.trace(cov.rotation[s])), float(np.trace(mc[:3, :3]))
    assert abs(tr_lin / tr_mc - 1) < 0.10, (model, tr_lin, tr_mc)
    assert abs(float(jnp.trace(cov.translation[s])) / np.trace(mc[3:5, 3:5]) - 1) < 0.10
    if model != "orthographic":
        assert abs(float(cov.scale[s]) / mc[5, 5] - 1) < 0.15
    else:
        assert float(cov.scale[s]) == 0 and cov.full.shape == (2, 5, 5)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize(
    "dtype, points", [(jnp.float64, "z=0 (m, 2)"), (jnp.float32, "z=0 (m, 2)"), (jnp.float64, "general plane (m, 3)")]
)
def test_moment_reduction_equals_the_full_jacobian(model, dtype, points):
    """Σ from the moments equals σ² J diag(1/w) Jᵀ with J = jacfwd of the public solver
    with respect to all image coordinates (non-uniform weights, one padded point), every
    entry of both slots (the z = 0 path mirrors slot 0 into slot 1)."""
    general = points.startswith("general")
    pb = synth.resection_problem(
        jax.random.key(3),
        m=11,
        model=model,
        sigma=0.5,
        min_tilt_deg=25,
        max_tilt_deg=50,
        general_plane=general,
        translation_sigma=20.0,
        dtype=dtype,
    )
    X = pb.X if general else pb.X[:, :2]
    d = pb.camera.d if model == "paraperspective" else None
    w = jnp.linspace(0.5, 2.0, 11, dtype=dtype).at[4].set(0)
    sigma = 0.7
    cov = ja.pose_covariance(X, pb.Y, model=model, sigma=sigma, weights=w, **_kw(model, d))
    solve = _solver(model, X, d, w)
    res = solve(pb.Y)
    JR, Jt, Js = jax.jacfwd(lambda Y: (solve(Y).R, solve(Y).t, solve(Y).scale))(pb.Y)
    A = jnp.einsum("sab,sac...->sbc...", res.R, JR)
    om = 0.5 * jnp.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], 1)
    J = jnp.concatenate([om, Jt] + ([] if model == "orthographic" else [Js[:, None]]), 1)  # (2, k, m, 2)
    inv_var = jnp.where(w > 0, 1 / jnp.where(w > 0, w, 1), 0)
    full = sigma**2 * jnp.einsum("spja,sqja,j->spq", J, J, inv_var)
    tol = 2e-4 if dtype == jnp.float32 else 1e-9
    sd = jnp.sqrt(jnp.diagonal(full, axis1=-2, axis2=-1))
    scale = sd[:, :, None] * sd[:, None, :]  # entries relative to sqrt(Σ_pp Σ_qq)
    assert jnp.max(jnp.abs(cov.full - full) / scale) <= tol, (model, points)
    assert cov.full.dtype == dtype
    np.testing.assert_allclose(cov.solutions.R, res.R, atol=1e-5 if dtype == jnp.float32 else 1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_frontal_and_degenerate_views_stay_finite(model):
    """Exactly frontal: finite (documented meaning: the branches' implicit tangents).
    Colinear model points: zeros and ``degenerate_points``."""
    pb = synth.resection_problem(jax.random.key(4), m=10, model=model, sigma=0.0, max_tilt_deg=0.0)
    d = pb.camera.d if model == "paraperspective" else None
    cov = ja.pose_covariance(pb.X, pb.Y, model=model, sigma=0.3, **_kw(model, d))
    assert bool(jnp.all(jnp.isfinite(cov.full)))
    assert float(jnp.trace(cov.translation[0])) > 0
    g = jax.grad(lambda Y: jnp.trace(ja.pose_covariance(pb.X, Y, model=model, sigma=0.3, **_kw(model, d)).rotation[0]))(
        pb.Y
    )
    assert bool(jnp.all(jnp.isfinite(g)))
    Xc = jnp.stack([jnp.linspace(-50.0, 50.0, 10), jnp.linspace(-20.0, 20.0, 10)], 1)
    bad = ja.pose_covariance(Xc, pb.Y, model=model, sigma=0.3, **_kw(model, d))
    assert bad.result == ja.RESULTS.degenerate_points
    assert float(jnp.max(jnp.abs(bad.full))) == 0


def test_covariance_is_vmap_and_jit_clean():
    pbs = synth.batch(synth.resection_problem, jax.random.key(5), 6, m=10, model="weak_perspective", sigma=0.5)
    batched = jax.jit(jax.vmap(lambda X, Y: ja.pose_covariance(X, Y, model="weak_perspective", sigma=0.5)))(
        pbs.X, pbs.Y
    )
    for b in range(6):
        one = ja.pose_covariance(pbs.X[b], pbs.Y[b], model="weak_perspective", sigma=0.5)
        np.testing.assert_allclose(batched.full[b], one.full, rtol=1e-10, atol=1e-16)


def test_covariance_errors_name_the_argument():
    X, Y = jnp.zeros((5, 2)), jnp.zeros((5, 2))
    with pytest.raises(ValueError, match="model"):
        ja.pose_covariance(X, Y, model="perspective", sigma=1.0)
    with pytest.raises(ValueError, match="`d`"):
        ja.pose_covariance(X, Y, model="paraperspective", sigma=1.0)
    with pytest.raises(ValueError, match="`scale`"):
        ja.pose_covariance(X, Y, model="weak_perspective", sigma=1.0, scale=2.0)
    with pytest.raises(ValueError, match="`sigma`"):
        ja.pose_covariance(X, Y, model="weak_perspective", sigma=jnp.ones(2))
    with pytest.raises(ValueError, match="Y"):
        ja.pose_covariance(X, jnp.zeros((4, 2)), model="weak_perspective", sigma=1.0)


# ----------------------------------------------------------------------------------
# ambiguity_loss


def _two_rotations(key):
    k1, k2 = jax.random.split(key)
    return ja.random_rotation(k1, (2,)), ja.random_rotation(k2)


def test_loss_is_the_closer_slot_and_the_soft_minimum_is_bounded():
    R, Rt = _two_rotations(jax.random.key(0))
    e = jnp.sum((R - Rt) ** 2, axis=(-1, -2))
    assert float(ja.ambiguity_loss(R, Rt)) == pytest.approx(float(e.min()))
    for tau in (1e-3, 0.1, 1.0):
        L = float(ja.ambiguity_loss(R, Rt, temperature=tau))
        assert e.min() <= L <= e.min() + tau * np.log(2) + 1e-12
        ref = -tau * (logsumexp(-np.asarray(e) / tau) - np.log(2))  # scipy's, stable
        assert L == pytest.approx(ref, rel=1e-10)
    # chordal error = 8 sin²(θ/2)
    th = ja.rotation_angle(R[0], Rt)
    assert float(e[0]) == pytest.approx(float(8 * jnp.sin(th / 2) ** 2), rel=1e-10)
    # an invalid slot takes the other slot's error
    L = ja.ambiguity_loss(R, Rt, valid=jnp.array([False, True]))
    assert float(L) == pytest.approx(float(e[1]))


@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_loss_gradients_match_finite_differences_away_from_ties(tau):
    R, Rt = _two_rotations(jax.random.key(1))
    w = jnp.asarray([0.1, -0.2, 0.3])

    def f(w, Rt):
        Rs = R @ ja.so3_exp(w)
        return ja.ambiguity_loss(Rs, Rt, temperature=tau)

    check_grads(f, (w, Rt), order=2, modes=["fwd", "rev"], eps=1e-5)


@pytest.mark.parametrize("model, tau", [("orthographic", 0.0), ("weak_perspective", 0.05), ("paraperspective", 0.0)])
def test_loss_through_the_solver_matches_finite_differences(model, tau):
    pb = synth.resection_problem(
        jax.random.key(2), m=10, model=model, sigma=0.5, min_tilt_deg=30, max_tilt_deg=50, translation_sigma=5.0
    )
    d = pb.camera.d if model == "paraperspective" else None
    solve = _solver(model, pb.X, d)

    def f(Y):
        return ja.ambiguity_loss(solve(Y), pb.camera.R, pb.camera.t, temperature=tau, translation_weight=1e-3)

    check_grads(f, (pb.Y,), order=1, modes=["fwd", "rev"], eps=1e-6)


@pytest.mark.parametrize("model, tau", [("orthographic", 0.05), ("weak_perspective", 0.0), ("paraperspective", 0.05)])
def test_loss_gradients_are_finite_at_ties_and_frontal_views(model, tau):
    """Exactly frontal problems (the two solutions coincide: a tie) and an exact tie of
    two distinct rotations (R* halfway on the geodesic)."""
    pbs = synth.batch(synth.resection_problem, jax.random.key(3), 4, m=10, model=model, sigma=0.0, max_tilt_deg=0.0)
    d = pbs.camera.d if model == "paraperspective" else None
    solve = jax.vmap(lambda X, Y, d: _solver(model, X, d)(Y))

    def loss(Y):
        return jnp.mean(ja.ambiguity_loss(solve(pbs.X, Y, d), pbs.camera.R, temperature=tau))

    g = jax.grad(loss)(pbs.Y)
    assert bool(jnp.all(jnp.isfinite(g)))
    # exact tie: R₀ = R* exp(+w), R₁ = R* exp(-w)
    Rt = ja.random_rotation(jax.random.key(9))
    w = jnp.asarray([0.2, -0.1, 0.05])

    def tie(w):
        R = jnp.stack([Rt @ ja.so3_exp(w), Rt @ ja.so3_exp(-w)])
        return ja.ambiguity_loss(R, Rt, temperature=tau)

    gt = jax.grad(tie)(w)
    # at the tie: the average of the two slots' gradients (both errors are 8 sin²(|w|/2))
    avg = jax.grad(lambda w: 0.5 * sum(jnp.sum((Rt @ ja.so3_exp(s * w) - Rt) ** 2) for s in (1, -1)))(w)
    assert bool(jnp.all(jnp.isfinite(gt)))
    np.testing.assert_allclose(gt, avg, rtol=1e-10)


def test_loss_errors_name_the_argument():
    with pytest.raises(ValueError, match="solutions"):
        ja.ambiguity_loss(jnp.zeros((3, 3)), jnp.eye(3))
    with pytest.raises(ValueError, match="R_true"):
        ja.ambiguity_loss(jnp.zeros((2, 3, 3)), jnp.eye(2))
    with pytest.raises(ValueError, match="t_true"):
        ja.ambiguity_loss(jnp.zeros((2, 3, 3)), jnp.eye(3), jnp.zeros(2))
