"""Planar perspective resection (`ja.resect_perspective`) against OpenCV's IPPE + LM, and
its implicit derivatives.

One compiled program serves the accuracy tests: every problem (synthetic ones of 4 to 50
points, the five template photos, frontal, degenerate and non-finite ones) is padded with
weight-0 rows to one size and solved by one ``jit(vmap)`` call.
"""

import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxaffine as ja
from jaxaffine._resection.perspective import MAX_STEPS

M_PAD = 256
K_SYN = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
DATA = np.load(
    pathlib.Path(__file__).resolve().parents[1] / "notebooks" / "data" / "ippe-planar-template" / "matches.npz"
)


def synthetic(rng, m, tilt_deg, sigma, back, K=K_SYN):
    """A plane of m points in [-1, 1]² seen from 4–8 units by ``K``, tilted by
    ``tilt_deg``, its back towards the camera where ``back``; pixel noise ``sigma``."""
    R = np.asarray(ja.rotation_with_tilt(np.radians(tilt_deg), rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi)))
    if back:
        R = R @ np.diag([1.0, -1.0, -1.0])
    X = rng.uniform(-1, 1, (m, 2))
    t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(4, 8)])
    p = np.c_[X, np.zeros(m)] @ R.T + t
    h = p @ K.T
    Y = h[:, :2] / h[:, 2:] + sigma * rng.normal(size=(m, 2))
    return X, Y, R, t


def opencv_best(X, Y, K):
    """OpenCV's best refined IPPE pose: ``(cost, R, t)`` (``None`` if not finite)."""
    obj = np.c_[X, np.zeros(len(X))].astype(np.float64)
    Y = np.ascontiguousarray(Y, np.float64)
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, Y, K, None, flags=cv2.SOLVEPNP_IPPE)
    best = None
    for r, t in zip(rvecs, tvecs):
        r, t = cv2.solvePnPRefineLM(obj, Y, K, None, r.copy(), t.copy())
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            continue
        proj, _ = cv2.projectPoints(obj, r, t, K, None)
        c = float(np.sum((proj[:, 0] - Y) ** 2))
        if best is None or c < best[0]:
            best = (c, cv2.Rodrigues(r)[0], t.ravel())
    return best


def _pad(X, Y):
    m = len(X)
    Xp, Yp, w = np.zeros((M_PAD, 2)), np.zeros((M_PAD, 2)), np.zeros(M_PAD)
    Xp[:m], Yp[:m], w[:m] = X, Y, 1.0
    return Xp, Yp, w


def _build():
    rng = np.random.default_rng(29)
    cases = []  # (kind, X, Y, K)
    for m in (4, 6, 10, 50):
        for tilt in (0.0, 5.0, 20.0, 45.0, 60.0, 80.0):
            for sigma in (0.0, 0.5, 2.0):
                for back in (False, True):
                    X, Y, _, _ = synthetic(rng, m, tilt, sigma, back)
                    cases.append(("synthetic", X, Y, K_SYN))
    K_real = np.asarray(DATA["K"], np.float64)
    for p in DATA["photos"]:
        inl = DATA[f"inliers_{p}"]
        cases.append(("photo", DATA[f"X_{p}"][inl], DATA[f"Y_{p}"][inl], K_real))
    # exactly frontal, noise-free: R = I (and the back: diag(1, -1, -1)), t on the axis
    Xf = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [0.3, 0.2], [-0.5, 0.7]])
    for R in (np.eye(3), np.diag([1.0, -1.0, -1.0])):
        h = (np.c_[Xf, np.zeros(6)] @ R.T + [0.0, 0.0, 5.0]) @ K_SYN.T
        cases.append(("frontal", Xf, h[:, :2] / h[:, 2:], K_SYN))
    colinear = np.stack([np.linspace(-1, 1, 6), np.linspace(-1, 1, 6)], -1)
    cases.append(("colinear", colinear, 400 * colinear + 300, K_SYN))
    Xn, Yn, _, _ = synthetic(rng, 6, 30.0, 0.5, False)
    Yn[2, 0] = np.nan
    cases.append(("nonfinite", Xn, Yn, K_SYN))
    padded = [_pad(X, Y) for _, X, Y, _ in cases]
    arrays = tuple(jnp.asarray(np.stack(a)) for a in zip(*padded))
    Ks = jnp.asarray(np.stack([c[3] for c in cases]))
    return cases, arrays, Ks


SOLVE = jax.jit(jax.vmap(lambda X, Y, K, w: ja.resect_perspective(X, Y, K, w)))


@pytest.fixture(scope="module")
def solved():
    cases, (X, Y, w), Ks = _build()
    return cases, SOLVE(X, Y, Ks, w), (X, Y, w, Ks)


def _angle(R1, R2):
    c = (np.trace(R1.T @ R2) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_best_slot_matches_opencv_or_has_lower_cost(solved):
    cases, res, _ = solved
    checked, slow = 0, []
    names = ja.result_names(res.result)
    for i, (kind, X, Y, K) in enumerate(cases):
        if kind not in ("synthetic", "photo"):
            continue
        ref = opencv_best(X, Y, K)
        assert ref is not None
        c_cv, R_cv, _ = ref
        assert bool(res.valid[i, 0]), (i, kind)
        assert names[i] == "successful"
        ours = float(res.cost[i, 0])
        angle = _angle(np.asarray(res.R[i, 0]), R_cv)
        if not (angle <= 0.01 or ours <= c_cv * (1 + 1e-9) + 1e-12):
            assert len(X) == 4, (i, kind, len(X), angle, ours, c_cv)
            slow.append(i)
        checked += 1
    assert checked == 4 * 6 * 3 * 2 + 5
    # 4 points: the default 10 steps do not always carry the start in the better basin to its
    # minimum (a documented limit); 40 steps do
    assert len(slow) <= 2, slow
    if slow:
        sel = np.asarray(slow)
        _, _, (X, Y, w, Ks) = solved
        more = jax.jit(jax.vmap(lambda X, Y, K, w: ja.resect_perspective(X, Y, K, w, max_steps=40)))(
            X[sel], Y[sel], Ks[sel], w[sel]
        )
        for j, i in enumerate(slow):
            c_cv, R_cv, _ = opencv_best(*cases[i][1:])
            angle = _angle(np.asarray(more.R[j, 0]), R_cv)
            assert angle <= 0.01 or float(more.cost[j, 0]) <= c_cv * (1 + 1e-9) + 1e-12, (i, angle)
    # slots sorted by cost, costs finite
    c = np.asarray(res.cost)
    v = np.asarray(res.valid)
    assert np.all(np.isfinite(c)) and np.all(np.isfinite(np.asarray(res.R))) and np.all(np.isfinite(np.asarray(res.t)))
    both = v[:, 0] & v[:, 1]
    assert np.all(c[both, 0] <= c[both, 1])


def test_four_points_unpadded_match_opencv_or_have_lower_cost(solved):
    # (n, 4, 2) problems get the few-point defaults (the affine-part starts, 30 steps):
    # every 4-point case of the batch, none left to more steps
    cases, _, _ = solved
    idx = [i for i, c in enumerate(cases) if c[0] == "synthetic" and len(c[1]) == 4]
    X = jnp.asarray(np.stack([cases[i][1] for i in idx]))
    Y = jnp.asarray(np.stack([cases[i][2] for i in idx]))
    res = jax.jit(jax.vmap(lambda X, Y: ja.resect_perspective(X, Y, jnp.asarray(K_SYN))))(X, Y)
    assert len(idx) == 6 * 3 * 2
    for j, i in enumerate(idx):
        c_cv, R_cv, _ = opencv_best(*cases[i][1:])
        assert bool(res.valid[j, 0])
        angle = _angle(np.asarray(res.R[j, 0]), R_cv)
        assert angle <= 0.01 or float(res.cost[j, 0]) <= c_cv * (1 + 1e-9) + 1e-12, (i, angle)


def test_photos_match_the_stored_opencv_pose(solved):
    cases, res, _ = solved
    idx = [i for i, c in enumerate(cases) if c[0] == "photo"]
    for i, p in zip(idx, DATA["photos"]):
        assert _angle(np.asarray(res.R[i, 0]), DATA[f"R_{p}"]) <= 0.5, p


def test_frontal_noise_free_views_are_exact_and_finite(solved):
    cases, res, _ = solved
    idx = [i for i, c in enumerate(cases) if c[0] == "frontal"]
    for i, R in zip(idx, (np.eye(3), np.diag([1.0, -1.0, -1.0]))):
        assert bool(res.valid[i, 0])
        np.testing.assert_allclose(np.asarray(res.R[i, 0]), R, atol=1e-9)
        np.testing.assert_allclose(np.asarray(res.t[i, 0]), [0, 0, 5], atol=1e-8)
        assert float(res.cost[i, 0]) < 1e-12
        assert not bool(res.ambiguous[i])  # the two slots are one pose


def test_closed_form_start_is_ippe(solved):
    # refine=False returns the closed-form start: the two IPPE poses. On noise-free views,
    # and on 4-point views (whose homography is exact whatever the noise), they are OpenCV's
    # two IPPE poses (before refinement), in front of the camera.
    cases, _, (X, Y, w, Ks) = solved
    start = jax.jit(jax.vmap(lambda X, Y, K, w: ja.resect_perspective(X, Y, K, w, refine=False)))(X, Y, Ks, w)
    checked = 0
    for i, (kind, Xi, Yi, K) in enumerate(cases):
        # sigma = 0: the first two synthetic cases of every (m, tilt) block
        exact = kind == "frontal" or (kind == "synthetic" and (len(Xi) == 4 or i % 6 in (0, 1)))
        if not exact:
            continue
        obj = np.c_[Xi, np.zeros(len(Xi))]
        _, rv, tv, _ = cv2.solvePnPGeneric(obj, np.ascontiguousarray(Yi), K, None, flags=cv2.SOLVEPNP_IPPE)
        ours = [np.asarray(start.R[i, s]) for s in range(2)]
        for r, t in zip(rv, tv):
            Rc = cv2.Rodrigues(r)[0]
            if t[2, 0] <= 0:  # OpenCV can return the view from behind; ours is in front
                continue
            # to the rounding of the normal equations (amplified on ill-conditioned 4-point
            # layouts, up to ~5e-4 degrees here; the refinement then reaches the minimum)
            assert min(_angle(Ro, Rc) for Ro in ours) <= 2e-3, (i, kind, len(Xi))
            checked += 1
    assert checked >= 100
    assert np.all(np.asarray(start.valid)[[i for i, c in enumerate(cases) if c[0] == "frontal"]])


def test_result_codes_and_finite_outputs(solved):
    cases, res, _ = solved
    names = ja.result_names(res.result)
    for i, (kind, *_rest) in enumerate(cases):
        if kind == "colinear":
            assert names[i] == "degenerate_points" and not np.any(np.asarray(res.valid[i]))
        elif kind == "nonfinite":
            assert names[i] == "nonfinite_input" and not np.any(np.asarray(res.valid[i]))
        else:
            assert names[i] == "successful"


def test_padding_equals_the_unpadded_problem(solved):
    cases, res, _ = solved
    i = 7  # a synthetic problem (m = 4) inside the padded batch
    _, X, Y, K = cases[i]
    X4 = jnp.asarray(np.tile(X, (2, 1, 1)))
    # at the padded batch's settings (its defaults follow its M_PAD rows)
    one = jax.jit(
        jax.vmap(lambda X, Y: ja.resect_perspective(X, Y, jnp.asarray(K), max_steps=MAX_STEPS, affine_starts=False))
    )(X4, jnp.asarray(np.tile(Y, (2, 1, 1))))
    np.testing.assert_allclose(np.asarray(one.R[0]), np.asarray(res.R[i]), atol=1e-10)
    np.testing.assert_allclose(np.asarray(one.t[0]), np.asarray(res.t[i]), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(one.cost[0]), np.asarray(res.cost[i]), rtol=1e-8, atol=1e-12)


def test_ambiguity_flag():
    # a distant, nearly frontal plane under noise: the two planar solutions are close in cost
    rng = np.random.default_rng(3)
    X, Y, _, _ = synthetic(rng, 10, 10.0, 1.0, False, K=np.diag([300.0, 300.0, 1.0]))
    f = jax.jit(
        lambda X, Y, r: ja.resect_perspective(X, Y, jnp.diag(jnp.asarray([300.0, 300.0, 1.0])), ambiguity_ratio=r)
    )
    lo, hi = f(X, Y, 1.0), f(X, Y, 1e6)
    assert bool(jnp.all(lo.valid)) and not bool(lo.ambiguous) and bool(hi.ambiguous)


# ----------------------------------------------------------------------------------
# derivatives (float64)


def _problem(frontal=False):
    rng = np.random.default_rng(11)
    if frontal:
        X = rng.uniform(-1, 1, (10, 2))
        h = (np.c_[X, np.zeros(10)] + [0.1, -0.2, 5.0]) @ K_SYN.T
        return X, h[:, :2] / h[:, 2:]
    X, Y, _, _ = synthetic(rng, 10, 35.0, 1.0, False)
    return X, Y


def _outputs(X, Y, K, w):
    r = ja.resect_perspective(X, Y, K, w)
    return jnp.concatenate([r.R[0].ravel(), r.t[0], r.cost[:1]])


JAC = jax.jit(jax.jacfwd(_outputs, argnums=(0, 1, 2, 3)))
GRAD_Y = jax.jit(jax.grad(lambda X, Y, K, w: jnp.sum(_outputs(X, Y, K, w) * jnp.arange(13.0)), argnums=1))
OUT = jax.jit(_outputs)


def test_jacobians_match_central_differences():
    X, Y = _problem()
    K, w = K_SYN.copy(), np.linspace(0.5, 1.5, 10)
    args = [np.asarray(a, np.float64) for a in (X, Y, K, w)]
    J = JAC(*args)
    for k, h in zip(range(4), (1e-4, 1e-4, 1e-3, 1e-4)):
        a = args[k]
        num = np.zeros((J[k].shape[0],) + a.shape)
        for idx in np.ndindex(a.shape):
            if k == 2 and idx not in ((0, 0), (1, 1), (0, 2), (1, 2), (0, 1)):
                continue  # K's last row is not a free parameter of an upper-triangular K
            ap, am = [x.copy() for x in args], [x.copy() for x in args]
            ap[k][idx] += h
            am[k][idx] -= h
            num[(slice(None),) + idx] = (np.asarray(OUT(*ap)) - np.asarray(OUT(*am))) / (2 * h)
        ana = np.asarray(J[k])
        if k == 2:
            mask = np.zeros((3, 3), bool)
            mask[0, 0] = mask[1, 1] = mask[0, 2] = mask[1, 2] = mask[0, 1] = True
            ana, num = ana[:, mask], num[:, mask]
        scale = np.max(np.abs(num), axis=tuple(range(1, num.ndim)), keepdims=True) + 1e-12
        np.testing.assert_allclose(ana / scale, num / scale, rtol=1e-6, atol=2e-6, err_msg=f"argument {k}")


def test_reverse_mode_matches_forward_and_is_finite_at_frontal():
    for frontal in (False, True):
        X, Y = _problem(frontal)
        args = (jnp.asarray(X), jnp.asarray(Y), jnp.asarray(K_SYN), jnp.ones(10))
        Jf = JAC(*args)
        assert all(np.all(np.isfinite(np.asarray(j))) for j in Jf)
        gr = GRAD_Y(*args)
        np.testing.assert_allclose(
            np.asarray(gr), np.einsum("o,oij->ij", np.arange(13.0), np.asarray(Jf[1])), rtol=1e-9, atol=1e-9
        )


def test_float32(solved):
    cases, res, (X, Y, w, Ks) = solved
    sel = np.array([i for i, c in enumerate(cases) if c[0] == "synthetic" and len(c[1]) >= 10])
    f32 = lambda a: a[sel].astype(jnp.float32)  # noqa: E731
    res32 = SOLVE(f32(X), f32(Y), f32(Ks), f32(w))
    res64 = jax.tree.map(lambda a: a[sel], res)
    assert res32.R.dtype == jnp.float32 and res32.cost.dtype == jnp.float32
    ang = np.asarray(ja.rotation_angle_deg(res32.R[:, 0].astype(jnp.float64), res64.R[:, 0]))
    ok = np.asarray(res32.valid[:, 0])
    assert ok.all()
    assert np.median(ang) < 0.01 and np.quantile(ang, 0.95) < 0.2, np.sort(ang)[-5:]


# ----------------------------------------------------------------------------------
# OpenCV interop


def test_opencv_round_trip_and_projection():
    rng = np.random.default_rng(5)
    X = np.c_[rng.uniform(-1, 1, (8, 2)), np.zeros(8)]
    K = np.array([[700.0, 0.0, 300.0], [0.0, 710.0, 250.0], [0.0, 0.0, 1.0]])  # OpenCV has no skew
    for angle in (0.0, 1e-9, 0.3, 2.0, np.pi - 1e-7):
        axis = rng.normal(size=3)
        rvec = angle * axis / np.linalg.norm(axis)
        tvec = np.array([0.2, -0.1, 6.0])
        cam = ja.from_opencv(rvec.reshape(3, 1), tvec.reshape(3, 1), K)
        np.testing.assert_allclose(np.asarray(cam.R), cv2.Rodrigues(rvec)[0], atol=1e-12)
        proj, _ = cv2.projectPoints(X, rvec, tvec, K, None)
        np.testing.assert_allclose(np.asarray(cam.project(X)), proj[:, 0], atol=1e-9)
        r2, t2 = ja.to_opencv(cam)
        np.testing.assert_allclose(cv2.Rodrigues(np.asarray(r2))[0], np.asarray(cam.R), atol=1e-9)
        np.testing.assert_allclose(np.asarray(t2), tvec)
        if angle < 3:
            np.testing.assert_allclose(np.asarray(r2), rvec, atol=1e-9)
    # batched, and a solver's result straight to OpenCV
    res = ja.resect_perspective(X[:, :2], np.asarray(cam.project(X)), K)
    rv, tv = ja.to_opencv(res.cameras())
    assert rv.shape == (2, 3) and tv.shape == (2, 3)
    proj, _ = cv2.projectPoints(X, np.asarray(rv[0]), np.asarray(tv[0]), K, None)
    np.testing.assert_allclose(proj[:, 0], np.asarray(cam.project(X)), atol=1e-6)
    with pytest.raises(ValueError, match="rvec"):
        ja.from_opencv(np.zeros(4), np.zeros(3), K)
    with pytest.raises(TypeError, match="camera"):
        ja.to_opencv(res)
