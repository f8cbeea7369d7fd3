"""Point-set statistics of the resection generator (Bartoli & Collins, JMIV 2018, §6.2.1).

    python benchmarks/synth_statistics.py [--trials 10000]

Square root of the convex hull's area of the model points and of their orthographic
image (tilt uniform in [0°, 80°]) per m, to compare with the paper's 54.7 ± 11.4 px.
Writes results/synth_statistics.json; the numbers are quoted in jaxaffine/synth.py and
checked by tests/test_synth.py.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
from _common import enable_x64, save_json
from scipy.spatial import ConvexHull

enable_x64()

from jaxaffine import synth  # noqa: E402


def sqrt_hull_area(P):
    return np.sqrt(np.array([ConvexHull(p).volume for p in P]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10_000)
    args = ap.parse_args()
    rows = []
    for m in (3, 4, 5, 10, 20):
        pb = synth.batch(synth.resection_problem, jax.random.key(m), args.trials, m=m)
        model = sqrt_hull_area(np.asarray(pb.X)[:, :, :2])
        image = sqrt_hull_area(np.asarray(pb.Y))
        rows.append(
            dict(m=m, model_mean=model.mean(), model_std=model.std(), image_mean=image.mean(), image_std=image.std())
        )
        print(
            f"m={m:3d}  model {model.mean():6.1f} ± {model.std():5.1f}   image {image.mean():6.1f} ± {image.std():5.1f}"
        )
    save_json("synth_statistics", {"trials": args.trials, "paper": {"mean": 54.7, "std": 11.4}, "rows": rows})


if __name__ == "__main__":
    main()
