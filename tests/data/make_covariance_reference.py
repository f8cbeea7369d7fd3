"""Monte-Carlo pose covariances for the `pose_covariance` tests.

    python tests/data/make_covariance_reference.py     # writes covariance_reference.npz

Independent of jaxaffine (numpy + scipy only). For each stored case — a model
(orthographic, weak-perspective, paraperspective), m model points uniform in a disk of
radius 100 px (on z = 0, or on a general plane), a rotation of given tilt, noise-free
images — 2,000 noisy images are drawn (i.i.d. Gaussian, std sigma px) and each is solved
by scipy's Levenberg–Marquardt (`least_squares`, tolerances 1e-14) on the full parameters
(rotation vector ω with R = R* exp([ω]×), t, and γ except for orthographic), started at
the true pose: the optimum on the true solution's branch. The sample covariance of
θ = (ω, t[, γ]) is stored. About 40 s on 2 cores.
"""

from __future__ import annotations

import multiprocessing as mp
import pathlib

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

DRAWS = 2000
# (model, m, tilt_deg, sigma, general_plane)
CASES = [
    (model, m, tilt, sigma, general)
    for model in ("orthographic", "weak_perspective", "paraperspective")
    for (m, tilt, sigma, general) in (
        (10, 20.0, 0.5, False),
        (10, 60.0, 0.5, False),
        (25, 40.0, 0.25, False),
        (12, 35.0, 0.5, True),
    )
]


def rot(tilt, az, spin):
    return (Rotation.from_euler("z", az) * Rotation.from_euler("x", tilt) * Rotation.from_euler("z", spin)).as_matrix()


def make_case(i, case):
    model, m, tilt, sigma, general = case
    rng = np.random.default_rng(1000 + i)
    r = 100 * np.sqrt(rng.uniform(0, 1, m))
    a = rng.uniform(0, 2 * np.pi, m)
    S = np.stack([r * np.cos(a), r * np.sin(a)], 1) + rng.normal(0, 20, 2)
    R_cam = rot(np.deg2rad(tilt), *rng.uniform(0, 2 * np.pi, 2))
    if general:  # points on a general plane x = G (s, 0) + g; the pose maps world -> camera
        G = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        g = rng.normal(0, 30, 3)
        X = S @ G[:, :2].T + g
        R = R_cam @ G.T
    else:
        X = S
        R = R_cam
    gamma = 1.0 if model == "orthographic" else rng.uniform(0.5, 2.0)
    d = rng.normal(0, 0.3, 2) if model == "paraperspective" else np.zeros(2)
    t = rng.normal(0, 10, 2)
    return dict(model=model, X=X, R=R, gamma=gamma, d=d, t=t, sigma=sigma)


def project(Rm, gamma, d, t, X):
    X3 = X if X.shape[1] == 3 else np.concatenate([X, np.zeros((len(X), 1))], 1)
    P = gamma * (Rm[:2] + d[:, None] * Rm[2][None, :])
    return X3 @ P.T + t


def solve_case(args):
    i, case = args
    c = make_case(i, case)
    X, R, d = c["X"], c["R"], c["d"]
    Y0 = project(R, c["gamma"], d, c["t"], X)
    ortho = c["model"] == "orthographic"
    rng = np.random.default_rng(5000 + i)

    def unpack(p):
        Rm = R @ Rotation.from_rotvec(p[:3]).as_matrix()
        return Rm, (c["gamma"] if ortho else p[5]), p[3:5]

    def resid(p, Y):
        Rm, g, t = unpack(p)
        return (project(Rm, g, d, t, X) - Y).ravel()

    p0 = np.concatenate([np.zeros(3), c["t"]] + ([] if ortho else [[c["gamma"]]]))
    thetas = []
    for _ in range(DRAWS):
        Y = Y0 + c["sigma"] * rng.normal(size=Y0.shape)
        sol = least_squares(resid, p0, args=(Y,), method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
        thetas.append(sol.x)
    thetas = np.asarray(thetas)
    return dict(c, Y=Y0, cov=np.cov(thetas.T))


def main():
    with mp.Pool(2) as pool:
        out = pool.map(solve_case, list(enumerate(CASES)))
    k = 6
    arrays = dict(
        model=np.array([o["model"] for o in out]),
        m=np.array([c[1] for c in CASES]),
        tilt_deg=np.array([c[2] for c in CASES]),
        sigma=np.array([o["sigma"] for o in out]),
        general=np.array([c[4] for c in CASES]),
        R=np.stack([o["R"] for o in out]),
        gamma=np.array([o["gamma"] for o in out]),
        d=np.stack([o["d"] for o in out]),
        t=np.stack([o["t"] for o in out]),
        draws=np.array(DRAWS),
    )
    for i, o in enumerate(out):
        arrays[f"X_{i}"] = o["X"]
        arrays[f"Y_{i}"] = o["Y"]
        cov = np.zeros((k, k))
        n = o["cov"].shape[0]
        cov[:n, :n] = o["cov"]
        arrays[f"cov_{i}"] = cov
    path = pathlib.Path(__file__).with_name("covariance_reference.npz")
    np.savez_compressed(path, **arrays)
    print("wrote", path, len(out), "cases")


if __name__ == "__main__":
    main()
