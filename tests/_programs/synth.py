"""The synth group's own programs: the resection generator at the point counts of the
protocol statistics (m = 3, 5, 20), and the generators through ``synth.batch`` and
eagerly (the API itself). The other families generate their problems in their own
programs (tests/_programs/resection.py, correction.py, psfm.py, refine.py)."""

import functools

import jax
import numpy as np

from jaxaffine import synth

from . import Batched

HULL_POINTS = (3, 5, 20)


def _hull_problems(index, seed):
    key = jax.random.fold_in(jax.random.key(seed), index)
    return {m: synth.resection_problem(key, m=m) for m in HULL_POINTS}


@functools.cache
def _hull_program():
    return Batched(_hull_problems, 4096)


def hull_problems(seed, n, m):
    return _hull_program()(np.arange(n), np.full(n, seed))[m]
