"""Test configuration: float64 for the suite (the library itself never flips it);
float32 tests set their dtypes explicitly."""

import jax

# no XLA_FLAGS: the suite runs at the settings a user meets first (docs/scaling.md)
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
