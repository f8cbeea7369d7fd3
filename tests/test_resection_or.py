"""Orthographic planar resection (Bartoli & Collins, JMIV 2018, §4): global optimality against stored
brute-force minima (including near-frontal views and frontal squares), the stable
sextic, noise-free recovery, degeneracies, gradients, dtypes."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _reference import pose_loss as _pose_loss
from jax.test_util import check_grads

import jaxaffine as ja
from jaxaffine import synth
from jaxaffine._resection.orthographic import sextic_coefficients, sextic_real_roots

REF = np.load(pathlib.Path(__file__).parent / "data" / "resection_reference.npz")
SEL = REF["model"] == "orthographic"
OR = {k: REF[k][SEL] for k in REF.files}

SOLVE = jax.jit(jax.vmap(lambda X, Y, w: ja.resect_orthographic(X, Y, w)))


def _groups():
    for m in np.unique(OR["m"]):
        sel = OR["m"] == m
        yield m, sel, OR["X"][sel][:, :m], OR["Y"][sel][:, :m], OR["w"][sel][:, :m]


def test_reference_covers_the_required_cases():
    assert len(OR["m"]) >= 2000
    assert set(np.unique(OR["m"])) >= {3, 4, 5, 10, 20, 50}
    for g in ("tilt_0_80", "tilt_0_2", "frontal", "frontal_square"):
        assert np.sum(OR["group"] == g) >= 50, g
    assert np.max(OR["noise"]) == 2.5
    assert np.max(OR["tilt"]) > np.deg2rad(79) and np.sum(OR["tilt"] < np.deg2rad(2)) >= 500


def test_cost_is_the_brute_force_global_minimum_in_every_case():
    failures = []
    for m, sel, X, Y, w in _groups():
        res = SOLVE(jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w))
        cost = np.asarray(res.cost)
        bf = OR["cost_bf"][sel]
        scale = np.sum((Y - Y.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        tol = 1e-9 * bf + 1e-13 * scale
        bad = ~(np.abs(cost[:, 0] - bf) <= tol)
        failures += [(m, OR["group"][sel][i], (cost[i, 0] - bf[i]) / scale[i]) for i in np.where(bad)[0]]
        np.testing.assert_allclose(cost[:, 1], cost[:, 0], rtol=1e-9, atol=1e-12 * scale.max())
    assert not failures, failures[:10]


def test_solutions_are_rotations_and_stationary():
    loss = _pose_loss("orthographic")
    grad = jax.jit(jax.vmap(jax.grad(loss), in_axes=(None, 0)))
    for _m, _sel, X, Y, w in _groups():
        res = SOLVE(jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w))
        R = np.asarray(res.R)
        assert np.max(np.abs(np.linalg.det(R) - 1)) < 1e-12
        assert np.max(np.abs(np.einsum("nkji,nkjl->nkil", R, R) - np.eye(3))) < 1e-12
        scale = np.sum((Y - Y.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        for i in range(2):
            data = (
                res.R[:, i],
                res.t[:, i],
                res.scale[:, i],
                jnp.asarray(X),
                jnp.asarray(Y),
                jnp.asarray(w),
                jnp.zeros((len(X), 2)),
                jnp.ones(len(X)),
            )
            g = np.asarray(grad(jnp.zeros(5), data))
            assert np.max(np.abs(g[:, :3]) / (scale[:, None] + 1e-300)) < 1e-7
            assert np.max(np.abs(g[:, 3:]) / np.sqrt(scale + 1e-300)[:, None]) < 1e-7


@pytest.mark.parametrize("tilt", [(5.0, 80.0), (0.5, 2.0), (0.01, 0.011)])
def test_noise_free_rotation_recovery(tilt):
    lo, hi = tilt
    pb = synth.batch(
        synth.resection_problem,
        jax.random.key(21),
        300,
        m=6,
        model="orthographic",
        min_tilt_deg=lo,
        max_tilt_deg=hi,
        translation_sigma=10.0,
    )
    res = SOLVE(pb.X, pb.Y, jnp.ones((300, 6)))
    err = np.minimum(*[np.asarray(ja.rotation_angle_deg(res.R[:, i], pb.camera.R)) for i in range(2)])
    assert np.max(err) < 1e-6, (tilt, np.max(err))
    assert np.all(np.asarray(res.result == ja.RESULTS.successful))


def test_known_scale_is_used():
    pb = synth.batch(
        synth.resection_problem, jax.random.key(22), 100, m=5, model="orthographic", scale=0.37, min_tilt_deg=5.0
    )
    res = jax.jit(jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y, scale=0.37)))(pb.X, pb.Y)
    np.testing.assert_allclose(np.asarray(res.scale), 0.37)
    err = np.minimum(*[np.asarray(ja.rotation_angle_deg(res.R[:, i], pb.camera.R)) for i in range(2)])
    assert np.max(err) < 1e-7
    assert np.max(np.asarray(res.cost)) < 1e-16 * 1e4


def test_frontal_square_leading_coefficient_vanishes():
    # a square seen frontally (σ₁ = σ₂, similarity image): c₆ = 0, the O(2) case wins
    S = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * 50
    a = 0.3
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Y = S @ Rz[:2].T + np.array([3.0, 4.0])
    res = ja.resect_orthographic(S, Y)
    assert float(res.cost[0]) < 1e-18 * np.sum(Y**2)
    # exactly frontal, noise-free: the tilt θ enters the data only through 1 - cos θ, so
    # float64 data determine it to ~sqrt(2 eps) rad ≈ 1e-6° (README); the in-plane angle
    # is determined to rounding
    for k in range(2):
        assert float(ja.rotation_angle_deg(res.R[k], jnp.asarray(Rz))) < 3e-6
        np.testing.assert_allclose(np.asarray(res.R[k])[:2, :2], Rz[:2, :2], atol=1e-12)
        assert abs(np.linalg.det(np.asarray(res.R[k])) - 1) < 1e-12


def test_sextic_roots_and_frontal_limit():
    # the real-root isolation finds every root numpy finds in the admissible range
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v, k = rng.normal(size=3) * 0.3
        D = rng.uniform(0.1, 1.0)
        c = np.asarray(sextic_coefficients(jnp.asarray(u), jnp.asarray(v), jnp.asarray(k * k), jnp.asarray(D)))
        beta, valid = map(np.asarray, sextic_real_roots(jnp.asarray(c)))
        ref = np.roots(c[::-1])
        ref = np.sort(ref[(np.abs(ref.imag) < 1e-10) & (ref.real >= -1)].real)
        got = beta[:6][valid[:6]]
        for r in ref:
            assert np.min(np.abs(got - r)) < 1e-8 * max(1, abs(r))
    # frontal limit: u = v = k = 0 gives (1 - D)² β⁴ (β + 2)(β + 2D)
    D = 0.4
    c = np.asarray(sextic_coefficients(jnp.zeros(()), jnp.zeros(()), jnp.zeros(()), jnp.asarray(D)))
    ref = np.polynomial.polynomial.polyfromroots([0, 0, 0, 0, -2, -2 * D]) * (1 - D) ** 2
    np.testing.assert_allclose(c, ref, atol=1e-14)


def test_degenerate_input():
    pb = synth.resection_problem(jax.random.key(23), m=6, model="orthographic", sigma=0.5)
    X, Y = np.asarray(pb.X), np.asarray(pb.Y)
    col = X.copy()
    col[:, 1] = 2 * col[:, 0]
    nan = Y.copy()
    nan[0, 1] = np.nan
    f = jax.jit(lambda X, Y, w: ja.resect_orthographic(X, Y, w))
    for Xc, Yc, w, name in [
        (X, Y, np.array([1.0, 1, 0, 0, 0, 0]), "degenerate_points"),
        (col, Y, np.ones(6), "degenerate_points"),
        (X, nan, np.ones(6), "nonfinite_input"),
    ]:
        res = f(jnp.asarray(Xc), jnp.asarray(Yc), jnp.asarray(w))
        assert ja.result_name(res.result) == name
        assert all(np.all(np.isfinite(np.asarray(x))) for x in (res.R, res.t, res.cost))


BRANCH = {k: jax.jit(lambda X, Y, k=k: (lambda r: (r.R[k], r.t[k]))(ja.resect_orthographic(X, Y))) for k in (0, 1)}


def test_check_grads_on_each_branch_and_finite_at_frontal():
    pb = synth.resection_problem(jax.random.key(24), m=6, model="orthographic", sigma=1.0, min_tilt_deg=20.0)
    for k in (0, 1):
        check_grads(BRANCH[k], (pb.X, pb.Y), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5)
    fr = synth.resection_problem(jax.random.key(25), m=5, model="orthographic", max_tilt_deg=0.0)
    J = jax.jit(
        lambda X, Y: (jax.jacfwd(BRANCH[0], argnums=(0, 1))(X, Y), jax.jacrev(BRANCH[1], argnums=(0, 1))(X, Y))
    )(fr.X, fr.Y)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(J))


def test_jit_eager_vmap_loop_and_padding():
    idx = np.where(OR["m"] == 5)[0][:8]
    X, Y, w = OR["X"][idx], OR["Y"][idx], OR["w"][idx]
    padded = SOLVE(jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w))
    plain = SOLVE(jnp.asarray(X[:, :5]), jnp.asarray(Y[:, :5]), jnp.asarray(w[:, :5]))
    np.testing.assert_allclose(np.asarray(padded.cost), np.asarray(plain.cost), rtol=1e-9, atol=1e-10)
    for i in range(len(idx)):
        eager = ja.resect_orthographic(X[i, :5], Y[i, :5])
        np.testing.assert_allclose(float(eager.cost[0]), float(plain.cost[i, 0]), rtol=1e-10, atol=1e-12)


FLOAT32_TOL_DEG = 5e-3  # rotation difference float32 vs float64, tilt ≥ 5° (README)


def test_float32_within_documented_tolerance():
    pb = synth.batch(
        synth.resection_problem, jax.random.key(26), 200, m=10, model="orthographic", sigma=1.0, min_tilt_deg=5.0
    )
    r64 = SOLVE(pb.X, pb.Y, jnp.ones((200, 10)))

    def f32(x):
        return jnp.asarray(x, jnp.float32)

    r32 = SOLVE(f32(pb.X), f32(pb.Y), jnp.ones((200, 10), jnp.float32))
    assert r32.R.dtype == jnp.float32
    e = np.minimum(
        *[np.asarray(ja.rotation_angle_deg(jnp.asarray(r32.R[:, 0], jnp.float64), r64.R[:, i])) for i in range(2)]
    )
    assert np.max(e) < FLOAT32_TOL_DEG
