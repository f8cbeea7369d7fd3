"""Brute-force global minima for the metric affine correction tests (Bartoli, Collins & Pizarro, CVIU 2015).

    python tests/data/make_correction_reference.py     # writes correction_reference.npz

Independent of jaxaffine: for each P (and d), every model's cost is minimized over
rotation vectors by multi-start BFGS (scipy) on the reduced problem — for fixed R the
optimal scale is closed form, so the cost is ``||P||² + 2 - 2<P, R[:2]>`` (orthographic)
and ``||P||² - max(0, <DᵀP, R>)² / ||D||²`` (weak-perspective: D = [I 0];
paraperspective: D = [I d]) — from 8 random starts, the best one then polished by a
Riemannian Newton polish with the exact gradient and Hessian. Categories follow the study
notes (§9): generic, scaled (1e-3 … 1e3), near rank 1
(σ₂/σ₁ = 1e-4, 1e-8, 1e-12), exact rank 1, σ₁ = σ₂ (σ = 1, random σ, σ₁/σ₂ - 1 = 1e-9),
P = 0, metric cameras with 0 / 10 / 50 / 100 % noise; d cycles over 0, 1e-6, N(0, 1),
10 N(0, 1). Deterministic (seeded); takes a few minutes on 2 cores.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

PER_CATEGORY = 200
STARTS = 8


def _rot(rng):
    return Rotation.random(random_state=rng).as_matrix()


def _with_singular_values(rng, s1, s2):
    U = np.linalg.qr(rng.normal(size=(2, 2)))[0]
    V = _rot(rng)
    return U @ np.c_[np.diag([s1, s2]), np.zeros(2)] @ V.T


def make_P(rng, category):
    if category == "generic":
        return rng.normal(size=(2, 3))
    if category == "scaled":
        return rng.normal(size=(2, 3)) * 10.0 ** rng.uniform(-3, 3)
    if category.startswith("near_rank1_"):
        ratio = float(category.split("_")[-1])
        s1 = 10.0 ** rng.uniform(-1, 1)
        return _with_singular_values(rng, s1, ratio * s1)
    if category == "rank1":
        return np.outer(rng.normal(size=2), rng.normal(size=3))
    if category == "equal_sv_one":
        return _with_singular_values(rng, 1.0, 1.0)
    if category == "equal_sv":
        s = 10.0 ** rng.uniform(-2, 2)
        return _with_singular_values(rng, s, s)
    if category == "nearly_equal_sv":
        s = 10.0 ** rng.uniform(-1, 1)
        return _with_singular_values(rng, s * (1 + 1e-9), s)
    if category == "zero":
        return np.zeros((2, 3))
    if category.startswith("metric_noise_"):
        level = float(category.split("_")[-1]) / 100
        R = _rot(rng)
        alpha = 10.0 ** rng.uniform(-1, 1)
        d = rng.normal(size=2)
        kind = rng.integers(3)
        P0 = R[:2] if kind == 0 else alpha * (R[:2] if kind == 1 else np.c_[np.eye(2), d] @ R)
        N = rng.normal(size=(2, 3))
        return P0 + level * np.linalg.norm(P0) * N / np.linalg.norm(N)
    raise ValueError(category)


CATEGORIES = [
    "generic",
    "scaled",
    "near_rank1_1e-4",
    "near_rank1_1e-8",
    "near_rank1_1e-12",
    "rank1",
    "equal_sv_one",
    "equal_sv",
    "nearly_equal_sv",
    "zero",
    "metric_noise_0",
    "metric_noise_10",
    "metric_noise_50",
    "metric_noise_100",
]


def make_d(rng, i):
    kind = i % 4
    if kind == 0:
        return np.zeros(2)
    if kind == 1:
        return 1e-6 * rng.normal(size=2)
    if kind == 2:
        return rng.normal(size=2)
    return 10 * rng.normal(size=2)


def _maximize_inner(A, rng):
    """max over SO(3) of <A, R> by multi-start BFGS on the rotation vector."""

    def f(w):
        R = Rotation.from_rotvec(w).as_matrix()
        return -np.sum(A * R)

    best_val, best_w = -np.inf, None
    for _ in range(STARTS):
        r = minimize(
            f, Rotation.random(random_state=rng).as_rotvec(), method="BFGS", options=dict(gtol=1e-14, maxiter=500)
        )
        if -r.fun > best_val:
            best_val, best_w = -r.fun, r.x
    return _newton_polish(A, Rotation.from_rotvec(best_w).as_matrix(), best_val)


_E = np.array(
    [[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]], [[0, -1, 0], [1, 0, 0], [0, 0, 0]]],
    dtype=float,
)


def _newton_polish(A, R, val, iters=40):
    """Riemannian Newton ascent of <A, R exp([w]x)> with the exact gradient and Hessian at
    w = 0 (re-centered every step), step length clipped to 0.5 rad and monotone. Needed
    because BFGS with finite differences stalls in the nearly flat valleys of near-rank-1
    P (σ₂/σ₁ ~ 1e-8) before the cost is converged to 1e-10."""
    for _ in range(iters):
        B = R.T @ A  # <A, R X> = <Rᵀ A, X>
        g = np.array([np.sum(B * E) for E in _E])
        H = np.array([[np.sum(B * (Ek @ El + El @ Ek)) / 2 for El in _E] for Ek in _E])
        w_eig, V = np.linalg.eigh(H)
        # maximize the quadratic model; non-negative curvature directions: gradient step
        step = np.zeros(3)
        for lam, v in zip(w_eig, V.T):
            gv = g @ v
            step += (-gv / lam if lam < -1e-300 else np.sign(gv) * 0.1) * v
        nrm = np.linalg.norm(step)
        if nrm > 0.5:
            step *= 0.5 / nrm
        for _ in range(30):
            R_new = R @ Rotation.from_rotvec(step).as_matrix()
            v_new = np.sum(A * R_new)
            if v_new >= val:
                break
            step *= 0.5
        else:
            break
        if v_new == val:
            break
        R, val = R_new, v_new
    return val


def brute_force_costs(P, d, rng):
    nP2 = np.sum(P * P)
    A_or = np.r_[P, np.zeros((1, 3))]
    c_or = nP2 + 2 - 2 * _maximize_inner(A_or, rng)
    D0 = np.c_[np.eye(2), np.zeros(2)]
    c_wp = nP2 - max(_maximize_inner(D0.T @ P, rng), 0.0) ** 2 / 2.0
    D = np.c_[np.eye(2), d]
    c_pp = nP2 - max(_maximize_inner(D.T @ P, rng), 0.0) ** 2 / np.sum(D * D)
    return c_or, c_wp, c_pp


def main():
    rng = np.random.default_rng(20261212)
    Ps, ds, cats, costs = [], [], [], []
    t0 = time.time()
    i = 0
    for category in CATEGORIES:
        for _ in range(PER_CATEGORY):
            P = make_P(rng, category)
            d = make_d(rng, i)
            Ps.append(P)
            ds.append(d)
            cats.append(category)
            costs.append(brute_force_costs(P, d, rng))
            i += 1
        print(f"{category:20s} done ({time.time() - t0:.0f} s)", flush=True)
    out = pathlib.Path(__file__).with_name("correction_reference.npz")
    costs = np.asarray(costs)
    np.savez_compressed(
        out,
        P=np.asarray(Ps),
        d=np.asarray(ds),
        category=np.asarray(cats),
        cost_or=costs[:, 0],
        cost_wp=costs[:, 1],
        cost_pp=costs[:, 2],
    )
    print(f"wrote {out}: {len(Ps)} problems")


if __name__ == "__main__":
    main()
