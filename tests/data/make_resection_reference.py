"""Brute-force global minima for the planar resection tests (Bartoli & Collins, JMIV 2018).

    python tests/data/make_resection_reference.py [--fresh]   # writes resection_reference.npz

Independent of jaxaffine (numpy + scipy only). Problems follow Bartoli & Collins (JMIV 2018) §6.2.1: m
points uniform in a disk, rescaled to a mean centroid distance of 50√2 px, a random
rotation with a given tilt, Gaussian image noise; weak-perspective / paraperspective
scales U[0.3, 2], d ~ N(0, 0.3²). Groups: tilt U[0°, 80°]; near-frontal tilt U[0°, 2°];
exactly frontal; and (orthographic) frontal squares. For each problem the global minimum
of the reprojection cost is found by (i) evaluating the cost — with translation and scale
in closed form for a fixed rotation — at 3,000 random rotations, (ii) running scipy's
Levenberg–Marquardt (``least_squares``, tolerances 1e-15) on the full parameters
(rotation vector, t, log γ) from the 12 best samples and 8 random ones, (iii) polishing
the best once more from a re-centered rotation parameterization; the lowest cost is
stored. Deterministic (seeded); about 15 minutes on 2 cores from scratch (``--fresh``);
otherwise the stored minima of unchanged problems are reused.
"""

from __future__ import annotations

import multiprocessing as mp
import pathlib
import sys
import time

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

M_MAX = 50
MS = (3, 4, 5, 10, 50)
NOISES = (0.0, 0.1, 0.5, 1.0, 2.0)
SAMPLES = 3000


def rot_with_tilt(rng, tilt):
    az, spin = rng.uniform(0, 2 * np.pi, 2)

    def rz(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    c, s = np.cos(tilt), np.sin(tilt)
    rx = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    return rz(az) @ rx @ rz(spin)


def points(rng, m, square=False):
    if square:
        P = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    else:
        r = np.sqrt(rng.uniform(0, 1, m))
        th = rng.uniform(0, 2 * np.pi, m)
        P = np.c_[r * np.cos(th), r * np.sin(th)]
    P = P - P.mean(0)
    P *= 50 * np.sqrt(2) / np.linalg.norm(P, axis=1).mean()
    return np.c_[P, np.zeros(len(P))]


def make_problem(rng, model, m, noise, tilt, square=False):
    X = points(rng, m, square)
    R = rot_with_tilt(rng, tilt)
    g = 1.0 if model == "orthographic" else rng.uniform(0.3, 2.0)
    d = 0.3 * rng.normal(size=2) if model == "paraperspective" else np.zeros(2)
    t = rng.normal(size=2) * 10
    D = np.c_[np.eye(2), d]
    Y = g * X @ (D @ R).T + t + noise * rng.normal(size=(len(X), 2))
    return X, Y, d, g, R


def _cost_fixed_R(Rs, X, Y, d, model):
    """Cost for each rotation in Rs (K, 3, 3) with t (and γ) optimal in closed form."""
    D = np.c_[np.eye(2), d]
    Xc, Yc = X - X.mean(0), Y - Y.mean(0)
    A = np.einsum("ij,kjl,ml->kmi", D, Rs, Xc)  # (K, m, 2): [I d] R x'
    if model == "orthographic":
        return np.sum((A - Yc) ** 2, axis=(1, 2))
    num = np.maximum(np.einsum("kmi,mi->k", A, Yc), 0)
    den = np.sum(A * A, axis=(1, 2))
    return np.sum(Yc**2) - num**2 / den


def _residual(p, X, Y, d, model, R0):
    R = R0 @ Rotation.from_rotvec(p[:3]).as_matrix()
    g = 1.0 if model == "orthographic" else np.exp(p[5])
    D = np.c_[np.eye(2), d]
    return (g * X @ (D @ R).T + p[3:5] - Y).ravel()


def brute_force(args):
    seed, X, Y, d, model = args
    rng = np.random.default_rng(seed)
    Rs = Rotation.random(SAMPLES, random_state=rng).as_matrix()
    c = _cost_fixed_R(Rs, X, Y, d, model)
    starts = list(np.argsort(c)[:12]) + list(rng.integers(0, SAMPLES, 8))
    best = (np.inf, None)
    n = 5 if model == "orthographic" else 6
    for i in starts:
        R0 = Rs[i]
        D = np.c_[np.eye(2), d]
        A = X @ (D @ R0).T
        g0 = (
            1.0
            if model == "orthographic"
            else max(np.sum((A - A.mean(0)) * (Y - Y.mean(0))) / np.sum((A - A.mean(0)) ** 2), 1e-3)
        )
        t0 = Y.mean(0) - g0 * A.mean(0)
        p0 = np.r_[np.zeros(3), t0, np.log(g0)][:n]
        r = least_squares(
            _residual, p0, args=(X, Y, d, model, R0), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=4000
        )
        cost = np.sum(r.fun**2)
        if cost < best[0]:
            best = (cost, (R0 @ Rotation.from_rotvec(r.x[:3]).as_matrix(), r.x))
    R1, p = best[1]
    r = least_squares(
        _residual,
        np.r_[np.zeros(3), p[3:]],
        args=(X, Y, d, model, R1),
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=4000,
    )
    return min(best[0], np.sum(r.fun**2))


def problems():
    rng = np.random.default_rng(20261213)
    out = []
    for model, n_gen in (("weak_perspective", 800), ("paraperspective", 800), ("orthographic", 1600)):
        for k in range(n_gen):
            m = MS[k % len(MS)]
            noise = NOISES[(k // len(MS)) % len(NOISES)]
            out.append((model, m, noise, np.deg2rad(rng.uniform(0, 80)), "tilt_0_80", False))
        n_near = 300 if model != "orthographic" else 500
        for k in range(n_near):
            m = MS[k % len(MS)]
            noise = NOISES[(k // len(MS)) % len(NOISES)]
            out.append((model, m, noise, np.deg2rad(rng.uniform(0, 2)), "tilt_0_2", False))
        for k in range(50):
            out.append((model, MS[k % len(MS)], NOISES[(k // len(MS)) % len(NOISES)], 0.0, "frontal", False))
        if model == "orthographic":
            for k in range(50):
                out.append((model, 4, NOISES[k % len(NOISES)], 0.0, "frontal_square", True))
    return out, rng


def extra_problems():
    """Orthographic supplement (own seed, so the problems above are unchanged): m = 20 and
    noise up to 2.5 px (the orthographic issue's range), tilt U[0°, 80°] and U[0°, 2°]."""
    rng = np.random.default_rng(20261214)
    out = []
    ms, noises = (3, 4, 5, 10, 20, 50), (0.0, 0.5, 1.5, 2.5)
    for k in range(300):
        m = ms[k % len(ms)]
        noise = noises[(k // len(ms)) % len(noises)]
        hi, group = (80, "tilt_0_80") if k < 200 else (2, "tilt_0_2")
        out.append(("orthographic", m, noise, np.deg2rad(rng.uniform(0, hi)), group, False))
    return out, rng


def main():
    spec, rng = problems()
    extra, rng_extra = extra_problems()
    Xs, Ys, ds, ws, models, groups, ms, noises, tilts, gts, Rgt = [], [], [], [], [], [], [], [], [], [], []
    jobs = []
    for i, (model, m, noise, tilt, group, square) in enumerate(spec + extra):
        X, Y, d, g, R = make_problem(rng if i < len(spec) else rng_extra, model, m, noise, tilt, square)
        mm = len(X)
        Xp = np.zeros((M_MAX, 3))
        Yp = np.zeros((M_MAX, 2))
        w = np.zeros(M_MAX)
        Xp[:mm], Yp[:mm], w[:mm] = X, Y, 1.0
        Xs.append(Xp), Ys.append(Yp), ds.append(d), ws.append(w), models.append(model), groups.append(group)
        ms.append(mm), noises.append(noise), tilts.append(tilt), gts.append(g), Rgt.append(R)
        jobs.append((i + 1, X, Y, d, model))
    t0 = time.time()
    out = pathlib.Path(__file__).with_name("resection_reference.npz")
    # reuse stored minima of identical problems (``--fresh`` recomputes everything)
    known = {}
    if out.exists() and "--fresh" not in sys.argv:
        old = np.load(out)
        for X, Y, c in zip(old["X"], old["Y"], old["cost_bf"]):
            known[(X.tobytes(), Y.tobytes())] = float(c)
    keys = [(Xp.tobytes(), Yp.tobytes()) for Xp, Yp in zip(Xs, Ys)]
    todo = [j for j, k in zip(jobs, keys) if k not in known]
    print(f"{len(jobs) - len(todo)} stored minima reused, {len(todo)} to compute", flush=True)
    with mp.Pool(2) as pool:
        new = {}
        for k, (job, c) in enumerate(zip(todo, pool.imap(brute_force, todo, chunksize=8))):
            new[job[0]] = c
            if k % 500 == 0:
                print(f"{k}/{len(todo)} ({time.time() - t0:.0f} s)", flush=True)
    costs = [known[k] if k in known else new[j[0]] for j, k in zip(jobs, keys)]
    np.savez_compressed(
        out,
        X=np.asarray(Xs),
        Y=np.asarray(Ys),
        d=np.asarray(ds),
        w=np.asarray(ws),
        model=np.asarray(models),
        group=np.asarray(groups),
        m=np.asarray(ms),
        noise=np.asarray(noises),
        tilt=np.asarray(tilts),
        scale_true=np.asarray(gts),
        R_true=np.asarray(Rgt),
        cost_bf=np.asarray(costs),
    )
    print(f"wrote {out}: {len(jobs)} problems in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
