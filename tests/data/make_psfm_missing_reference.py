"""Reference optima of the missing-data affine factorization (the last step of
Collins & Bartoli, TPAMI 2017, Algorithm 6) for the planar SfM tests.

    python tests/data/make_psfm_missing_reference.py   # writes psfm_missing_reference.npz (~10 s)

Independent of jaxaffine (numpy + scipy only). Scenes as in make_psfm_reference.py
(Collins & Bartoli, TPAMI 2017, §IV-C: N points uniform in a square, mean distance 100 to the origin, ZYX Euler
angles uniform in [-80°, 80°], orthographic views, Gaussian noise σ = 2), with 30 % of the
image points hidden at random (resampled until every view keeps ≥ 4 points and every
point is seen in ≥ 2 views). For each scene: the minimum of the masked affine
reprojection error ``Σ_ij V_ij ||A_i s_j + b_i - y_ij||²`` found by scipy's
``least_squares`` (method "lm", tolerances 1e-15) over the affine cameras and the
points, started at the ground truth (``A_i = R_i[:2, :2]``, ``b_i = 0``).
Shapes: (M, N) = (8, 50) × 30 scenes and (4, 20) × 20 scenes.
"""

from __future__ import annotations

import pathlib

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

OUT = pathlib.Path(__file__).with_name("psfm_missing_reference.npz")
SHAPES = ((8, 50, 30), (4, 20, 20))
SIGMA = 2.0
MISSING = 0.3


def scene(rng, M, N):
    S = rng.uniform(-1, 1, (N, 2))
    S -= S.mean(0)
    S *= 100 / np.linalg.norm(S, axis=1).mean()
    R = np.stack([Rotation.from_euler("ZYX", rng.uniform(-1, 1, 3) * np.deg2rad(80)).as_matrix() for _ in range(M)])
    Y = np.einsum("mij,nj->mni", R[:, :2, :2], S) + SIGMA * rng.standard_normal((M, N, 2))
    while True:
        V = rng.random((M, N)) >= MISSING
        if V.sum(1).min() >= 4 and V.sum(0).min() >= 2:
            break
    return S, R, np.where(V[..., None], Y, 0.0), V


def affine_optimum(S, R, Y, V):
    M, N = V.shape

    def res(x):
        F = x[: 6 * M].reshape(M, 2, 3)
        s = x[6 * M :].reshape(N, 2)
        r = np.einsum("mab,nb->mna", F[:, :, :2], s) + F[:, None, :, 2] - Y
        return (r * V[..., None]).ravel()

    F0 = np.concatenate([R[:, :2, :2], np.zeros((M, 2, 1))], axis=2)
    x0 = np.concatenate([F0.ravel(), S.ravel()])
    sol = least_squares(res, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=20000)
    r = res(sol.x)
    return float(r @ r)


def main():
    rng = np.random.default_rng(20261215)
    out = {}
    for M, N, n in SHAPES:
        Ys, Vs, costs = [], [], []
        for _ in range(n):
            S, R, Y, V = scene(rng, M, N)
            Ys.append(Y)
            Vs.append(V)
            costs.append(affine_optimum(S, R, Y, V))
        out[f"m{M}_Y"], out[f"m{M}_V"], out[f"m{M}_cost"] = np.stack(Ys), np.stack(Vs), np.array(costs)
        print(f"M={M} N={N}: {n} scenes, cost median {np.median(costs):.1f}")
    np.savez_compressed(OUT, **out)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
