"""ASIFT matches and OpenCV reference poses of the five planar-template photos, for
tests/test_real_template.py and notebooks/real_template.ipynb.

    python tests/data/make_template_matches.py     # writes notebooks/data/ippe-planar-template/matches.npz

For each photo of notebooks/data/ippe-planar-template: ASIFT matches (benchmarks/_template.py:
`cv2.AffineFeature` around SIFT on the photo, SIFT on the template, Lowe's ratio 0.75),
then the OpenCV reference, findHomography (RANSAC, 3 px) + IPPE + solvePnPRefineLM, whose
inliers and rotation are stored. Independent of jaxaffine. ASIFT takes about a minute
per photo on 2 cores.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "benchmarks"))
import _template as T  # noqa: E402

OUT = T.DATA / "matches.npz"


def main():
    K, template, photos = T.load()
    data = {"K": K, "photos": np.array(T.PHOTOS), "threshold": np.array(T.THRESHOLD)}
    for name, photo in photos.items():
        X, Y = T.asift_matches(template, photo)
        ref = T.homography_ippe_lm(X, Y, K)
        data[f"X_{name}"], data[f"Y_{name}"] = X, Y
        data[f"inliers_{name}"], data[f"R_{name}"], data[f"t_{name}"] = ref["inliers"], ref["R"], ref["t"]
        print(f"{name}: {len(X)} matches, {ref['inliers'].sum()} homography inliers", flush=True)
    np.savez_compressed(OUT, **data)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
