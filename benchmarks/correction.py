"""Metric affine correction (Bartoli, Collins & Pizarro, CVIU 2015): throughput and the paper's §6 comparison.

    python benchmarks/correction.py [--quick]
    python benchmarks/correction.py --plot-only   # redraw the figure from results/correction.json

(a) Throughput of ``correct_orthographic / _weak_perspective / _paraperspective`` under
    ``jit(vmap)``, float64 and float32, batch 10³ … 10⁶, against a straightforward
    ``jnp.linalg.svd`` implementation of the paper's procedures (ORAC, WPAC, PPAC with
    reduced SVDs) timed interleaved in the same run.
(b) §6: metric cameras (random R, scale, d) perturbed by Gaussian noise of 0 … 100 % of
    the matrix norm; ALG (our closed forms) against an independent global method with
    refinement — multi-start Levenberg–Marquardt (optimistix, vmapped over starts and
    problems, best of the starts) — and ALGREF (LM started from ALG). Reported per noise
    level: mean / std of the rotation discrepancy (degrees) and scale discrepancy to the
    multi-start LM solution, residuals sqrt(O) of each, time per problem.

Writes results/correction.json and results/correction.png.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import RESULTS, enable_x64, pyplot, save_figure, save_json, time_pair

enable_x64()

import optimistix as optx  # noqa: E402

import jaxaffine as ja  # noqa: E402
from jaxaffine import synth  # noqa: E402

MODELS = ("orthographic", "weak_perspective", "paraperspective")


# ----------------------------------------------------------------------------------
# straightforward jnp.linalg.svd versions of ORAC / WPAC / PPAC (paper Tables 3-5)


def svd_orac(P):
    U, s, Vh = jnp.linalg.svd(P, full_matrices=False)
    Rbar = U @ Vh
    R = jnp.concatenate([Rbar, jnp.cross(Rbar[0], Rbar[1])[None]], axis=0)
    return R, jnp.ones((), P.dtype), jnp.sum((P - Rbar) ** 2)


def svd_wpac(P):
    U, s, Vh = jnp.linalg.svd(P, full_matrices=False)
    Rbar = U @ Vh
    R = jnp.concatenate([Rbar, jnp.cross(Rbar[0], Rbar[1])[None]], axis=0)
    a = 0.5 * (s[0] + s[1])
    return R, a, jnp.sum((P - a * Rbar) ** 2)


def svd_ppac(P, d):
    D = jnp.concatenate([jnp.eye(2, dtype=P.dtype), d[:, None]], axis=1)
    Up, sp, Vph = jnp.linalg.svd(P, full_matrices=False)
    Ud, sd, Vdh = jnp.linalg.svd(D, full_matrices=False)
    U = Ud.T @ Up
    beta = sd[0] * sp[0] + sd[1] * sp[1]
    gamma = sd[0] * sp[1] + sd[1] * sp[0]
    delta = sd[0] ** 2 + sd[1] ** 2
    eta = jnp.sqrt(beta**2 * U[1, 1] ** 2 + gamma**2 * U[0, 1] ** 2)
    alpha = eta / delta
    Y = jnp.asarray([[beta * U[0, 0], gamma * U[0, 1]], [gamma * U[1, 0], beta * U[1, 1]]]) / eta
    R = Vdh.T @ Y @ Vph + jnp.linalg.det(U) * jnp.outer(jnp.cross(Vdh[0], Vdh[1]), jnp.cross(Vph[0], Vph[1]))
    Rbar = R[:2] + d[:, None] * R[2][None]
    return R, alpha, jnp.sum((P - alpha * Rbar) ** 2)


def ours(model):
    if model == "paraperspective":
        return lambda P, d: (lambda r: (r.R, r.scale, r.cost))(ja.correct_paraperspective(P, d))
    fn = ja.correct_orthographic if model == "orthographic" else ja.correct_weak_perspective
    return lambda P, d: (lambda r: (r.R, r.scale, r.cost))(fn(P))


def baseline(model):
    if model == "paraperspective":
        return svd_ppac
    return (lambda P, d: svd_orac(P)) if model == "orthographic" else (lambda P, d: svd_wpac(P))


def throughput(batches, repeats):
    rows = []
    for dtype in (jnp.float64, jnp.float32):
        for n in batches:
            key = jax.random.key(n)
            P = jax.random.normal(key, (n, 2, 3), dtype)
            d = jax.random.normal(jax.random.fold_in(key, 1), (n, 2), dtype)
            for model in MODELS:
                f = jax.jit(jax.vmap(ours(model)))
                g = jax.jit(jax.vmap(baseline(model)))
                rep = max(3, min(repeats, int(2e7 / n)))
                t = time_pair(f, (P, d), g, (P, d), repeats=rep)
                a, b = f(P, d), g(P, d)
                cost_diff = float(jnp.max(jnp.abs(a[2] - b[2]) / jnp.maximum(1, jnp.sum(P**2, axis=(1, 2)))))
                row = dict(
                    model=model,
                    dtype=jnp.dtype(dtype).name,
                    batch=n,
                    ours_per_s=n / t["min_a"],
                    svd_per_s=n / t["min_b"],
                    speedup=t["min_b"] / t["min_a"],
                    ours_per_s_median=n / t["median_a"],
                    svd_per_s_median=n / t["median_b"],
                    ours_compile_s=t["first_a"] - t["min_a"],
                    svd_compile_s=t["first_b"] - t["min_b"],
                    max_cost_difference=cost_diff,
                )
                rows.append(row)
                print(
                    f"{model:17s} {row['dtype']:8s} n={n:8d}  ours {row['ours_per_s']:10.3e}/s  "
                    f"jnp.linalg.svd {row['svd_per_s']:10.3e}/s  x{row['speedup']:6.1f}  "
                    f"|Δcost| {cost_diff:.1e}",
                    flush=True,
                )
    return rows


# ----------------------------------------------------------------------------------
# §6: ALG against multi-start LM


def _residual_fn(model):
    def residual(y, args):
        P, d = args
        w, log_s = y
        R = ja.so3_exp(w)
        s = jnp.ones_like(log_s) if model == "orthographic" else jnp.exp(log_s)
        Rbar = R[:2] + d[:, None] * R[2][None]
        return (P - s * Rbar).reshape(-1)

    return residual


def lm_solve(model, P, d, w0, s0, max_steps=200):
    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-14)
    sol = optx.least_squares(
        _residual_fn(model), solver, (w0, jnp.log(s0)), args=(P, d), max_steps=max_steps, throw=False
    )
    w, log_s = sol.value
    R = ja.so3_exp(w)
    s = jnp.ones_like(log_s) if model == "orthographic" else jnp.exp(log_s)
    r = _residual_fn(model)(sol.value, (P, d))
    return R, s, jnp.sum(r * r)


def multistart_lm(model, P, d, key, starts):
    k1, k2 = jax.random.split(key)
    W0 = jax.vmap(ja.so3_log)(ja.random_rotation(k1, shape=(starts,), dtype=P.dtype))
    s0 = jnp.full((starts,), jnp.linalg.norm(P) / jnp.sqrt(2.0))
    Rs, ss, cs = jax.vmap(lambda w, s: lm_solve(model, P, d, w, s))(W0, s0)
    i = jnp.argmin(cs)
    return Rs[i], ss[i], cs[i]


def _timed(fn, *args):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def section6(levels, trials, starts):
    out = []
    for model in MODELS:
        for level in levels:
            key = jax.random.key(int(1000 * level) + 7)
            pb = synth.batch(
                synth.affine_camera_problem, key, trials, model=model, noise=float(level), log10_scale_range=(-1.0, 1.0)
            )
            alg = jax.jit(jax.vmap(ours(model)))
            R_a, s_a, c_a = alg(pb.P, pb.d)
            keys = jax.random.split(jax.random.fold_in(key, 3), trials)
            ms = jax.jit(jax.vmap(lambda P, d, k: multistart_lm(model, P, d, k, starts)))  # noqa: B023
            t0 = time.perf_counter()
            R_m, s_m, c_m = jax.block_until_ready(ms(pb.P, pb.d, keys))
            t_first = time.perf_counter() - t0
            t0 = time.perf_counter()
            jax.block_until_ready(ms(pb.P, pb.d, keys))
            t_ms = (time.perf_counter() - t0) / trials
            ref = jax.jit(jax.vmap(lambda P, d, R, s: lm_solve(model, P, d, ja.so3_log(R), jnp.maximum(s, 1e-12))))  # noqa: B023
            R_r, s_r, c_r = jax.block_until_ready(ref(pb.P, pb.d, R_a, s_a))
            t_alg = min(_timed(alg, pb.P, pb.d) for _ in range(5)) / trials
            rot = np.asarray(ja.rotation_angle_deg(R_a, R_m))
            rot_ref = np.asarray(ja.rotation_angle_deg(R_r, R_m))
            row = dict(
                model=model,
                noise=float(level),
                trials=trials,
                starts=starts,
                rot_disc_mean=float(rot.mean()),
                rot_disc_std=float(rot.std()),
                algref_rot_disc_mean=float(rot_ref.mean()),
                scale_disc_mean=float(np.abs(np.asarray(s_a - s_m)).mean()),
                scale_disc_std=float(np.abs(np.asarray(s_a - s_m)).std()),
                residual_alg=float(np.sqrt(np.asarray(c_a)).mean()),
                residual_lm=float(np.sqrt(np.asarray(c_m)).mean()),
                residual_algref=float(np.sqrt(np.asarray(c_r)).mean()),
                lm_lower_than_alg=int(np.sum(np.asarray(c_m) < np.asarray(c_a) - 1e-12)),
                alg_s_per_problem=t_alg,
                multistart_lm_s_per_problem=t_ms,
                multistart_lm_compile_s=t_first,
            )
            out.append(row)
            print(
                f"§6 {model:17s} noise {level:4.2f}: rot disc {row['rot_disc_mean']:.1e}±{row['rot_disc_std']:.1e} deg,"
                f" scale disc {row['scale_disc_mean']:.1e},"
                f" sqrt(O) ALG {row['residual_alg']:.4f} LM {row['residual_lm']:.4f},"
                f" LM<ALG in {row['lm_lower_than_alg']}, ALG {t_alg * 1e9:.0f} ns, LM {t_ms * 1e6:.0f} µs",
                flush=True,
            )
    return out


def plot(rows6, path):
    """The §6 residual of ALG and of the multi-start LM against the noise level (linear
    axes). Their rotation and scale discrepancies are at the LM's tolerance or at rounding
    level, which a log axis would only show as noise: they are in the JSON."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4))
    for model in MODELS:
        rs = [r for r in rows6 if r["model"] == model]
        x = [100 * r["noise"] for r in rs]
        (line,) = ax.plot(x, [r["residual_alg"] for r in rs], "o-", label=f"{model}, ALG (closed form)")
        ax.plot(x, [r["residual_lm"] for r in rs], "x--", color=line.get_color(), label=f"{model}, multi-start LM")
    trials = rows6[0]["trials"] if rows6 else 0
    ax.set(
        xlabel="noise (% of ‖P‖)",
        ylabel="mean √cost (units of P)",
        title=f"residual of the closest metric camera ({trials} trials per level)",
    )
    save_figure(fig, [ax], path, legend_size=7)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--trials", type=int, default=1000, help="§6 trials per noise level (paper: 10,000)")
    ap.add_argument("--starts", type=int, default=8, help="LM starts per problem")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw results/correction.png from the JSON")
    args = ap.parse_args()
    if args.plot_only:
        import json

        plot(json.loads((RESULTS / "correction.json").read_text())["section6"], RESULTS / "correction.png")
        return
    batches = (1000, 10_000) if args.quick else (1000, 10_000, 100_000, 1_000_000)
    levels = (0.0, 0.5, 1.0) if args.quick else tuple(np.round(np.linspace(0, 1, 11), 2))
    trials = 50 if args.quick else args.trials
    if args.skip_throughput:  # keep the throughput rows of the previous run
        import json

        previous = RESULTS / "correction.json"
        rows = json.loads(previous.read_text())["throughput"] if previous.exists() else []
    else:
        rows = throughput(batches, repeats=15)
    rows6 = section6(levels, trials, args.starts)
    png = RESULTS / "correction.png"
    plot(rows6, png)
    path = save_json("correction", {"throughput": rows, "section6": rows6})
    print(f"wrote {path} and {png}")


if __name__ == "__main__":
    main()
