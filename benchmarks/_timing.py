"""Timing helpers of the benchmark scripts (compile time separated from run time, median
of repeats, interleaved pairs, ``block_until_ready``). Not part of the package."""

from __future__ import annotations

import platform
import statistics
import time

import jax


def block(tree):
    """Block until every array leaf of ``tree`` is computed."""
    return jax.block_until_ready(tree)


def time_jitted(fn, *args, repeats: int = 5, min_time: float = 0.0):
    """Time a function (jit-compiled or compiled on first call).

    Returns ``(first_call_s, median_s, output)``: the first call includes tracing and
    compilation; the median is over ``repeats`` further calls (at least ``min_time``
    seconds in total)."""
    t0 = time.perf_counter()
    out = block(fn(*args))
    first = time.perf_counter() - t0
    times = []
    t_start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - t_start) < min_time:
        t0 = time.perf_counter()
        block(fn(*args))
        times.append(time.perf_counter() - t0)
        if len(times) > 1000:
            break
    return first, statistics.median(times), out


def machine_info() -> dict:
    """Machine description recorded in benchmark JSON."""
    import os

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
    }


def time_pair(fn_a, args_a, fn_b, args_b, repeats: int = 15):
    """Time two functions interleaved (a, b, a, b, ...) so that load changes on a shared
    machine hit both alike. Returns ``dict(first_a, first_b, min_a, min_b, median_a,
    median_b)`` in seconds; ``min`` is the least disturbed estimate, used for ratios."""
    t0 = time.perf_counter()
    block(fn_a(*args_a))
    first_a = time.perf_counter() - t0
    t0 = time.perf_counter()
    block(fn_b(*args_b))
    first_b = time.perf_counter() - t0
    ta, tb = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(fn_a(*args_a))
        ta.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        block(fn_b(*args_b))
        tb.append(time.perf_counter() - t0)
    return dict(
        first_a=first_a,
        first_b=first_b,
        min_a=min(ta),
        min_b=min(tb),
        median_a=statistics.median(ta),
        median_b=statistics.median(tb),
    )
