"""Throughput, derivatives, compile time and planar SfM on one device, in minutes.

    python benchmarks/device.py              # an accelerator: batches 10⁵–10⁷, ≤ 8 min; writes results/device.json
    python benchmarks/device.py --smoke      # the same rows at small sizes on the CPU, < 1 min;
                                             # writes results/device_smoke.json
    python benchmarks/device.py --smoke --out some.json

Every row reuses the function of the benchmark that measures the same thing on the CPU, so
that the figures compare (float64, no ``XLA_FLAGS``; the default device, recorded with
its kind):

* ``throughput``: ``jit(vmap(solver))`` forward, every output, first call and median of
  later calls (``_timing.time_jitted``), on the data of ``gradients.resection_data`` and
  ``gradients.correction_data`` (m = 10, model points (m, 2));
* ``gradients``: the four programs of ``gradients.programs`` (forward, JVP, VJP, the
  gradient of a batch loss) timed interleaved by ``gradients.time_interleaved``: minimum
  times, their ratios to the forward, and each program's compile time (first call minus
  the best later call); the smoke run times the forward and the loss gradient only;
* ``compile``: every row's compile time is recorded with it (``compile_s``);
* ``planar_sfm``: ``jit(vmap(psfm_orthographic))`` on complete scenes of
  ``psfm_speed.scenes`` (M = 8 views, N = 50 points) through ``psfm_speed.row``; the smoke
  run times the exact method on 3 views instead, whose program compiles fastest.

The full run stops adding rows once ``--budget`` seconds (default 420) are spent and lists
the rows it skipped, so that it ends within 8 minutes on one GPU whatever its speed.
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
from _common import enable_x64, save_json, time_jitted
from gradients import correction_data, programs, resection_data, time_interleaved
from psfm_speed import row as psfm_row
from psfm_speed import scenes

import jaxaffine as ja
from jaxaffine import synth

# (section, solver, batches) per mode; smoke: the same code paths at CPU sizes
FULL = {
    "throughput": [
        ("resect_weak_perspective", (10**5, 10**6, 10**7)),
        ("resect_paraperspective", (10**5, 10**6, 10**7)),
        ("resect_orthographic", (10**5, 10**6)),
        ("correct_paraperspective", (10**5, 10**6, 10**7)),
    ],
    "gradients": [
        ("resect_weak_perspective", (10**5, 10**6)),
        ("resect_orthographic", (10**5,)),
        ("correct_paraperspective", (10**5, 10**6)),
    ],
    "planar_sfm": [("psfm_orthographic", (10**4, 10**5))],
}
SMOKE = {  # one batch size (the data are generated once), the exact planar SfM (3 views: compiles fastest)
    "throughput": [("resect_weak_perspective", (2048,)), ("correct_paraperspective", (2048,))],
    "gradients": [("resect_weak_perspective", (2048,))],
    "planar_sfm": [("psfm_orthographic exact", (64,))],
}
M_POINTS = 10


def _resection(name):
    fns = {
        "resect_weak_perspective": lambda X, Y, w, d: ja.resect_weak_perspective(X, Y, w),
        "resect_paraperspective": lambda X, Y, w, d: ja.resect_paraperspective(X, Y, d, w),
        "resect_orthographic": lambda X, Y, w, d: ja.resect_orthographic(X, Y, w),
        "correct_paraperspective": lambda P, d: ja.correct_paraperspective(P, d),
    }
    return fns[name]


def _data(name, n, key):
    if name.startswith("correct"):
        return correction_data(n, jnp.float64, key)
    return resection_data(n, M_POINTS, 2, jnp.float64, key)


def throughput(name, n, repeats, key):
    fn = _resection(name)
    args = _data(name, n, key)
    first, med, _ = time_jitted(jax.jit(jax.vmap(fn)), *args, repeats=repeats)
    return dict(per_s=n / med, median_s=med, first_call_s=first, compile_s=max(first - med, 0.0))


def gradients(name, n, repeats, key, kinds=("forward", "jvp", "vjp", "loss_vjp")):
    fn = _resection(name)
    args = _data(name, n, key)
    n_diff = {"correct_paraperspective": 2, "resect_paraperspective": 4}.get(name, 3)
    progs = {k: v for k, v in programs(fn, n_diff, args, key).items() if k in kinds}
    t = time_interleaved(progs, repeats)
    f = t["forward"]["min_s"]
    return dict(
        forward_per_s=n / f,
        **{f"{k}_s": v["min_s"] for k, v in t.items()},
        **{f"{k}_ratio": v["min_s"] / f for k, v in t.items() if k != "forward"},
        **{f"{k}_compile_s": v["compile_s"] for k, v in t.items()},
    )


def planar_sfm(name, n, repeats, key):
    if name.endswith("exact"):  # M = 3 views (Algorithms 1–2), N = 50 points
        Y = synth.batch(synth.planar_sfm_scene, key, n, N=50, M=3, sigma_n=2.0).Y
        fn = jax.jit(jax.vmap(lambda Y: ja.psfm_orthographic(Y, method="exact")))
    else:  # the scenes of psfm_speed.py: M = 8 views, N = 50 points, Approximate PSfM-O
        Y, fn = scenes(0, n).Y, jax.jit(jax.vmap(ja.psfm_orthographic))
    r = psfm_row(f"{name} complete", fn, (Y,), n, repeats=repeats)
    first, med = r["first_call_s"], r["median_s"]
    return dict(per_s=r["scenes_per_s"], median_s=med, first_call_s=first, compile_s=max(first - med, 0.0))


SECTIONS = {"throughput": throughput, "gradients": gradients, "planar_sfm": planar_sfm}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="small sizes, the CPU, < 1 min")
    ap.add_argument("--budget", type=float, default=420.0, help="seconds after which no further row starts")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--out", default=None, help="the JSON file to write (default: results/device[_smoke].json)")
    args = ap.parse_args()
    enable_x64()  # (also done by the imported benchmarks)
    plan = SMOKE if args.smoke else FULL
    repeats = args.repeats or (3 if args.smoke else 7)
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}, {jax.device_count()} device(s)", flush=True)
    rows, skipped = [], []
    key = jax.random.key(0)
    t_start = time.perf_counter()
    for section, entries in plan.items():
        for name, batches in entries:
            for n in batches:
                spent = time.perf_counter() - t_start
                if spent > args.budget:
                    skipped.append(dict(section=section, solver=name, batch=n))
                    print(f"{section:10s} {name:25s} n={n:9d}  skipped ({spent:.0f} s spent)", flush=True)
                    continue
                r = dict(section=section, solver=name, batch=n, dtype="float64")
                t0 = time.perf_counter()
                try:
                    extra = dict(kinds=("forward", "loss_vjp")) if args.smoke and section == "gradients" else {}
                    r.update(SECTIONS[section](name, n, repeats, key, **extra))
                except Exception as e:  # one row out of memory must not lose the others
                    r["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
                r["wall_s"] = time.perf_counter() - t0  # data, compilation and every timed call
                rows.append(r)
                rate = r.get("per_s", r.get("forward_per_s", math.nan))
                ratios = "".join(f"  {k[:-6]} x{v:.2f}" for k, v in r.items() if k.endswith("_ratio"))
                msg = r.get("error") or f"{rate:10.3e}/s{ratios}"
                print(f"{section:10s} {name:25s} n={n:9d}  {msg}", flush=True)
    total = time.perf_counter() - t_start
    payload = dict(
        mode="smoke" if args.smoke else "full",
        device_kind=device.device_kind,
        platform=device.platform,
        m=M_POINTS,
        repeats=repeats,
        total_s=total,
        rows=rows,
        skipped=skipped,
    )
    path = save_json("device_smoke" if args.smoke else "device", payload, path=args.out)
    print(f"total {total:.0f} s; wrote {path}")


if __name__ == "__main__":
    main()
