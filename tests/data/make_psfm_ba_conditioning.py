"""Conditioning of the stored bundle adjustments of psfm_reference.npz (Collins & Bartoli, TPAMI 2017, OBA).

    python tests/data/make_psfm_ba_conditioning.py   # writes psfm_ba_conditioning.npz (~1 min)

Independent of jaxaffine (numpy + scipy). For each ``ba{M}`` scene of
``psfm_reference.npz`` the orthographic bundle adjustment from the ground truth is run
again exactly as ``make_psfm_reference.py`` runs it (scipy ``least_squares``, "lm",
tolerances 1e-15; structure, rotation vectors and translations) and the reciprocal
condition number of its Jacobian at the solution is stored, with the 3 gauge directions
of planar orthographic SfM (in-plane translation and rotation of the structure) removed:
``rcond = σ_{k-3} / σ_1`` of the singular values in descending order. The paper filters
scenes with rcond < 1e-7. The re-run's cost is checked against the stored one.
"""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

HERE = pathlib.Path(__file__).parent
OUT = HERE / "psfm_ba_conditioning.npz"
_spec = importlib.util.spec_from_file_location("make_psfm_reference", HERE / "make_psfm_reference.py")
ref_script = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref_script)


def main():
    ref = np.load(HERE / "psfm_reference.npz")
    out = {}
    for M in (4, 8):
        rc, costs = [], []
        for S, R, Y in zip(ref[f"ba{M}_S"], ref[f"ba{M}_R"], ref[f"ba{M}_Y"]):
            N = S.shape[0]
            p0 = np.r_[S.ravel(), Rotation.from_matrix(R).as_rotvec().ravel(), np.zeros(2 * M)]
            res = least_squares(
                ref_script.ba_residuals,
                p0,
                args=(Y, M, N),
                method="lm",
                xtol=1e-15,
                ftol=1e-15,
                gtol=1e-15,
                max_nfev=20000,
            )
            s = np.linalg.svd(res.jac, compute_uv=False)
            rc.append(s[-4] / s[0])
            costs.append(2 * res.cost)
        costs = np.array(costs)
        assert np.allclose(costs, ref[f"ba{M}_cost"], rtol=1e-9), np.max(np.abs(costs / ref[f"ba{M}_cost"] - 1))
        out[f"ba{M}_rcond"] = np.array(rc)
        print(f"M={M}: rcond min {min(rc):.2e}, scenes below 1e-7: {int(np.sum(np.array(rc) < 1e-7))}")
    np.savez_compressed(OUT, **out)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
