"""One batch job on several processes or hosts, on JAX's own multi-controller runtime.

Launch it once per host (one process per host; every process runs the same program):

    python benchmarks/multihost.py                  # under SLURM, Open MPI, Kubernetes, Cloud TPU:
                                                    # jax.distributed.initialize() finds the cluster
    python benchmarks/multihost.py --coordinator 10.0.0.1:1234 --num-processes 2 --process-id 0  # host 0
    python benchmarks/multihost.py --coordinator 10.0.0.1:1234 --num-processes 2 --process-id 1  # host 1

or on this machine, N processes on the loopback interface (127.0.0.1, a free port):

    python benchmarks/multihost.py --local 0 1 2 4  # writes results/multihost.json
                                                    # (0: one process without jax.distributed)

Every process calls ``jax.distributed.initialize`` before any other JAX call, builds one
1-D mesh over every process's devices (``jax.devices()``), loads only the rows of the
batch that its own devices hold (``process_rows``), pads them to a multiple of the device
count with zero weights, and contributes them to one global array
(``jax.make_array_from_process_local_data``). Then, under ``jax.jit``, with the batch axis
sharded over the mesh (float64):

* ``resection``: ``vmap(resect_weak_perspective)`` over a batch of problems;
* ``correction``: ``vmap(correct_weak_perspective)`` over a batch of affine cameras;
* ``planar_sfm``: ``vmap(psfm_orthographic(method="exact"))`` over scenes of 3 views;
* ``patches``: ``resect_patches`` of one bent sheet, its patches sharded over the mesh
  (the joint choice of the ambiguity gathers neighbors across processes);
* ``step``: one gradient step of a loss through ``resect_weak_perspective``: a 2×2 image
  correction ``A`` (replicated on every device), ``loss(A) = mean_j cost_j(Y_j Aᵀ)``;
  the gradient of the sum over the sharded batch is all-reduced across processes by XLA.

The results are gathered onto every process
(``jax.experimental.multihost_utils.process_allgather``) and the padding dropped. Then
the throughput of the resection batch is timed (every process starts each repeat at a
barrier; a repeat lasts until the slowest process is done).

With ``--local``, the processes share this machine's cores: the figures are the cost of
the runtime (a coordinator, a collective library, the partitioned program), not a
speed-up; hosts of their own give the speed-up. Without ``--local``, process 0 prints one
JSON line of results.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

STEPS = ("resection", "correction", "planar_sfm", "patches", "step")
# batch sizes that need padding on 4 devices (the patches on 2 as well): padding is part of the job;
# m points per problem or patch, N per scene
SIZES = {"resection": 30, "correction": 30, "planar_sfm": 6, "patches": (3, 5), "m": 8, "N": 10}
LEARNING_RATE = 1e-3
# per-program XLA options (``jax.jit(..., compiler_options=...)``, nothing process-wide) for
# a fast first call, those jaxaffine uses for an eager call on the CPU: the job's programs
# compile several times faster and run slower (--fast-compile; the suite's test uses them)
FAST_COMPILE = {
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_parallel_codegen_split_count": 1,
    "xla_backend_optimization_level": 0,
}


def initialize(coordinator=None, num_processes=None, process_id=None, **timeouts):
    """``jax.distributed.initialize`` with CPU collectives over gloo (TCP), the first JAX
    call of the process. Without arguments JAX detects the cluster (SLURM, Open MPI,
    Kubernetes, Cloud TPU; ``JAX_COORDINATOR_ADDRESS``). ``timeouts``:
    ``heartbeat_timeout_seconds``, ``shutdown_timeout_seconds``,
    ``initialization_timeout``."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator, num_processes=num_processes, process_id=process_id, **timeouts
    )


def batch_mesh():
    """A 1-D mesh over every process's devices: the shardings of the batch axis and of a
    replicated value. The mesh axis is ``Auto`` (XLA partitions the program);
    ``jax.make_mesh`` makes ``Explicit`` axes by default, under which the solvers fail to trace."""
    from jax.sharding import AxisType, NamedSharding, PartitionSpec

    mesh = jax.make_mesh((jax.device_count(),), ("batch",), axis_types=(AxisType.Auto,))
    return NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())


def padded(n: int) -> int:
    """``n`` rounded up to a multiple of the device count."""
    d = jax.device_count()
    return d * math.ceil(n / d)


def process_rows(sharding, total: int):
    """The rows ``[start, stop)`` of a ``total``-row array that this process's devices hold
    under ``sharding`` (one contiguous block on a 1-D mesh over ``jax.devices()``)."""
    blocks = sorted(
        (s[0].start or 0, total if s[0].stop is None else s[0].stop)
        for s in sharding.addressable_devices_indices_map((total,)).values()
    )
    start, stop = blocks[0][0], blocks[-1][1]
    if sum(b - a for a, b in blocks) != stop - start:
        raise ValueError(f"this process's devices hold rows {blocks}, not one block")
    return start, stop


def make_inputs(sizes=SIZES):
    """Every step's inputs, NumPy arrays with the batch first (``jaxaffine.synth``; a
    real job reads its data instead). Deterministic: every process makes the same."""
    from jaxaffine import synth

    m, N, keys = sizes["m"], sizes["N"], jax.random.split(jax.random.key(0), len(STEPS))
    key = dict(zip(STEPS, keys))

    def resection(k, n):
        pb = synth.batch(synth.resection_problem, k, n, m=m, model="weak_perspective", sigma=0.5, general_plane=True)
        return pb.X, pb.Y

    P = synth.batch(synth.affine_camera_problem, key["correction"], sizes["correction"], noise=0.05).P
    scenes = synth.batch(synth.planar_sfm_scene, key["planar_sfm"], sizes["planar_sfm"], N=N, M=3, sigma_n=1.0)
    sheet = synth.deformed_sheet(key["patches"], grid=sizes["patches"], m=m, sigma=0.5, tilt_deg=50.0)
    data = dict(
        resection=resection(key["resection"], sizes["resection"]),
        correction=(P,),
        planar_sfm=(scenes.Y,),
        patches=(sheet.X, sheet.Y, sheet.neighbors),
        step=resection(key["step"], sizes["resection"]),
    )
    return {k: tuple(np.asarray(a) for a in v) for k, v in data.items()}


def batch_size(step, data):
    """The number of problems (patches for ``patches``) of a step."""
    return len(data[step][0])


def local_inputs(data, step, start, stop):
    """Rows ``[start, stop)`` of a step's inputs, the arguments of its program: rows past
    the batch are padding, zeros with zero weights (and no neighbor) where the solver
    takes weights, dropped from the results."""
    n = batch_size(step, data)
    real = np.arange(start, stop) < n

    def rows(a, fill=0):
        a = a[start : min(stop, n)]
        return np.concatenate([a, np.full((stop - start - len(a), *a.shape[1:]), fill, a.dtype)])

    if step in ("correction", "planar_sfm"):
        return (rows(data[step][0]),)
    X, Y = (rows(a) for a in data[step][:2])
    w = np.broadcast_to(real[:, None], X.shape[:2]).astype(X.dtype)
    if step == "patches":
        return X, Y, w, rows(data[step][2], -1).astype(np.int32)
    return X, Y, w


def programs(n_step):
    """The job's functions of the global arrays, one per step, shared with the
    single-process reference; ``n_step``: the number of problems of the loss."""
    import jax.numpy as jnp

    import jaxaffine as ja

    def resection(X, Y, w):
        r = jax.vmap(ja.resect_weak_perspective)(X, Y, w)
        return dict(R=r.R, t=r.t, scale=r.scale, cost=r.cost, ok=r.result == ja.RESULTS.successful)

    def correction(P):
        r = jax.vmap(ja.correct_weak_perspective)(P)
        return dict(R=r.R, scale=r.scale, cost=r.cost, ok=r.result == ja.RESULTS.successful)

    def planar_sfm(Y):
        r = jax.vmap(lambda Y: ja.psfm_orthographic(Y, method="exact"))(Y)
        return dict(S=r.S, R=r.R, t=r.t, cost=r.cost, valid=r.valid, ok=r.result == ja.RESULTS.successful)

    def patches(X, Y, w, neighbors):
        r = ja.resect_patches(X, Y, w, neighbors=neighbors)
        return dict(R=r.R, t=r.t, scale=r.scale, choice=r.choice, component=r.component)

    def loss(A, X, Y, w):
        cost = jax.vmap(ja.resect_weak_perspective)(X, Y @ A.T, w).cost[:, 0]
        return jnp.sum(jnp.where(w[:, 0] > 0, cost, 0.0)) / n_step  # padding rows: weight 0

    def step(A, X, Y, w):
        value, g = jax.value_and_grad(loss)(A, X, Y, w)
        return dict(loss=value, grad=g, A=A - LEARNING_RATE * g)

    return dict(resection=resection, correction=correction, planar_sfm=planar_sfm, patches=patches, step=step)


def reference(data, compiler_options=None):
    """The job in one process on one device, without a mesh or padding: the result every
    multi-process run must reproduce."""
    out = {}
    for name, f in programs(batch_size("step", data)).items():
        args = local_inputs(data, name, 0, batch_size(name, data))
        if name == "step":
            args = (np.eye(2), *args)
        out[name] = jax.tree.map(np.asarray, jax.jit(f, compiler_options=compiler_options)(*args))
    return out


def run_job(data, compiler_options=None, after_step=None):
    """The job on the global mesh. Returns ``(results, info)``: per step a dict of NumPy
    arrays, gathered onto this process, padding dropped; ``info`` per step the first
    call's time (compile and run) and whether the compiled program holds a cross-device
    reduction. ``after_step(name)`` is called after each step's computation, before the
    results are gathered. ``compiler_options``: XLA options of these programs only."""
    from jax.experimental import multihost_utils

    shard, replicated = batch_mesh()
    results, info = {}, {}
    for name, f in programs(batch_size("step", data)).items():
        n = batch_size(name, data)
        total = padded(n)
        start, stop = process_rows(shard, total)
        args = [  # one global array each, (total, ...), sharded over "batch"
            jax.make_array_from_process_local_data(shard, a, (total, *a.shape[1:]))
            for a in local_inputs(data, name, start, stop)
        ]
        if name == "step":
            args = [jax.make_array_from_process_local_data(replicated, np.eye(2)), *args]
        t0 = time.perf_counter()
        # what jax.jit(f)(*args) compiles, kept to read the program
        compiled = jax.jit(f, compiler_options=compiler_options).lower(*args).compile()
        out = jax.block_until_ready(compiled(*args))
        first = time.perf_counter() - t0
        if after_step is not None:
            after_step(name)
        all_reduce = "all-reduce" in compiled.as_text()
        info[name] = dict(first_call_s=first, rows=n, padded_rows=total, all_reduce=all_reduce)
        gathered = multihost_utils.process_allgather(out, tiled=True)
        results[name] = {k: (v if name == "step" else v[:n]) for k, v in gathered.items()}
    return results, info


def time_resection(batch, repeats, m=SIZES["m"]):
    """Per repeat, the time from a common barrier until the slowest process has its
    share of ``jit(vmap(resect_weak_perspective))`` over ``batch`` problems (padded to a
    multiple of the device count). Returns ``(first_call_s, [seconds per repeat], info)``,
    ``info``: one problem's model points' shape, the dtype, and ``cores_per_process``, the
    CPU time of a process over its wall time while it computed (the mean over processes)."""
    from jax.experimental import multihost_utils

    import jaxaffine as ja
    from jaxaffine import synth

    shard, _ = batch_mesh()
    total = padded(batch)
    start, stop = process_rows(shard, total)
    pb = synth.batch(synth.resection_problem, jax.random.key(1), batch, m=m, model="weak_perspective", sigma=0.5)
    data = {"resection": (np.asarray(pb.X), np.asarray(pb.Y))}
    X, Y, w = (
        jax.make_array_from_process_local_data(shard, a, (total, *a.shape[1:]))
        for a in local_inputs(data, "resection", start, stop)
    )
    fn = jax.jit(jax.vmap(ja.resect_weak_perspective))
    info = dict(X=list(X.shape[1:]), dtype=str(X.dtype))
    multihost_utils.sync_global_devices("first")
    t0 = time.perf_counter()
    jax.block_until_ready(fn(X, Y, w))
    first = time.perf_counter() - t0
    times, cpu = [], 0.0
    for i in range(repeats):
        multihost_utils.sync_global_devices(f"repeat {i}")
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(X, Y, w))
        times.append(time.perf_counter() - t0)
        cpu += time.process_time() - c0
    mine = np.asarray([first, cpu / sum(times), *times])
    every = np.asarray(multihost_utils.process_allgather(mine)).reshape(jax.process_count(), -1)
    slowest = every.max(axis=0)
    info["cores_per_process"] = float(every[:, 1].mean())
    return float(slowest[0]), [float(t) for t in slowest[2:]], info


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(n, args, timeout=900):
    """Start this script ``n`` times on 127.0.0.1 with ``args``; return process 0's JSON
    output. Every process is ended in the end, whatever happens. ``n = 0``: one process
    without the distributed runtime."""
    port = free_port()
    procs = []
    with tempfile.TemporaryDirectory() as tmp:
        logs = [(open(f"{tmp}/out{i}", "w+"), open(f"{tmp}/err{i}", "w+")) for i in range(max(n, 1))]
        try:
            for i, (out, err) in enumerate(logs):
                cmd = [sys.executable, os.path.abspath(__file__), *args]
                if n:
                    cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]
                else:
                    cmd += ["--no-distributed"]
                procs.append(subprocess.Popen(cmd, stdout=out, stderr=err, text=True))
            for p in procs:
                p.wait(timeout=timeout)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        text = []
        for out, err in logs:
            out.seek(0), err.seek(0)
            text.append((out.read(), err.read()))
            out.close(), err.close()
    for i, (p, (_, err)) in enumerate(zip(procs, text)):
        if p.returncode != 0:
            raise RuntimeError(f"process {i} of {n} exited with {p.returncode}:\n{err[-3000:]}")
    return json.loads(text[0][0].strip().splitlines()[-1])


def table(path=None):
    """The Markdown table of results/multihost.json (docs/scaling.md shows it)."""
    import pathlib

    path = path or pathlib.Path(__file__).resolve().parent / "results" / "multihost.json"
    d = json.loads(pathlib.Path(path).read_text())
    job = all("job" in r for r in d["rows"])
    head = ["processes", "devices", "resection batch", "problems/s (median)", "its first call (s)"]
    head += ["the job's five first calls (s)"] * job
    head += ["cores busy per process", "wall, whole launch (s)", "load average before / after"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in d["rows"]:
        cells = [r["processes"] if r.get("distributed", True) else "1, without `jax.distributed`", r["devices"]]
        cells += [f"{r['batch']:,}", f"{r['per_s']:,.0f}", f"{r['first_call_s']:.1f}"]
        if job:
            cells.append(f"{sum(v['first_call_s'] for v in r['job'].values()):.0f}")
        cells += [f"{r.get('cores_per_process', float('nan')):.2f}", f"{r['wall_s']:.0f}"]
        cells += [" / ".join(f"{x:.1f}" for x in r.get("load_average_1min", ()))]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coordinator", help="host:port of process 0 (default: detected by JAX)")
    ap.add_argument("--num-processes", type=int)
    ap.add_argument("--process-id", type=int)
    ap.add_argument(
        "--local",
        type=int,
        nargs="+",
        metavar="N",
        help="run N processes on this machine, for each N (0: one process without jax.distributed)",
    )
    ap.add_argument("--no-distributed", action="store_true", help="one process, no jax.distributed (a baseline)")
    ap.add_argument("--batch", type=int, default=2**16, help="problems in the timed resection batch")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-job", action="store_true", help="only time the resection batch")
    ap.add_argument("--fast-compile", action="store_true", help="compile the job's programs with FAST_COMPILE")
    ap.add_argument("--table", action="store_true", help="print the table of results/multihost.json")
    args = ap.parse_args()
    if args.table:
        return print(table())

    if args.local:
        from _common import enable_x64, save_json

        enable_x64()  # recorded in the results' machine description; the processes set their own
        rows = []
        for n in args.local:
            t0, load = time.perf_counter(), os.getloadavg()[0]
            opts = ["--batch", str(args.batch), "--repeats", str(args.repeats)]
            opts += ["--no-job"] * args.no_job + ["--fast-compile"] * args.fast_compile
            row = spawn(n, opts)
            row["wall_s"] = time.perf_counter() - t0
            row["load_average_1min"] = [load, os.getloadavg()[0]]  # before, after: other work on the machine
            rows.append(row)
            label = f"{n} process(es)" if n else "1 process without jax.distributed"
            print(
                f"{label}: {row['per_s']:.3e} problems/s (median {row['median_s']:.3f} s for "
                f"{row['batch']}), first call {row['first_call_s']:.1f} s, wall {row['wall_s']:.0f} s",
                flush=True,
            )
        path = save_json(
            "multihost",
            {
                "rows": rows,
                "launch": "--local: N processes on 127.0.0.1, CPU collectives over gloo, one CPU device each",
                "note": "the processes share this machine's cores: the cost of the runtime, not a speed-up",
            },
        )
        print(f"wrote {path}")
        return

    from _common import enable_x64

    if not args.no_distributed:
        try:
            initialize(args.coordinator, args.num_processes, args.process_id)
        except ValueError as e:  # no cluster detected and no arguments
            hint = "Pass --coordinator HOST:PORT --num-processes N --process-id I, or use --local N."
            raise SystemExit(f"{e}\n{hint}") from e
    enable_x64()
    row = dict(processes=jax.process_count(), devices=jax.device_count(), platform=jax.devices()[0].platform)
    row["distributed"] = not args.no_distributed
    if not args.no_job:
        results, info = run_job(make_inputs(), FAST_COMPILE if args.fast_compile else None)
        row["fast_compile"] = args.fast_compile
        row["job"] = info
        row["step_loss"] = float(results["step"]["loss"])
        row["ok"] = {k: int(np.sum(v["ok"])) for k, v in results.items() if "ok" in v}
    first, times, info = time_resection(args.batch, args.repeats)
    med = statistics.median(times)
    row.update(batch=padded(args.batch), **info, first_call_s=first, median_s=med, min_s=min(times))
    row["per_s"] = row["batch"] / med
    if jax.process_index() == 0:
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
