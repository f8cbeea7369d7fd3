"""Throughput of the closed-form small linear algebra against vmapped ``jnp.linalg``.

    python benchmarks/linalg.py [--batch 100000] [--repeats 15]

For each routine and dtype: problems per second of ``jit(fn)`` on a batch (the closed
forms broadcast over leading axes) and of ``jit(vmap(lapack_equivalent))`` on the same
data. The two are timed interleaved after a warm-up call (compile time reported
separately); rates and ratios use the fastest run of each (the least disturbed on a
shared machine), medians are recorded too. Writes ``results/linalg.json``.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
from _common import enable_x64, save_json, time_pair

enable_x64()

from jaxaffine._numerics import linalg as L  # noqa: E402


def _lapack_polar(a):
    u, _, vh = jnp.linalg.svd(a)
    return u @ vh


def _lapack_sqrtm(m):
    w, v = jnp.linalg.eigh(m)
    return (v * jnp.sqrt(jnp.maximum(w, 0))) @ v.T


def _lapack_rank1(m):
    w, v = jnp.linalg.eigh(m)
    return v[:, -1] * jnp.sqrt(jnp.maximum(w[-1], 0))


def cases(key, n, dtype):
    k1, k2, k3 = jax.random.split(key, 3)
    A2 = jax.random.normal(k1, (n, 2, 2), dtype)
    S2 = A2 @ jnp.swapaxes(A2, -1, -2)
    P = jax.random.normal(k2, (n, 2, 3), dtype)
    B = jax.random.normal(k3, (n, 3, 3), dtype)
    S3 = B + jnp.swapaxes(B, -1, -2)
    x = jax.random.normal(k1, (n, 3), dtype)
    R1 = x[:, :, None] * x[:, None, :]
    return [
        ("svd2", L.svd2, jnp.linalg.svd, A2),
        ("polar2", L.polar2, _lapack_polar, A2),
        ("svd2x3", L.svd2x3, lambda p: jnp.linalg.svd(p, full_matrices=False), P),
        ("eigh_sym2", L.eigh_sym2, jnp.linalg.eigh, S2),
        ("eigh_sym3", L.eigh_sym3, jnp.linalg.eigh, S3),
        ("sqrtm_psd2", L.sqrtm_psd2, _lapack_sqrtm, S2),
        ("rank1_factor", L.rank1_factor, _lapack_rank1, R1),
    ]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    n = args.batch
    rows = []
    for dtype in (jnp.float64, jnp.float32):
        for name, fn, ref, x in cases(jax.random.key(0), n, dtype):
            t = time_pair(jax.jit(fn), (x,), jax.jit(jax.vmap(ref)), (x,), repeats=args.repeats)
            row = dict(
                routine=name,
                dtype=jnp.dtype(dtype).name,
                batch=n,
                closed_form_per_s=n / t["min_a"],
                lapack_vmap_per_s=n / t["min_b"],
                speedup=t["min_b"] / t["min_a"],
                closed_form_per_s_median=n / t["median_a"],
                lapack_vmap_per_s_median=n / t["median_b"],
                speedup_median=t["median_b"] / t["median_a"],
                closed_form_compile_s=t["first_a"] - t["min_a"],
                lapack_compile_s=t["first_b"] - t["min_b"],
            )
            rows.append(row)
            print(
                f"{name:13s} {row['dtype']:8s} closed form {row['closed_form_per_s']:10.3e}/s   "
                f"vmap(jnp.linalg) {row['lapack_vmap_per_s']:10.3e}/s   x{row['speedup']:6.1f} "
                f"(medians: x{row['speedup_median']:5.1f})",
                flush=True,
            )
    path = save_json("linalg", {"batch": n, "repeats": args.repeats, "rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
