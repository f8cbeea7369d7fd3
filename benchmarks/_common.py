"""Shared helpers for the benchmark scripts (not part of the package)."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import time

import jax
from _timing import block, machine_info, time_jitted, time_pair  # noqa: F401

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
# figures the documentation site shows: mkdocs builds from docs/, so a copy lives there
DOCS_FIGURES = pathlib.Path(__file__).resolve().parents[1] / "docs" / "figures"
SHOWN_IN_DOCS = ("correction.png", "patches.png", "refine.png", "resection_or.png", "resection_wp_pp.png")


def save_json(name: str, payload: dict, path=None) -> pathlib.Path:
    """Write ``payload`` with machine info and a timestamp to ``results/<name>.json`` (or
    to ``path``)."""
    payload = dict(payload)
    payload["machine"] = machine_info()
    payload["timestamp"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    path = pathlib.Path(path) if path else RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, default=float))
    return path


def enable_x64():
    """Benchmarks are applications: they may enable float64 (the library never does)."""
    if os.environ.get("JAX_ENABLE_X64", "1") != "0":
        jax.config.update("jax_enable_x64", True)


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (the bench extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, axes, path, legend_size=8):
    """Grid and legend on every axis, tight layout, write ``path`` (PNG, 120 dpi); a
    figure the documentation shows (``SHOWN_IN_DOCS``) is also written to docs/figures/."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=legend_size)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    path = pathlib.Path(path)
    if path.name in SHOWN_IN_DOCS:
        DOCS_FIGURES.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, DOCS_FIGURES / path.name)


def ippe_seconds_per_call(X, Y, K, n_calls=None):
    """OpenCV ``solvePnPGeneric(..., SOLVEPNP_IPPE)`` timed per call in a Python loop on
    the first ``n_calls`` problems of batched ``X`` (B, m, 3), ``Y`` (B, m, 2), ``K``
    (B, 3, 3). Returns seconds per call."""
    import cv2
    import numpy as np

    X, Y, K = (np.asarray(a)[:n_calls] for a in (X, Y, K))
    t0 = time.perf_counter()
    for i in range(len(X)):
        cv2.solvePnPGeneric(X[i], Y[i], K[i], None, flags=cv2.SOLVEPNP_IPPE)
    return (time.perf_counter() - t0) / len(X)
