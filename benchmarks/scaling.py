"""Throughput against device count: the problems sharded over a 1-D mesh.

    python benchmarks/scaling.py [--quick] [--devices 1 2 4] [--batch 131072]

For each device count a fresh process is started (``XLA_FLAGS=
--xla_force_host_platform_device_count=N`` on the CPU; on a GPU host the real devices
are used, up to N). In it, the inputs are placed with ``NamedSharding(mesh,
PartitionSpec("batch"))`` and ``jax.jit(jax.vmap(solver))`` and the gradient of a
batch loss through it are timed (warm-up, then the minimum of repeats), for
``resect_weak_perspective`` and ``resect_orthographic`` (m = 10, float64) and
``correct_paraperspective``. Forced host devices share the machine's cores: on the CPU
this measures the cost of sharding, not a speed-up (the 2-core CI machine has two
cores whatever the device count); several GPUs, or several hosts
(``jax.distributed.initialize``), give the speed-up.

Writes results/scaling.json, and results/scaling.png where the devices are real (GPUs):
forced host devices sharing the CPU's cores are no scaling, and a plot against their
count would read as one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

WORKER = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
import jaxaffine as ja
n, repeats, ndev = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
devices = jax.devices()[:ndev]
mesh = Mesh(np.array(devices), ("batch",))
shard = NamedSharding(mesh, PartitionSpec("batch"))
key = jax.random.key(0)
X = jax.random.normal(key, (n, 10, 2)) * 50
Y = jax.random.normal(jax.random.key(1), (n, 10, 2)) * 40
P = jax.random.normal(jax.random.key(2), (n, 2, 3))
d = 0.3 * jax.random.normal(jax.random.key(3), (n, 2))
cases = {
    "resect_weak_perspective": (lambda X, Y: ja.resect_weak_perspective(X, Y).R, (X, Y)),
    "resect_orthographic": (lambda X, Y: ja.resect_orthographic(X, Y).R, (X, Y)),
    "correct_paraperspective": (lambda P, d: ja.correct_paraperspective(P, d).R, (P, d)),
}
for name, (f, args) in cases.items():
    args = [jax.device_put(a, shard) for a in args]
    fwd = jax.jit(jax.vmap(f))
    grad = jax.jit(jax.grad(lambda *a: jnp.sum(jax.vmap(f)(*a) ** 2), argnums=(0, 1)))
    for kind, g in (("forward", fwd), ("gradient", grad)):
        t0 = time.perf_counter(); jax.block_until_ready(g(*args)); first = time.perf_counter() - t0
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter(); jax.block_until_ready(g(*args)); ts.append(time.perf_counter() - t0)
        print(json.dumps(dict(solver=name, kind=kind, devices=len(devices), platform=devices[0].platform,
                              batch=n, per_s=n / min(ts), compile_s=first - min(ts))), flush=True)
"""


def run(ndev, n, repeats):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={ndev}"
    out = subprocess.run(
        [sys.executable, "-c", WORKER, str(n), str(repeats), str(ndev)],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def plot(rows, path):
    """Throughput against the number of real devices; nothing on forced host devices."""
    from _common import pyplot, save_figure

    if all(r["platform"] == "cpu" for r in rows):
        print("forced host devices share the CPU's cores: no scaling figure (the JSON has the rows)")
        return
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, kind in zip(axes, ("forward", "gradient")):
        for solver in sorted({r["solver"] for r in rows}):
            rs = sorted((r for r in rows if r["solver"] == solver and r["kind"] == kind), key=lambda r: r["devices"])
            ax.plot([r["devices"] for r in rs], [r["per_s"] for r in rs], "o-", label=solver)
        platform = rs[0]["platform"] if rs else ""
        ax.set(
            title=f"{kind}, batch sharded over {platform} devices",
            xlabel=f"{platform} devices",
            ylabel="problems / s (log scale)",
            yscale="log",
        )
    save_figure(fig, axes, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--batch", type=int, default=None)
    args = ap.parse_args()
    n = args.batch or (2**14 if args.quick else 2**17)
    repeats = 3 if args.quick else 7
    rows = []
    for ndev in args.devices:
        t0 = time.perf_counter()
        got = run(ndev, n, repeats)
        rows += got
        for r in got:
            print(
                f"{r['devices']} device(s) [{r['platform']}] {r['solver']:25s} {r['kind']:8s} {r['per_s']:10.3e}/s"
                f"  (compile {r['compile_s']:.1f} s)",
                flush=True,
            )
        print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    from _common import RESULTS, save_json

    plot(rows, RESULTS / "scaling.png")
    path = save_json("scaling", {"rows": rows, "batch": n, "note": "forced host devices share the machine's CPU cores"})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
