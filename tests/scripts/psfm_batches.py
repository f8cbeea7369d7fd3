"""Planar SfM at a large batch, repeatedly, at default settings: ``calls`` calls of
``jit(vmap(psfm_orthographic))`` on ``n`` scenes (M = 4, N = 20, noise 1), first on one
device, then with the scenes sharded over every device (run with
``XLA_FLAGS=--xla_force_host_platform_device_count=4``; no other flag). The first-wave
implementation (batched LAPACK SVD) did not return from the sharded calls within 400 s.
Prints one JSON line per configuration and ``OK`` at the end."""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

import jaxaffine as ja  # noqa: E402
from jaxaffine import synth  # noqa: E402


def main(n=2000, calls=8):
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    scs = jax.jit(jax.vmap(lambda k: synth.planar_sfm_scene(k, N=20, M=4, sigma_n=1.0)))(keys)
    f = jax.jit(jax.vmap(lambda Y: (lambda r: (r.S, r.R, r.cost, r.valid))(ja.psfm_orthographic(Y))))
    devices = jax.devices()
    mesh = Mesh(np.array(devices), ("scenes",))
    sharded = jax.device_put(scs.Y, NamedSharding(mesh, PartitionSpec("scenes")))
    ref = None
    for label, Y in (("one device", scs.Y), ("sharded", sharded)):
        t0 = time.perf_counter()
        for _ in range(calls):
            out = jax.block_until_ready(f(Y))
        wall = time.perf_counter() - t0
        if ref is None:
            ref = out
        # relative to each entry's magnitude (the sharded program sums in another order)
        diff = max(
            float(jnp.max(jnp.where(jnp.isfinite(a), jnp.abs(a - b) / (1 + jnp.abs(b)), 0)))
            for a, b in zip(out[:3], ref[:3])
        )
        same_valid = bool(jnp.all(out[3] == ref[3]))
        print(
            json.dumps(
                {
                    "config": label,
                    "devices": len(out[0].sharding.device_set),
                    "calls": calls,
                    "scenes": n,
                    "wall_s": round(wall, 2),
                    "max_rel_diff": diff,
                    "same_valid": same_valid,
                    "finite": bool(all(jnp.all(jnp.isfinite(a)) for a in out[:2])),
                }
            ),
            flush=True,
        )
    print("OK")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
