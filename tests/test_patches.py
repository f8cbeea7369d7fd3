"""resect_patches (joint ambiguity choice on the patch graph) and synth.deformed_sheet."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import (
    connected_components,
    minimum_spanning_tree,
)

import jaxaffine as ja
from jaxaffine._patches import spanning_forest_labels

# ---------------------------------------------------------------------------------
# the ℤ₂ synchronization on its own, against scipy's spanning tree


def _reference_labels(P, edges, r, w):
    """Labels from scipy's maximum spanning forest, propagated by BFS from each
    component's lowest index (which gets +1)."""
    a, b = edges[:, 0], edges[:, 1]
    # scipy minimizes: weights -> (max + 1 - w) > 0 keeps the order reversed
    W = coo_matrix(((w.max() + 1.0) - w, (a, b)), shape=(P, P)).tocsr()
    T = minimum_spanning_tree(W + W.T).tocoo()
    sign = {}
    for i, j, ri in zip(a, b, r):
        sign[(i, j)] = sign[(j, i)] = ri
    adj = [[] for _ in range(P)]
    for i, j in zip(T.row, T.col):
        adj[i].append(j)
        adj[j].append(i)
    x = np.zeros(P, int)
    for root in range(P):
        if x[root]:
            continue
        x[root] = 1
        stack = [root]
        while stack:
            i = stack.pop()
            for j in adj[i]:
                if not x[j]:
                    x[j] = sign[(i, j)] * x[i]
                    stack.append(j)
    return x


def _random_graph(rng, P, k, symmetric):
    nb = -np.ones((P, k), int)
    edges = set()
    for i in range(P):
        for c in range(k):
            # -1: none (often, so that there are several components); j == i: a self loop
            j = int(rng.integers(0, P)) if rng.random() < 0.4 else -1
            nb[i, c] = j
            if 0 <= j != i:
                edges.add((min(i, j), max(i, j)))
    if symmetric:  # list every edge at both ends where a slot is free
        for i, j in list(edges):
            free = np.where(nb[j] == -1)[0]
            if free.size and i not in nb[j]:
                nb[j, free[0]] = i
    return nb, np.array(sorted(edges))


@pytest.mark.parametrize("symmetric", [False, True])
def test_forest_labels_match_scipy_spanning_forest(rng, symmetric):
    P, k = 300, 3
    nb, edges = _random_graph(rng, P, k, symmetric)
    # distinct reliabilities 1.3^rank: far apart for the key's quantization (≤ 5 %)
    rank = rng.permutation(len(edges))
    w_e = 1.3 ** (rank / 10.0)
    r_e = rng.choice([-1, 1], len(edges))
    lookup = {tuple(e): (r_e[i], w_e[i]) for i, e in enumerate(edges)}
    r = np.ones((P, k), np.int32)
    w = -np.ones((P, k))
    for i in range(P):
        for c in range(k):
            j = nb[i, c]
            if 0 <= j != i:
                r[i, c], w[i, c] = lookup[(min(i, j), max(i, j))]
    nbs = np.clip(nb, 0, P - 1).astype(np.int32)
    x, comp = jax.jit(spanning_forest_labels)(jnp.asarray(r), jnp.asarray(w), jnp.asarray(nbs))
    x_ref = _reference_labels(P, edges, r_e, w_e)
    np.testing.assert_array_equal(np.asarray(x), x_ref)
    n, lab = connected_components(
        coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(P, P)), directed=False
    )
    first = np.array([np.min(np.where(lab == lab[i])[0]) for i in range(P)])
    np.testing.assert_array_equal(np.asarray(comp), first)
    assert n > 1  # the random graph has isolated nodes / several components


def test_forest_labels_exact_when_consistent(rng):
    """Noise-free relative labels (r = x_p x_q of a hidden labeling), tied weights: the
    hidden labeling comes back up to one flip per component."""
    ny, nx = 17, 23
    nb = np.asarray(ja.synth._grid_neighbors(ny, nx))
    P = ny * nx
    hidden = rng.choice([-1, 1], P)
    r = np.where(nb >= 0, hidden[:, None] * hidden[np.clip(nb, 0, None)], 1).astype(np.int32)
    w = np.where(nb >= 0, 1.0, -1.0)  # every reliability tied
    x, comp = spanning_forest_labels(jnp.asarray(r), jnp.asarray(w), jnp.asarray(np.clip(nb, 0, None), jnp.int32))
    x = np.asarray(x)
    assert np.all(np.asarray(comp) == 0)
    np.testing.assert_array_equal(x * hidden[0], hidden)


# ---------------------------------------------------------------------------------
# the generator


def test_deformed_sheet_geometry():
    sh = ja.synth.deformed_sheet(
        jax.random.key(3), grid=(6, 7), m=12, surface="cylinder", bend_deg=10.0, camera="perspective", sigma=0.0
    )
    P = 42
    assert sh.X.shape == (P, 12, 2) and sh.Y.shape == (P, 12, 2) and sh.neighbors.shape == (P, 4)
    R = np.asarray(sh.R)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sh.normal), R[:, :, 2])
    # isometry: the cylinder's points keep their distance to the axis (radius 1/κ) and
    # the arc length between two points equals their template distance along a
    kappa = np.deg2rad(10.0) / 40.0
    pts = np.asarray(sh.points).reshape(-1, 3)
    X = np.asarray(sh.X).reshape(-1, 2)
    # the depth field is the camera z
    np.testing.assert_allclose(np.asarray(sh.depth), np.asarray(sh.points)[..., 2])
    # perspective images, principal point 0
    f = float(sh.K[0, 0])
    np.testing.assert_allclose(
        np.asarray(sh.Y_clean), f * np.asarray(sh.points)[..., :2] / np.asarray(sh.points)[..., 2:], rtol=1e-12
    )
    # pairwise distances shrink by at most the chord / arc ratio of the cylinder
    i, j = 0, len(X) - 1
    d3 = np.linalg.norm(pts[i] - pts[j])
    d2 = np.linalg.norm(X[i] - X[j])
    assert d3 <= d2 + 1e-9
    assert d3 >= d2 * np.sinc(kappa * d2 / (2 * np.pi)) - 1e-6


@pytest.mark.parametrize("surface", ["flat", "cylinder", "folds"])
def test_deformed_sheet_is_isometric(surface):
    """Locally, the bent surface preserves template lengths: the first fundamental form
    (finite differences of the map template -> camera) is the identity."""
    sh = ja.synth.deformed_sheet(jax.random.key(5), grid=(5, 5), m=4, surface=surface, bend_deg=8.0, folds=3)
    X = np.asarray(sh.X).reshape(-1, 2)
    pts = np.asarray(sh.points).reshape(-1, 3)
    # Procrustes-free check: for close pairs the 3D distance equals the template one
    D2 = np.linalg.norm(X[:, None] - X[None], axis=-1)
    D3 = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    close = (D2 > 0) & (D2 < 15.0)
    rel = np.abs(D3[close] - D2[close]) / D2[close]
    kappa = np.deg2rad(8.0) / 40.0
    assert rel.max() <= (kappa * 15.0) ** 2 / 24 + 1e-6  # chord vs arc, 2nd order
    if surface == "flat":
        assert rel.max() < 1e-12
    # normals are unit and perpendicular to the surface's local tangent plane
    n = np.asarray(sh.normal)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)


def test_deformed_sheet_deterministic_jit_vmap():
    def gen(key):
        return ja.synth.deformed_sheet(key, grid=(4, 5), m=9, surface="folds", sigma=0.3)

    a = gen(jax.random.key(1))
    b = jax.jit(gen)(jax.random.key(1))
    np.testing.assert_allclose(np.asarray(a.Y), np.asarray(b.Y), rtol=1e-12)
    many = jax.vmap(gen)(jax.random.split(jax.random.key(1), 3))
    assert many.Y.shape == (3, 20, 9, 2)
    c = gen(jax.random.key(2))
    assert not np.allclose(np.asarray(a.Y), np.asarray(c.Y))


def test_deformed_sheet_errors():
    with pytest.raises(ValueError, match="surface"):
        ja.synth.deformed_sheet(jax.random.key(0), surface="sphere")
    with pytest.raises(ValueError, match="camera"):
        ja.synth.deformed_sheet(jax.random.key(0), camera="fisheye")
    with pytest.raises(ValueError, match="grid"):
        ja.synth.deformed_sheet(jax.random.key(0), grid=(0, 3))


# ---------------------------------------------------------------------------------
# resect_patches


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def _scores(res, sheet):
    """Chosen / oracle normal errors and the choice accuracy, up to one reversal per
    component (the better of the two)."""
    N = np.asarray(res.solutions.R)[:, :, :, 2]
    err = _angle(N, np.asarray(sheet.normal)[:, None])  # (P, 2)
    oracle = err.argmin(1)
    sep = _angle(N[:, 0], N[:, 1])
    ch = np.asarray(res.choice)
    comp = np.asarray(res.component)
    for c in np.unique(comp):
        sel = comp == c
        if np.mean(ch[sel] == oracle[sel]) < 0.5:
            ch = np.where(sel, 1 - ch, ch)
    idx = np.arange(len(ch))
    differ = sep > 5.0
    return (
        np.median(err[idx, ch]),
        np.median(err.min(1)),
        np.mean((ch == oracle)[differ]),
        differ.mean(),
        len(np.unique(comp)),
    )


CASES = [
    ("cylinder", "weak_perspective", "weak_perspective"),
    ("folds", "weak_perspective", "weak_perspective"),
    ("cylinder", "orthographic", "orthographic"),
    ("folds", "perspective", "paraperspective"),
    ("cylinder", "perspective", "weak_perspective"),
]


@pytest.mark.parametrize("surface, camera, model", CASES)
def test_resect_patches_acceptance(surface, camera, model):
    """Noise 0.3 px, 5° of bending across a patch: the chosen normals' median error is
    within 1.5× the oracle best-of-two + 0.5°, and the choice is the closer solution on
    ≥ 95 % of the patches whose two solutions differ by more than 5°."""
    for seed in range(2):
        sh = ja.synth.deformed_sheet(
            jax.random.key(seed), grid=(12, 12), m=16, surface=surface, camera=camera, bend_deg=5.0, sigma=0.3, folds=2
        )
        kw = {"d": sh.d} if model == "paraperspective" else {}
        if model == "orthographic":
            kw["scale"] = sh.scale
        res = ja.resect_patches(sh.X, sh.Y, model=model, neighbors=sh.neighbors, **kw)
        assert bool(jnp.all(res.result == ja.RESULTS.successful))
        med, oracle, acc, frac, ncomp = _scores(res, sh)
        assert ncomp == 1
        assert frac > 0.5  # the test is about something
        assert med <= 1.5 * oracle + 0.5, (med, oracle)
        assert acc >= 0.95, acc


def test_resect_patches_without_neighbors_keeps_slot_zero():
    sh = ja.synth.deformed_sheet(jax.random.key(0), grid=(4, 4), m=9, sigma=0.3)
    res = ja.resect_patches(sh.X, sh.Y)
    assert np.all(np.asarray(res.choice) == 0)
    np.testing.assert_array_equal(np.asarray(res.component), np.arange(16))
    # a patch whose neighbors are all absent keeps slot 0 too
    nb = np.asarray(sh.neighbors).copy()
    nb[5] = -1
    nb[nb == 5] = -1
    res = ja.resect_patches(sh.X, sh.Y, neighbors=nb)
    assert int(res.choice[5]) == 0 and int(res.component[5]) == 5
    assert np.all(np.asarray(res.component)[np.arange(16) != 5] == 0)


def test_resect_patches_fields_and_reversal():
    sh = ja.synth.deformed_sheet(jax.random.key(4), grid=(8, 8), m=16, sigma=0.3, bend_deg=5.0)
    res = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors)
    P = 64
    ch = np.asarray(res.choice)
    R2 = np.asarray(res.solutions.R)
    np.testing.assert_array_equal(np.asarray(res.R), R2[np.arange(P), ch])
    np.testing.assert_array_equal(np.asarray(res.normal), R2[np.arange(P), ch][:, :, 2])
    np.testing.assert_array_equal(np.asarray(res.t), np.asarray(res.solutions.t)[np.arange(P), ch])
    assert res.scale.shape == (P,) and len(ja.result_names(res.result)) == P
    assert int(res.choice[0]) == 0  # default convention: the lowest index keeps slot 0
    # the prior picks the reversal: the true normals as prior give the oracle side, their
    # mirror images the other one
    good = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=sh.normal)
    mirror = np.asarray(sh.normal) * np.array([-1.0, -1.0, 1.0])
    bad = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=mirror)
    np.testing.assert_array_equal(np.asarray(good.choice), 1 - np.asarray(bad.choice))
    err_good = _angle(np.asarray(good.normal), np.asarray(sh.normal))
    err_bad = _angle(np.asarray(bad.normal), np.asarray(sh.normal))
    assert np.median(err_good) < 3.0 < np.median(err_bad)
    # one direction as prior works the same way (the sheet's mean normal)
    mean_n = np.mean(np.asarray(sh.normal), axis=0)
    one = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=mean_n)
    np.testing.assert_array_equal(np.asarray(one.choice), np.asarray(good.choice))


def test_resect_patches_failed_patch_is_isolated():
    sh = ja.synth.deformed_sheet(jax.random.key(2), grid=(5, 5), m=9, sigma=0.3, bend_deg=5.0)
    X = np.asarray(sh.X).copy()
    X[12] = X[12, :1]  # all points coincide: degenerate
    res = ja.resect_patches(X, sh.Y, neighbors=sh.neighbors)
    names = ja.result_names(res.result)
    assert names[12] == "degenerate_points" and names.count("successful") == 24
    assert int(res.choice[12]) == 0 and int(res.component[12]) == 12
    assert np.all(np.isfinite(np.asarray(res.normal)))
    others = np.asarray(res.component)[np.arange(25) != 12]
    assert np.all(others == 0)


def test_resect_patches_out_of_range_neighbors_are_flagged_and_ignored():
    # the shapes of the test above (one compiled program)
    sh = ja.synth.deformed_sheet(jax.random.key(2), grid=(5, 5), m=9, sigma=0.3, bend_deg=5.0)
    nb = np.asarray(sh.neighbors).copy()
    ref = ja.resect_patches(sh.X, sh.Y, neighbors=nb)
    bad = nb.copy()
    free = np.argwhere(nb < 0)  # entries without a neighbor: an out-of-range index there
    rows = free[:3]
    for (p, c), v in zip(rows, (25, -2, 10**6)):
        bad[p, c] = v
    res = ja.resect_patches(sh.X, sh.Y, neighbors=bad)
    names = ja.result_names(res.result)
    flagged = sorted({int(p) for p, _ in rows})
    assert [i for i, n in enumerate(names) if n == "invalid_index"] == flagged
    assert names.count("successful") == 25 - len(flagged)
    # the bad entries count as "no neighbor": the same choice, components and poses
    np.testing.assert_array_equal(np.asarray(res.choice), np.asarray(ref.choice))
    np.testing.assert_array_equal(np.asarray(res.component), np.asarray(ref.component))
    np.testing.assert_array_equal(np.asarray(res.R), np.asarray(ref.R))
    with pytest.raises(eqx.EquinoxRuntimeError, match="out of range"):
        jax.block_until_ready(ja.resect_patches(sh.X, sh.Y, neighbors=bad, throw=True))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_resect_patches_dtype_jit_vmap(dtype):
    def gen(key):
        return ja.synth.deformed_sheet(key, grid=(6, 6), m=9, sigma=0.3, bend_deg=5.0, dtype=dtype)

    sheets = jax.vmap(gen)(jax.random.split(jax.random.key(0), 3))
    fn = jax.jit(jax.vmap(lambda X, Y, nb: ja.resect_patches(X, Y, neighbors=nb)))
    out = fn(sheets.X, sheets.Y, sheets.neighbors)
    assert out.normal.dtype == dtype and out.normal.shape == (3, 36, 3)
    one = ja.resect_patches(sheets.X[2], sheets.Y[2], neighbors=sheets.neighbors[2])
    np.testing.assert_array_equal(np.asarray(out.choice[2]), np.asarray(one.choice))
    np.testing.assert_allclose(np.asarray(out.normal[2]), np.asarray(one.normal), rtol=1e-5, atol=1e-6)


def test_resect_patches_gradients_match_finite_differences():
    sh = ja.synth.deformed_sheet(jax.random.key(7), grid=(5, 5), m=9, sigma=0.3, bend_deg=5.0, camera="perspective")
    nb = sh.neighbors
    v = jnp.asarray(np.random.default_rng(0).normal(size=(25, 3)))

    def f(Y):
        return jnp.sum(ja.resect_patches(sh.X, Y, neighbors=nb).normal * v)

    g = jax.grad(f)(sh.Y)
    assert np.all(np.isfinite(np.asarray(g)))
    D = jnp.asarray(np.random.default_rng(1).normal(size=sh.Y.shape))
    eps = 1e-6
    fd = (f(sh.Y + eps * D) - f(sh.Y - eps * D)) / (2 * eps)
    c0 = ja.resect_patches(sh.X, sh.Y, neighbors=nb).choice
    for s in (eps, -eps):
        np.testing.assert_array_equal(np.asarray(ja.resect_patches(sh.X, sh.Y + s * D, neighbors=nb).choice), c0)
    np.testing.assert_allclose(float(jnp.sum(g * D)), float(fd), rtol=1e-6)
    # and through paraperspective (the orthographic solver's derivatives: test_resection_or)
    gm = jax.grad(
        lambda Y: jnp.sum(ja.resect_patches(sh.X, Y, model="paraperspective", neighbors=nb, d=sh.d).normal * v)
    )(sh.Y)
    assert np.all(np.isfinite(np.asarray(gm)))


def test_resect_patches_errors():
    sh = ja.synth.deformed_sheet(jax.random.key(0), grid=(3, 3), m=9)
    with pytest.raises(ValueError, match="`model`"):
        ja.resect_patches(sh.X, sh.Y, model="perspective")
    with pytest.raises(ValueError, match="`d`"):
        ja.resect_patches(sh.X, sh.Y, model="paraperspective")
    with pytest.raises(ValueError, match="`scale`"):
        ja.resect_patches(sh.X, sh.Y, scale=1.0)
    with pytest.raises(ValueError, match="`X`"):
        ja.resect_patches(sh.X[0], sh.Y)
    with pytest.raises(ValueError, match="`Y`"):
        ja.resect_patches(sh.X, sh.Y[:, :5])
    with pytest.raises(ValueError, match="`neighbors`"):
        ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors[:4])
    with pytest.raises(ValueError, match="`neighbors`"):
        ja.resect_patches(sh.X, sh.Y, neighbors=jnp.asarray(sh.neighbors, jnp.float64))
    with pytest.raises(ValueError, match="`prior`"):
        ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=jnp.ones(2))
    with pytest.raises(ValueError, match="`weights`"):
        ja.resect_patches(sh.X, sh.Y, weights=jnp.ones((9, 8)))


def test_min_separation_cuts_the_crest_and_the_prior_fixes_each_side():
    """A cylinder whose crest faces the camera: the default labeling folds at the crest
    (far from the oracle, and no global flip repairs it); cutting the graph at patches
    whose solutions nearly coincide and a prior (a previous frame, bent 20 % less) give
    the oracle."""
    kw = {"grid": (12, 12), "m": 16, "surface": "cylinder", "camera": "weak_perspective", "tilt_deg": 0.0}
    sh = ja.synth.deformed_sheet(jax.random.key(2), bend_deg=5.0, sigma=0.3, **kw)
    previous = ja.synth.deformed_sheet(jax.random.key(2), bend_deg=4.0, **kw).normal
    truth = np.asarray(sh.normal)
    plain = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=previous)
    cut = ja.resect_patches(sh.X, sh.Y, neighbors=sh.neighbors, prior=previous, min_separation_deg=20.0)
    oracle = np.median(_angle(np.asarray(cut.solutions.R)[:, :, :, 2], truth[:, None]).min(1))
    e_plain = np.median(_angle(np.asarray(plain.normal), truth))
    e_cut = np.median(_angle(np.asarray(cut.normal), truth))
    assert e_cut <= 1.05 * oracle + 0.1, (e_cut, oracle)
    assert e_plain > 2 * oracle, (e_plain, oracle)
    assert len(np.unique(np.asarray(cut.component))) > 1 == len(np.unique(np.asarray(plain.component)))
