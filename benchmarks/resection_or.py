"""Orthographic planar resection (Bartoli & Collins, JMIV 2018, §4): throughput against OpenCV's IPPE,
the paper's Figure 1 experiment, flop count.

    python benchmarks/resection_or.py [--quick] [--trials 5000]
    python benchmarks/resection_or.py --plot-only   # redraw the figure from results/resection_or.json

(a) Throughput of ``resect_orthographic`` under ``jit(vmap)``, float64 / float32, batch
    10³ … 10⁵ (10⁶ for m = 10, float64, (m, 2) points only: ~10 s per call on 2 CPU
    cores), m ∈ {3, 4, 10, 100}, against ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE)``
    timed per call on the same (perspective) scenes in the same run; XLA's flop count
    per problem.
(b) Figure 1 (§6.2.1): rotation error vs image noise 0–2.5 px for m ∈ {3, 5, 20},
    orthographic (ALGOR, known scale 1) vs weak-perspective (ALGWP), ``--trials`` per
    noise level (paper: 5,000). Each method returns two poses; the error is that of the
    closer one (the two-fold ambiguity is not resolved by either).

Writes results/resection_or.json and results/resection_or.png.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from _common import RESULTS, enable_x64, ippe_seconds_per_call, pyplot, save_figure, save_json, time_jitted

enable_x64()

import jaxaffine as ja  # noqa: E402
from jaxaffine import synth  # noqa: E402


def ippe_time(m, calls):
    pb = synth.batch(synth.perspective_resection_problem, jax.random.key(1), calls, m=m, sigma=1.0)
    return ippe_seconds_per_call(pb.X, pb.Y, pb.camera.K)


def flops_per_problem(m, dtype):
    n = 1000
    X = jnp.zeros((n, m, 2), dtype)
    f = jax.jit(jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y)))
    try:
        ca = f.lower(X, X).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return float(ca.get("flops", float("nan"))) / n
    except Exception:  # pragma: no cover - depends on the backend
        return float("nan")


def throughput(batches, ms, quick):
    rows = []
    for m in ms:
        ippe = ippe_time(m, 300 if quick else 2000) if m >= 4 else None
        for dtype in (jnp.float64, jnp.float32):
            fl = flops_per_problem(m, dtype)
            for n in batches:
                if n > 100_000 and (m != 10 or dtype != jnp.float64):
                    continue  # 10⁶ only for the headline case (m = 10, float64): ~10 s per call
                pb = synth.batch(synth.resection_problem, jax.random.key(m + n), n, m=m, sigma=1.0, dtype=dtype)
                for dims in (2,) if n > 100_000 else (2, 3):
                    f = jax.jit(jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y)))
                    first, med, _ = time_jitted(f, pb.X[..., :dims], pb.Y, repeats=max(2, min(5, int(1e5 / n))))
                    row = dict(
                        m=m,
                        batch=n,
                        dtype=jnp.dtype(dtype).name,
                        X_dims=dims,
                        per_s=n / med,
                        compile_s=first - med,
                        flops_per_problem=fl,
                        ippe_s_per_call=ippe,
                        speedup_vs_ippe=(ippe * n / med) if ippe else None,
                    )
                    rows.append(row)
                    print(
                        f"m={m:3d} n={n:8d} {row['dtype']} X(m,{dims}) {row['per_s']:10.3e}/s  flops/problem {fl:9.0f}"
                        + (f"  IPPE {1 / ippe:9.3e}/s  x{row['speedup_vs_ippe']:6.1f}" if ippe else ""),
                        flush=True,
                    )
    return rows


def figure1(trials, levels, ms):
    rows = []
    for m in ms:
        for sigma in levels:
            pb = synth.batch(
                synth.resection_problem,
                jax.random.key(int(sigma * 100) + 1000 * m),
                trials,
                m=m,
                model="orthographic",
                sigma=float(sigma),
            )
            orr = jax.jit(jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y)))(pb.X, pb.Y)
            wp = jax.jit(jax.vmap(lambda X, Y: ja.resect_weak_perspective(X, Y)))(pb.X, pb.Y)

            def err(R2, pb=pb):
                return np.asarray(
                    jnp.minimum(
                        ja.rotation_angle_deg(R2[:, 0], pb.camera.R),
                        ja.rotation_angle_deg(R2[:, 1], pb.camera.R),
                    )
                )

            e_or, e_wp = err(orr.R), err(wp.R)
            row = dict(
                m=m,
                sigma=float(sigma),
                trials=trials,
                or_mean=float(e_or.mean()),
                wp_mean=float(e_wp.mean()),
                or_median=float(np.median(e_or)),
                wp_median=float(np.median(e_wp)),
            )
            rows.append(row)
            print(
                f"Fig. 1  m={m:2d} σ={sigma:.2f} px: mean rotation error"
                f" OR {row['or_mean']:.3f}°  WP {row['wp_mean']:.3f}°",
                flush=True,
            )
    return rows


def plot(rows, path):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for m in sorted({r["m"] for r in rows}):
        rs = [r for r in rows if r["m"] == m]
        x = [r["sigma"] for r in rs]
        (line,) = ax.plot(x, [r["or_mean"] for r in rs], "o-", label=f"ALGOR m={m}")
        ax.plot(x, [r["wp_mean"] for r in rs], "x--", color=line.get_color(), label=f"ALGWP m={m}")
    ax.set(
        xlabel="noise σ (px)",
        ylabel="mean rotation error, closer pose (deg)",
        title="Bartoli & Collins (JMIV 2018), Figure 1: orthographic data",
    )
    save_figure(fig, [ax], path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--trials", type=int, default=5000)
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw results/resection_or.png from the JSON")
    args = ap.parse_args()
    if args.plot_only:
        import json

        plot(json.loads((RESULTS / "resection_or.json").read_text())["figure1"], RESULTS / "resection_or.png")
        return
    batches = (1000, 10_000) if args.quick else (1000, 10_000, 100_000, 1_000_000)
    ms = (4, 10) if args.quick else (3, 4, 10, 100)
    rows = [] if args.skip_throughput else throughput(batches, ms, args.quick)
    fig1 = figure1(
        200 if args.quick else args.trials,
        (0.0, 1.0, 2.5) if args.quick else (0.0, 0.5, 1.0, 1.5, 2.0, 2.5),
        (3, 5, 20),
    )
    png = RESULTS / "resection_or.png"
    plot(fig1, png)
    path = save_json("resection_or", {"throughput": rows, "figure1": fig1})
    print(f"wrote {path} and {png}")


if __name__ == "__main__":
    main()
