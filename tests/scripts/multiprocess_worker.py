"""One process of the multi-process job of ``benchmarks/multihost.py`` (tests/test_multiprocess.py
starts several): ``jax.distributed.initialize`` on the given coordinator with short
heartbeat and shutdown timeouts, the job on the global mesh, and the gathered results
written to ``<out>/process<i>.npz`` (with the job's timings in ``process<i>.json``).

    multiprocess_worker.py --reference --out DIR   # the job in one process, no mesh; writes
                                                   # DIR/inputs.npz and DIR/reference.npz
    multiprocess_worker.py --coordinator 127.0.0.1:PORT --num-processes N --process-id I
        --out DIR [--inputs FILE] [--die-after STEP --die-process K]
                                         # process K exits (os._exit(1)) after STEP

float64 comes from the environment (``JAX_ENABLE_X64=1``), set by the caller.
"""

import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "benchmarks"))

import multihost  # noqa: E402

# the job's programs compiled for a fast first call, the reference's too (per-program
# options; they change the results by rounding at most)
FAST_COMPILE = multihost.FAST_COMPILE


def flat(results):
    return {f"{step}/{k}": v for step, fields in results.items() for k, v in fields.items()}


def load_inputs(path):
    """The inputs written by the reference run: ``{step: (array, ...)}``."""
    data = {}
    with np.load(path) as f:
        for name in sorted(f.files, key=lambda n: int(n.split("/")[1])):
            data.setdefault(name.split("/")[0], []).append(f[name])
    return {k: tuple(v) for k, v in data.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--coordinator")
    ap.add_argument("--num-processes", type=int)
    ap.add_argument("--process-id", type=int)
    ap.add_argument("--out", required=True)
    ap.add_argument("--inputs", help="the inputs.npz of a reference run (default: <out>/inputs.npz)")
    ap.add_argument("--reference", action="store_true")
    ap.add_argument("--die-after")
    ap.add_argument("--die-process", type=int, default=1)
    ap.add_argument("--heartbeat-timeout", type=int, default=10)
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    if args.reference:  # also writes the inputs, which every process then reads its rows of
        data = multihost.make_inputs()
        np.savez(out / "inputs.npz", **{f"{k}/{i}": a for k, v in data.items() for i, a in enumerate(v)})
        np.savez(out / "reference.npz", **flat(multihost.reference(data, FAST_COMPILE)))
        return
    multihost.initialize(
        args.coordinator,
        args.num_processes,
        args.process_id,
        heartbeat_timeout_seconds=args.heartbeat_timeout,
        shutdown_timeout_seconds=30,
        initialization_timeout=60,
    )

    def after_step(name):
        if name == args.die_after and args.process_id == args.die_process:
            print(json.dumps({"died_after": name, "time": time.time()}), flush=True)
            os._exit(1)

    data = load_inputs(args.inputs or out / "inputs.npz")
    results, info = multihost.run_job(data, FAST_COMPILE, after_step)
    i = args.process_id
    np.savez(out / f"process{i}.npz", **flat(results))
    (out / f"process{i}.json").write_text(json.dumps(info))


if __name__ == "__main__":
    main()
