"""``benchmarks/device.py --smoke``: the one-device benchmark (throughput, derivatives,
compile time, planar SfM) runs its every section at small sizes on the CPU and writes its
JSON, so that its full run on an accelerator is ready to go."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

# starts other processes: the slow tier
pytestmark = pytest.mark.slow

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "device.py"


def test_device_benchmark_smoke_runs_every_section(tmp_path):
    out = tmp_path / "device_smoke.json"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--smoke", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    d = json.loads(out.read_text())
    assert d["mode"] == "smoke" and d["platform"] == "cpu" and not d["skipped"]
    assert {r["section"] for r in d["rows"]} == {"throughput", "gradients", "planar_sfm"}
    for r in d["rows"]:
        assert "error" not in r, r
        rate = r.get("per_s", r.get("forward_per_s"))
        assert np.isfinite(rate) and rate > 0, r
    grads = [r for r in d["rows"] if r["section"] == "gradients"]
    for r in grads:  # a compile time is measured, not left at a default
        assert r["loss_vjp_ratio"] > 0 and np.isfinite(r["forward_compile_s"]) and r["forward_compile_s"] > 0, r
    assert d["machine"]["x64"] and d["total_s"] > 0
