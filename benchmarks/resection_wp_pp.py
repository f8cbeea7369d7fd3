"""Weak-perspective and paraperspective planar resection (Bartoli & Collins, JMIV 2018, §5): throughput
against OpenCV's IPPE, accuracy on perspective scenes (§6.2.3), peak memory.

    python benchmarks/resection_wp_pp.py [--quick]
    python benchmarks/resection_wp_pp.py --plot-only   # redraw the figure from results/resection_wp_pp.json

(a) Throughput of ``resect_weak_perspective`` / ``resect_paraperspective`` under
    ``jit(vmap)``, float64 and float32, batch 10³ … 10⁶, m ∈ {3, 4, 10, 100}, model points
    given as (m, 2) (on z = 0) and as (m, 3); OpenCV ``solvePnPGeneric(...,
    SOLVEPNP_IPPE)`` timed per call in a Python loop on the same (perspective) scenes in
    the same run (IPPE needs m ≥ 4).
(b) §6.2.3: perspective camera (f = 4000 px, 500 × 500 image, depth 2f), noise 0–2 px,
    m ∈ {4, 5, 20}: rotation error of ALGWP, ALGPP (d from the image centroid and K),
    IPPE and a perspective Levenberg–Marquardt refinement (optimistix, from both ALGPP
    solutions); every method returns two poses and the error is that of the closer one
    (the two-fold ambiguity is not resolved by any of them).
(c) Peak memory of one call on 10⁶ problems at m = 10 (a fresh subprocess).

Writes results/resection_wp_pp.json and results/resection_wp_pp.png.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
from _common import RESULTS, enable_x64, ippe_seconds_per_call, pyplot, save_figure, save_json, time_jitted

enable_x64()

import cv2  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxaffine as ja  # noqa: E402
from jaxaffine import synth  # noqa: E402


def solvers():
    def wp(X, Y, d):
        return ja.resect_weak_perspective(X, Y)

    def pp(X, Y, d):
        return ja.resect_paraperspective(X, Y, d)

    return {"weak_perspective": wp, "paraperspective": pp}


def ippe_time(pb, n_calls):
    return ippe_seconds_per_call(pb.X, pb.Y, pb.camera.K, n_calls)


def throughput(batches, ms, quick):
    rows = []
    ippe = {}
    for m in ms:
        for n in batches:
            if m >= 100 and n > 100_000:
                continue
            for dtype in (jnp.float64, jnp.float32):
                pb = synth.batch(
                    synth.perspective_resection_problem, jax.random.key(m * 7 + n), n, m=m, sigma=1.0, dtype=dtype
                )
                if m >= 4 and m not in ippe:
                    ippe[m] = ippe_time(
                        synth.batch(synth.perspective_resection_problem, jax.random.key(1), 2000, m=m, sigma=1.0),
                        300 if quick else 2000,
                    )
                for name, fn in solvers().items():
                    for dims in (2, 3):
                        X = pb.X[..., :dims]
                        f = jax.jit(jax.vmap(fn))
                        rep = max(3, min(15, int(3e6 / n)))
                        first, med, _ = time_jitted(f, X, pb.Y, pb.d, repeats=rep)
                        row = dict(
                            model=name,
                            m=m,
                            batch=n,
                            dtype=jnp.dtype(dtype).name,
                            X_dims=dims,
                            per_s=n / med,
                            compile_s=first - med,
                            ippe_s_per_call=ippe.get(m),
                            speedup_vs_ippe=(ippe[m] * n / med) if m in ippe else None,
                        )
                        rows.append(row)
                        print(
                            f"{name:17s} m={m:3d} n={n:8d} {row['dtype']} X(m,{dims}) {row['per_s']:10.3e}/s"
                            + (f"  IPPE {1 / ippe[m]:9.3e}/s  x{row['speedup_vs_ippe']:7.1f}" if m in ippe else ""),
                            flush=True,
                        )
    return rows


# ----------------------------------------------------------------------------------
# perspective refinement for (b)


def _persp_residual(y, args):
    X, Y, K = args
    w, t = y
    R = ja.so3_exp(w)
    return (ja.PerspectiveCamera(R, t, K).project(X) - Y).reshape(-1)


def perspective_lm(X, Y, K, R0, t0):
    sol = optx.least_squares(
        _persp_residual,
        optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10),
        (ja.so3_log(R0), t0),
        args=(X, Y, K),
        max_steps=100,
        throw=False,
    )
    w, t = sol.value
    r = _persp_residual(sol.value, (X, Y, K))
    return ja.so3_exp(w), jnp.sum(r * r)


def pp_to_perspective_init(res, K, i):
    """A perspective pose from a paraperspective solution: depth f / γ, the centroid's
    sightline from the translation."""
    R = res.R[i]
    f = K[0, 0]
    z = f / res.scale[i]
    c = (res.t[i] - K[:2, 2]) / f
    return R, z * jnp.concatenate([c, jnp.ones(1, c.dtype)])


def accuracy(trials, levels, ms):
    out = []
    for m in ms:
        for sigma in levels:
            pb = synth.batch(
                synth.perspective_resection_problem,
                jax.random.key(int(100 * sigma) + m),
                trials,
                m=m,
                sigma=float(sigma),
            )
            wp = jax.jit(jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y)))(pb.X, pb.Y)
            pp = jax.jit(jax.vmap(lambda X, Y, d: ja.resect_paraperspective(X, Y, d)))(pb.X, pb.Y, pb.d)

            def best_err(R2):
                e = jnp.stack([ja.rotation_angle_deg(R2[:, i], pb.camera.R) for i in range(2)])  # noqa: B023
                return np.asarray(jnp.min(e, axis=0))

            e_wp, e_pp = best_err(wp.R), best_err(pp.R)

            def refine(X, Y, K, res):  # perspective LM from both paraperspective solutions
                return jnp.stack([perspective_lm(X, Y, K, *pp_to_perspective_init(res, K, i))[0] for i in range(2)])

            e_lm = best_err(jax.jit(jax.vmap(refine))(pb.X, pb.Y, pb.camera.K, pp))
            e_ippe = []
            Xn, Yn, Kn, Rt = map(np.asarray, (pb.X, pb.Y, pb.camera.K, pb.camera.R))
            for i in range(trials):
                _, rvecs, tvecs, errs = cv2.solvePnPGeneric(Xn[i], Yn[i], Kn[i], None, flags=cv2.SOLVEPNP_IPPE)
                e_ippe.append(
                    min(
                        float(ja.rotation_angle_deg(jnp.asarray(cv2.Rodrigues(r)[0]), jnp.asarray(Rt[i])))
                        for r in rvecs
                    )
                )
            row = dict(
                m=m,
                sigma=float(sigma),
                trials=trials,
                wp_mean=float(np.mean(e_wp)),
                pp_mean=float(np.mean(e_pp)),
                ippe_mean=float(np.mean(e_ippe)),
                lm_mean=float(np.mean(e_lm)),
                wp_median=float(np.median(e_wp)),
                pp_median=float(np.median(e_pp)),
                ippe_median=float(np.median(e_ippe)),
                lm_median=float(np.median(e_lm)),
            )
            out.append(row)
            print(
                f"§6.2.3 m={m:2d} σ={sigma:.2f}px  rotation error (deg, mean): WP {row['wp_mean']:.3f}  "
                f"PP {row['pp_mean']:.3f}  IPPE {row['ippe_mean']:.3f}  LM {row['lm_mean']:.3f}",
                flush=True,
            )
    return out


PEAK_SCRIPT = r"""
import jax, resource, time, json
import numpy as np
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxaffine as ja
n, m = 1_000_000, 10
rng = np.random.default_rng(0)
X = jnp.asarray(rng.normal(size=(n, m, 2)) * 70)
Y = jnp.asarray(rng.normal(size=(n, m, 2)) * 70)
jax.block_until_ready((X, Y))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
f = jax.jit(jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y)))
t0 = time.perf_counter(); out = jax.block_until_ready(f(X, Y)); t1 = time.perf_counter()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps(dict(peak_rss_gb=peak / 1e6, rss_before_call_gb=base / 1e6, first_call_s=t1 - t0)))
"""


def peak_memory():
    out = subprocess.run([sys.executable, "-c", PEAK_SCRIPT], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def plot(acc, path):
    plt = pyplot()

    ms = sorted({r["m"] for r in acc})
    fig, axes = plt.subplots(1, len(ms), figsize=(4.5 * len(ms), 3.8), squeeze=False)
    for ax, m in zip(axes[0], ms):
        rs = [r for r in acc if r["m"] == m]
        x = [r["sigma"] for r in rs]
        for key, label in [
            ("wp_mean", "ALGWP"),
            ("pp_mean", "ALGPP-CAL"),
            ("ippe_mean", "IPPE"),
            ("lm_mean", "perspective LM"),
        ]:
            ax.plot(x, [r[key] for r in rs], "o-", label=label)
        ax.set(
            title=f"perspective camera, m = {m}, {rs[0]['trials']} trials per level",
            xlabel="noise σ (px)",
            ylabel="mean rotation error, closer pose (deg)",
        )
        ax.title.set_fontsize(10)
    save_figure(fig, axes[0], path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--plot-only", action="store_true", help="redraw results/resection_wp_pp.png from the JSON")
    args = ap.parse_args()
    if args.plot_only:
        saved = json.loads((RESULTS / "resection_wp_pp.json").read_text())
        plot(saved["perspective_accuracy"], RESULTS / "resection_wp_pp.png")
        return
    batches = (1000, 10_000) if args.quick else (1000, 10_000, 100_000, 1_000_000)
    ms = (4, 10) if args.quick else (3, 4, 10, 100)
    rows = throughput(batches, ms, args.quick)
    acc = accuracy(
        50 if args.quick else args.trials, (0.0, 1.0, 2.0) if args.quick else (0.0, 0.5, 1.0, 1.5, 2.0), (4, 5, 20)
    )
    mem = peak_memory()
    print("peak memory, 10⁶ problems at m = 10:", mem)
    png = RESULTS / "resection_wp_pp.png"
    plot(acc, png)
    path = save_json("resection_wp_pp", {"throughput": rows, "perspective_accuracy": acc, "peak_memory": mem})
    print(f"wrote {path} and {png}")


if __name__ == "__main__":
    main()
