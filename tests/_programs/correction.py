"""The metric-correction family (Bartoli, Collins & Pizarro, CVIU 2015): the three
corrections of one affine camera in one program, and their gradients.

- `solve` (float64) / `solve32`: ``jit(vmap)`` over chunks of `CHUNK` cameras of the
  three corrections (``"orthographic"``, ``"weak_perspective"``, ``"paraperspective"``),
  each with `correction_family` at a vector of `THETAS` angles.
- `grads`: check_grads (`GradCheck`) of ``(R, scale, cost)`` for each model.
- `generate`: ``synth.affine_camera_problem`` for the three models in one program
  (the noise and the scale range traced).
- `EAGER`: the public functions themselves; their eager programs (one camera, float64)
  are compiled once per worker.
"""

import functools

import numpy as np

import jaxaffine as ja
from jaxaffine import synth

from . import Batched, GradCheck, generated

CHUNK = 1024
THETAS = 13
MODELS = ("orthographic", "weak_perspective", "paraperspective")


def _all(P, d, thetas):
    out = {}
    for model in MODELS:
        r = ja.correct_paraperspective(P, d) if model == "paraperspective" else _FN[model](P)
        out[model] = (r, ja.correction_family(r, thetas))
    return out


_FN = {"orthographic": ja.correct_orthographic, "weak_perspective": ja.correct_weak_perspective}


@functools.cache
def _program(dtype):
    return Batched(_all, CHUNK)


def solve(P, d=None, thetas=None, dtype=np.float64):
    """``{model: (CorrectionResult, family rotations (n, THETAS, 3, 3))}`` for cameras
    ``P`` ``(n, 2, 3)`` (directions ``d`` ``(n, 2)``, zeros by default; family angles
    ``thetas`` ``(n, THETAS)`` or ``(THETAS,)``, zeros by default), as NumPy."""
    P = np.asarray(P, dtype)
    n = len(P)
    d = np.zeros((n, 2), dtype) if d is None else np.broadcast_to(np.asarray(d, dtype), (n, 2))
    thetas = np.zeros(THETAS, dtype) if thetas is None else np.asarray(thetas, dtype)
    thetas = np.broadcast_to(thetas, (n, THETAS))
    return _program(np.dtype(dtype).name)(P, d, thetas)


def outputs(model):
    """``(R, scale, cost)`` of one camera's correction, the function the gradients check."""
    if model == "paraperspective":
        return lambda P, d: (lambda r: (r.R, r.scale, r.cost))(ja.correct_paraperspective(P, d))
    return lambda P, d: (lambda r: (r.R, r.scale, r.cost))(_FN[model](P))


def code(model):
    """The result code (int) of one camera's correction."""
    if model == "paraperspective":
        return lambda P, d: ja.correct_paraperspective(P, d).result._value
    return lambda P, d: _FN[model](P).result._value


@functools.cache
def grads():
    example = (np.eye(3)[:2] * 1.5 + 0.1, np.array([0.1, -0.2]))
    return GradCheck({m: outputs(m) for m in MODELS}, {m: example for m in MODELS}, aux={m: code(m) for m in MODELS})


EAGER = {
    "orthographic": lambda P, d: ja.correct_orthographic(P),
    "weak_perspective": lambda P, d: ja.correct_weak_perspective(P),
    "paraperspective": ja.correct_paraperspective,
}


def generate(seed, n, model, noise=0.0, log10_scale_range=(-1.0, 1.0)):
    """``n`` problems of ``synth.affine_camera_problem`` (keys ``fold_in(key(seed), i)``),
    as NumPy."""
    return generated(
        synth.affine_camera_problem, seed, n, model=model, noise=noise, log10_scale_range=log10_scale_range
    )
