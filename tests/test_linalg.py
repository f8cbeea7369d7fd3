"""Closed-form small linear algebra against numpy/LAPACK, gradients, float32.

The programs: tests/_programs/linalg.py (every closed form in one batched program, float64
and float32; the dense routines at one shape each; their gradients in one check_grads
program); multi_sum against jnp.sum under every transformation, one program (the
`sums` fixture here)."""

import jax
import numpy as np
import pytest
from _programs import linalg as LA

from jaxaffine._numerics.sums import multi_sum_p

TOL = 1e-12  # relative to the matrix norm, float64


def _rel(err, ref):
    return np.max(err) / max(np.max(np.abs(ref)), 1e-300)


def _random_rotations(rng, n, d):
    Q, R = np.linalg.qr(rng.normal(size=(n, d, d)))
    return Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]


def _matrices_2x2(rng, n=4000):
    """Random, repeated singular values (scaled rotations and reflections), rank 1, zero."""
    gen = rng.normal(size=(n, 2, 2))
    Q = _random_rotations(rng, n, 2)
    rep = Q * rng.uniform(0.1, 10, size=(n, 1, 1))
    rank1 = rng.normal(size=(n, 2, 1)) * rng.normal(size=(n, 1, 2))
    zero = np.zeros((10, 2, 2))
    ident = np.tile(np.eye(2), (10, 1, 1))
    return {
        "random": gen,
        "repeated": rep,
        "rank1": rank1,
        "zero": zero,
        "identity": ident,
        "scaled": gen * 10.0 ** rng.uniform(-3, 3, size=(n, 1, 1)),
    }


def _matrices_2x3(rng, n=4000):
    gen = rng.normal(size=(n, 2, 3))
    V = _random_rotations(rng, n, 3)[:, :2, :]
    U = _random_rotations(rng, n, 2)
    rep = np.einsum("nij,njk->nik", U, V) * rng.uniform(0.1, 10, size=(n, 1, 1))
    rank1 = rng.normal(size=(n, 2, 1)) * rng.normal(size=(n, 1, 3))
    near1 = rank1 + 1e-9 * rng.normal(size=(n, 2, 3))
    return {"random": gen, "repeated": rep, "rank1": rank1, "near_rank1": near1, "zero": np.zeros((10, 2, 3))}


def _sym3(rng, n=20000):
    B = rng.normal(size=(n, 3, 3))
    R = _random_rotations(rng, n, 3)
    out = {"random": B + np.swapaxes(B, 1, 2)}
    for name, ev in {
        "double_top": [2.0, 2.0, 1.0],
        "double_bottom": [2.0, 1.0, 1.0],
        "cluster": [1.0, 1.0 + 1e-9, 2.0],
        "triple": [3.0, 3.0, 3.0],
        "near_triple": [3.0, 3.0 + 1e-10, 3.0 - 1e-10],
        "rank1": [5.0, 0.0, 0.0],
        "rank2": [5.0, 2.0, 0.0],
        "scaled": [1e6, 1.0, 1e-6],
        "negative": [-1.0, -1.0, -3.0],
    }.items():
        out[name] = np.einsum("nij,j,nkj->nik", R, np.asarray(ev), R)
    out["zero"] = np.zeros((10, 3, 3))
    out["diagonal"] = np.tile(np.diag([1.0, 2.0, 3.0]), (10, 1, 1))
    return out


def svd2(A, dtype=np.float64):
    return LA.closed(A22=A, dtype=dtype)["svd2"]


def svd2x3(A):
    return LA.closed(A23=A)["svd2x3"]


def polar2(A):
    return LA.closed(A22=A)["polar2"]


def eigh2(A):
    return LA.closed(A22=A)["eigh2"]


def eigh3(A, dtype=np.float64):
    return LA.closed(S33=A, dtype=dtype)["eigh3"]


def _check_svd(U, s, Vh, A, full_U=True):
    U, s, Vh = map(np.asarray, (U, s, Vh))
    s_ref = np.linalg.svd(A, compute_uv=False)
    scale = np.maximum(np.linalg.norm(A, axis=(1, 2)), 1e-300)[:, None]
    assert np.max(np.abs(s - s_ref) / scale) < TOL
    assert np.all(s[:, 0] >= s[:, 1]) and np.all(s >= 0)
    recon = np.einsum("nij,nj,njk->nik", U, s, Vh)
    assert np.max(np.abs(recon - A) / scale[:, :, None]) < TOL
    k = Vh.shape[1]
    assert np.max(np.abs(np.einsum("nij,nkj->nik", Vh, Vh) - np.eye(k))) < TOL
    assert np.max(np.abs(np.einsum("nji,njk->nik", U, U) - np.eye(2))) < TOL


@pytest.mark.parametrize("case", ["random", "repeated", "rank1", "zero", "identity", "scaled"])
def test_svd2_matches_lapack(rng, case):
    A = _matrices_2x2(rng)[case]
    _check_svd(*svd2(A), A)


def test_svd2_singular_vectors_match_lapack_when_distinct(rng):
    A = rng.normal(size=(2000, 2, 2))
    U, s, Vh = svd2(A)
    Ur, sr, Vhr = np.linalg.svd(A)
    gap = (sr[:, 0] - sr[:, 1]) / sr[:, 0]
    ok = gap > 1e-3
    # equal up to the sign of each singular pair
    M = np.abs(np.einsum("nji,njk->nik", U, Ur))[ok]
    assert np.max(np.abs(M - np.eye(2))) < 1e-9


@pytest.mark.parametrize("case", ["random", "repeated", "rank1", "near_rank1", "zero"])
def test_svd2x3_matches_lapack(rng, case):
    A = _matrices_2x3(rng)[case]
    _check_svd(*svd2x3(A), A)


def test_svd2x3_small_singular_value_keeps_relative_accuracy(rng):
    base = rng.normal(size=(500, 2, 1)) * rng.normal(size=(500, 1, 3))
    A = base + 1e-8 * rng.normal(size=(500, 2, 3))
    s = svd2x3(A)[1]
    s_ref = np.linalg.svd(A, compute_uv=False)
    assert np.max(np.abs(s[:, 1] - s_ref[:, 1]) / s_ref[:, 1]) < 1e-6


@pytest.mark.parametrize("case", ["random", "repeated", "rank1", "zero", "identity", "scaled"])
def test_polar2_matches_lapack(rng, case):
    A = _matrices_2x2(rng)[case]
    Q = polar2(A)
    assert np.max(np.abs(np.einsum("nji,njk->nik", Q, Q) - np.eye(2))) < TOL
    U, s, Vh = np.linalg.svd(A)
    full = s[:, 1] > 1e-9 * np.maximum(s[:, 0], 1e-300)
    ref = np.einsum("nij,njk->nik", U, Vh)
    if full.any():
        assert np.max(np.abs(Q - ref)[full]) < 1e-11
    # polar factor: Qᵀ A is symmetric positive semi-definite
    S = np.einsum("nji,njk->nik", Q, A)
    scale = np.maximum(np.linalg.norm(A, axis=(1, 2)), 1e-300)
    assert np.max(np.abs(S - np.swapaxes(S, 1, 2)).max(axis=(1, 2)) / scale) < TOL
    assert np.all(np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, 1, 2))) >= -TOL * scale[:, None])


def test_eigh_sym2_matches_lapack(rng):
    for name, A in _matrices_2x2(rng).items():
        M = A + np.swapaxes(A, 1, 2)
        w, V = eigh2(M)
        scale = np.maximum(np.abs(M).max(axis=(1, 2)), 1e-300)
        assert np.max(np.abs(w - np.linalg.eigvalsh(M)[:, ::-1]).max(1) / scale) < TOL, name
        recon = np.einsum("nij,nj,nkj->nik", V, w, V)
        assert np.max(np.abs(recon - M).max(axis=(1, 2)) / scale) < TOL, name
        assert np.max(np.abs(np.einsum("nji,njk->nik", V, V) - np.eye(2))) < TOL, name


@pytest.mark.parametrize(
    "case",
    [
        "random",
        "double_top",
        "double_bottom",
        "cluster",
        "triple",
        "near_triple",
        "rank1",
        "rank2",
        "scaled",
        "negative",
        "zero",
        "diagonal",
    ],
)
def test_eigh_sym3_matches_lapack(rng, case):
    A = _sym3(rng)[case]
    w, V = eigh3(A)
    w_ref = np.linalg.eigvalsh(A)[:, ::-1]
    scale = np.maximum(np.abs(w_ref).max(1), 1e-300)
    assert np.max(np.abs(w - w_ref).max(1) / scale) < TOL
    assert np.all(w[:, 0] >= w[:, 1]) and np.all(w[:, 1] >= w[:, 2])
    recon = np.einsum("nij,nj,nkj->nik", V, w, V)
    assert np.max(np.abs(recon - A).max(axis=(1, 2)) / scale) < TOL
    # orthonormal for every matrix of the batch: this is what catches a branch decision
    # evaluated inconsistently by different fused consumers (see _linalg.frozen)
    assert np.max(np.abs(np.einsum("nji,njk->nik", V, V) - np.eye(3))) < TOL


def test_eigh_sym3_eigenvectors_match_lapack_when_distinct(rng):
    A = _sym3(rng, 3000)["random"]
    w, V = eigh3(A)
    wr, Vr = np.linalg.eigh(A)
    Vr = Vr[:, :, ::-1]
    gaps = np.min(np.abs(np.diff(wr, axis=1)), axis=1) / np.abs(wr).max(1)
    ok = gaps > 1e-3
    M = np.abs(np.einsum("nji,njk->nik", V, Vr))[ok]
    assert np.max(np.abs(M - np.eye(3))) < 1e-9


def test_top_root_polynomial_matches_trigonometric_form():
    s = np.linspace(0.0, 1.0, 20001)
    t = LA.closed(s=s)["cubic"]
    ref = 2 * np.cos(np.arccos(s) / 3)
    assert np.max(np.abs(t - ref)) < 5e-15
    t32 = LA.closed(s=s, dtype=np.float32)["cubic"]
    assert np.max(np.abs(t32 - ref)) < 5e-7


def test_sqrtm_and_rank1(rng):
    A = rng.normal(size=(2000, 2, 2))
    M = np.einsum("nij,nkj->nik", A, A)
    x = rng.normal(size=(2000, 3))
    R1 = x[:, :, None] * x[:, None, :]
    R1[0] = 0  # the zero matrix factors to 0
    out = LA.closed(A22=M, S33=R1)
    S = out["sqrtm"]
    assert np.max(np.abs(np.einsum("nij,njk->nik", S, S) - M) / np.abs(M).max()) < 1e-12
    assert np.max(np.abs(S - np.swapaxes(S, 1, 2))) < 1e-14
    u = out["rank1"]
    assert np.max(np.abs(u[:, :, None] * u[:, None, :] - R1)) < 1e-12 * np.abs(R1).max()
    assert np.all(u[0] == 0)


# ---------------------------------------------------------------------------------
# gradients (one check_grads program: tests/_programs/linalg.py GRAD_FUNS)

IN_GENERAL_POSITION = [
    "svd2 values",
    "svd2 projector",
    "polar2",
    "svd2x3 values",
    "svd2x3 right projector",
    "eigh_sym2 values",
    "eigh_sym3 values",
    "eigh_sym3 projector",
    "sqrtm_psd2",
    "rank1_factor",
]


@pytest.fixture(scope="module")
def gradients():
    """Every gradient check of this file, one program evaluation."""
    rng = np.random.default_rng(20261212)
    R = np.asarray([[0.6, -0.8], [0.8, 0.6]])
    problems = {name: [(rng.normal(size=LA.GRAD_FUNS[name][1]),)] for name in IN_GENERAL_POSITION}
    # smooth at equal singular values: the polar factor and the matrix square root at 2R
    problems["polar2"].append((2.0 * R,))
    problems["sqrtm_psd2"].append((2.0 * R,))
    problems["top-2 eigenspace projector"] = [(0.5 * np.diag([2.0, 2.0, 1.0]),)]
    problems["eigenvalue sum"] = [(np.eye(3),)]
    degenerate = {
        "svd2 vectors": [np.eye(2), np.zeros((2, 2))],
        "svd2x3 right vectors": [np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.zeros((2, 3))],
        "eigh_sym3 vectors": [3.0 * np.eye(3), np.zeros((3, 3))],
        "eigh_sym2 vectors": [np.eye(2)],
        "polar2 sum": [np.zeros((2, 2))],
        "safe_norm": [np.zeros(3)],
        "safe_sqrt": [np.zeros(())],
    }
    problems.update({k: [(x,) for x in v] for k, v in degenerate.items()})
    # the top-2 SVD's rank-2 approximation, at the shapes of test_top_svd (padded)
    top = []
    for m, n, noise in TOP_CASES:
        A = rng.normal(size=(m, 2)) @ rng.normal(size=(2, n)) + noise * rng.normal(size=(m, n))
        top.append((LA._pad(A, LA.TOP),))
    problems["top_svd"] = top
    return LA.grads().evaluate(problems), list(degenerate)


@pytest.mark.parametrize("name", IN_GENERAL_POSITION)
def test_gradients_in_general_position(name, gradients):
    gradients[0].check(name, atol=1e-6, rtol=1e-6, only=[0])


def test_gradients_at_repeated_values_where_smooth(gradients):
    ev, _ = gradients
    # polar factor and matrix square root are smooth at equal singular values
    ev.check("polar2", atol=1e-6, rtol=1e-6, only=[1])
    ev.check("sqrtm_psd2", only=[1])
    # the projector onto the top-2 eigenspace is smooth at λ1 = λ2 > λ3
    ev.check("top-2 eigenspace projector", atol=1e-6, rtol=1e-6)
    # the sum of eigenvalues (trace) is smooth everywhere, even at a triple value
    ev.check("eigenvalue sum")


def test_gradients_finite_at_degenerate_points(gradients):
    """Reverse (gradient) and forward derivatives along a random direction are finite:
    a non-finite Jacobian entry would show in both."""
    ev, degenerate = gradients
    for name in degenerate:
        out = ev.outputs(name)
        for leaf in (out["vjp"], out["jvp"][1]):
            for x in leaf:
                assert np.all(np.isfinite(x)), name


def test_float32_accuracy(rng):
    A = rng.normal(size=(3000, 2, 2)).astype(np.float32)
    U, s, Vh = svd2(A, dtype=np.float32)
    assert s.dtype == np.float32
    assert np.max(np.abs(s - np.linalg.svd(A.astype(np.float64), compute_uv=False))) < 2e-5
    S = _sym3(rng, 3000)["random"].astype(np.float32)
    w, V = eigh3(S, dtype=np.float32)
    assert w.dtype == np.float32
    ref = np.linalg.eigvalsh(S.astype(np.float64))[:, ::-1]
    assert np.max(np.abs(w - ref) / np.abs(ref).max(1, keepdims=True)) < 5e-6
    assert np.max(np.abs(np.einsum("nji,njk->nik", V, V) - np.eye(3))) < 5e-6


def test_vmap_equals_a_loop_of_unbatched_programs(rng):
    """The batched program against one unbatched program per matrix (other fusions)."""
    S = _sym3(rng, 16)["random"]
    w_b, V_b = eigh3(S)
    s_b = svd2(S[:, :2, :2])[1]
    for i in range(16):
        (w, V), (_, s, _) = LA.single()(S[i], S[i, :2, :2])
        np.testing.assert_allclose(w, w_b[i], atol=1e-13)
        np.testing.assert_allclose(np.abs(V), np.abs(V_b[i]), atol=1e-10)
        np.testing.assert_allclose(s, s_b[i], atol=1e-13)


def test_frozen_is_identity_with_identity_gradient():
    x = np.asarray([1.0, -2.0, 3.0])
    f, fb = LA.closed(x3=x[None])["frozen"]
    np.testing.assert_array_equal(f[0], x)
    np.testing.assert_array_equal(fb[0], x > 0)
    # its derivative is the identity: the gradient of Σ frozen(v)² is 2 v
    name = "frozen square sum"
    ev = LA.grads().evaluate({name: [(x,)]}, cotangents={name: [(1.0,)]})
    np.testing.assert_array_equal(ev.outputs(name)["vjp"][0][0], 2 * x)


# ----------------------------------------------------------------------------------
# fixed-loop dense factorizations: Jacobi SVD, Cholesky, truncated SVD (planar SfM)


@pytest.mark.parametrize("shape", [(8, 4), (50, 2), (12, 6), (16, 16), (20, 3)])
def test_jacobi_svd_matches_lapack(rng, shape):
    """On the matrix zero-padded to the program's (50, 16): its singular values are the
    matrix's and zeros."""
    A = rng.normal(size=shape)
    A[:, -1] = A[:, 0] - 2 * A[:, 1]  # exactly rank-deficient
    Ap = LA._pad(A, LA.JACOBI)
    U, s, V = LA.dense_call(jacobi=Ap)["jacobi"]
    s0 = np.linalg.svd(Ap, compute_uv=False)
    assert np.max(np.abs(s - s0)) <= 64 * np.finfo(float).eps * s0[0]
    np.testing.assert_allclose(U * s[None, :] @ V.T, Ap, atol=1e-13 * s0[0])
    np.testing.assert_allclose(V.T @ V, np.eye(LA.JACOBI[1]), atol=1e-13)
    assert np.all(np.diff(s) <= 0)


def test_jacobi_singular_values_keep_absolute_accuracy_where_the_gram_matrix_does_not(rng):
    # σ₂/σ₁ = 1e-10: the eigenvalues of AᵀA lose it (rounding ~eps σ₁²); Jacobi keeps it
    Q1, _ = np.linalg.qr(rng.normal(size=(30, 2)))
    Q2, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    A = Q1 @ np.diag([1.0, 1e-10]) @ Q2.T
    s = LA.dense_call(sv=A)["singular_values"]
    assert abs(s[1] - 1e-10) <= 1e-14


def test_cholesky_solve_matches_numpy(rng):
    B = rng.normal(size=(12, 12))
    A = B @ B.T + 0.1 * np.eye(12)
    b = rng.normal(size=12)
    x = LA.dense_call(chol=(A, b))["cho_solve"]
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9)


TOP_CASES = [(16, 50, 1e-2), (16, 50, 0.0), (24, 10, 1e-3), (6, 3, 0.1), (16, 50, 1.0)]


@pytest.mark.parametrize("case", range(len(TOP_CASES)))
def test_top_svd_matches_lapack_and_its_gradient_checks(case, gradients):
    """On the matrix zero-padded to the program's (24, 50); the rank-2 approximation
    U S Vᵀ (sign- and rotation-invariant) passes check_grads, forward and reverse."""
    ev, _ = gradients
    (A,) = ev.rows["top_svd"][case][0]
    U, s, V, ritz = LA.dense_call(top=A)["top2"]
    U0, s0, _ = np.linalg.svd(A)
    assert np.max(np.abs(s - s0[:2])) <= 1e-14 * s0[0]
    np.testing.assert_allclose(U @ U.T, U0[:, :2] @ U0[:, :2].T, atol=1e-12)
    assert float(ritz) < 1e-12  # the accuracy check
    ev.check("top_svd", atol=1e-6, rtol=1e-6, only=[case])


# ----------------------------------------------------------------------------------
# multi_sum: sums over the points in one pass, against jnp.sum


@pytest.fixture(scope="module")
def sums():
    """multi_sum and jnp.sum under every transformation, one program."""
    rng = np.random.default_rng(20261212)
    a, ta = rng.normal(size=(2, LA.SUMS_B, LA.SUMS_M))
    b, tb = rng.normal(size=(2, LA.SUMS_M))
    out = LA.sums()(a, b, ta, tb)
    return out["multi"], out["ref"], (a, b)


@pytest.mark.parametrize(
    "name", ["value", "value axis 1", "jvp", "grad", "jacfwd", "hvp", "custom_jvp grad", "custom_jvp jvp"]
)
def test_multi_sum_matches_jnp_sum_under_transformations(sums, name):
    multi, ref, _ = sums
    jax.tree.map(lambda p, q: np.testing.assert_allclose(p, q, rtol=1e-13, atol=1e-13), multi[name], ref[name])


def test_multi_sum_values(sums):
    multi, _, (a, b) = sums
    cols = np.stack(np.broadcast_arrays(a, a * b, b * b, np.sin(b)), 1)  # (B, 4, m)
    np.testing.assert_allclose(multi["value"], cols.sum(-1), rtol=1e-14)


def test_multi_sum_batching_reduces_unbatched_operands_once():
    """Under vmap the columns of the unbatched operand are summed at their own shape
    (m,), never broadcast over the batch; the batched ones in one (B, m) reduction."""
    a, b = np.ones((LA.SUMS_B, LA.SUMS_M)), np.ones(LA.SUMS_M)
    jaxpr = jax.make_jaxpr(jax.vmap(LA.sums_multi, (0, None)))(a, b).jaxpr
    shapes = {tuple(v.aval.shape) for e in jaxpr.eqns if e.primitive is multi_sum_p for v in e.invars}
    assert shapes == {(LA.SUMS_M,), (LA.SUMS_B, LA.SUMS_M)}
    assert not any(
        e.primitive.name == "broadcast_in_dim" and tuple(e.outvars[0].aval.shape) == (LA.SUMS_B, LA.SUMS_M)
        for e in jaxpr.eqns
    )
