"""The IPPE planar-template photos (notebooks/data/ippe-planar-template): loading, ASIFT
matching, and the OpenCV reference poses. Shared by benchmarks/real_template.py,
tests/data/make_template_matches.py and notebooks/real_template.ipynb (not part of the
package: it needs OpenCV and scipy).

Model points are template-image pixels on the plane z = 0; image points are photo pixels.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

DATA = pathlib.Path(__file__).resolve().parents[1] / "notebooks" / "data" / "ippe-planar-template"
PHOTOS = ("DSC_9976", "DSC_9977", "DSC_9982", "DSC_9983", "DSC_9985")
THRESHOLD = 3.0  # px, the inlier threshold of every robust fit below


def load():
    """``(K (3, 3), template (H, W) uint8, {name: photo (h, w) uint8})``."""
    import cv2
    import scipy.io

    K = scipy.io.loadmat(DATA / "K.mat")["K"].astype(np.float64)
    kc = scipy.io.loadmat(DATA / "kc.mat")["kc"]
    assert not np.any(kc), "the distortion kc.mat is zero for these photos"
    template = cv2.imread(str(DATA / "templateImage.png"), cv2.IMREAD_GRAYSCALE)
    photos = {n: cv2.imread(str(DATA / f"{n}.JPG"), cv2.IMREAD_GRAYSCALE) for n in PHOTOS}
    return K, template, photos


def asift_matches(template, photo, ratio=0.75):
    """ASIFT on the photo (``cv2.AffineFeature`` around SIFT), plain SIFT on the template,
    Lowe's ratio test. Returns ``(X (n, 2) template px, Y (n, 2) photo px)``."""
    import cv2

    sift = cv2.SIFT_create()
    kt, dt = sift.detectAndCompute(template, None)
    kp, dp = cv2.AffineFeature_create(cv2.SIFT_create()).detectAndCompute(photo, None)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dt, dp, k=2)
    good = [a for a, b in (p for p in pairs if len(p) == 2) if a.distance < ratio * b.distance]
    X = np.array([kt[g.queryIdx].pt for g in good], np.float64)
    Y = np.array([kp[g.trainIdx].pt for g in good], np.float64)
    return X, Y


def _lift(X):
    return np.concatenate([X, np.zeros((len(X), 1))], 1)


def homography_ippe_lm(X, Y, K, threshold=THRESHOLD):
    """findHomography (RANSAC) inliers, IPPE on them (the lower-reprojection solution),
    then solvePnPRefineLM. Returns a dict: inliers, R, t, seconds."""
    import cv2

    cv2.setRNGSeed(0)
    t0 = time.perf_counter()
    _, mask = cv2.findHomography(X, Y, cv2.RANSAC, threshold, maxIters=2000, confidence=0.999)
    inl = mask.ravel().astype(bool)
    X3 = _lift(X[inl])
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(X3, Y[inl], K, None, flags=cv2.SOLVEPNP_IPPE)
    rvec, tvec = cv2.solvePnPRefineLM(X3, Y[inl], K, None, rvecs[0].copy(), tvecs[0].copy())
    seconds = time.perf_counter() - t0
    return {"inliers": inl, "R": cv2.Rodrigues(rvec)[0], "t": tvec.ravel(), "seconds": seconds}


def pnp_ransac_ippe(X, Y, K, threshold=THRESHOLD):
    """``solvePnPRansac(..., flags=SOLVEPNP_IPPE)``. Returns a dict (R None on failure)."""
    import cv2

    cv2.setRNGSeed(0)
    t0 = time.perf_counter()
    ok, rvec, tvec, idx = cv2.solvePnPRansac(
        _lift(X),
        Y,
        K,
        None,
        reprojectionError=threshold,
        iterationsCount=2000,
        confidence=0.999,
        flags=cv2.SOLVEPNP_IPPE,
    )
    seconds = time.perf_counter() - t0
    inl = np.zeros(len(X), bool)
    if ok and idx is not None:
        inl[idx.ravel()] = True
    return {
        "inliers": inl,
        "R": cv2.Rodrigues(rvec)[0] if ok else None,
        "t": tvec.ravel() if ok else None,
        "seconds": seconds,
    }


def rms_reprojection(R, t, K, X, Y, mask):
    import cv2

    proj, _ = cv2.projectPoints(_lift(X[mask]), cv2.Rodrigues(R)[0], t, K, None)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - Y[mask]) ** 2, 1))))


def rotation_difference_deg(R1, R2):
    c = (np.trace(R1.T @ R2) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def jaccard(a, b):
    return float(np.sum(a & b) / max(np.sum(a | b), 1))


def pad(arrays):
    """Stack (n_i, 2) arrays into (B, n_max, 2) with (B, n_max) weights (1 real, 0 pad)."""
    n = max(len(a) for a in arrays)
    out = np.zeros((len(arrays), n, 2))
    w = np.zeros((len(arrays), n))
    for i, a in enumerate(arrays):
        out[i, : len(a)] = a
        w[i, : len(a)] = 1.0
    return out, w
