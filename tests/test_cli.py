"""The command line: --help and the demo on a tiny batch."""

import subprocess
import sys

import pytest

from jaxaffine.__main__ import build_parser, main


def test_help_lists_every_subcommand(capsys):
    parser = build_parser()
    text = parser.format_help()
    for cmd in ("demo", "info"):
        assert cmd in text
    assert main([]) == 0
    assert "demo" in capsys.readouterr().out


@pytest.mark.slow  # the full demo in a fresh process
def test_demo_runs_on_a_tiny_batch():
    out = subprocess.run(
        [sys.executable, "-m", "jaxaffine", "demo", "--batch", "32", "--dtype", "float32"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "problems/s" in out.stdout
    assert "non-finite" not in out.stdout
    assert "synthetic data" in out.stdout and "closed-form linalg" in out.stdout


def test_info(capsys):
    assert main(["info"]) == 0
    assert "jaxaffine" in capsys.readouterr().out
