"""Large batches and several devices, in fresh processes at default settings.

* ``jit(vmap(grad(...)))`` of every resection at batch 10⁵ with no ``XLA_FLAGS``
  returns (the first-wave LAPACK eigen-solve in every resection gradient never returned
  at batch 10⁴ with jaxlib 0.10.x);
* every public batched resection, correction and refinement solver and the gradient of
  a batch loss through it run under ``jax.jit`` with the problems sharded over 4 forced
  host devices: they equal the single-device result and the outputs stay sharded;
* planar SfM: 8 calls of ``jit(vmap(psfm_orthographic))`` on 2,000 scenes return, on one
  device and with the scenes sharded over 4 forced host devices, with equal results (the
  first-wave batched LAPACK SVD hung there without a process-wide scheduler flag).
"""

import json
import os
import pathlib
import subprocess
import sys

import pytest

# starts other processes: the slow tier
pytestmark = pytest.mark.slow

SCRIPTS = pathlib.Path(__file__).parent / "scripts"


def _run(script, args=(), xla_flags=None, timeout=480):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run(
        [sys.executable, str(SCRIPTS / script), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert lines[-1] == "OK", out.stdout[-3000:]
    return [json.loads(line) for line in lines[:-1]]


def test_resection_gradients_at_batch_1e5_return_without_flags():
    rows = _run("large_batch_gradients.py", [100_000])
    assert {r["solver"] for r in rows} == {"resect_weak_perspective", "resect_paraperspective", "resect_orthographic"}
    assert all(r["finite"] and r["batch"] == 100_000 for r in rows)


def test_sharded_solvers_and_gradients_equal_the_single_device_result():
    rows = _run("sharded_solvers.py", [32, 8], xla_flags="--xla_force_host_platform_device_count=4")
    assert {r["solver"] for r in rows} == {
        "resect_weak_perspective",
        "resect_paraperspective",
        "resect_orthographic",
        "correct_orthographic",
        "correct_weak_perspective",
        "correct_paraperspective",
        "refine_resection",
    }
    for r in rows:
        assert r["devices"] == 4 and r["outputs_sharded"] and r["max_abs_diff"] < 1e-8, r


def test_planar_sfm_large_batches_return_on_one_and_four_devices_without_flags():
    rows = _run("psfm_batches.py", [2000, 8], xla_flags="--xla_force_host_platform_device_count=4", timeout=400)
    assert [r["config"] for r in rows] == ["one device", "sharded"]
    one, four = rows
    assert one["devices"] == 1 and four["devices"] == 4
    assert all(r["calls"] == 8 and r["scenes"] == 2000 and r["finite"] for r in rows)
    assert four["same_valid"] and four["max_rel_diff"] < 1e-9, four
