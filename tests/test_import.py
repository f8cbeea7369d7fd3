"""Importing the package must not start a JAX backend: users set ``XLA_FLAGS`` (e.g. a
forced host device count) or the platform after ``import``."""

import subprocess
import sys

import pytest

# starts other processes: the slow tier
pytestmark = pytest.mark.slow


def test_import_does_not_start_a_backend():
    code = (
        "import jax\n"
        "from jax._src import xla_bridge\n"  # private, but the only direct witness
        "import jaxaffine\n"
        "import jaxaffine.metrics, jaxaffine.synth\n"
        "assert not xla_bridge._backends, 'import jaxaffine started a backend'\n"
        "jax.numpy.zeros(1).block_until_ready()\n"
        "assert xla_bridge._backends  # the witness works\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]


def test_default_dtype_follows_the_x64_setting_without_warnings():
    """Without x64, the generators' and rotations' default dtype is float32 (they used to
    request float64 and print a truncation warning per array)."""
    code = (
        "import warnings\n"
        "warnings.simplefilter('error', UserWarning)\n"
        "import jax\n"
        "import jaxaffine as ja\n"
        "from jaxaffine import synth\n"
        "pb = synth.resection_problem(jax.random.key(1), m=6, model='paraperspective', sigma=0.5)\n"
        "sc = synth.planar_sfm_scene(jax.random.key(0), N=8, M=3, sigma_n=0.5)\n"
        "R = ja.random_rotation(jax.random.key(2))\n"
        "assert pb.X.dtype == sc.Y.dtype == R.dtype == jax.numpy.float32, (pb.X.dtype, sc.Y.dtype, R.dtype)\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
