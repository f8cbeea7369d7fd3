"""JAX's persistent compilation cache: the first call of a second process.

    python benchmarks/compile_cache.py

For a few entry points (float32, the inputs of ``compile.py``), in a fresh cache folder:

* ``cold_s``: the first call in a fresh process with the cache enabled and empty (it
  compiles and writes the program);
* ``warm_s``: the same first call in a second fresh process (it traces and lowers, then
  reads the compiled program instead of compiling it);
* ``nocache_s``: the first call without a cache, for reference.

Then the concurrent case: ``--concurrent`` rounds of two processes started at the same
moment on one empty cache folder (as test workers or data-loader processes do), each
compiling the same programs; the JSON records every exit status.

The cache is enabled as a user would, in the process itself:
``jax.config.update("jax_compilation_cache_dir", path)`` and
``jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)`` (the default, 1 s,
skips the small programs). Writes results/compile_cache.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

ROWS = [
    ("resect_weak_perspective", "eager"),
    ("resect_orthographic", "eager"),
    ("refine_resection", "eager"),
    ("psfm_orthographic", "eager"),
    ("resect_orthographic", "grad"),
]


def child(name, kind, npz, cache):
    import jax

    if cache != "-":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import compile as c
    import jax.numpy as jnp
    import numpy as np

    import jaxaffine as ja

    jax.block_until_ready(jax.jit(lambda x: x + 1)(jnp.zeros(())))
    data = dict(np.load(npz))
    B = 1000
    build, argnums = c._entries()[name]
    suffix = "" if kind == "eager" else "_b"
    D = {n: (v[:B] if n.endswith("_b") else v) for n, v in data.items()}
    fn, args = build(ja, D, suffix)
    if kind == "grad":

        def loss(*a):
            leaves = [x for x in jax.tree.leaves(fn(*a)) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
            return sum(jnp.sum(x) for x in leaves)

        f = jax.jit(jax.vmap(jax.grad(loss, argnums=argnums)))
    else:
        f = fn
    jax.block_until_ready(args)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    print("ROW " + json.dumps({"first_s": time.perf_counter() - t0}), flush=True)


def _run(name, kind, npz, cache, env):
    p = subprocess.run(
        [sys.executable, __file__, "--child", name, kind, npz, cache],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("ROW ")]
    if p.returncode or not lines:
        return {"error": f"exit {p.returncode}: " + (p.stderr.strip().splitlines() or [""])[-1][:300]}
    return json.loads(lines[-1][4:])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--inputs", default="", help="the folder of compile.py's inputs (made if missing)")
    ap.add_argument("--concurrent", type=int, default=4, help="rounds of two concurrent processes")
    ap.add_argument("--no-save", action="store_true")
    a = ap.parse_args()
    if a.child:
        return child(*a.child)
    tmp = a.inputs or tempfile.mkdtemp(prefix="jaxaffine-cache-")
    os.makedirs(tmp, exist_ok=True)
    npz = os.path.join(tmp, "inputs_float32.npz")
    if not os.path.exists(npz):
        subprocess.run(
            [
                sys.executable,
                "-c",
                f"import sys; sys.path.insert(0, {HERE!r}); import compile as c; c.make_inputs('float32', {npz!r})",
            ],
            check=True,
        )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    env.update(PYTHONPATH=HERE + os.pathsep + env.get("PYTHONPATH", ""))
    rows = []
    for name, kind in ROWS:
        cache = tempfile.mkdtemp(prefix="jaxaffine-cache-dir-")
        row = {"entry": name, "kind": kind, "batch": 1 if kind == "eager" else 1000}
        for label, where in (("nocache", "-"), ("cold", cache), ("warm", cache)):
            r = _run(name, kind, npz, where, env)
            row[label + "_s"] = r.get("first_s")
            if "error" in r:
                row[label + "_error"] = r["error"]
        row["cache_bytes"] = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(cache) for f in fs)
        shutil.rmtree(cache, ignore_errors=True)
        rows.append(row)
        print(
            f"{name:28s} {kind:5s} no cache {row['nocache_s']:.2f} s, cold {row['cold_s']:.2f} s, "
            f"warm {row['warm_s']:.2f} s ({row['cache_bytes'] / 1e6:.1f} MB)",
            flush=True,
        )
    concurrent = []
    for i in range(a.concurrent):
        cache = tempfile.mkdtemp(prefix="jaxaffine-cache-dir-")
        procs = [
            subprocess.Popen(
                [sys.executable, __file__, "--child", "psfm_orthographic", "eager", npz, cache],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            )
            for _ in range(2)
        ]
        codes = []
        for p in procs:
            _, err = p.communicate(timeout=900)
            codes.append(p.returncode)
        shutil.rmtree(cache, ignore_errors=True)
        concurrent.append(codes)
        print(f"concurrent round {i}: exit codes {codes}", flush=True)
    if not a.no_save:
        from _common import machine_info

        payload = {
            "rows": rows,
            "concurrent_exit_codes": concurrent,
            "machine": machine_info(),
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "settings": "fresh process per call, default settings, no XLA_FLAGS, float32",
        }
        out = os.path.join(HERE, "results", "compile_cache.json")
        with open(out, "w") as f:
            json.dump(payload, f, indent=1)
        print("wrote", out)


if __name__ == "__main__":
    main()
