"""Test configuration: float64 for the suite (the library itself never flips it);
float32 tests set their dtypes explicitly; strict dtype promotion; the package's jaxtyping
annotations checked at run time (``--jaxtyping-packages`` in pyproject.toml).

A persistent compilation cache under ``.jax_cache/`` (git-ignored) makes a second run of
the suite, and the subprocesses it starts (demo, notebooks, sharding), reuse compiled
programs; it changes no result and no XLA setting. Delete the folder (or set
``JAX_COMPILATION_CACHE_DIR=`` to an empty value) for a cold run.
"""

import os
import pathlib

_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))  # inherited by subprocesses
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax  # noqa: E402

if os.environ["JAX_COMPILATION_CACHE_DIR"]:
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

# no XLA_FLAGS: the suite runs at the settings a user meets first (docs/scaling.md)
jax.config.update("jax_enable_x64", True)
# strict dtype promotion in the test process (the demo and notebook subprocesses run at
# the defaults): a float32 problem must never meet a float64 constant or an integer
# array without an explicit cast
jax.config.update("jax_numpy_dtype_promotion", "strict")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
