"""``jit(vmap(grad(...)))`` of every resection at a training-size batch, at default
settings (the caller runs this in a fresh process without ``XLA_FLAGS``): with jaxlib
0.10.x a LAPACK kernel on this path hung the CPU backend at batch 10⁴. Prints one JSON
line per solver and ``OK``."""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import jaxaffine as ja  # noqa: E402


def main(n=100_000, m=10):
    key = jax.random.key(0)
    X = jax.random.normal(key, (n, m, 2)) * 50
    Y = jax.random.normal(jax.random.key(1), (n, m, 2)) * 40
    d = 0.2 * jax.random.normal(jax.random.key(2), (n, 2))
    solvers = {
        "resect_weak_perspective": lambda X, Y, d: ja.resect_weak_perspective(X, Y),
        "resect_paraperspective": lambda X, Y, d: ja.resect_paraperspective(X, Y, d),
        "resect_orthographic": lambda X, Y, d: ja.resect_orthographic(X, Y, scale=0.8),
    }
    for name, f in solvers.items():
        g = jax.jit(
            jax.vmap(jax.grad(lambda X, Y, d: jnp.sum(f(X, Y, d).R[0]) + jnp.sum(f(X, Y, d).t[0]), argnums=(0, 1)))  # noqa: B023
        )
        t0 = time.perf_counter()
        gx, gy = jax.block_until_ready(g(X, Y, d))
        ok = bool(jnp.all(jnp.isfinite(gx)) & jnp.all(jnp.isfinite(gy)))
        print(json.dumps({"solver": name, "batch": n, "seconds": time.perf_counter() - t0, "finite": ok}), flush=True)
        assert ok, name
    print("OK")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
