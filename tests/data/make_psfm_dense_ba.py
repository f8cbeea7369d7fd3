"""Dense bundle adjustment on the stored scenes of psfm_reference.npz, the reference of the
block-sparse one (Collins & Bartoli, TPAMI 2017, OBA).

    python tests/data/make_psfm_dense_ba.py   # writes psfm_dense_ba.npz (a few minutes)

For each ``ba{M}`` scene (M = 4 and 8, N = 20, σ = 2) the dense optimistix bundle
adjustment (`jaxaffine._psfm.bundle.dense_bundle_adjust`: Levenberg–Marquardt on the full
Jacobian, up to 1,000 steps, Gauss–Newton polish) is run from the ground truth (structure
and rotations, zero translations, as ``make_psfm_reference.py`` starts scipy) and from the
best slot of Approximate PSfM-O, in float64; its costs and structures are stored. It is
too slow for the test suite (one compile of minutes per shape); the test compares the
block-sparse `bundle_adjust` with these values.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxaffine as ja  # noqa: E402
from jaxaffine._psfm.bundle import dense_bundle_adjust  # noqa: E402

HERE = pathlib.Path(__file__).parent
OUT = HERE / "psfm_dense_ba.npz"


def main():
    ref = np.load(HERE / "psfm_reference.npz")
    out = {}
    for M in (4, 8):
        Y = jnp.asarray(ref[f"ba{M}_Y"])
        S, R = jnp.asarray(ref[f"ba{M}_S"]), jnp.asarray(ref[f"ba{M}_R"])
        approx = jax.jit(jax.vmap(lambda Y: ja.psfm_orthographic(Y)))(Y)

        def from_truth(S, R, Y):
            cams = ja.OrthographicCamera(R, jnp.zeros((R.shape[0], 2)), jnp.ones((R.shape[0],)))
            return dense_bundle_adjust(S, cams, Y, max_steps=1000)

        def from_approx(r, Y):
            cams = ja.OrthographicCamera(r.R[0, :, 0], r.t[0], jnp.ones(r.t.shape[1:2]))
            return dense_bundle_adjust(r.S[0], cams, Y, max_steps=1000)

        gt = jax.jit(jax.vmap(from_truth))(S, R, Y)
        ap = jax.jit(jax.vmap(from_approx))(approx, Y)
        out[f"gt{M}_cost"], out[f"gt{M}_S"] = np.asarray(gt.cost), np.asarray(gt.S)
        out[f"ap{M}_cost"], out[f"ap{M}_S"] = np.asarray(ap.cost), np.asarray(ap.S)
        out[f"gt{M}_steps"], out[f"ap{M}_steps"] = np.asarray(gt.num_steps), np.asarray(ap.num_steps)
        rel = np.abs(np.asarray(gt.cost) / ref[f"ba{M}_cost"] - 1)
        print(f"M={M}: dense BA from the truth vs scipy: max rel {rel.max():.1e}; steps max {int(gt.num_steps.max())}")
    np.savez_compressed(OUT, **out)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
