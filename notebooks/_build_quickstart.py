"""Regenerate notebooks/quickstart.ipynb from the cells below (outputs are not stored;
the test suite executes the notebook)."""

import pathlib

import nbformat as nbf

cells = [
    ("md", "# jaxaffine quickstart\n\nMetric affine cameras in JAX: build synthetic problems, "
     "solve them in batches, measure errors. Every solver solves **one** problem; batch with "
     "`jax.vmap`. Set `JAXAFFINE_NB_BATCH` to change the batch size (the test suite runs "
     "this notebook with a small one)."),
    ("code", "import os\n\nimport jax\n\njax.config.update(\"jax_enable_x64\", True)  # the application's choice; jaxaffine never flips it\n"
     "import jax.numpy as jnp\n\nimport jaxaffine as ja\nfrom jaxaffine import metrics, synth\n\n"
     "N = int(os.environ.get(\"JAXAFFINE_NB_BATCH\", \"10000\"))\nkey = jax.random.key(0)"),
    ("md", "## Synthetic problems\n\n`synth` follows the papers' protocols. A batch is a pytree "
     "whose leaves have a leading axis of size N."),
    ("code", "pb = synth.batch(synth.resection_problem, key, N, m=10, model=\"weak_perspective\", sigma=1.0)\n"
     "print(pb.X.shape, pb.Y.shape, type(pb.camera).__name__, pb.camera.R.shape)\n"
     "# ground-truth cameras reproduce the noise-free images exactly\n"
     "proj = jax.vmap(lambda c, X: c.project(X))(pb.camera, pb.X)\n"
     "print(\"max |project(X) - Y_clean| =\", float(jnp.abs(proj - pb.Y_clean).max()))\n"
     "print(\"RMS noise:\", float(jnp.sqrt(jnp.mean((pb.Y - pb.Y_clean) ** 2))))"),
    ("md", "## Rotations and errors\n\n`rotation_error_deg` is accurate down to 1e-7 degrees "
     "(no `arccos` of a clamped trace)."),
    ("code", "R = pb.camera.R\nR_perturbed = R @ ja.so3_exp(jnp.asarray([1e-9, 0.0, 0.0]))\n"
     "err = metrics.rotation_error_deg(R, R_perturbed)\n"
     "print(\"expected\", float(jnp.rad2deg(1e-9)), \"got\", float(err.mean()))"),
    ("md", "## Closed-form small linear algebra\n\nElementwise closed forms instead of batched LAPACK."),
    ("code", "P = jax.random.normal(key, (N, 2, 3))\nU, s, Vh = jax.jit(ja.svd2x3)(P)\n"
     "print(\"max singular-value error vs LAPACK:\", float(jnp.abs(s - jnp.linalg.svd(P, compute_uv=False)).max()))"),
]

nb = nbf.v4.new_notebook()
nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
path = pathlib.Path(__file__).with_name("quickstart.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
