"""Shared by the notebook builders: write ``cells`` (``("md" | "code", source)`` pairs) as
``notebooks/<name>``; with ``--execute``, then run it at full size and store its outputs.

    python notebooks/_build_quickstart.py             # cells only, no outputs
    python notebooks/_build_quickstart.py --execute   # + a full run, its outputs and run time

A full run saves its figures into docs/figures/ (``JAXAFFINE_NB_FIGURES``) and records its
wall time and machine in a cell after the title (tagged ``run-time``). The test suite
executes the committed notebooks again at a small size (``JAXAFFINE_NB_BATCH=64``).
"""

import os
import pathlib
import platform
import sys
import time

import nbformat as nbf

HERE = pathlib.Path(__file__).resolve().parent
FIGURES = HERE.parent / "docs" / "figures"


class Cells(list):
    """``(kind, source)`` pairs, appended by `md` and `code` (stripped)."""

    def md(self, source):
        self.append(("md", source.strip()))

    def code(self, source):
        self.append(("code", source.strip()))


def write_notebook(cells, name):
    nb = nbf.v4.new_notebook()
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = HERE / name
    nbf.write(nb, path)
    print(f"wrote {path}")
    if "--execute" in sys.argv:
        execute(path)


def _machine():
    model = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax

    devices = ", ".join(sorted({d.device_kind for d in jax.devices()}))
    return f"{os.cpu_count()} cores of {model} ({devices}), jax {jax.__version__}"


def execute(path):
    """Run the notebook at full size from its folder, store the outputs and the run time."""
    from nbclient import NotebookClient

    nb = nbf.read(path, as_version=4)
    os.environ.pop("JAXAFFINE_NB_BATCH", None)
    os.environ["JAXAFFINE_NB_FIGURES"] = str(FIGURES)
    print(f"executing {path.name} at full size …", flush=True)
    t0 = time.perf_counter()
    NotebookClient(
        nb, timeout=7200, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    ).execute()
    seconds = time.perf_counter() - t0
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    if errors:
        raise SystemExit(f"{path.name}: a cell failed: {errors[0].ename}: {errors[0].evalue}")
    when = time.strftime("%Y-%m-%d")
    note = nbf.v4.new_markdown_cell(
        f"*The outputs stored below are from a full run of this notebook: {seconds:.0f} s "
        f"({seconds / 60:.1f} min) on {_machine()}, {when}. Timings printed in the cells are from that run.*"
    )
    note.metadata["tags"] = ["run-time"]
    nb.cells.insert(1, note)
    nbf.write(nb, path)
    print(f"{path.name}: full run {seconds:.0f} s, outputs stored", flush=True)
