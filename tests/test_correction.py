"""Metric affine correction (Bartoli, Collins & Pizarro, CVIU 2015): optimality against stored brute-force minima,
the paper's closed-form costs, exact recovery, Table 1 ambiguities, gradients, dtypes."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxaffine as ja

REF = np.load(pathlib.Path(__file__).parent / "data" / "correction_reference.npz")
P_ALL, D_ALL, CAT = REF["P"], REF["d"], REF["category"]
NORM2 = np.sum(P_ALL**2, axis=(1, 2))
TOL = 1e-10 * np.maximum(1.0, NORM2)

SOLVERS = {
    "orthographic": jax.jit(jax.vmap(ja.correct_orthographic)),
    "weak_perspective": jax.jit(jax.vmap(ja.correct_weak_perspective)),
    "paraperspective": jax.jit(jax.vmap(ja.correct_paraperspective)),
}


def _solve(model, P, d=None):
    if model == "paraperspective":
        return SOLVERS[model](jnp.asarray(P), jnp.asarray(d))
    return SOLVERS[model](jnp.asarray(P))


def _paper_costs(P, d):
    """v_OR, v_WP (§3, §4) and v_PP (end of §5.1.1, expanded form) from numpy SVDs."""
    Up, sp, _ = np.linalg.svd(P)
    v_or = (sp[:, 0] - 1) ** 2 + (sp[:, 1] - 1) ** 2
    v_wp = (sp[:, 0] - sp[:, 1]) ** 2 / 2
    D = np.concatenate([np.broadcast_to(np.eye(2), (len(d), 2, 2)), d[:, :, None]], axis=2)
    Ud, sd, _ = np.linalg.svd(D)
    U = np.einsum("nji,njk->nik", Ud, Up)
    v_pp = (
        (sd[:, 1] * sp[:, 0] - sd[:, 0] * sp[:, 1]) ** 2 * U[:, 1, 1] ** 2
        + (sd[:, 0] * sp[:, 0] - sd[:, 1] * sp[:, 1]) ** 2 * U[:, 0, 1] ** 2
    ) / np.sum(sd**2, axis=1)
    return {"orthographic": v_or, "weak_perspective": v_wp, "paraperspective": v_pp}


def _cost(P, R, scale, d):
    Rbar = R[:, :2, :] + d[:, :, None] * R[:, None, 2, :]
    return np.sum((P - scale[:, None, None] * Rbar) ** 2, axis=(1, 2))


def test_reference_covers_the_required_cases():
    assert len(P_ALL) >= 2000
    for cat in [
        "generic",
        "scaled",
        "near_rank1_1e-12",
        "rank1",
        "equal_sv",
        "zero",
        "metric_noise_0",
        "metric_noise_100",
    ]:
        assert np.sum(CAT == cat) >= 100
    assert np.sum(np.all(D_ALL == 0, axis=1)) >= 500 and np.sum(np.abs(D_ALL).max(1) > 5) >= 100


@pytest.mark.parametrize("model", list(SOLVERS))
def test_cost_is_the_brute_force_global_minimum_and_the_papers_closed_form(model):
    d = D_ALL if model == "paraperspective" else np.zeros_like(D_ALL)
    res = _solve(model, P_ALL, d)
    R, scale, cost = (np.asarray(x) for x in (res.R, res.scale, res.cost))
    # the returned cost is the cost of the returned camera, which is metric
    assert np.max(np.abs(cost - _cost(P_ALL, R, scale, d)) / np.maximum(1, NORM2)) < 1e-13
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-12
    assert np.max(np.abs(np.linalg.det(R) - 1)) < 1e-12
    assert np.all(scale >= 0)
    bf = REF[{"orthographic": "cost_or", "weak_perspective": "cost_wp", "paraperspective": "cost_pp"}[model]]
    assert np.all(np.abs(cost - bf) <= TOL), np.max(np.abs(cost - bf) / np.maximum(1, NORM2))
    paper = _paper_costs(P_ALL, d)[model]
    assert np.all(np.abs(cost - paper) <= TOL), np.max(np.abs(cost - paper) / np.maximum(1, NORM2))


@pytest.mark.parametrize("model", list(SOLVERS))
def test_exact_metric_cameras_are_recovered(model):
    n = 300
    key = jax.random.key(11)
    pb = ja.synth.batch(ja.synth.affine_camera_problem, key, n, model=model, log10_scale_range=(-3.0, 3.0))
    res = _solve(model, pb.P, pb.d)
    assert np.max(np.abs(np.asarray(res.R) - np.asarray(pb.R))) < 1e-10
    np.testing.assert_allclose(np.asarray(res.scale), np.asarray(pb.scale), rtol=1e-11)
    assert np.all(np.asarray(res.result == ja.RESULTS.successful))


def test_paraperspective_with_zero_direction_is_weak_perspective(rng):
    P = jnp.asarray(rng.normal(size=(50, 2, 3)))
    a = _solve("weak_perspective", P)
    b = _solve("paraperspective", P, jnp.zeros((50, 2)))
    np.testing.assert_allclose(a.R, b.R, atol=1e-13)
    np.testing.assert_allclose(a.scale, b.scale, rtol=1e-13)
    np.testing.assert_allclose(a.cost, b.cost, atol=1e-12)


# ---------------------------------------------------------------------------------
# result codes and the ambiguities of Table 1


def _names(res):
    return ja.result_names(res.result)


@pytest.mark.parametrize("model", list(SOLVERS))
def test_result_codes(model):
    d = D_ALL if model == "paraperspective" else np.zeros_like(D_ALL)
    res = _solve(model, P_ALL, d)
    names = np.asarray(_names(res))
    rank = np.asarray(res.rank)
    assert set(names[CAT == "zero"]) == {"rank_deficient"} and set(rank[CAT == "zero"]) == {0}
    assert set(names[CAT == "rank1"]) == {"ambiguous"} and set(rank[CAT == "rank1"]) == {1}
    for cat in ["generic", "equal_sv", "near_rank1_1e-12", "metric_noise_0"]:
        assert set(names[CAT == cat]) == {"successful"}, cat
    bad = np.asarray(P_ALL[:3]).copy()
    bad[0, 0, 0] = np.nan
    bad[1, 1, 2] = np.inf
    dd = np.zeros((3, 2))
    dd[2, 0] = np.nan
    res = _solve(model, bad, dd)
    expect = ["nonfinite_input", "nonfinite_input"] + (
        ["nonfinite_input"] if model == "paraperspective" else ["successful"]
    )
    assert _names(res) == expect
    for leaf in (res.R, res.scale, res.cost):
        assert np.all(np.isfinite(np.asarray(leaf)))


def _member_costs(model, P, d, res, thetas):
    Rs = ja.correction_family(res, jnp.asarray(thetas))
    scale = np.broadcast_to(np.asarray(res.scale), len(thetas))
    return _cost(np.broadcast_to(P, (len(thetas), 2, 3)), np.asarray(Rs), scale, np.broadcast_to(d, (len(thetas), 2)))


@pytest.mark.parametrize("model", list(SOLVERS))
def test_rank1_family_members_are_all_optimal_and_others_are_not(model, rng):
    solve = {"orthographic": ja.correct_orthographic, "weak_perspective": ja.correct_weak_perspective}
    thetas = np.linspace(-np.pi, np.pi, 13)
    for _ in range(20):
        P = np.outer(rng.normal(size=2), rng.normal(size=3))
        d = rng.normal(size=2) if model == "paraperspective" else np.zeros(2)
        res = ja.correct_paraperspective(P, d) if model == "paraperspective" else solve[model](P)
        assert ja.result_name(res.result) == "ambiguous"
        costs = _member_costs(model, P, d, res, thetas)
        np.testing.assert_allclose(costs, float(res.cost), atol=1e-12 * max(1, np.sum(P**2)))
        # the members are distinct rotations
        Rs = np.asarray(ja.correction_family(res, jnp.asarray(thetas)))
        assert np.abs(Rs[3] - Rs[6]).max() > 0.1
        # rotating about an axis orthogonal to the family axis increases the cost
        perp = np.cross(np.asarray(res.axis), rng.normal(size=3))
        perp /= np.linalg.norm(perp)
        R_off = np.asarray(res.R) @ np.asarray(ja.so3_exp(jnp.asarray(0.3 * perp)))
        c_off = _cost(P[None], R_off[None], np.asarray(res.scale)[None], d[None])[0]
        assert c_off > float(res.cost) + 1e-6


@pytest.mark.parametrize("model", list(SOLVERS))
def test_rank2_is_unique_and_rank0_is_unrecoverable(model, rng):
    solve = {"orthographic": ja.correct_orthographic, "weak_perspective": ja.correct_weak_perspective}
    for P in [rng.normal(size=(2, 3)), 2.5 * np.asarray(ja.random_rotation(jax.random.key(2)))[:2]]:
        d = rng.normal(size=2) if model == "paraperspective" else np.zeros(2)
        res = ja.correct_paraperspective(P, d) if model == "paraperspective" else solve[model](P)
        np.testing.assert_array_equal(np.asarray(res.axis), 0.0)
        np.testing.assert_allclose(ja.correction_family(res, 1.0), res.R)
        # strict minimum: every small rotation increases the cost
        for _ in range(10):
            w = rng.normal(size=3)
            R2 = np.asarray(res.R) @ np.asarray(ja.so3_exp(jnp.asarray(1e-3 * w / np.linalg.norm(w))))
            c2 = _cost(P[None], R2[None], np.asarray(res.scale)[None], d[None])[0]
            assert c2 > float(res.cost)
    Z = np.zeros((2, 3))
    d = rng.normal(size=2) if model == "paraperspective" else np.zeros(2)
    res = ja.correct_paraperspective(Z, d) if model == "paraperspective" else solve[model](Z)
    assert ja.result_name(res.result) == "rank_deficient" and float(res.scale) == (
        1.0 if model == "orthographic" else 0.0
    )
    Rs = np.asarray(ja.random_rotation(jax.random.key(5), shape=(10,)))
    c = _cost(np.zeros((10, 2, 3)), Rs, np.full(10, float(res.scale)), np.broadcast_to(d, (10, 2)))
    np.testing.assert_allclose(c, float(res.cost))  # every rotation is optimal


# ---------------------------------------------------------------------------------
# gradients


def _outputs(model):
    if model == "paraperspective":
        return lambda P, d: (lambda r: (r.R, r.scale, r.cost))(ja.correct_paraperspective(P, d))
    fn = ja.correct_orthographic if model == "orthographic" else ja.correct_weak_perspective
    return lambda P: (lambda r: (r.R, r.scale, r.cost))(fn(P))


@pytest.mark.parametrize("model", list(SOLVERS))
def test_check_grads_random_and_equal_singular_values(model, rng):
    f = _outputs(model)
    R = np.asarray(ja.random_rotation(jax.random.key(3)))
    random = [P for P in rng.normal(size=(20, 2, 3)) if np.linalg.cond(P) < 5][:3]
    # central differences with a small step: the finite-difference error (third derivative
    # times step²) grows like 1 / σ₂² and would otherwise dominate the comparison
    kw = dict(order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6, eps=1e-6)
    for P in random + [1.7 * R[:2], R[:2]]:
        args = (jnp.asarray(P),) if model != "paraperspective" else (jnp.asarray(P), jnp.asarray(rng.normal(size=2)))
        check_grads(jax.jit(f), args, **kw)
    if model == "paraperspective":
        for P in random[:2] + [1.7 * R[:2]]:
            check_grads(jax.jit(f), (jnp.asarray(P), jnp.zeros(2)), **kw)


@pytest.mark.parametrize("model", list(SOLVERS))
def test_gradients_finite_for_every_rank2_reference_input(model):
    keep = np.isin(
        CAT,
        [
            "generic",
            "scaled",
            "near_rank1_1e-4",
            "near_rank1_1e-8",
            "near_rank1_1e-12",
            "equal_sv_one",
            "equal_sv",
            "nearly_equal_sv",
            "metric_noise_0",
            "metric_noise_50",
        ],
    )
    P = jnp.asarray(P_ALL[keep])
    d = jnp.asarray(D_ALL[keep])
    f = _outputs(model)
    args = (P, d) if model == "paraperspective" else (P,)
    jf = jax.jit(jax.vmap(jax.jacfwd(f, argnums=tuple(range(len(args))))))(*args)
    jr = jax.jit(jax.vmap(jax.jacrev(f, argnums=tuple(range(len(args))))))(*args)
    for leaf in jax.tree.leaves((jf, jr)):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_cost_gradient_is_the_envelope_gradient(rng):
    # at the optimum, d cost / dP = 2 (P - α [I d] R) (the solution's own variation cancels)
    P = jnp.asarray(rng.normal(size=(2, 3)))
    d = jnp.asarray(rng.normal(size=2))
    res = ja.correct_paraperspective(P, d)
    g = jax.grad(lambda P: ja.correct_paraperspective(P, d).cost)(P)
    np.testing.assert_allclose(g, 2 * (P - res.matrix), atol=1e-10)


# ---------------------------------------------------------------------------------
# jit / vmap / dtypes / shapes


@pytest.mark.parametrize("model", list(SOLVERS))
def test_jit_eager_vmap_loop(model):
    P, d = P_ALL[::100], D_ALL[::100]
    batched = _solve(model, P, d)
    s = np.linalg.svd(P, compute_uv=False)
    for i in range(len(P)):
        eager = (
            ja.correct_paraperspective(P[i], d[i])
            if model == "paraperspective"
            else (ja.correct_orthographic if model == "orthographic" else ja.correct_weak_perspective)(P[i])
        )
        # R is ill-conditioned near rank 1 (different rounding moves it by eps σ₁/σ₂)
        if s[i, 1] > 1e-3 * s[i, 0]:
            np.testing.assert_allclose(np.asarray(eager.R), np.asarray(batched.R[i]), atol=1e-12)
        np.testing.assert_allclose(float(eager.cost), float(batched.cost[i]), atol=1e-12 * max(1, NORM2[::100][i]))
        assert ja.result_name(eager.result) == ja.result_name(jax.tree.map(lambda x: x[i], batched.result))  # noqa: B023


FLOAT32_TOL = {"R": 2e-4, "scale": 2e-6, "cost": 2e-5}  # documented in the README


@pytest.mark.parametrize("model", list(SOLVERS))
def test_float32_within_documented_tolerance(model):
    keep = np.isin(CAT, ["generic", "metric_noise_10", "metric_noise_50", "equal_sv"])
    P, d = P_ALL[keep], D_ALL[keep] if model == "paraperspective" else np.zeros_like(D_ALL[keep])
    r64 = _solve(model, P, d)
    r32 = _solve(model, P.astype(np.float32), d.astype(np.float32))
    assert r32.R.dtype == jnp.float32 and r32.cost.dtype == jnp.float32
    scale = np.maximum(1, NORM2[keep])
    assert np.max(np.abs(np.asarray(r32.R) - np.asarray(r64.R))) < FLOAT32_TOL["R"]
    assert (
        np.max(np.abs(np.asarray(r32.scale) - np.asarray(r64.scale)) / np.maximum(1, np.asarray(r64.scale)))
        < FLOAT32_TOL["scale"]
    )
    assert np.max(np.abs(np.asarray(r32.cost) - np.asarray(r64.cost)) / scale) < FLOAT32_TOL["cost"]


def test_shape_errors_name_the_argument(without_jaxtyping):
    with pytest.raises(ValueError, match=r"`P` must have shape \(2, 3\)"):
        ja.correct_orthographic(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"`d` must have shape \(2,\)"):
        ja.correct_paraperspective(np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(TypeError, match="complex"):
        ja.correct_weak_perspective(np.zeros((2, 3), np.complex64))
