"""Levenberg–Marquardt refinement of resection and bundle adjustment (optimistix).

The papers judge their closed forms against iterative refinement (paper 000 "REF*",
§6.2.2–6.2.4; paper 002 "Best+OBA" / "Best+PBA", §IV). These are the JAX equivalents,
built on ``optimistix.least_squares`` with ``optimistix.LevenbergMarquardt``:

* rotations are updated on SO(3) through a local parameterisation around the initial
  rotation, ``R = R₀ cay(ω)`` (the Cayley map, equal to ``exp([ω]×)`` to second order
  and free of trigonometric functions; never a global Rodrigues vector);
* translations and scales are optimised as increments ``t = t₀ + δt``,
  ``γ = γ₀ exp(δ)`` (for the perspective camera ``t = t₀ + ||t₀|| δt``: optimistix's LM
  damps with ``λI``, so parameters must be comparably scaled; positive scale by
  construction; the solver's tolerances then act on
  increments, not on large translations);
* one problem per call, a fixed ``max_steps``, ``throw=False``: a failure becomes a
  result code (``max_steps_reached``, ``solver_failed``), never an exception under vmap;
* derivatives of the refined solution with respect to the data come from optimistix's
  implicit adjoint (the optimality conditions at the solution) — not from unrolling the
  iterations — and work in forward and reverse mode. There is no derivative with respect
  to the initial guess (the solution does not depend on it locally).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._cameras import (
    OrthographicCamera,
    ParaperspectiveCamera,
    PerspectiveCamera,
    WeakPerspectiveCamera,
    lift_points,
)
from ._check import check_points, check_shape, check_weights, float_dtype
from ._jit import public
from ._lm import least_squares, tolerances
from ._results import RESULTS
from ._rotations import so3_cayley

_CAMERAS = (OrthographicCamera, WeakPerspectiveCamera, ParaperspectiveCamera, PerspectiveCamera)


# ----------------------------------------------------------------------------------
# resection refinement


class RefineResult(eqx.Module):
    """Result of :func:`refine_resection`.

    Fields: ``camera`` the refined camera (same type as the initial one); ``cost`` ()
    the weighted sum of squared reprojection residuals; ``num_steps`` () int;
    ``result``: ``successful``, ``max_steps_reached`` or ``solver_failed``.
    """

    camera: eqx.Module
    cost: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: RESULTS


def _camera_from(cam0, params):
    """Camera of the same type as ``cam0`` from the local parameters."""
    R = cam0.R @ so3_cayley(params["w"])
    if isinstance(cam0, PerspectiveCamera):
        # increments in units of the initial distance: optimistix's LM damps with λI, so
        # the parameters must be comparably scaled (a depth in raw units would be frozen)
        return PerspectiveCamera(R, cam0.t + jnp.sqrt(jnp.sum(cam0.t * cam0.t)) * params["dt"], cam0.K)
    t = cam0.t + params["dt"]
    if isinstance(cam0, OrthographicCamera):
        return OrthographicCamera(R, t, cam0.scale)
    scale = cam0.scale * jnp.exp(params["dlog_scale"])
    if isinstance(cam0, WeakPerspectiveCamera):
        return WeakPerspectiveCamera(R, t, scale)
    return ParaperspectiveCamera(R, t, scale, cam0.d)


def _initial_params(cam0):
    """All parameters are increments from ``cam0`` (so that the solver's relative and
    absolute tolerances act on the increments, not on large translations)."""
    p = {"w": jnp.zeros((3,), cam0.R.dtype), "dt": jnp.zeros_like(cam0.t)}
    if isinstance(cam0, (WeakPerspectiveCamera, ParaperspectiveCamera)):
        p["dlog_scale"] = jnp.zeros_like(cam0.scale)
    return p


def _resection_residuals(params, args):
    cam0, X, Y, sw = args
    cam = _camera_from(cam0, params)
    return (sw[:, None] * (cam.project(X) - Y)).reshape(-1)


@public(arrays=("rtol", "atol"))
def refine_resection(camera, X, Y, weights=None, *, max_steps: int = 200, rtol=None, atol=None) -> RefineResult:
    """Levenberg–Marquardt refinement of a planar (or any) resection — paper 000 REF*.

    Minimises ``Σ_j w_j ||camera.project(x_j) - y_j||²`` over the pose — rotation
    ``R = R₀ cay(ω)`` (Cayley), translation, and ``γ = γ₀ exp(δ)`` for the weak-perspective and
    paraperspective models — from the initial ``camera`` (an
    :class:`OrthographicCamera` (known scale), :class:`WeakPerspectiveCamera`,
    :class:`ParaperspectiveCamera` (known ``d``) or :class:`PerspectiveCamera` (known
    ``K``, ``t ∈ R³``)). ``X`` (m, 3) or (m, 2); ``Y`` (m, 2); ``weights`` (m,) ≥ 0.

    Returns a :class:`RefineResult`. Derivatives with respect to ``X``, ``Y``,
    ``weights`` (and the camera's fixed intrinsics) by the implicit function theorem.
    """
    if not isinstance(camera, _CAMERAS):
        raise TypeError(f"`camera` must be one of {[c.__name__ for c in _CAMERAS]}, got {type(camera).__name__}")
    dtype = float_dtype(X, Y, weights, camera.R)
    X = lift_points(check_points(X, "X", (2, 3), dtype))
    m = X.shape[0]
    Y = check_shape(Y, "Y", (m, 2), dtype)
    w = jnp.maximum(check_weights(weights, m, dtype), 0)
    cam0 = jax.tree.map(lambda a: jax.lax.stop_gradient(jnp.asarray(a, dtype)), camera)
    sw = jnp.sqrt(w)
    args = (cam0, X, Y, sw)
    rtol, atol = tolerances(dtype, rtol, atol)
    y, steps, result = least_squares(_resection_residuals, _initial_params(cam0), args, rtol, atol, max_steps)
    r = _resection_residuals(y, args)
    return RefineResult(_camera_from(cam0, y), jnp.sum(r * r), steps, result)


# ----------------------------------------------------------------------------------
# bundle adjustment


class BundleResult(eqx.Module):
    """Result of :func:`bundle_adjust`.

    Fields: ``S`` (N, 2) planar structure (points on ``z = 0``); ``cameras`` the refined
    cameras (batched module, leading axis M, same type as the initial ones); ``cost`` ()
    ``Σ_ij V_ij ||P_i(s_j) - y_ij||²``; ``num_steps``; ``result``.
    """

    S: Float[Array, "N 2"]
    cameras: eqx.Module
    cost: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: RESULTS


def _gauge_basis(S0, with_scale: bool):
    """Orthonormal basis (G, N, 2) of the gauge directions of planar structure at S0:
    in-plane translations, the infinitesimal in-plane rotation about the centroid and,
    when the cameras have a free scale, the scaling about it."""
    c = S0 - jnp.mean(S0, axis=0)
    one = jnp.ones_like(S0[:, 0])
    zero = jnp.zeros_like(one)
    dirs = [jnp.stack([one, zero], -1), jnp.stack([zero, one], -1), jnp.stack([-c[:, 1], c[:, 0]], -1)]
    if with_scale:
        dirs.append(c)
    basis = []
    for g in dirs:  # Gram–Schmidt (the directions are independent for non-degenerate S0)
        for b in basis:
            g = g - jnp.sum(g * b) * b
        n = jnp.sqrt(jnp.sum(g * g))
        basis.append(g / jnp.where(n > 0, n, 1))
    return jnp.stack(basis)


def _ba_residuals(params, args):
    cams0, S0, G, Y, sv = args
    dS = params["dS"]
    dS = dS - jnp.einsum("g,gnk->nk", jnp.einsum("gnk,nk->g", G, dS), G)  # remove the gauge
    S = S0 + dS
    cams = jax.vmap(_camera_from)(cams0, params["cams"])
    proj = jax.vmap(lambda c: c.project(S))(cams)  # (M, N, 2)
    return (sv[..., None] * (proj - Y)).reshape(-1), S, cams


@public(arrays=("rtol", "atol"))
def bundle_adjust(S0, cameras, Y, visible=None, *, max_steps: int = 100, rtol=None, atol=None) -> BundleResult:
    """Joint refinement of planar structure and per-view cameras — paper 002 OBA / PBA.

    Minimises ``Σ_ij V_ij ||P_i(s_j, 0) - y_ij||²`` (paper 002 eq. 6 for orthographic
    cameras) over the structure ``S`` (N, 2) on the plane ``z = 0`` and every camera's
    pose (and scale for weak-perspective / paraperspective; ``K`` fixed for perspective),
    from ``S0`` (N, 2) and the batched ``cameras`` (leading axis M, all of one type).
    ``Y`` (M, N, 2); ``visible`` (M, N) bool (default all).

    Gauge: planar reconstruction is defined up to a motion of the plane (and a scale when
    the cameras' scale is free). It is fixed explicitly: structure updates are projected
    onto the orthogonal complement of the gauge directions at ``S0`` — in-plane
    translation (2), rotation about the centroid (1) and, except for orthographic cameras
    with their known scale, scaling about the centroid (1) — so the returned structure
    keeps the centroid, orientation (and scale) of ``S0`` to first order, and the
    remaining parameters are determined.
    """
    if not isinstance(cameras, _CAMERAS):
        raise TypeError(f"`cameras` must be a batched camera module, got {type(cameras).__name__}")
    dtype = float_dtype(S0, Y, cameras.R)
    S0 = check_shape(S0, "S0", (None, 2), dtype)
    N = S0.shape[0]
    M = cameras.R.shape[0]
    Y = check_shape(Y, "Y", (M, N, 2), dtype)
    V = jnp.ones((M, N), dtype) if visible is None else check_shape(visible, "visible", (M, N)).astype(dtype)
    cams0 = jax.tree.map(lambda a: jax.lax.stop_gradient(jnp.asarray(a, dtype)), cameras)
    G = _gauge_basis(jax.lax.stop_gradient(S0), not isinstance(cameras, OrthographicCamera))
    params0 = {"dS": jnp.zeros_like(S0), "cams": jax.vmap(_initial_params)(cams0)}
    fn = lambda p, a: _ba_residuals(p, a)[0]  # noqa: E731
    args = (cams0, jax.lax.stop_gradient(S0), G, jnp.where(V[..., None] > 0, Y, 0), jnp.sqrt(V))
    rtol, atol = tolerances(dtype, rtol, atol)
    y, steps, result = least_squares(fn, params0, args, rtol, atol, max_steps)
    r, S, cams = _ba_residuals(y, args)
    return BundleResult(S, cams, jnp.sum(r * r), steps, result)
