"""The five real planar-template photos, on stored ASIFT matches
(notebooks/data/ippe-planar-template/matches.npz, written by
tests/data/make_template_matches.py): jaxaffine's perspective RANSAC, vmapped over the
photos with padding, finds the homography-RANSAC inliers (Jaccard ≥ 0.9) and a rotation
within 0.5° of OpenCV's findHomography + IPPE + LM pose."""

import pathlib

import numpy as np
from _programs import names
from _programs import perspective as PS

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
    """The perspective family's RANSAC program (512 hypotheses, the photos padded with
    zero-weight rows)."""
    X, w = _padded("X_{}")
    Y, _ = _padded("Y_{}")
    res, _ = PS.ransac(X, Y, w, DATA["K"], np.arange(len(X)), float(DATA["threshold"]))
    assert set(names(res.result)) == {"successful"}
    for i, p in enumerate(DATA["photos"]):
        n = int(w[i].sum())
        ours = res.inliers[i, :n]
        ref = DATA[f"inliers_{p}"]
        jac = np.sum(ours & ref) / np.sum(ours | ref)
        R = res.camera.R[i]
        c = (np.trace(R.T @ DATA[f"R_{p}"]) - 1) / 2
        angle = np.degrees(np.arccos(np.clip(c, -1, 1)))
        assert jac >= 0.9, (p, jac)
        assert angle <= 0.5, (p, angle)
        assert not np.any(res.inliers[i, n:])  # padding is never an inlier
