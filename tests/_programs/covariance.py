"""The pose-covariance and ambiguity-loss programs (part of the affine-resection family:
they run in its worker and share its generator and gradient programs).

- `solve` (float64, and float32 with ``dtype``): eager calls, problem by problem, on
  problems of `M` points (zero weights pad) of ``pose_covariance`` for the three models, on points on
  ``z = 0`` given as ``(M, 2)`` ("planar") and, in float64, as ``(M, 3)`` ("general").
- `grad_trace`: the gradient of ``trace(rotation[0])`` with respect to the image points,
  one problem of ``(M, 3)`` points, the three models.
- `values`: ``ambiguity_loss`` of two rotations, hard and soft, with a slot mask.
- `grads`: check_grads (`GradCheck`) of ``ambiguity_loss`` of ``R exp([w]×)`` for
  τ = 0 and 0.05 to second order (the function, its JVP and its VJP, each checked to first
  order, as ``check_grads(order=2)`` does), and at an exact tie of two slots.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

import jaxaffine as ja

from . import Batched, GradCheck, Looped, Single

M = 25
CHUNK = 16
MODELS = ("orthographic", "weak_perspective", "paraperspective")
TEMPERATURES = (0.0, 0.05)


def _solver(model, X, d, w):
    if model == "orthographic":
        return lambda Y: ja.resect_orthographic(X, Y, w)
    if model == "weak_perspective":
        return lambda Y: ja.resect_weak_perspective(X, Y, w)
    return lambda Y: ja.resect_paraperspective(X, Y, d, w)


def _kw(model, d):
    return {"d": d} if model == "paraperspective" else {}


def _cov(model, X, Y, w, d, sigma):
    return ja.pose_covariance(X, Y, model=model, sigma=sigma, weights=w, **_kw(model, d))


def _solve(X2, X3, Y, w, d, sigma, kinds):
    X = {"planar": X2, "general": X3}
    return {m: {k: _cov(m, X[k], Y, w, d, sigma) for k in kinds} for m in MODELS}


@functools.cache
def _program(dtype):
    kinds = ("planar", "general") if dtype == "float64" else ("planar",)
    return Looped(functools.partial(_solve, kinds=kinds))


def _pad(X, Y, w, d, sigma, dtype):
    X, Y = np.asarray(X, dtype), np.asarray(Y, dtype)
    n, k = Y.shape[:2]
    w = np.ones((n, k), dtype) if w is None else np.asarray(w, dtype)
    X3 = np.zeros((n, M, 3), dtype)
    X3[:, :k, : X.shape[-1]] = X
    Yp, wp = np.zeros((n, M, 2), dtype), np.zeros((n, M), dtype)
    Yp[:, :k], wp[:, :k] = Y, w
    d = np.zeros((n, 2), dtype) if d is None else np.broadcast_to(np.asarray(d, dtype), (n, 2))
    s = np.broadcast_to(np.asarray(sigma, dtype), (n,))
    return X3, Yp, wp, d, s


def solve(X, Y, w=None, d=None, sigma=1.0, dtype=np.float64):
    """``{model: {"planar", "general": PoseCovariance}}`` (float32: "planar" only) for
    ``n`` problems ``X (n, k, 2 or 3)``, ``Y (n, k, 2)`` padded to `M` rows; a problem
    with ``(k, 2)`` points goes in as both kinds (``z = 0`` added for "general")."""
    X3, Y, w, d, s = _pad(X, Y, w, d, sigma, dtype)
    return _program(np.dtype(dtype).name)(X3[..., :2], X3, Y, w, d, s)


def _grad_trace(X3, Y, w, d, sigma):
    return {m: jax.grad(lambda Y, m=m: jnp.trace(_cov(m, X3, Y, w, d, sigma).rotation[0]))(Y) for m in MODELS}


@functools.cache
def _grad_program():
    return Single(_grad_trace)


def grad_trace(X, Y, d=None, sigma=1.0):
    """``{model: ∂ trace(Cov(ω) of slot 0) / ∂Y}`` for one problem (points padded to `M`,
    ``(M, 3)``)."""
    X3, Y, w, d, s = _pad(np.asarray(X)[None], np.asarray(Y)[None], None, None if d is None else d, sigma, np.float64)
    return _grad_program()(X3[0], Y[0], w[0], d[0], s[0])


# ----------------------------------------------------------------------------------
# ambiguity_loss on its own


def _values(R, Rt, tau, valid):
    return {
        "hard": ja.ambiguity_loss(R, Rt),
        "soft": ja.ambiguity_loss(R, Rt, temperature=tau),
        "masked": ja.ambiguity_loss(R, Rt, valid=valid),
    }


@functools.cache
def values():
    return Batched(_values, 16)


def _loss(tau):
    def f(w, Rt, R):
        return (ja.ambiguity_loss(R @ ja.so3_exp(w), Rt, temperature=tau),)

    return f


def _jvp_of(f):
    """``check_grads``' second-order forward check differentiates ``partial(jax.jvp, f)``:
    here as a function of the flattened ``(primals, tangents)``."""

    def F(w, Rt, tw, tRt, R):
        primal, tangent = jax.jvp(lambda w, Rt: f(w, Rt, R), (w, Rt), (tw, tRt))
        return primal[0], tangent[0]

    return F


def _vjp_of(f):
    """``check_grads``' second-order reverse check differentiates ``vjp(f)(f(args))``."""

    def G(w, Rt, R):
        out, vjp = jax.vjp(lambda w, Rt: f(w, Rt, R), w, Rt)
        return vjp(out)

    return G


def _tie(tau):
    def f(w, Rt):
        R = jnp.stack([Rt @ ja.so3_exp(w), Rt @ ja.so3_exp(-w)])
        return (ja.ambiguity_loss(R, Rt, temperature=tau),)

    return f


def _tie_average(w, Rt):
    return (0.5 * sum(jnp.sum((Rt @ ja.so3_exp(s * w) - Rt) ** 2) for s in (1, -1)),)


@functools.cache
def grads():
    fns, examples, nondiff = {}, {}, {}
    w, R, R2 = np.array([0.1, -0.2, 0.3]), np.eye(3), np.stack([np.eye(3)] * 2)
    for tau in TEMPERATURES:
        f = _loss(tau)
        fns[f"loss {tau}"], examples[f"loss {tau}"], nondiff[f"loss {tau}"] = f, (w, R, R2), 1
        fns[f"jvp {tau}"], examples[f"jvp {tau}"], nondiff[f"jvp {tau}"] = _jvp_of(f), (w, R, w, R, R2), 1
        fns[f"vjp {tau}"], examples[f"vjp {tau}"], nondiff[f"vjp {tau}"] = _vjp_of(f), (w, R, R2), 1
        fns[f"tie {tau}"], examples[f"tie {tau}"], nondiff[f"tie {tau}"] = _tie(tau), (w, R), 1
    fns["tie average"], examples["tie average"], nondiff["tie average"] = _tie_average, (w, R), 1
    # the tie's target rotation R* is data (the original test differentiates w only)
    return GradCheck(fns, examples, nondiff=nondiff)
