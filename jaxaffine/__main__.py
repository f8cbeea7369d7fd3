"""Command line: ``python -m jaxaffine {demo,resect,info} ...`` (``--help`` on each)."""

import argparse
import sys


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jaxaffine",
        description=(
            "jaxaffine: metric affine cameras (orthographic, weak-perspective, "
            "paraperspective) in JAX - affine correction, planar resection, planar SfM."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="run every solver on batches of built-in synthetic problems and print "
        "accuracy against ground truth and throughput (compile time shown separately)",
        description="Run every solver of the package on batches of built-in synthetic "
        "problems; print a table of accuracy against ground truth, problems per second and "
        "compile time. float64 rows are added when JAX_ENABLE_X64=1 is set.",
    )
    demo.add_argument("--batch", type=_positive_int, default=10_000, help="problems per line (default 10000)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.add_argument(
        "--dtype",
        choices=["float32", "float64", "both"],
        default="both",
        help="which precision(s) to run; float64 needs JAX_ENABLE_X64=1 (default: both if available)",
    )
    from ._cli.resect import add_parser as add_resect

    add_resect(sub)
    sub.add_parser(
        "info",
        help="print versions, the JAX backend and whether float64 is enabled",
        description="Print the versions of jaxaffine and its dependencies and the JAX backend.",
    )
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "resect":
        from ._cli.resect import run

        return run(args)
    import jax
    import jax.numpy as jnp

    if args.command == "info":
        import os
        import platform

        import equinox
        import optimistix

        from . import __version__

        print(f"jaxaffine {__version__}, equinox {equinox.__version__}, optimistix {optimistix.__version__}")
        info = {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "x64": bool(jax.config.jax_enable_x64),
        }
        for k, v in info.items():
            print(f"{k}: {v}")
        return 0
    if args.command == "demo":
        from ._cli.demo import run_demo

        x64 = bool(jax.config.jax_enable_x64)
        if args.dtype == "float64" and not x64:
            print("float64 requested but JAX_ENABLE_X64 is not set", file=sys.stderr)
            return 2
        dtypes = {
            "float32": [jnp.float32],
            "float64": [jnp.float64],
            "both": [jnp.float32] + ([jnp.float64] if x64 else []),
        }[args.dtype]
        run_demo(n=args.batch, seed=args.seed, dtypes=dtypes)
        return 0
    parser.error(f"unknown command {args.command}")  # pragma: no cover
    return 2


if __name__ == "__main__":
    sys.exit(main())
