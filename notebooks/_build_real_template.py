"""Regenerate notebooks/real_template.ipynb from the cells below (outputs are not stored;
the test suite executes the notebook on the stored matches, docs/robust.md shows the full
run's figures and table).

    python notebooks/_build_real_template.py
"""

from _nbwrite import Cells, write_notebook

cells = Cells()
md, code = cells.md, cells.code


md("""
# Real photos of a planar template, with outliers

Five photos of a printed planar template (`notebooks/data/ippe-planar-template`, BSD
license; intrinsics `K.mat`, zero distortion). Feature matches contain outliers, so the
pose comes from `ja.ransac_resection`:

- 3-point closed-form hypotheses, all scored in one vmapped pass;
- for `model="perspective"`, paraperspective hypotheses lifted to perspective poses;
- MSAC scoring, a refit on the inliers, and perspective Levenberg–Marquardt.

All five photos are solved in **one** call, vmapped with zero-weight padding. The
comparison is with OpenCV `solvePnPRansac(..., SOLVEPNP_IPPE)` and with findHomography
+ IPPE + LM (the reference).

Matches: ASIFT (`cv2.AffineFeature` around SIFT) on the photo and SIFT on the template,
with Lowe's ratio test. Plain SIFT fails on most of these photos. With
`JAXAFFINE_NB_BATCH` below 500 (the test suite), the notebook uses the matches stored by
`tests/data/make_template_matches.py` instead of running ASIFT (about a minute per photo).
`JAXAFFINE_NB_FIGURES=dir` saves the figures.
""")

code("""
import os
import sys
import time

import cv2
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

if "JAXAFFINE_NB_FIGURES" in os.environ:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

sys.path.insert(0, os.path.abspath("../benchmarks"))
import _template as T  # loading, ASIFT, the OpenCV references (shared with the benchmark)

import jaxaffine as ja

SMALL = int(os.environ.get("JAXAFFINE_NB_BATCH", "1024")) < 500
FIGS = os.environ.get("JAXAFFINE_NB_FIGURES")


def save(fig, name):
    if FIGS:
        os.makedirs(FIGS, exist_ok=True)
        fig.savefig(os.path.join(FIGS, name), dpi=100, bbox_inches="tight")


K, template, photos = T.load()
if SMALL:
    stored = np.load("../tests/data/template_matches.npz")
    matches = {n: (stored[f"X_{n}"], stored[f"Y_{n}"]) for n in T.PHOTOS}
    print("matches: stored (tests/data/template_matches.npz)")
else:
    t0 = time.perf_counter()
    matches = {n: T.asift_matches(template, p) for n, p in photos.items()}
    print(f"matches: ASIFT, {time.perf_counter() - t0:.0f} s")
for n, (X, _) in matches.items():
    print(f"{n}: {len(X)} matches")
print("K =", np.array2string(K, precision=2))
""")

md("""
## One call for the five photos

The match sets have different sizes: they are padded to the largest with zero weights
(a padded point is never sampled and never an inlier). The 3 px threshold is the
homography RANSAC's.
""")

code("""
names = list(matches)
Xp, w = T.pad([matches[n][0] for n in names])
Yp, _ = T.pad([matches[n][1] for n in names])
keys = jax.random.split(jax.random.key(0), len(names))
Kj = jnp.asarray(K, jnp.float32)


def solve_all(model):
    kw = {"K": Kj} if model in ("perspective", "paraperspective") else {}
    return jax.jit(jax.vmap(lambda X, Y, w, k: ja.ransac_resection(
        X, Y, k, model=model, threshold=T.THRESHOLD, weights=w, hypotheses=512, **kw)))


args = tuple(jnp.asarray(a, jnp.float32) for a in (Xp, Yp, w)) + (keys,)
fn = solve_all("perspective")
t0 = time.perf_counter(); res = jax.block_until_ready(fn(*args)); t_first = time.perf_counter() - t0
t0 = time.perf_counter(); res = jax.block_until_ready(fn(*args)); t_run = time.perf_counter() - t0
print(f"jaxaffine, 5 photos x 512 hypotheses: first call {t_first:.1f} s (compile), then {1e3 * t_run:.1f} ms")
print("results:", ja.result_names(res.result))
""")

code("""
rows = []
for i, n in enumerate(names):
    X, Y = matches[n]
    m = len(X)
    ref = T.homography_ippe_lm(X, Y, K)
    pnp = T.pnp_ransac_ippe(X, Y, K)
    ours = {"inliers": np.asarray(res.inliers[i, :m]), "R": np.asarray(res.camera.R[i], np.float64),
            "t": np.asarray(res.camera.t[i], np.float64), "seconds": t_run / len(names)}
    for label, r in (("jaxaffine RANSAC (perspective)", ours), ("OpenCV solvePnPRansac(IPPE)", pnp),
                     ("OpenCV homography+IPPE+LM", ref)):
        ok = r["R"] is not None
        rows.append((n, label, m, int(r["inliers"].sum()), T.jaccard(r["inliers"], ref["inliers"]),
                     T.rotation_difference_deg(r["R"], ref["R"]) if ok else float("nan"),
                     T.rms_reprojection(r["R"], r["t"], K, X, Y, ref["inliers"]) if ok else float("nan"),
                     1e3 * r["seconds"]))
print(f"{'photo':9s} {'method':31s} {'matches':>7s} {'inliers':>7s} {'Jaccard':>7s} {'dR deg':>7s} {'RMSE px':>7s} {'ms':>7s}")
for r in rows:
    print(f"{r[0]:9s} {r[1]:31s} {r[2]:7d} {r[3]:7d} {r[4]:7.3f} {r[5]:7.3f} {r[6]:7.2f} {r[7]:7.2f}")
ours_rows = [r for r in rows if r[1].startswith("jaxaffine")]
print(f"jaxaffine vs the reference: Jaccard {min(r[4] for r in ours_rows):.3f} … {max(r[4] for r in ours_rows):.3f}, "
      f"rotation difference ≤ {max(r[5] for r in ours_rows):.3f}°")
""")

md("""
## The affine models on the same matches

These photos are strongly perspective, so an affine camera explains only part of the
template to 3 px. Weak perspective and paraperspective fit the same planar affinity (every
2×2 map of the plane is reachable by both, Bartoli & Collins, JMIV 2018, eq. 5), so they share their inliers;
only the poses differ. Orthographic fixes the magnification (here `scale=1`, which is
wrong for template pixels seen in photo pixels), so it finds almost nothing: it needs the
known scale.
""")

code("""
for model in ("orthographic", "weak_perspective", "paraperspective"):
    out = solve_all(model)(*args)
    jac = [T.jaccard(np.asarray(out.inliers[i, : len(matches[n][0])]), T.homography_ippe_lm(*matches[n], K)["inliers"])
           for i, n in enumerate(names)]
    print(f"{model:17s} inliers " + " ".join(f"{int(k):4d}" for k in np.asarray(out.n_inliers))
          + "   Jaccard vs homography " + " ".join(f"{j:.2f}" for j in jac))
""")

md("""
## The poses drawn on the photos

The template's outline (green) and its axes (x red, y blue, z = the normal, black) are
projected with jaxaffine's pose. Inliers are drawn green and outliers red.
""")

code("""
h, w_t = template.shape
outline = np.array([[0, 0, 0], [w_t, 0, 0], [w_t, h, 0], [0, h, 0], [0, 0, 0]], np.float64)
axes3 = np.array([[0, 0, 0], [300, 0, 0], [0, 300, 0], [0, 0, -300]], np.float64)
fig, axs = plt.subplots(2, 3, figsize=(16, 7.5))
for ax, (i, n) in zip(axs.ravel(), enumerate(names)):
    X, Y = matches[n]
    R = np.asarray(res.camera.R[i], np.float64)
    t = np.asarray(res.camera.t[i], np.float64)
    rvec = cv2.Rodrigues(R)[0]
    ax.imshow(photos[n], cmap="gray")
    o = cv2.projectPoints(outline, rvec, t, K, None)[0].reshape(-1, 2)
    ax.plot(o[:, 0], o[:, 1], "g-", lw=2)
    a = cv2.projectPoints(axes3, rvec, t, K, None)[0].reshape(-1, 2)
    for j, c in zip((1, 2, 3), ("r", "b", "k")):
        ax.plot([a[0, 0], a[j, 0]], [a[0, 1], a[j, 1]], c + "-", lw=2.5)
    inl = np.asarray(res.inliers[i, : len(X)])
    ax.plot(Y[inl, 0], Y[inl, 1], "g.", ms=3)
    ax.plot(Y[~inl, 0], Y[~inl, 1], "r.", ms=4)
    ax.set_title(f"{n}: {inl.sum()} inliers / {len(X)} matches", fontsize=10)
    ax.set_axis_off()
axs.ravel()[-1].imshow(template, cmap="gray")
axs.ravel()[-1].set_title("the template", fontsize=10)
axs.ravel()[-1].set_axis_off()
save(fig, "real_template_poses.png")
plt.show()
print("real template section done")
""")

write_notebook(cells, "real_template.ipynb")
