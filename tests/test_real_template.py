"""The five real planar-template photos, on stored ASIFT matches
(notebooks/data/ippe-planar-template/matches.npz, written by
tests/data/make_template_matches.py): jaxaffine's perspective RANSAC, vmapped over the
photos with padding, finds the homography-RANSAC inliers (Jaccard ≥ 0.9) and a rotation
within 0.5° of OpenCV's findHomography + IPPE + LM pose."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import jaxaffine as ja

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = np.load(ROOT / "notebooks" / "data" / "ippe-planar-template" / "matches.npz")


def _padded(name_fmt):
    arrays = [DATA[name_fmt.format(p)] for p in DATA["photos"]]
    n = max(len(a) for a in arrays)
    out = np.zeros((len(arrays), n, arrays[0].shape[1]))
    w = np.zeros((len(arrays), n))
    for i, a in enumerate(arrays):
        out[i, : len(a)], w[i, : len(a)] = a, 1.0
    return out, w


def test_real_photos_against_opencv():
    X, w = _padded("X_{}")
    Y, _ = _padded("Y_{}")
    K = jnp.asarray(DATA["K"])
    thr = float(DATA["threshold"])
    keys = jax.random.split(jax.random.key(0), len(X))
    res = jax.jit(
        jax.vmap(
            lambda X, Y, w, k: ja.ransac_resection(
                X, Y, k, model="perspective", threshold=thr, K=K, weights=w, hypotheses=512
            )
        )
    )(jnp.asarray(X), jnp.asarray(Y), jnp.asarray(w), keys)
    assert bool(jnp.all(res.result == ja.RESULTS.successful))
    for i, p in enumerate(DATA["photos"]):
        n = int(w[i].sum())
        ours = np.asarray(res.inliers[i, :n])
        ref = DATA[f"inliers_{p}"]
        jac = np.sum(ours & ref) / np.sum(ours | ref)
        R = np.asarray(res.camera.R[i])
        c = (np.trace(R.T @ DATA[f"R_{p}"]) - 1) / 2
        angle = np.degrees(np.arccos(np.clip(c, -1, 1)))
        assert jac >= 0.9, (p, jac)
        assert angle <= 0.5, (p, angle)
        assert not np.any(np.asarray(res.inliers[i, n:]))  # padding is never an inlier
