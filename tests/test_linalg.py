"""Closed-form small linear algebra against numpy/LAPACK, gradients, float32."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxaffine._numerics import linalg as L
from jaxaffine.linalg import top_svd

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


svd2 = jax.jit(L.svd2)
svd2x3 = jax.jit(L.svd2x3)
polar2 = jax.jit(L.polar2)
eigh2 = jax.jit(L.eigh_sym2)
eigh3 = jax.jit(L.eigh_sym3)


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
    _check_svd(*svd2(jnp.asarray(A)), A)


def test_svd2_singular_vectors_match_lapack_when_distinct(rng):
    A = rng.normal(size=(2000, 2, 2))
    U, s, Vh = map(np.asarray, svd2(jnp.asarray(A)))
    Ur, sr, Vhr = np.linalg.svd(A)
    gap = (sr[:, 0] - sr[:, 1]) / sr[:, 0]
    ok = gap > 1e-3
    # equal up to the sign of each singular pair
    M = np.abs(np.einsum("nji,njk->nik", U, Ur))[ok]
    assert np.max(np.abs(M - np.eye(2))) < 1e-9


@pytest.mark.parametrize("case", ["random", "repeated", "rank1", "near_rank1", "zero"])
def test_svd2x3_matches_lapack(rng, case):
    A = _matrices_2x3(rng)[case]
    _check_svd(*svd2x3(jnp.asarray(A)), A)


def test_svd2x3_small_singular_value_keeps_relative_accuracy(rng):
    base = rng.normal(size=(500, 2, 1)) * rng.normal(size=(500, 1, 3))
    A = base + 1e-8 * rng.normal(size=(500, 2, 3))
    s = np.asarray(svd2x3(jnp.asarray(A))[1])
    s_ref = np.linalg.svd(A, compute_uv=False)
    assert np.max(np.abs(s[:, 1] - s_ref[:, 1]) / s_ref[:, 1]) < 1e-6


@pytest.mark.parametrize("case", ["random", "repeated", "rank1", "zero", "identity", "scaled"])
def test_polar2_matches_lapack(rng, case):
    A = _matrices_2x2(rng)[case]
    Q = np.asarray(polar2(jnp.asarray(A)))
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
        w, V = map(np.asarray, eigh2(jnp.asarray(M)))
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
    w, V = map(np.asarray, eigh3(jnp.asarray(A)))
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
    w, V = map(np.asarray, eigh3(jnp.asarray(A)))
    wr, Vr = np.linalg.eigh(A)
    Vr = Vr[:, :, ::-1]
    gaps = np.min(np.abs(np.diff(wr, axis=1)), axis=1) / np.abs(wr).max(1)
    ok = gaps > 1e-3
    M = np.abs(np.einsum("nji,njk->nik", V, Vr))[ok]
    assert np.max(np.abs(M - np.eye(3))) < 1e-9


def test_top_root_polynomial_matches_trigonometric_form():
    s = np.linspace(0.0, 1.0, 20001)
    t = np.asarray(L._cubic_top_root(jnp.asarray(s)))
    ref = 2 * np.cos(np.arccos(s) / 3)
    assert np.max(np.abs(t - ref)) < 5e-15
    t32 = np.asarray(L._cubic_top_root(jnp.asarray(s, jnp.float32)))
    assert np.max(np.abs(t32 - ref)) < 5e-7


def test_sqrtm_and_rank1(rng):
    A = rng.normal(size=(2000, 2, 2))
    M = np.einsum("nij,nkj->nik", A, A)
    S = np.asarray(jax.jit(L.sqrtm_psd2)(jnp.asarray(M)))
    assert np.max(np.abs(np.einsum("nij,njk->nik", S, S) - M) / np.abs(M).max()) < 1e-12
    assert np.max(np.abs(S - np.swapaxes(S, 1, 2))) < 1e-14
    x = rng.normal(size=(2000, 3))
    R1 = x[:, :, None] * x[:, None, :]
    u = np.asarray(jax.jit(L.rank1_factor)(jnp.asarray(R1)))
    assert np.max(np.abs(u[:, :, None] * u[:, None, :] - R1)) < 1e-12 * np.abs(R1).max()
    assert np.all(np.asarray(L.rank1_factor(jnp.zeros((3, 3)))) == 0)


# ---------------------------------------------------------------------------------
# gradients


def _sym(x):
    return x + x.T


GRAD_FUNS = {
    "svd2 values": lambda A: L.svd2(A)[1],
    "svd2 projector": lambda A: (lambda U, s, Vh: jnp.outer(U[:, 0], Vh[0]))(*L.svd2(A)),
    "polar2": L.polar2,
    "svd2x3 values": lambda P: L.svd2x3(P)[1],
    "svd2x3 right projector": lambda P: (lambda U, s, Vh: Vh.T @ Vh)(*L.svd2x3(P)),
    "eigh_sym2 values": lambda M: L.eigh_sym2(_sym(M))[0],
    "eigh_sym3 values": lambda M: L.eigh_sym3(_sym(M))[0],
    "eigh_sym3 projector": lambda M: (lambda w, V: jnp.outer(V[:, 0], V[:, 0]))(*L.eigh_sym3(_sym(M))),
    "sqrtm_psd2": lambda A: L.sqrtm_psd2(A @ A.T),
    "rank1_factor": lambda x: L.rank1_factor(jnp.outer(x, x)),
}
SHAPES = {
    "svd2x3 values": (2, 3),
    "svd2x3 right projector": (2, 3),
    "eigh_sym3 values": (3, 3),
    "eigh_sym3 projector": (3, 3),
    "rank1_factor": (3,),
}


@pytest.mark.parametrize("name", list(GRAD_FUNS))
def test_gradients_in_general_position(rng, name):
    x = jnp.asarray(rng.normal(size=SHAPES.get(name, (2, 2))))
    check_grads(GRAD_FUNS[name], (x,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def test_gradients_at_repeated_values_where_smooth():
    R = jnp.asarray([[0.6, -0.8], [0.8, 0.6]])
    # polar factor and matrix square root are smooth at equal singular values
    check_grads(L.polar2, (2.0 * R,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)
    check_grads(lambda A: L.sqrtm_psd2(A @ A.T), (2.0 * R,), order=1, modes=("fwd", "rev"))
    # the projector onto the top-2 eigenspace is smooth at λ1 = λ2 > λ3
    A = jnp.diag(jnp.asarray([2.0, 2.0, 1.0]))

    def proj2(M):
        w, V = L.eigh_sym3(M + M.T)
        return V[:, :2] @ V[:, :2].T

    check_grads(proj2, (0.5 * A,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)
    # the sum of eigenvalues (trace) is smooth everywhere, even at a triple value
    check_grads(lambda M: jnp.sum(L.eigh_sym3(M + M.T)[0]), (jnp.eye(3),), order=1, modes=("fwd", "rev"))


@pytest.mark.parametrize(
    "fn, x",
    [
        (lambda A: jnp.sum(L.svd2(A)[0]) + jnp.sum(L.svd2(A)[2]), jnp.eye(2)),
        (lambda A: jnp.sum(L.svd2(A)[0] + L.svd2(A)[2]), jnp.zeros((2, 2))),
        (lambda P: jnp.sum(L.svd2x3(P)[2]), jnp.asarray([[1.0, 0, 0], [0, 1.0, 0]])),
        (lambda P: jnp.sum(L.svd2x3(P)[2]), jnp.zeros((2, 3))),
        (lambda M: jnp.sum(L.eigh_sym3(M)[1]), 3.0 * jnp.eye(3)),
        (lambda M: jnp.sum(L.eigh_sym3(M)[1]), jnp.zeros((3, 3))),
        (lambda M: jnp.sum(L.eigh_sym2(M)[1]), jnp.eye(2)),
        (lambda A: jnp.sum(L.polar2(A)), jnp.zeros((2, 2))),
        (lambda x: L.safe_norm(x), jnp.zeros(3)),
        (lambda x: L.safe_sqrt(x), jnp.zeros(())),
    ],
)
def test_gradients_finite_at_degenerate_points(fn, x):
    g = jax.grad(fn)(x)
    assert np.all(np.isfinite(np.asarray(g)))
    jf = jax.jacfwd(fn)(x)
    assert np.all(np.isfinite(np.asarray(jf)))


# ---------------------------------------------------------------------------------
# float32, jit / vmap


def test_float32_accuracy(rng):
    A = rng.normal(size=(3000, 2, 2)).astype(np.float32)
    U, s, Vh = svd2(jnp.asarray(A))
    assert s.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(s) - np.linalg.svd(A.astype(np.float64), compute_uv=False))) < 2e-5
    S = _sym3(rng, 3000)["random"].astype(np.float32)
    w, V = eigh3(jnp.asarray(S))
    assert w.dtype == jnp.float32
    ref = np.linalg.eigvalsh(S.astype(np.float64))[:, ::-1]
    assert np.max(np.abs(np.asarray(w) - ref) / np.abs(ref).max(1, keepdims=True)) < 5e-6
    assert np.max(np.abs(np.einsum("nji,njk->nik", V, V) - np.eye(3))) < 5e-6


def test_jit_vmap_and_eager_agree(rng):
    S = _sym3(rng, 16)["random"]
    w_eager, V_eager = L.eigh_sym3(jnp.asarray(S))
    w_vmap, V_vmap = jax.jit(jax.vmap(L.eigh_sym3))(jnp.asarray(S))
    np.testing.assert_allclose(w_eager, w_vmap, atol=1e-13)
    np.testing.assert_allclose(np.abs(V_eager), np.abs(V_vmap), atol=1e-10)
    loop = np.stack([np.asarray(L.svd2(jnp.asarray(a))[1]) for a in S[:, :2, :2]])
    np.testing.assert_allclose(jax.vmap(L.svd2)(jnp.asarray(S[:, :2, :2]))[1], loop, atol=1e-13)


def test_frozen_is_identity_with_identity_gradient():
    x = jnp.asarray([1.0, -2.0, 3.0])
    np.testing.assert_array_equal(L.frozen(x), x)
    np.testing.assert_array_equal(jax.grad(lambda v: jnp.sum(L.frozen(v) ** 2))(x), 2 * x)
    b = jnp.asarray([True, False])
    np.testing.assert_array_equal(L.frozen(b), b)


# ----------------------------------------------------------------------------------
# fixed-loop dense factorizations: Jacobi SVD, Cholesky, truncated SVD (planar SfM)


@pytest.mark.parametrize("shape", [(8, 4), (50, 2), (12, 6), (16, 16), (20, 3)])
def test_jacobi_svd_matches_lapack(rng, shape):
    A = rng.normal(size=shape)
    A[:, -1] = A[:, 0] - 2 * A[:, 1]  # exactly rank-deficient
    U, s, V = JSVD(jnp.asarray(A))
    s0 = np.linalg.svd(A, compute_uv=False)
    assert np.max(np.abs(np.asarray(s) - s0)) <= 64 * np.finfo(float).eps * s0[0]
    np.testing.assert_allclose(np.asarray(U * s[None, :] @ V.T), A, atol=1e-13 * s0[0])
    np.testing.assert_allclose(np.asarray(V.T @ V), np.eye(shape[1]), atol=1e-13)
    assert np.all(np.diff(np.asarray(s)) <= 0)


def test_jacobi_singular_values_keep_absolute_accuracy_where_the_gram_matrix_does_not(rng):
    # σ₂/σ₁ = 1e-10: the eigenvalues of AᵀA lose it (rounding ~eps σ₁²); Jacobi keeps it
    Q1, _ = np.linalg.qr(rng.normal(size=(30, 2)))
    Q2, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    A = Q1 @ np.diag([1.0, 1e-10]) @ Q2.T
    s = np.asarray(L.singular_values(jnp.asarray(A)))
    assert abs(s[1] - 1e-10) <= 1e-14


def test_cholesky_solve_matches_numpy(rng):
    B = rng.normal(size=(12, 12))
    A = B @ B.T + 0.1 * np.eye(12)
    b = rng.normal(size=12)
    x = jax.jit(lambda A, b: L.cho_solve(L.cholesky(A), b))(jnp.asarray(A), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(A, b), rtol=1e-9)


@pytest.mark.parametrize("m,n,noise", [(16, 50, 1e-2), (16, 50, 0.0), (24, 10, 1e-3), (6, 3, 0.1), (16, 50, 1.0)])
def test_top_svd_matches_lapack_and_its_gradient_checks(rng, m, n, noise):
    A = rng.normal(size=(m, 2)) @ rng.normal(size=(2, n)) + noise * rng.normal(size=(m, n))
    U, s, V, ritz = TOP2(jnp.asarray(A))
    U0, s0, _ = np.linalg.svd(A)
    assert np.max(np.abs(np.asarray(s) - s0[:2])) <= 1e-14 * s0[0]
    np.testing.assert_allclose(np.asarray(U @ U.T), U0[:, :2] @ U0[:, :2].T, atol=1e-12)
    assert float(ritz) < 1e-12  # the accuracy check
    # the rank-2 approximation U S Vᵀ (sign- and rotation-invariant), forward and reverse
    check_grads(
        lambda A: (lambda o: (o[0] * o[1][None]) @ o[2].T)(top_svd(A, 2)),
        (jnp.asarray(A),),
        order=1,
        modes=["fwd", "rev"],
        atol=1e-6,
        rtol=1e-6,
    )


JSVD = jax.jit(L.jacobi_svd)
TOP2 = jax.jit(lambda A: top_svd(A, 2))
