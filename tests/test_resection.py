"""Weak-perspective and paraperspective planar resection (Bartoli & Collins, JMIV 2018, §5): optimality
against stored brute-force minima, stationarity, recovery, degeneracies, padding,
gradients, dtypes."""

import pathlib

import jax
import jax.numpy as jnp
import jaxtyping
import numpy as np
import pytest
from _reference import pose_loss as _pose_loss
from _reference import table8
from jax.test_util import check_grads

import jaxaffine as ja
from jaxaffine import synth

REF = np.load(pathlib.Path(__file__).parent / "data" / "resection_reference.npz")
MODELS = ("weak_perspective", "paraperspective")


def _solver(model):
    if model == "weak_perspective":
        return lambda X, Y, d, w: ja.resect_weak_perspective(X, Y, w)
    return lambda X, Y, d, w: ja.resect_paraperspective(X, Y, d, w)


SOLVE = {m: jax.jit(jax.vmap(_solver(m))) for m in MODELS}


def _ref(model):
    sel = REF["model"] == model
    return {k: REF[k][sel] for k in REF.files}


def _by_m(ref):
    """Unpadded groups of equal m."""
    for m in np.unique(ref["m"]):
        sel = ref["m"] == m
        yield m, sel, ref["X"][sel][:, :m], ref["Y"][sel][:, :m], ref["d"][sel], ref["w"][sel][:, :m]


@pytest.mark.parametrize("model", MODELS)
def test_reference_covers_the_required_cases(model):
    ref = _ref(model)
    assert len(ref["m"]) >= 1000
    assert set(np.unique(ref["m"])) == {3, 4, 5, 10, 50}
    assert set(np.unique(ref["group"])) >= {"tilt_0_80", "tilt_0_2", "frontal"}
    assert np.max(ref["noise"]) == 2.0 and np.min(ref["noise"]) == 0.0


@pytest.mark.parametrize("model", MODELS)
def test_cost_is_the_brute_force_global_minimum(model):
    ref = _ref(model)
    for m, sel, X, Y, d, w in _by_m(ref):
        res = SOLVE[model](jnp.asarray(X), jnp.asarray(Y), jnp.asarray(d), jnp.asarray(w))
        cost = np.asarray(res.cost)
        bf = ref["cost_bf"][sel]
        scale = np.sum((Y - Y.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        tol = 1e-9 * bf + 1e-13 * scale
        assert np.all(cost[:, 0] <= bf + tol), (m, np.max((cost[:, 0] - bf) / scale))
        assert np.all(np.abs(cost[:, 0] - bf) <= tol), (m, np.max(np.abs(cost[:, 0] - bf) / scale))
        # both solutions have the same cost
        np.testing.assert_allclose(cost[:, 1], cost[:, 0], rtol=1e-9, atol=1e-12 * scale.max())
        assert np.all(np.asarray(res.valid))


@pytest.mark.parametrize("model", MODELS)
def test_both_solutions_are_stationary_points(model):
    ref = _ref(model)
    loss = _pose_loss(model)
    grad = jax.jit(jax.vmap(jax.grad(loss), in_axes=(None, 0)))
    for _m, _sel, X, Y, d, w in _by_m(ref):
        res = SOLVE[model](jnp.asarray(X), jnp.asarray(Y), jnp.asarray(d), jnp.asarray(w))
        scale = np.sum((Y - Y.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        for i in range(2):
            data = (
                res.R[:, i],
                res.t[:, i],
                res.scale[:, i],
                jnp.asarray(X),
                jnp.asarray(Y),
                jnp.asarray(w),
                jnp.asarray(d),
                jnp.ones(len(X)),
            )
            g = np.asarray(grad(jnp.zeros(6), data))
            # relative to the cost's natural scale: rotation gradients ~ Σ|y'|², t ~ √(Σ|y'|²)
            assert np.max(np.abs(g[:, :3]) / scale[:, None]) < 1e-8
            assert np.max(np.abs(g[:, 3:]) / np.sqrt(scale)[:, None]) < 1e-7


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("general_plane", [False, True])
def test_noise_free_ground_truth_is_recovered(model, general_plane):
    pb = synth.batch(
        synth.resection_problem, jax.random.key(4), 400, m=7, model=model, min_tilt_deg=5.0, general_plane=general_plane
    )
    d = pb.camera.d if model == "paraperspective" else jnp.zeros((400, 2))
    res = SOLVE[model](pb.X, pb.Y, d, jnp.ones((400, 7)))
    err = np.stack([np.asarray(ja.rotation_angle_deg(res.R[:, i], pb.camera.R)) for i in range(2)])
    best = np.argmin(err, axis=0)
    assert np.max(err.min(0)) < 1e-8
    t_best = np.asarray(res.t)[np.arange(400), best]
    np.testing.assert_allclose(t_best, np.asarray(pb.camera.t), atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.scale[:, 0]), np.asarray(pb.camera.scale), rtol=1e-11)
    assert np.all(np.asarray(res.result == ja.RESULTS.successful))


@pytest.mark.parametrize("model", MODELS)
def test_frontal_views_give_coinciding_solutions(model):
    """The branches meet when the plane is fronto-parallel in the aligned frame: facing the
    optical axis (weak-perspective), facing the projection direction (-d, 1)
    (paraperspective: R = R_d Rz, paper Table 8)."""
    pb = synth.batch(synth.resection_problem, jax.random.key(5), 100, m=6, model=model, max_tilt_deg=0.0)
    R_true, X, Y = pb.camera.R, pb.X, pb.Y
    d = pb.camera.d if model == "paraperspective" else jnp.zeros((100, 2))
    if model == "paraperspective":
        R_true = jax.vmap(lambda d, R: table8(d)[2] @ R)(d, pb.camera.R)
        cams = jax.vmap(ja.ParaperspectiveCamera)(R_true, pb.camera.t, pb.camera.scale, d)
        Y = jax.vmap(lambda c, X: c.project(X))(cams, X)
    res = SOLVE[model](X, Y, d, jnp.ones((100, 6)))
    # they coincide to the conditioning of the problem at a frontal view (√eps): the
    # tilt is the square root of a rounding-level gap, so the error is a few tens of
    # √eps radians (worst of 2,000 such problems: 3.3e-5°, with the first-wave
    # implementation and with this one alike)
    assert np.max(np.abs(np.asarray(res.R[:, 0] - res.R[:, 1]))) < 1e-6
    assert np.max(np.asarray(ja.rotation_angle_deg(res.R[:, 0], R_true))) < 5e-5


# ---------------------------------------------------------------------------------
# degenerate input, padding


def _result_names(res):
    return ja.result_names(res.result)


def _solve_and_grad(model):
    solve = _solver(model)

    def f(X, Y, d, w):
        res = solve(X, Y, d, w)
        g = jax.grad(lambda Y: jnp.sum(solve(X, Y, d, w).R) + jnp.sum(solve(X, Y, d, w).t))(Y)
        return res, g

    return jax.jit(f)


SOLVE_AND_GRAD = {m: _solve_and_grad(m) for m in MODELS}


@pytest.mark.parametrize("model", MODELS)
def test_degenerate_input_gives_result_codes_and_finite_outputs(model):
    pb = synth.resection_problem(jax.random.key(6), m=6, model=model, sigma=0.5)
    X, Y = np.asarray(pb.X), np.asarray(pb.Y)
    d = np.asarray(pb.camera.d) if model == "paraperspective" else np.zeros(2)
    ones = np.ones(6)
    cases = {}
    cases["two_effective"] = (X, Y, np.array([1.0, 1.0, 0, 0, 0, 0]))
    col = X.copy()
    col[:, 1] = 2 * col[:, 0]
    cases["colinear"] = (col, Y, ones)
    cases["coincident"] = (np.tile(X[:1], (6, 1)), Y, ones)
    nan = Y.copy()
    nan[2, 0] = np.nan
    cases["nan_image"] = (X, nan, ones)
    inf = X.copy()
    inf[1, 2] = np.inf
    cases["inf_model"] = (inf, Y, ones)
    badw = ones.copy()
    badw[3] = np.nan
    cases["nan_weight"] = (X, Y, badw)
    expect = {
        "two_effective": "degenerate_points",
        "colinear": "degenerate_points",
        "coincident": "degenerate_points",
        "nan_image": "nonfinite_input",
        "inf_model": "nonfinite_input",
        "nan_weight": "nonfinite_input",
    }
    for name, (Xc, Yc, w) in cases.items():
        res, g = SOLVE_AND_GRAD[model](jnp.asarray(Xc), jnp.asarray(Yc), jnp.asarray(d), jnp.asarray(w))
        assert _result_names(res) == [expect[name]], name
        for leaf in (res.R, res.t, res.scale, res.cost, g):
            assert np.all(np.isfinite(np.asarray(leaf))), name
        assert not np.any(np.asarray(res.valid)), name
    # fewer than three points at all
    res = _solver(model)(jnp.asarray(X[:2]), jnp.asarray(Y[:2]), jnp.asarray(d), None)
    assert _result_names(res) == ["degenerate_points"]
    assert all(np.all(np.isfinite(np.asarray(x))) for x in (res.R, res.t, res.scale, res.cost))
    # a NaN in a zero-weight (absent) point is ignored
    w = ones.copy()
    w[2] = 0.0
    res, _ = SOLVE_AND_GRAD[model](jnp.asarray(X), jnp.asarray(nan), jnp.asarray(d), jnp.asarray(w))
    assert _result_names(res) == ["successful"]


def test_shape_errors_name_the_argument(without_jaxtyping):
    X, Y = np.zeros((5, 3)), np.zeros((5, 2))
    with pytest.raises(ValueError, match=r"`X` must have shape \(m, 2\) or \(m, 3\)"):
        ja.resect_weak_perspective(np.zeros((5, 4)), Y)
    with pytest.raises(ValueError, match=r"`Y` must have shape \(5, 2\)"):
        ja.resect_weak_perspective(X, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"`weights` must have shape \(5,\)"):
        ja.resect_weak_perspective(X, Y, np.ones(4))
    with pytest.raises(ValueError, match=r"`d` must have shape \(2,\)"):
        ja.resect_paraperspective(X, Y, np.zeros(3))


@pytest.mark.parametrize("model", MODELS)
def test_padding_with_zero_weight_points_changes_nothing(model):
    ref = _ref(model)
    sel = (ref["m"] == 5)[:60]
    idx = np.where(ref["m"] == 5)[0][:60]
    X, Y, d, w = ref["X"][idx], ref["Y"][idx], ref["d"][idx], ref["w"][idx]  # padded to 50
    padded = SOLVE[model](jnp.asarray(X), jnp.asarray(Y), jnp.asarray(d), jnp.asarray(w))
    # junk in the padding must not matter either
    Xj = X.copy()
    Yj = Y.copy()
    Xj[:, 5:] = 1e6 * np.random.default_rng(0).normal(size=Xj[:, 5:].shape)
    Yj[:, 5:] = np.nan
    junk = SOLVE[model](jnp.asarray(Xj), jnp.asarray(Yj), jnp.asarray(d), jnp.asarray(w))
    plain = SOLVE[model](jnp.asarray(X[:, :5]), jnp.asarray(Y[:, :5]), jnp.asarray(d), jnp.asarray(w[:, :5]))
    for a in (padded, junk):
        np.testing.assert_allclose(np.asarray(a.R), np.asarray(plain.R), atol=1e-10)
        np.testing.assert_allclose(np.asarray(a.t), np.asarray(plain.t), atol=1e-8)
        np.testing.assert_allclose(np.asarray(a.cost), np.asarray(plain.cost), rtol=1e-9, atol=1e-9)
    assert sel.sum() >= 0


# ---------------------------------------------------------------------------------
# gradients, jit / vmap, float32


def _branch(model, slot):
    if model == "weak_perspective":
        return lambda X, Y, d: (lambda r: (r.R[slot], r.t[slot], r.scale[slot]))(ja.resect_weak_perspective(X, Y))
    return lambda X, Y, d: (lambda r: (r.R[slot], r.t[slot], r.scale[slot]))(ja.resect_paraperspective(X, Y, d))


BRANCH = {(m, k): jax.jit(_branch(m, k)) for m in MODELS for k in (0, 1)}


@pytest.mark.parametrize("model", MODELS)
def test_check_grads_on_each_branch(model):
    for seed, general in [(1, False), (2, True)]:
        pb = synth.resection_problem(
            jax.random.key(seed), m=6, model=model, sigma=1.0, min_tilt_deg=20.0, general_plane=general
        )
        d = pb.camera.d if model == "paraperspective" else jnp.zeros(2)
        for slot in (0, 1):
            check_grads(
                BRANCH[model, slot], (pb.X, pb.Y, d), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5
            )


@pytest.mark.parametrize("model", MODELS)
def test_gradients_finite_at_frontal_views(model):
    pb = synth.resection_problem(jax.random.key(3), m=5, model=model, max_tilt_deg=0.0)
    d = pb.camera.d if model == "paraperspective" else jnp.zeros(2)
    jacs = jax.jit(
        lambda X, Y, d: (
            jax.jacfwd(_branch(model, 0), argnums=(0, 1))(X, Y, d),
            jax.jacrev(_branch(model, 1), argnums=(0, 1))(X, Y, d),
        )
    )
    J = jacs(pb.X, pb.Y, d)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(J))


@pytest.mark.parametrize("model", MODELS)
def test_jit_eager_and_vmap_loop_agree(model):
    pb = synth.batch(synth.resection_problem, jax.random.key(8), 6, m=5, model=model, sigma=1.0)
    d = pb.camera.d if model == "paraperspective" else jnp.zeros((6, 2))
    batched = SOLVE[model](pb.X, pb.Y, d, jnp.ones((6, 5)))
    for i in range(6):
        eager = _solver(model)(pb.X[i], pb.Y[i], d[i], None)
        np.testing.assert_allclose(np.asarray(eager.R), np.asarray(batched.R[i]), atol=1e-11)
        np.testing.assert_allclose(np.asarray(eager.t), np.asarray(batched.t[i]), atol=1e-9)
        np.testing.assert_allclose(np.asarray(eager.cost), np.asarray(batched.cost[i]), rtol=1e-10)


FLOAT32_TOL_DEG = 2e-3  # rotation difference float32 vs float64, tilt ≥ 5° (README)


@pytest.mark.parametrize("model", MODELS)
def test_float32_within_documented_tolerance(model):
    pb = synth.batch(synth.resection_problem, jax.random.key(9), 300, m=10, model=model, sigma=1.0, min_tilt_deg=5.0)
    d = pb.camera.d if model == "paraperspective" else jnp.zeros((300, 2))
    r64 = SOLVE[model](pb.X, pb.Y, d, jnp.ones((300, 10)))

    def f32(x):
        return jnp.asarray(x, jnp.float32)

    r32 = jax.jit(jax.vmap(_solver(model)))(f32(pb.X), f32(pb.Y), f32(d), jnp.ones((300, 10), jnp.float32))
    assert r32.R.dtype == jnp.float32
    err = np.asarray(ja.rotation_angle_deg(jnp.asarray(r32.R, jnp.float64), r64.R))
    assert np.max(err) < FLOAT32_TOL_DEG
    np.testing.assert_allclose(np.asarray(r32.scale), np.asarray(r64.scale), rtol=1e-4)


def test_best_returns_a_camera():
    pb = synth.resection_problem(jax.random.key(1), m=5, model="paraperspective")
    res = ja.resect_paraperspective(pb.X, pb.Y, pb.camera.d)
    cam = res.best()
    assert isinstance(cam, ja.ParaperspectiveCamera)
    np.testing.assert_allclose(cam.project(pb.X), pb.Y, atol=1e-9)
    assert isinstance(ja.resect_weak_perspective(pb.X, pb.Y).camera(1), ja.WeakPerspectiveCamera)


def test_resect_dispatch_is_the_per_model_solvers():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(6, 2))
    Y = X @ np.array([[0.7, 0.2], [-0.1, 0.9]]).T + 0.01 * rng.normal(size=(6, 2))
    w = rng.uniform(0.5, 1.0, size=6)
    d = np.array([0.1, -0.2])
    pairs = {
        "orthographic": (ja.resect(X, Y, w, model="orthographic", scale=0.8), ja.resect_orthographic(X, Y, w, 0.8)),
        "weak_perspective": (ja.resect(X, Y, w, model="weak_perspective"), ja.resect_weak_perspective(X, Y, w)),
        "paraperspective": (ja.resect(X, Y, w, model="paraperspective", d=d), ja.resect_paraperspective(X, Y, d, w)),
    }
    cameras = {
        "orthographic": ja.OrthographicCamera,
        "weak_perspective": ja.WeakPerspectiveCamera,
        "paraperspective": ja.ParaperspectiveCamera,
    }
    for model, (a, b) in pairs.items():
        assert a.model == b.model == model
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        # one camera constructor: camera(i), cameras() and camera_for agree
        cam = ja.camera_for(model, a.R[1], a.t[1], a.scale[1], a.d)
        assert type(cam) is type(a.camera(1)) is cameras[model]
        both = a.cameras()
        np.testing.assert_allclose(np.asarray(both.project(X)[1]), np.asarray(cam.project(X)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(a.camera(1).project(X)), np.asarray(cam.project(X)), rtol=0, atol=1e-12)
    with pytest.raises(jaxtyping.TypeCheckError, match="model"):  # the Literal annotation, under the hook
        ja.resect(X, Y, model="perspective")


def test_resect_dispatch_errors(without_jaxtyping):
    X = np.random.default_rng(3).normal(size=(6, 2))
    d = np.array([0.1, -0.2])
    with pytest.raises(ValueError, match="`model` must be one of"):
        ja.resect(X, X, model="perspective")
    with pytest.raises(ValueError, match="`d` .* is required"):
        ja.resect(X, X, model="paraperspective")
    with pytest.raises(ValueError, match="`d` applies to model='paraperspective' only"):
        ja.resect(X, X, model="weak_perspective", d=d)
    with pytest.raises(ValueError, match="`scale` applies to model='orthographic' only"):
        ja.resect(X, X, model="paraperspective", d=d, scale=1.0)
    with pytest.raises(ValueError, match="`model` must be one of"):
        ja.camera_for("affine", np.eye(3), np.zeros(2), 1.0)
