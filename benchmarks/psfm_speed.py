"""Planar SfM speed at the sizes users call it (Collins & Bartoli, TPAMI 2017, PSfM-O, Approximate), float64.

    python benchmarks/psfm_speed.py      # ~3 min on 2 cores; writes results/psfm_speed.json

* complete data: ``jit(vmap(psfm_orthographic))`` at M = 8 views, N = 50 points, noise
  σ = 2, batch 1,000 (target ≥ 5,000 scenes/s), and the affine factorization alone;
* missing data (Algorithm 6, 30 % of the image points hidden): batch 200 (target ≥ 500
  scenes/s), and the factorization alone;
* the first call of each (tracing + compilation) and the median of later calls;
* eager ``psfm_orthographic(Y)`` / ``psfm_orthographic(Y, V)`` on one scene: the first call
  and the median of 10 later calls (target ≤ 100 ms);
* ``refine=True`` (the block-sparse bundle adjustment of every slot) at batch 100
  (target ≥ 200 scenes/s), its first call and the line count of its optimized HLO;
  ``--refine`` measures this row alone and replaces it in the existing JSON.

No ``XLA_FLAGS`` (the first wave needed a process-wide scheduler flag at these batches).
First-wave figures, measured on this machine and recorded for comparison: complete 2,308
scenes/s (batch 100, first call 11 s); missing 4.9 scenes/s (batch 20, first call 20 s);
eager 34 s first / 5.9 s later calls. ``refine=True`` on the dense optimistix bundle
adjustment (before the block-sparse one): 1.2 scenes/s at batch 20, first call 42 s.
"""

from __future__ import annotations

import json
import sys
import time

import jax
from _common import enable_x64, save_json, time_jitted

enable_x64()

import jaxaffine as ja  # noqa: E402
from jaxaffine import synth  # noqa: E402

M, N, SIGMA = 8, 50, 2.0
TARGETS = {"complete_scenes_per_s": 5000.0, "missing_scenes_per_s": 500.0, "eager_ms": 100.0}
REFINE_TARGET = 200.0
REFINE_BATCH = 100
DENSE_REFINE = {"scenes_per_s": 1.2, "batch": 20, "first_call_s": 42.5}
FIRST_WAVE = {
    "complete_scenes_per_s": 2308.0,
    "complete_batch": 100,
    "complete_first_call_s": 11.0,
    "missing_scenes_per_s": 4.9,
    "missing_batch": 20,
    "missing_first_call_s": 20.0,
    "eager_first_call_s": 34.0,
    "eager_later_call_s": 5.9,
}


def scenes(seed, n, missing=0.0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.jit(jax.vmap(lambda k: synth.planar_sfm_scene(k, N=N, M=M, sigma_n=SIGMA, missing=missing)))(keys)


def row(name, fn, args, batch, repeats=5):
    first, med, _ = time_jitted(fn, *args, repeats=repeats)
    r = {"name": name, "batch": batch, "first_call_s": round(first, 3), "median_s": med, "scenes_per_s": batch / med}
    print(f"{name:44s} batch {batch:5d}  first {first:6.2f} s  {batch / med:10.1f} scenes/s", flush=True)
    return r


def eager(name, fn, *args, repeats=10):
    first, med, _ = time_jitted(fn, *args, repeats=repeats)
    print(f"{name:44s} eager: first {first:6.2f} s  later {1e3 * med:8.2f} ms", flush=True)
    return {"name": name, "first_call_s": round(first, 3), "later_call_ms": 1e3 * med}


def refine_row():
    few = scenes(3, REFINE_BATCH)
    fn = jax.jit(jax.vmap(lambda Y: ja.psfm_orthographic(Y, refine=True)))
    r = row("psfm_orthographic complete refine=True", fn, (few.Y,), REFINE_BATCH, repeats=5)
    r["hlo_lines"] = len(fn.lower(few.Y).compile().as_text().splitlines())
    r["target_scenes_per_s"] = REFINE_TARGET
    r["met"] = r["scenes_per_s"] >= REFINE_TARGET
    r["dense_bundle_adjustment"] = DENSE_REFINE
    r["measured_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    print(f"refine=True: HLO {r['hlo_lines']} lines; target {REFINE_TARGET} -> {'met' if r['met'] else 'NOT met'}")
    return r


def refine_only():
    """Measure the refine=True row alone and replace it in results/psfm_speed.json."""
    from _common import RESULTS

    path = RESULTS / "psfm_speed.json"
    old = json.loads(path.read_text())
    new = refine_row()
    old["rows"] = [new if r["name"] == new["name"] else r for r in old["rows"]]
    save_json("psfm_speed", {k: v for k, v in old.items() if k not in ("machine", "timestamp")})


def main():
    rows = []
    full = scenes(1, 1000)
    rows.append(
        row("psfm_orthographic complete", jax.jit(jax.vmap(lambda Y: ja.psfm_orthographic(Y))), (full.Y,), 1000)
    )
    rows.append(row("affine_factorization complete", jax.jit(jax.vmap(ja.affine_factorization)), (full.Y,), 1000))
    miss = scenes(2, 200, missing=0.3)
    rows.append(
        row(
            "psfm_orthographic 30% missing",
            jax.jit(jax.vmap(lambda Y, V: ja.psfm_orthographic(Y, V))),
            (miss.Y, miss.visible),
            200,
        )
    )
    rows.append(
        row("affine_factorization 30% missing", jax.jit(jax.vmap(ja.affine_factorization)), (miss.Y, miss.visible), 200)
    )
    rows.append(refine_row())
    eagers = [
        eager("psfm_orthographic(Y)", ja.psfm_orthographic, full.Y[0]),
        eager("psfm_orthographic(Y, V)", ja.psfm_orthographic, miss.Y[0], miss.visible[0]),
    ]
    by = {r["name"]: r for r in rows}
    checks = {
        "complete_scenes_per_s": by["psfm_orthographic complete"]["scenes_per_s"],
        "missing_scenes_per_s": by["psfm_orthographic 30% missing"]["scenes_per_s"],
        "eager_ms": max(e["later_call_ms"] for e in eagers),
    }
    met = {k: (v >= TARGETS[k] if k != "eager_ms" else v <= TARGETS[k]) for k, v in checks.items()}
    print("targets:", {k: f"{checks[k]:.1f} vs {TARGETS[k]} -> {'met' if met[k] else 'NOT met'}" for k in checks})
    save_json(
        "psfm_speed",
        {
            "M": M,
            "N": N,
            "sigma": SIGMA,
            "rows": rows,
            "eager": eagers,
            "targets": TARGETS,
            "measured": checks,
            "met": met,
            "first_wave": FIRST_WAVE,
        },
    )


if __name__ == "__main__":
    refine_only() if "--refine" in sys.argv[1:] else main()
