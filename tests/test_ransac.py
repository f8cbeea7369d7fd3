"""ransac_resection: gross outliers, batches under vmap, padding, degenerate samples,
perspective lifting and refinement."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja
from jaxaffine import synth

B, M = 40, 30


def _with_outliers(Y, rng, fraction=0.4, spread=200.0):
    Y = np.asarray(Y).copy()
    out = rng.random(Y.shape[:2]) < fraction
    Y[out] += rng.uniform(-spread, spread, (int(out.sum()), 2))
    return jnp.asarray(Y), out


def _closer_error(R2, R_true):
    """(B,) the rotation error (deg) of the closer of two solutions (B, 2, 3, 3)."""
    e = jax.vmap(lambda R, Rt: ja.metrics.rotation_error_deg(R, Rt[None]))(R2, R_true)
    return np.asarray(e).min(1)


SOLVERS = {
    "orthographic": lambda X, Y, w, d: ja.resect_orthographic(X, Y, w),
    "weak_perspective": lambda X, Y, w, d: ja.resect_weak_perspective(X, Y, w),
    "paraperspective": lambda X, Y, w, d: ja.resect_paraperspective(X, Y, d, w),
}


@pytest.mark.parametrize("model", list(SOLVERS))
def test_forty_percent_outliers_under_vmap(model, rng):
    """Acceptance: inlier precision and recall ≥ 0.95 and a median rotation error within
    1.5× the inlier-only solve, per affine model, on a vmapped batch."""
    pb = synth.batch(synth.resection_problem, jax.random.key(0), B, m=M, model=model, sigma=0.5, min_tilt_deg=10.0)
    Y, out = _with_outliers(pb.Y, rng)
    d = pb.camera.d if model == "paraperspective" else jnp.zeros((B, 2))
    keys = jax.random.split(jax.random.key(1), B)

    def one(X, Y, k, d):
        kw = {"d": d} if model == "paraperspective" else {}
        return ja.ransac_resection(X, Y, k, model=model, threshold=2.0, **kw)

    res = jax.jit(jax.vmap(one))(pb.X, Y, keys, d)
    assert bool(jnp.all(res.result == ja.RESULTS.successful))
    inl, truth = np.asarray(res.inliers), ~out
    precision = (inl & truth).sum() / inl.sum()
    recall = (inl & truth).sum() / truth.sum()
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    np.testing.assert_array_equal(np.asarray(res.n_inliers), inl.sum(1))
    oracle = jax.vmap(SOLVERS[model])(pb.X, Y, jnp.asarray(truth, Y.dtype), d)
    e_ransac = np.median(_closer_error(res.solutions.R, pb.camera.R))
    e_oracle = np.median(_closer_error(oracle.R, pb.camera.R))
    assert e_ransac <= 1.5 * e_oracle, (e_ransac, e_oracle)
    # the camera is one of the two refit solutions
    Rc = np.asarray(res.camera.R)
    Rs = np.asarray(res.solutions.R)
    assert np.all(np.min(np.abs(Rs - Rc[:, None]).max((-1, -2)), 1) < 1e-12)


def test_perspective_lift_and_refine(rng):
    pb = synth.batch(synth.perspective_resection_problem, jax.random.key(2), 16, m=M, sigma=0.5)
    Y, out = _with_outliers(pb.Y, rng, spread=150.0)
    keys = jax.random.split(jax.random.key(3), 16)
    K = pb.camera.K
    res = jax.vmap(lambda X, Y, k, K: ja.ransac_resection(X, Y, k, model="perspective", threshold=2.0, K=K))(
        pb.X, Y, keys, K
    )
    inl, truth = np.asarray(res.inliers), ~out
    assert (inl & truth).sum() / inl.sum() >= 0.95 and (inl & truth).sum() / truth.sum() >= 0.95
    assert isinstance(res.camera, ja.PerspectiveCamera)
    # perspective refinement resolves the planar ambiguity: the camera itself is accurate
    err = np.asarray(ja.metrics.rotation_error_deg(res.camera.R, pb.camera.R))
    t_err = np.linalg.norm(np.asarray(res.camera.t - pb.camera.t), axis=-1) / np.linalg.norm(
        np.asarray(pb.camera.t), axis=-1
    )
    assert np.median(err) < 1.0 and np.median(t_err) < 0.01, (np.median(err), np.median(t_err))
    # inlier residuals are below the threshold under the returned camera
    r = np.linalg.norm(np.asarray(jax.vmap(lambda c, X: c.project(X))(res.camera, pb.X)) - np.asarray(Y), axis=-1)
    assert np.all(r[inl] < 2.0) and np.all(r[~inl] >= 2.0)


def test_deterministic_padding_and_errors(rng):
    pb = synth.resection_problem(jax.random.key(4), m=M, model="weak_perspective", sigma=0.5)
    Y, _ = _with_outliers(pb.Y[None], rng)
    Y = Y[0]
    a = ja.ransac_resection(pb.X, Y, jax.random.key(5), model="weak_perspective", threshold=2.0)
    b = ja.ransac_resection(pb.X, Y, jax.random.key(5), model="weak_perspective", threshold=2.0)
    np.testing.assert_array_equal(np.asarray(a.inliers), np.asarray(b.inliers))
    np.testing.assert_array_equal(np.asarray(a.camera.R), np.asarray(b.camera.R))
    # padding: 10 extra rows of garbage (NaN) with zero weight change nothing
    Xp = jnp.concatenate([pb.X, jnp.full((10, 3), jnp.nan)])
    Yp = jnp.concatenate([Y, jnp.full((10, 2), 1e6)])
    wp = jnp.concatenate([jnp.ones(M), jnp.zeros(10)])
    c = ja.ransac_resection(Xp, Yp, jax.random.key(5), model="weak_perspective", threshold=2.0, weights=wp)
    assert c.result == ja.RESULTS.successful
    assert not np.any(np.asarray(c.inliers)[M:])
    assert int(c.n_inliers) == int(a.n_inliers)
    # colinear model points: every sample is degenerate
    Xc = jnp.stack([jnp.linspace(0, 1, M), 2 * jnp.linspace(0, 1, M), jnp.zeros(M)], -1)
    bad = ja.ransac_resection(Xc, Y, jax.random.key(5), model="weak_perspective", threshold=2.0)
    assert bad.result == ja.RESULTS.degenerate_points
    assert np.all(np.isfinite(np.asarray(bad.camera.R)))
    # a present NaN point is reported
    Yn = Y.at[3, 0].set(jnp.nan)
    assert (
        ja.ransac_resection(pb.X, Yn, jax.random.key(5), model="weak_perspective", threshold=2.0).result
        == ja.RESULTS.nonfinite_input
    )
    with pytest.raises(ValueError, match="`model`"):
        ja.ransac_resection(pb.X, Y, jax.random.key(0), model="affine", threshold=2.0)
    with pytest.raises(ValueError, match="`K`"):
        ja.ransac_resection(pb.X, Y, jax.random.key(0), model="perspective", threshold=2.0)
    with pytest.raises(ValueError, match="`d`"):
        ja.ransac_resection(pb.X, Y, jax.random.key(0), model="paraperspective", threshold=2.0)
    with pytest.raises(ValueError, match="`X`"):
        ja.ransac_resection(pb.X[:2], Y[:2], jax.random.key(0), model="weak_perspective", threshold=2.0)


def test_float32():
    pb = synth.resection_problem(jax.random.key(6), m=M, model="orthographic", sigma=0.5, dtype=jnp.float32)
    res = ja.ransac_resection(pb.X, pb.Y, jax.random.key(0), model="orthographic", threshold=2.0)
    assert res.camera.R.dtype == jnp.float32 and res.result == ja.RESULTS.successful
    assert int(res.n_inliers) == M
