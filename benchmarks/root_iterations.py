"""How many fixed root-isolation iterations the orthographic resection needs.

    python benchmarks/root_iterations.py [--n 50000]

For tilts U[0°, 80°], U[0°, 2°] and U[0°, 0.05°] and m ∈ {3, 4, 10} (``--n`` problems
each, 1 px noise, 0.5 px at m = 3), the best cost of ``resect_orthographic`` with 12, 16
and 24 bracketed iterations per Rolle piece is compared with 40 iterations; a problem
counts as worse when its cost exceeds the 40-iteration one by 1e-13 · ||Y'||². Measured
(README): 12 iterations miss 3 of 450,000, 16 and more miss none — the default is 16.
Writes results/root_iterations.json.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from _common import enable_x64, save_json

enable_x64()

import jaxaffine as ja  # noqa: E402
import jaxaffine._resection.orthographic as R  # noqa: E402
from jaxaffine import synth  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50_000)
    args = ap.parse_args()
    orig = R.sextic_real_roots
    rows = []
    try:
        for lo, hi in [(0.0, 80.0), (0.0, 2.0), (0.0, 0.05)]:
            for m in (3, 4, 10):
                pb = synth.batch(
                    synth.resection_problem,
                    jax.random.key(int(hi * 100) + m),
                    args.n,
                    m=m,
                    model="orthographic",
                    sigma=1.0 if m > 3 else 0.5,
                    min_tilt_deg=lo,
                    max_tilt_deg=hi,
                )
                costs = {}
                for it in (12, 16, 24, 40):
                    R.sextic_real_roots = lambda c, iters=it: orig(c, iters)
                    f = jax.jit(jax.vmap(lambda X, Y: ja.resect_orthographic(X, Y)))
                    costs[it] = np.asarray(f(pb.X, pb.Y).cost[:, 0])
                scale = np.asarray(jnp.sum((pb.Y - pb.Y.mean(1, keepdims=True)) ** 2, axis=(1, 2)))
                for it in (12, 16, 24):
                    d = (costs[it] - costs[40]) / scale
                    row = dict(
                        tilt_max_deg=hi,
                        m=m,
                        iterations=it,
                        n=args.n,
                        worse=int(np.sum(d > 1e-13)),
                        max_rel_excess=float(d.max()),
                    )
                    rows.append(row)
                    print(row, flush=True)
    finally:
        R.sextic_real_roots = orig
    path = save_json("root_iterations", {"rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
