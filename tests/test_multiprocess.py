"""Several processes on JAX's own distributed runtime, on this machine's loopback interface.

The job of ``benchmarks/multihost.py`` (tests/scripts/multiprocess_worker.py runs one of
its processes): each process calls ``jax.distributed.initialize(coordinator_address=
"127.0.0.1:<free port>", num_processes=N, process_id=i)`` with CPU collectives over gloo,
builds one mesh over every process's device, contributes its rows of each batch
(``jax.make_array_from_process_local_data``, padded to a multiple of the device count
with zero weights) and runs under ``jax.jit``: a resection batch, a correction batch,
planar SfM over scenes, ``resect_patches`` with the patches sharded, and one gradient step
of a loss through ``resect_weak_perspective`` (the gradient all-reduced across processes).

* With 2 and 4 processes every process exits with 0 and holds the gathered results,
  equal to the same job in one process without a mesh (float64; every difference at most
  1e-10 of the output's scale, integer and boolean outputs identical).
* A process that dies in the middle of the job (``os._exit(1)`` after its share of the
  resection batch, before the results are gathered) makes the others exit with an error
  naming the distributed runtime within a bounded time, whether it is the coordinator
  (process 0) or not; the heartbeat timeout is 10 s here (JAX's default: 100 s).

Float64 and the collectives are set in the workers (``JAX_ENABLE_X64=1`` in their
environment, ``jax_cpu_collectives_implementation`` in the process), never here.
"""

import json
import os
import pathlib
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

# starts other processes: the slow tier
pytestmark = pytest.mark.slow

WORKER = pathlib.Path(__file__).parent / "scripts" / "multiprocess_worker.py"
TOL = 1e-10
HEARTBEAT_S = 10
DEATH_BOUND_S = 60  # from the death to the last survivor's exit


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COORDINATOR_ADDRESS")}
    env.update(JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
    return env


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_processes(n, out, *extra, timeout):
    """Start ``n`` workers, wait for all of them (until ``timeout`` s), kill whatever is
    left. Returns per process ``(returncode or None, exit time, stdout, stderr)``."""
    port = _free_port()
    procs, logs = [], []
    try:
        for i in range(n):
            log = (open(out / f"stdout{i}.txt", "w"), open(out / f"stderr{i}.txt", "w"))
            logs.append(log)
            cmd = [sys.executable, str(WORKER), "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n)]
            cmd += ["--process-id", str(i), "--out", str(out), "--heartbeat-timeout", str(HEARTBEAT_S), *extra]
            procs.append(subprocess.Popen(cmd, stdout=log[0], stderr=log[1], env=_env()))
        ended = [None] * n
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and None in ended:
            for i, p in enumerate(procs):
                if ended[i] is None and p.poll() is not None:
                    ended[i] = time.time()
            time.sleep(0.1)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        for log in logs:
            for f in log:
                f.close()
    return [
        (
            None if ended[i] is None else p.returncode,
            ended[i],
            *((out / f"{s}{i}.txt").read_text() for s in ("stdout", "stderr")),
        )
        for i, p in enumerate(procs)
    ]


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """The inputs and the single-process result (one device, no mesh, no padding)."""
    out = tmp_path_factory.mktemp("reference")
    proc = subprocess.run(
        [sys.executable, str(WORKER), "--reference", "--out", str(out)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out / "reference.npz") as f:
        reference = dict(f)
    # the comparison is worth something: the problems are solved in one process
    for step in ("resection", "correction", "planar_sfm"):
        assert reference[f"{step}/ok"].mean() >= 0.8, step
    assert np.isfinite(reference["step/grad"]).all() and np.abs(reference["step/grad"]).max() > 1e-3
    return out / "inputs.npz", reference


def _differences(got, reference):
    """Per output, the largest difference relative to the output's scale (floats) or
    whether it is identical (integers, booleans)."""
    assert sorted(got) == sorted(reference)
    bad = {}
    for k, b in reference.items():
        a = got[k]
        assert a.shape == b.shape and a.dtype == b.dtype, (k, a.shape, b.shape, a.dtype, b.dtype)
        if a.dtype.kind != "f":
            if not np.array_equal(a, b):
                bad[k] = "differs"
            continue
        finite = np.isfinite(b)  # invalid slots carry inf costs: they must match exactly
        if not (np.array_equal(np.isfinite(a), finite) and np.array_equal(a[~finite], b[~finite])):
            bad[k] = "non-finite entries differ"
            continue
        err = np.max(np.abs(a[finite] - b[finite]), initial=0.0) / (1 + np.max(np.abs(b[finite]), initial=0.0))
        if not err <= TOL:
            bad[k] = float(err)
    return bad


@pytest.mark.parametrize("n", [2, 4])
def test_the_job_on_several_processes_equals_the_single_process_result(job, n, tmp_path):
    inputs, reference = job
    ran = _run_processes(n, tmp_path, "--inputs", str(inputs), timeout=300)
    for i, (rc, _, _, err) in enumerate(ran):
        assert rc == 0, f"process {i} of {n}: exit {rc}\n{err[-3000:]}"
    for i in range(n):
        with np.load(tmp_path / f"process{i}.npz") as f:
            got = dict(f)
        bad = _differences(got, reference)
        assert not bad, f"process {i} of {n}: {bad}"
        info = json.loads((tmp_path / f"process{i}.json").read_text())
        assert all(v["padded_rows"] % n == 0 and v["padded_rows"] >= v["rows"] for v in info.values()), info
        assert any(v["padded_rows"] > v["rows"] for v in info.values()), info  # padding was exercised
        assert info["step"]["all_reduce"], "the gradient step holds no cross-device reduction"


@pytest.mark.parametrize("dies", [0, 1], ids=["the coordinator dies", "another process dies"])
def test_a_process_that_dies_stops_the_others_with_an_error(job, dies, tmp_path):
    inputs, _ = job
    ran = _run_processes(
        2, tmp_path, "--inputs", str(inputs), "--die-after", "resection", "--die-process", str(dies), timeout=240
    )
    rc, _, out, err = ran[dies]
    assert rc == 1, f"the dying process exited with {rc}\n{err[-3000:]}"
    died = json.loads(out.strip().splitlines()[-1])
    assert died["died_after"] == "resection"
    for i, (rc, ended, _, err) in enumerate(ran):
        if i == dies:
            continue
        assert rc is not None, f"process {i} was still running at the deadline (killed) after process {dies} died"
        assert rc != 0, f"process {i} exited with 0 although process {dies} died"
        assert ended - died["time"] <= DEATH_BOUND_S, ended - died["time"]
        assert "JAX distributed service detected fatal errors" in err, err[-3000:]
