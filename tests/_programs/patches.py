"""The local-patch family (``resect_patches``, ``synth.deformed_sheet``) at one canonical
sheet: a `GRID` grid of patches of `M` points.

- `sheets`: ``synth.deformed_sheet``, eager calls (one program per surface and camera;
  the bending, tilt, noise, … traced; ``folds=FOLDS``).
- `patches` (float64, and float32 with ``dtype``): ``resect_patches``, eager calls sheet by
  sheet: weak-perspective with neighbours, a prior normal per patch and a minimum
  separation (zero prior: no reversal), the same with one prior direction, without
  neighbours; orthographic and paraperspective with neighbours.
- `grads`: check_grads (`GradCheck`) of ``Σ normal · v`` (and the choice, whose derivative
  is 0 and whose finite difference is 0 unless a choice flips) with respect to the image
  points, weak-perspective and paraperspective.
- `forest`: ``spanning_forest_labels`` on `FOREST` nodes of at most 4 neighbours.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

import jaxaffine as ja
from jaxaffine import synth
from jaxaffine._patches import spanning_forest_labels

from . import GradCheck, Looped, Single, numpy_tree, stacked

GRID = (12, 12)
P = GRID[0] * GRID[1]
M = 16
FOLDS = 2
SURFACES = ("flat", "cylinder", "folds")
CAMERAS = ("orthographic", "weak_perspective", "perspective")
FOREST = (17 * 23, 4)


def sheets(seeds, surface, camera, bend_deg=5.0, sigma=0.0, tilt_deg=40.0):
    """Sheets of ``synth.deformed_sheet(key(seed), grid=GRID, m=M, ...)``, one per seed, as
    NumPy: eager calls (one program per surface and camera, the float options traced)."""
    kw = dict(grid=GRID, m=M, surface=surface, camera=camera, bend_deg=bend_deg, sigma=sigma, tilt_deg=tilt_deg)
    return stacked([numpy_tree(synth.deformed_sheet(jax.random.key(int(s)), folds=FOLDS, **kw)) for s in seeds])


def _patches(X, Y, nb, prior, direction, min_sep, d, scale):
    kw = {"neighbors": nb, "min_separation_deg": min_sep}
    return {
        "weak_perspective": ja.resect_patches(X, Y, prior=prior, **kw),
        "direction": ja.resect_patches(X, Y, prior=direction, **kw),
        "no_neighbors": ja.resect_patches(X, Y),
        "orthographic": ja.resect_patches(X, Y, model="orthographic", scale=scale, prior=prior, **kw),
        "paraperspective": ja.resect_patches(X, Y, model="paraperspective", d=d, prior=prior, **kw),
    }


@functools.cache
def _program(dtype):
    if dtype == "float32":
        return Looped(lambda X, Y, nb: ja.resect_patches(X, Y, neighbors=nb))
    return Looped(_patches)


def patches(X, Y, nb, prior=None, direction=None, min_separation_deg=0.0, d=None, scale=1.0):
    """The configurations of `_patches` for ``n`` sheets (``X (n, P, M, 2)``)."""
    n = len(X)
    z = np.zeros((n, P, 3))
    prior = z if prior is None else np.broadcast_to(prior, (n, P, 3))
    direction = np.zeros((n, 3)) if direction is None else np.broadcast_to(direction, (n, 3))
    d = np.zeros((n, P, 2)) if d is None else np.asarray(d)
    return _program("float64")(
        X, Y, np.asarray(nb, np.int32), prior, direction, np.full(n, min_separation_deg), d, np.full(n, scale)
    )


def patches32(X, Y, nb):
    return _program("float32")(np.asarray(X, np.float32), np.asarray(Y, np.float32), np.asarray(nb, np.int32))


def _normal_functional(model):
    def f(Y, X, nb, v, d):
        kw = {"d": d} if model == "paraperspective" else {}
        r = ja.resect_patches(X, Y, model=model, neighbors=nb, **kw)
        return jnp.sum(r.normal * v), r.choice.astype(Y.dtype)

    return f


@functools.cache
def grads():
    ex = (np.zeros((P, M, 2)), np.zeros((P, M, 2)), np.zeros((P, 4), np.int32), np.zeros((P, 3)), np.zeros((P, 2)))
    fns = {m: _normal_functional(m) for m in ("weak_perspective", "paraperspective")}
    return GradCheck(fns, {m: ex for m in fns}, nondiff={m: 4 for m in fns})


@functools.cache
def forest():
    """``(r (n, k), w (n, k), neighbors (n, k)) -> (labels, components)``."""
    return Single(spanning_forest_labels)
