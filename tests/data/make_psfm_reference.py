"""Brute-force references for the planar SfM tests (Collins & Bartoli, TPAMI 2017).

    python tests/data/make_psfm_reference.py      # writes psfm_reference.npz (~5 min, 2 cores)

Independent of jaxaffine (numpy + scipy only). Scenes follow Collins & Bartoli (TPAMI 2017) §IV-C: N points
uniform in a square, centered, scaled to a mean distance of 100 to the origin; M
rotations from ZYX Euler angles uniform in [-80°, 80°]; t = 0; orthographic projection;
i.i.d. Gaussian noise.

* ``upgrade_*``: for 500 scenes (M ∈ {3, 4, 5, 8, 12}, σ ∈ {0, 0.5, 2, 5}, N = 20) the
  rank-2 affine blocks ``M^A`` (numpy SVD, normalized to mean squared Frobenius norm 1)
  and every positive-definite local minimum of Algorithm 3's cost
  ``C(w) = Σ_i (b_i · (w, w1 w3 - w2²) - 1)²``, found by scipy's ``trust-exact`` from 200
  random starts (exact gradient and Hessian), merged to 1e-6.
* ``ba_*``: 100 scenes each for M = 4 and M = 8 (N = 20, σ = 2): the image points, the
  ground truth and the cost of an orthographic bundle adjustment (scipy
  ``least_squares``, method "lm", tolerances 1e-15) started at the ground truth, over the
  structure (N, 2), rotation vectors and translations.
"""

from __future__ import annotations

import multiprocessing as mp
import pathlib

import numpy as np
from scipy.optimize import least_squares, minimize
from scipy.spatial.transform import Rotation

OUT = pathlib.Path(__file__).with_name("psfm_reference.npz")
M_MAX = 12
UP_MS = (3, 4, 5, 8, 12)
UP_NOISES = (0.0, 0.5, 2.0, 5.0)
UP_PER = 25
STARTS = 300
SLOTS = 6
BA_MS = (4, 8)
BA_PER = 100


def euler_zyx(a):
    yaw, pitch, roll = a
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


def scene(rng, N, M, sigma):
    S = rng.uniform(-1, 1, (N, 2))
    S -= S.mean(0)
    S *= 100 / np.linalg.norm(S, axis=1).mean()
    R = np.stack([euler_zyx(rng.uniform(-1, 1, 3) * np.deg2rad(80)) for _ in range(M)])
    Y = np.einsum("mij,nj->mni", R[:, :2, :2], S) + sigma * rng.standard_normal((M, N, 2))
    return S, R, Y


def affine_blocks(Y):
    M, N = Y.shape[:2]
    Q = np.transpose(Y - Y.mean(1, keepdims=True), (0, 2, 1)).reshape(2 * M, N)
    U, s, _ = np.linalg.svd(Q, full_matrices=False)
    MA = (U[:, :2] * np.sqrt(s[:2])).reshape(M, 2, 2)
    return MA / np.sqrt(np.mean(np.sum(MA * MA, axis=(1, 2))))


def rows(MA):
    E = np.einsum("mki,mkj->mij", MA, MA)
    d = np.linalg.det(MA)
    return np.stack([E[:, 0, 0], 2 * E[:, 0, 1], E[:, 1, 1], -d * d], 1)


def cost_grad_hess(w, B):
    x = np.r_[w, w[0] * w[2] - w[1] ** 2]
    r = B @ x - 1
    gphi = np.array([w[2], -2 * w[1], w[0]])
    J = B[:, :3] + np.outer(B[:, 3], gphi)
    Hphi = np.array([[0, 0, 1.0], [0, -2, 0], [1, 0, 0]])
    return r @ r, 2 * J.T @ r, 2 * (J.T @ J + (B[:, 3] @ r) * Hphi)


def local_minima(B, rng):
    found = []
    scale = 1.0
    for _ in range(STARTS):
        w1, w3 = np.exp(rng.uniform(np.log(1e-3), np.log(1e4), 2)) * scale
        w2 = rng.uniform(-1, 1) * np.sqrt(w1 * w3)
        res = minimize(
            lambda w: cost_grad_hess(w, B)[0],
            np.array([w1, w2, w3]),
            jac=lambda w: cost_grad_hess(w, B)[1],
            hess=lambda w: cost_grad_hess(w, B)[2],
            method="trust-exact",
            options={"gtol": 1e-13, "maxiter": 500},
        )
        w = res.x
        for _ in range(5):  # Newton polish
            _, g, H = cost_grad_hess(w, B)
            try:
                w = w - np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                break
        C, g, H = cost_grad_hess(w, B)
        if not np.all(np.isfinite(w)):
            continue
        ev = np.linalg.eigvalsh(H)
        pd = w[0] > 0 and w[2] > 0 and w[0] * w[2] - w[1] ** 2 > 0
        if (
            pd
            and ev[0] > 1e-12 * ev[-1]
            and np.linalg.norm(g) < 1e-9 * (1 + np.linalg.norm(B)) * (1 + np.linalg.norm(w)) ** 2
        ):
            if not any(np.linalg.norm(w - f) < 1e-6 * (1 + np.linalg.norm(w)) for f in found):
                found.append(w)
    found.sort(key=lambda w: cost_grad_hess(w, B)[0])
    return found


def upgrade_case(args):
    seed, M, sigma = args
    rng = np.random.default_rng(seed)
    S, R, Y = scene(rng, 20, M, sigma)
    MA = affine_blocks(Y)
    mins = local_minima(rows(MA), rng)
    return MA, mins


def ba_residuals(p, Y, M, N):
    S = p[: 2 * N].reshape(N, 2)
    rv = p[2 * N : 2 * N + 3 * M].reshape(M, 3)
    t = p[2 * N + 3 * M :].reshape(M, 2)
    R = Rotation.from_rotvec(rv).as_matrix()
    return (np.einsum("mij,nj->mni", R[:, :2, :2], S) + t[:, None] - Y).ravel()


def ba_case(args):
    seed, M = args
    rng = np.random.default_rng(seed)
    S, R, Y = scene(rng, 20, M, 2.0)
    N = 20
    p0 = np.r_[S.ravel(), Rotation.from_matrix(R).as_rotvec().ravel(), np.zeros(2 * M)]
    res = least_squares(
        ba_residuals, p0, args=(Y, M, N), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=20000
    )
    return S, R, Y, 2 * res.cost


def main():
    cases = [
        (1000 + 100 * i + k, M, sigma)
        for i, (M, sigma) in enumerate([(M, s) for M in UP_MS for s in UP_NOISES])
        for k in range(UP_PER)
    ]
    with mp.Pool(2) as pool:
        up = pool.map(upgrade_case, cases, chunksize=4)
        ba = {M: pool.map(ba_case, [(50000 + 1000 * M + k, M) for k in range(BA_PER)]) for M in BA_MS}
    n = len(cases)
    MA = np.zeros((n, M_MAX, 2, 2))
    used = np.zeros((n, M_MAX), bool)
    mins = np.full((n, SLOTS, 3), np.nan)
    count = np.zeros(n, int)
    for c, ((_, M, _), (ma, ws)) in enumerate(zip(cases, up)):
        MA[c, :M] = ma
        used[c, :M] = True
        count[c] = len(ws)
        for k, w in enumerate(ws[:SLOTS]):
            mins[c, k] = w
    out = dict(
        upgrade_MA=MA,
        upgrade_used=used,
        upgrade_minima=mins,
        upgrade_count=count,
        upgrade_M=np.array([c[1] for c in cases]),
        upgrade_sigma=np.array([c[2] for c in cases]),
    )
    for M in BA_MS:
        out[f"ba{M}_S"] = np.stack([b[0] for b in ba[M]])
        out[f"ba{M}_R"] = np.stack([b[1] for b in ba[M]])
        out[f"ba{M}_Y"] = np.stack([b[2] for b in ba[M]])
        out[f"ba{M}_cost"] = np.array([b[3] for b in ba[M]])
    np.savez_compressed(OUT, **out)
    print(
        f"wrote {OUT}: {n} upgrade problems (minima per problem: {np.bincount(count)}), "
        f"{sum(len(v) for v in ba.values())} BA problems"
    )


if __name__ == "__main__":
    main()
