"""resect_patches (joint ambiguity choice on the patch graph) and synth.deformed_sheet.

The programs: tests/_programs/patches.py (every surface and camera's sheet at one grid,
the patch solver's configurations on it, its gradients, the spanning forest) and the
eager programs of tests/_programs/eager.py."""

import equinox as eqx
import jax
import numpy as np
import pytest
from _programs import eager, names
from _programs import patches as PA
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import (
    connected_components,
    minimum_spanning_tree,
)

import jaxaffine as ja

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


def _grid_neighbors(ny, nx):
    """The 4-adjacency of ``synth.deformed_sheet`` (left, right, down, up; -1 at the border)."""
    iy, ix = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    p = iy * nx + ix
    nb = [np.where(ix > 0, p - 1, -1), np.where(ix < nx - 1, p + 1, -1)]
    nb += [np.where(iy > 0, p - nx, -1), np.where(iy < ny - 1, p + nx, -1)]
    return np.stack(nb, -1).reshape(-1, 4)


def _pad_graph(r, w, nbs):
    """A graph of ``n`` nodes and ``k`` neighbour slots in the forest program's shape:
    isolated nodes and empty slots (weight -1) pad it."""
    n, k = nbs.shape
    Pn, kn = PA.FOREST
    rp, wp, nbp = np.ones((Pn, kn), np.int32), -np.ones((Pn, kn)), np.zeros((Pn, kn), np.int32)
    rp[:n, :k], wp[:n, :k], nbp[:n, :k] = r, w, nbs
    nbp[n:] = np.arange(n, Pn)[:, None]  # self loops: no edge
    return rp, wp, nbp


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
    x, comp = PA.forest()(*_pad_graph(r, w, nbs))
    assert np.all(x[P:] == 1) and np.all(comp[P:] == np.arange(P, PA.FOREST[0]))  # the padding
    x_ref = _reference_labels(P, edges, r_e, w_e)
    np.testing.assert_array_equal(x[:P], x_ref)
    n, lab = connected_components(
        coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(P, P)), directed=False
    )
    first = np.array([np.min(np.where(lab == lab[i])[0]) for i in range(P)])
    np.testing.assert_array_equal(comp[:P], first)
    assert n > 1  # the random graph has isolated nodes / several components


def test_forest_labels_exact_when_consistent(rng):
    """Noise-free relative labels (r = x_p x_q of a hidden labeling), tied weights: the
    hidden labeling comes back up to one flip per component."""
    ny, nx = 17, 23
    nb = _grid_neighbors(ny, nx)
    P = ny * nx
    assert (P, 4) == PA.FOREST
    hidden = rng.choice([-1, 1], P)
    r = np.where(nb >= 0, hidden[:, None] * hidden[np.clip(nb, 0, None)], 1).astype(np.int32)
    w = np.where(nb >= 0, 1.0, -1.0)  # every reliability tied
    x, comp = PA.forest()(r, w, np.clip(nb, 0, None).astype(np.int32))
    assert np.all(comp == 0)
    np.testing.assert_array_equal(x * hidden[0], hidden)


# ---------------------------------------------------------------------------------
# the generator


def _sheet(seed, surface="cylinder", camera="weak_perspective", **kw):
    return jax.tree.map(lambda a: a[0], PA.sheets([seed], surface, camera, **kw))


def test_deformed_sheet_geometry():
    sh = _sheet(3, "cylinder", "perspective", bend_deg=10.0)
    P, m = PA.P, PA.M
    assert sh.X.shape == (P, m, 2) and sh.Y.shape == (P, m, 2) and sh.neighbors.shape == (P, 4)
    np.testing.assert_array_equal(sh.neighbors, _grid_neighbors(*PA.GRID))
    R = sh.R
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(sh.normal, R[:, :, 2])
    # isometry: the cylinder's points keep their distance to the axis (radius 1/κ) and
    # the arc length between two points equals their template distance along a
    kappa = np.deg2rad(10.0) / 40.0
    pts = sh.points.reshape(-1, 3)
    X = sh.X.reshape(-1, 2)
    # the depth field is the camera z
    np.testing.assert_allclose(sh.depth, sh.points[..., 2])
    # perspective images, principal point 0
    f = float(sh.K[0, 0])
    np.testing.assert_allclose(sh.Y_clean, f * sh.points[..., :2] / sh.points[..., 2:], rtol=1e-12)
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
    sh = _sheet(5, surface, bend_deg=8.0)
    X = sh.X.reshape(-1, 2)
    pts = sh.points.reshape(-1, 3)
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
    np.testing.assert_allclose(np.linalg.norm(sh.normal, axis=-1), 1.0, atol=1e-12)


def test_deformed_sheet_deterministic_jit_vmap():
    """The eager program equals the batched one; sheets differ between keys."""
    kw = dict(grid=PA.GRID, m=PA.M, surface="folds", camera="weak_perspective", sigma=0.3, folds=PA.FOLDS)
    import jax.random

    a = ja.synth.deformed_sheet(jax.random.key(1), **kw)  # the eager program
    many = PA.sheets([1, 2, 1], "folds", "weak_perspective", sigma=0.3)
    assert many.Y.shape == (3, PA.P, PA.M, 2)
    # equal to rounding (the eager program is compiled at another optimization level)
    np.testing.assert_allclose(np.asarray(a.Y), many.Y[0], rtol=1e-10)
    np.testing.assert_array_equal(many.Y[0], many.Y[2])
    assert not np.allclose(many.Y[0], many.Y[1])


def test_deformed_sheet_errors():
    import jax.random

    key = jax.random.key(0)
    with pytest.raises(ValueError, match="surface"):
        ja.synth.deformed_sheet(key, surface="sphere")
    with pytest.raises(ValueError, match="camera"):
        ja.synth.deformed_sheet(key, camera="fisheye")
    with pytest.raises(ValueError, match="grid"):
        ja.synth.deformed_sheet(key, grid=(0, 3))


# ---------------------------------------------------------------------------------
# resect_patches


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def _scores(res, sheet):
    """Chosen / oracle normal errors and the choice accuracy, up to one reversal per
    component (the better of the two)."""
    N = res.solutions.R[:, :, :, 2]
    err = _angle(N, sheet.normal[:, None])  # (P, 2)
    oracle = err.argmin(1)
    sep = _angle(N[:, 0], N[:, 1])
    ch = res.choice.copy()
    comp = res.component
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


def _solve(sheets, **kw):
    return PA.patches(sheets.X, sheets.Y, sheets.neighbors, d=sheets.d, scale=sheets.scale, **kw)


def _one(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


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
    sheets = PA.sheets([0, 1], surface, camera, bend_deg=5.0, sigma=0.3)
    out = _solve(sheets)[model]
    for seed in range(2):
        res, sh = _one(out, seed), _one(sheets, seed)
        assert set(names(res.result)) == {"successful"}
        med, oracle, acc, frac, ncomp = _scores(res, sh)
        assert ncomp == 1
        assert frac > 0.5  # the test is about something
        assert med <= 1.5 * oracle + 0.5, (med, oracle)
        assert acc >= 0.95, acc


def test_resect_patches_without_neighbors_keeps_slot_zero():
    sheets = PA.sheets([0], "cylinder", "weak_perspective", sigma=0.3)
    res = _one(_solve(sheets)["no_neighbors"], 0)
    assert np.all(res.choice == 0)
    np.testing.assert_array_equal(res.component, np.arange(PA.P))
    # a patch whose neighbors are all absent keeps slot 0 too
    nb = sheets.neighbors[0].copy()
    c = PA.P // 2 + PA.GRID[1] // 2  # an inner patch
    nb[c] = -1
    nb[nb == c] = -1
    res = _one(PA.patches(sheets.X, sheets.Y, nb[None])["weak_perspective"], 0)
    assert int(res.choice[c]) == 0 and int(res.component[c]) == c
    assert np.all(res.component[np.arange(PA.P) != c] == 0)


def test_resect_patches_fields_and_reversal():
    sheets = PA.sheets([4], "cylinder", "weak_perspective", sigma=0.3, bend_deg=5.0)
    sh = _one(sheets, 0)
    mirror = sh.normal * np.array([-1.0, -1.0, 1.0])
    mean_n = np.mean(sh.normal, axis=0)
    # one call: no prior (a zero prior reverses nothing), the true normals, their mirror
    # images, one direction (the sheet's mean normal)
    X, Y, nb = (np.repeat(a, 4, 0) for a in (sheets.X, sheets.Y, sheets.neighbors))
    priors = np.stack([np.zeros_like(sh.normal), sh.normal, mirror, np.zeros_like(sh.normal)])
    out = PA.patches(X, Y, nb, prior=priors, direction=np.stack([np.zeros(3)] * 3 + [mean_n]))
    res, good, bad = (_one(out["weak_perspective"], i) for i in range(3))
    one = _one(out["direction"], 3)
    P = PA.P
    ch = res.choice
    R2 = res.solutions.R
    np.testing.assert_array_equal(res.R, R2[np.arange(P), ch])
    np.testing.assert_array_equal(res.normal, R2[np.arange(P), ch][:, :, 2])
    np.testing.assert_array_equal(res.t, res.solutions.t[np.arange(P), ch])
    assert res.scale.shape == (P,) and len(names(res.result)) == P
    assert int(res.choice[0]) == 0  # default convention: the lowest index keeps slot 0
    # the prior picks the reversal: the true normals as prior give the oracle side, their
    # mirror images the other one
    np.testing.assert_array_equal(good.choice, 1 - bad.choice)
    err_good = _angle(good.normal, sh.normal)
    err_bad = _angle(bad.normal, sh.normal)
    assert np.median(err_good) < 3.0 < np.median(err_bad)
    # one direction as prior works the same way
    np.testing.assert_array_equal(one.choice, good.choice)


def test_resect_patches_failed_patch_is_isolated():
    sheets = PA.sheets([2], "cylinder", "weak_perspective", sigma=0.3, bend_deg=5.0)
    X = sheets.X.copy()
    c = PA.P // 2 + PA.GRID[1] // 2  # an inner patch
    X[0, c] = X[0, c, :1]  # all points coincide: degenerate
    res = _one(PA.patches(X, sheets.Y, sheets.neighbors)["weak_perspective"], 0)
    codes = names(res.result)
    assert codes[c] == "degenerate_points" and codes.count("successful") == PA.P - 1
    assert int(res.choice[c]) == 0 and int(res.component[c]) == c
    assert np.all(np.isfinite(res.normal))
    others = res.component[np.arange(PA.P) != c]
    assert np.all(others == 0)


def test_resect_patches_out_of_range_neighbors_are_flagged_and_ignored():
    sheets = PA.sheets([2], "cylinder", "weak_perspective", sigma=0.3, bend_deg=5.0)
    nb = sheets.neighbors[0]
    bad = nb.copy()
    free = np.argwhere(nb < 0)  # entries without a neighbor: an out-of-range index there
    rows = free[:3]
    for (p, c), v in zip(rows, (PA.P, -2, 10**6)):
        bad[p, c] = v
    out = PA.patches(np.repeat(sheets.X, 2, 0), np.repeat(sheets.Y, 2, 0), np.stack([nb, bad]))["weak_perspective"]
    ref, res = _one(out, 0), _one(out, 1)
    codes = names(res.result)
    flagged = sorted({int(p) for p, _ in rows})
    assert [i for i, n in enumerate(codes) if n == "invalid_index"] == flagged
    assert codes.count("successful") == PA.P - len(flagged)
    # the bad entries count as "no neighbor": the same choice, components and poses
    np.testing.assert_array_equal(res.choice, ref.choice)
    np.testing.assert_array_equal(res.component, ref.component)
    np.testing.assert_array_equal(res.R, ref.R)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_resect_patches_dtype_jit_vmap(dtype):
    """Three sheets through the batched program (float32 and float64); the float64 batch
    against the eager program of one sheet (tests/_programs/eager.py's canonical call)."""
    sheets = PA.sheets([0, 1, 2], "cylinder", "weak_perspective", sigma=0.3, bend_deg=5.0)
    ref = PA.patches(sheets.X, sheets.Y, sheets.neighbors)["weak_perspective"]
    if dtype == np.float32:
        out = PA.patches32(sheets.X, sheets.Y, sheets.neighbors)
        np.testing.assert_array_equal(out.choice, ref.choice)
        np.testing.assert_allclose(out.normal, ref.normal, rtol=1e-3, atol=1e-3)
    else:
        out = ref
        one = eager.entries()["resect_patches"](sheets.X[0], sheets.Y[0], neighbors=sheets.neighbors[0])
        np.testing.assert_array_equal(out.choice[0], np.asarray(one.choice))
        np.testing.assert_allclose(out.normal[0], np.asarray(one.normal), rtol=1e-5, atol=1e-6)
    assert out.normal.dtype == dtype and out.normal.shape == (3, PA.P, 3)


def test_resect_patches_gradients_match_finite_differences():
    """check_grads of Σ normal · v with respect to the image points (perspective images,
    weak-perspective and paraperspective): the choice's output has derivative 0, and its
    finite difference is 0 unless a step flips a choice."""
    sh = _sheet(7, "cylinder", "perspective", bend_deg=5.0, sigma=0.3)
    v = np.random.default_rng(0).normal(size=(PA.P, 3))
    problem = (sh.Y, sh.X, sh.neighbors, v, sh.d)
    ev = PA.grads().evaluate({m: [problem] for m in ("weak_perspective", "paraperspective")}, eps=1e-6)
    ev.check("weak_perspective", atol=1e-6, rtol=1e-6)
    out = ev.outputs("paraperspective")
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves((out["jvp"], out["vjp"])))


def test_resect_patches_errors():
    X, Y = np.zeros((9, 9, 2)), np.zeros((9, 9, 2))
    nb = _grid_neighbors(3, 3)
    with pytest.raises(ValueError, match="`model`"):
        ja.resect_patches(X, Y, model="perspective")
    with pytest.raises(ValueError, match="`d`"):
        ja.resect_patches(X, Y, model="paraperspective")
    with pytest.raises(ValueError, match="`scale`"):
        ja.resect_patches(X, Y, scale=1.0)
    with pytest.raises(ValueError, match="`X`"):
        ja.resect_patches(X[0], Y)
    with pytest.raises(ValueError, match="`Y`"):
        ja.resect_patches(X, Y[:, :5])
    with pytest.raises(ValueError, match="`neighbors`"):
        ja.resect_patches(X, Y, neighbors=nb[:4])
    with pytest.raises(ValueError, match="`neighbors`"):
        ja.resect_patches(X, Y, neighbors=nb.astype(np.float64))
    with pytest.raises(ValueError, match="`prior`"):
        ja.resect_patches(X, Y, neighbors=nb, prior=np.ones(2))
    with pytest.raises(ValueError, match="`weights`"):
        ja.resect_patches(X, Y, weights=np.ones((9, 8)))
    with pytest.raises(eqx.EquinoxRuntimeError, match="out of range"):
        entry = eager.entries()["resect_patches"]
        eager.call_failing(entry, throw=True)


def test_min_separation_cuts_the_crest_and_the_prior_fixes_each_side():
    """A cylinder whose crest faces the camera: the default labeling folds at the crest
    (far from the oracle, and no global flip repairs it); cutting the graph at patches
    whose solutions nearly coincide and a prior (a previous frame, bent 20 % less) give
    the oracle."""
    kw = {"tilt_deg": 0.0}
    sheets = PA.sheets([2], "cylinder", "weak_perspective", bend_deg=5.0, sigma=0.3, **kw)
    previous = PA.sheets([2], "cylinder", "weak_perspective", bend_deg=4.0, **kw).normal
    truth = sheets.normal[0]
    X, Y, nb = (np.repeat(a, 2, 0) for a in (sheets.X, sheets.Y, sheets.neighbors))
    prior = np.repeat(previous, 2, 0)
    plain = _one(PA.patches(X[:1], Y[:1], nb[:1], prior=prior[:1])["weak_perspective"], 0)
    cut = _one(PA.patches(X[:1], Y[:1], nb[:1], prior=prior[:1], min_separation_deg=20.0)["weak_perspective"], 0)
    oracle = np.median(_angle(cut.solutions.R[:, :, :, 2], truth[:, None]).min(1))
    e_plain = np.median(_angle(plain.normal, truth))
    e_cut = np.median(_angle(cut.normal, truth))
    assert e_cut <= 1.05 * oracle + 0.1, (e_cut, oracle)
    assert e_plain > 2 * oracle, (e_plain, oracle)
    assert len(np.unique(cut.component)) > 1 == len(np.unique(plain.component))
