"""Importing the package must not start a JAX backend: users (and
``avoid_cpu_scheduler_deadlock``) set ``XLA_FLAGS`` or the platform after ``import``."""

import subprocess
import sys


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
