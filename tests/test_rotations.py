"""SO(3) helpers: exp/log, the accurate angle, completion, protocol rotations."""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxaffine as ja
from jaxaffine._core import rotations as rot


def _exact_angle(R1, R2):
    """Geodesic-angle formula atan2(|vee(M - Mᵀ)|/2, (tr M - 1)/2), M = R1ᵀ R2,
    evaluated in 60-digit arithmetic on the given float inputs."""
    mpmath.mp.dps = 60
    A = mpmath.matrix(R1.tolist())
    B = mpmath.matrix(R2.tolist())
    M = A.T * B
    v = [M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]
    s = mpmath.sqrt(sum(x * x for x in v)) / 2
    c = (M[0, 0] + M[1, 1] + M[2, 2] - 1) / 2
    return float(mpmath.degrees(mpmath.atan2(s, c)))


@pytest.mark.parametrize("deg", [1e-7, 1e-5, 1e-3, 0.1, 1.0, 10.0, 90.0, 179.0, 179.9999, 180.0])
def test_rotation_angle_accurate_from_1e7_to_180_degrees(rng, deg):
    errs = []
    for _ in range(20):
        R1 = np.asarray(ja.random_rotation(jax.random.key(int(rng.integers(1 << 30)))))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R2 = R1 @ np.asarray(ja.so3_exp(jnp.asarray(np.deg2rad(deg) * axis)))
        got = float(ja.rotation_angle_deg(jnp.asarray(R1), jnp.asarray(R2)))
        ref = _exact_angle(R1, R2)
        errs.append(abs(got - ref) / ref)
        # and the angle that was put in, up to the rounding of the inputs
        assert abs(got - deg) <= 1e-9 * deg + 1e-13
    assert max(errs) < 1e-9


def test_rotation_angle_axis_rotations_exact():
    for deg in [1e-7, 1e-4, 1.0, 45.0, 180.0]:
        a = jnp.deg2rad(deg)
        for f in (rot.rot_x, rot.rot_y, rot.rot_z):
            got = float(ja.rotation_angle_deg(jnp.eye(3), f(a)))
            assert abs(got - deg) <= 2e-15 * max(deg, 1) + 1e-22


def test_exp_log_roundtrip(rng):
    w = rng.normal(size=(1000, 3))
    w *= (rng.uniform(0, np.pi, size=1000) / np.linalg.norm(w, axis=1))[:, None]
    w[:10] *= 1e-9  # tiny angles
    w[10:20] *= (np.pi - 1e-9) / np.linalg.norm(w[10:20], axis=1)[:, None]  # near π
    R = jax.jit(ja.so3_exp)(jnp.asarray(w))
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-14
    assert np.allclose(np.linalg.det(np.asarray(R)), 1.0, atol=1e-14)
    w2 = np.asarray(jax.jit(ja.so3_log)(R))
    np.testing.assert_allclose(w2, w, atol=1e-9)
    R_exact_pi = np.diag([1.0, -1.0, -1.0])
    w_pi = np.asarray(ja.so3_log(jnp.asarray(R_exact_pi)))
    assert abs(np.linalg.norm(w_pi) - np.pi) < 1e-14
    np.testing.assert_allclose(np.asarray(ja.so3_exp(jnp.asarray(w_pi))), R_exact_pi, atol=1e-14)


def test_exp_log_gradients():
    check_grads(ja.so3_exp, (jnp.asarray([0.3, -0.2, 0.5]),), order=2, modes=("fwd", "rev"))
    J0 = jax.jacfwd(ja.so3_exp)(jnp.zeros(3))
    np.testing.assert_allclose(
        np.asarray(J0), np.asarray(jax.vmap(rot.hat, in_axes=1, out_axes=2)(jnp.eye(3))), atol=1e-15
    )
    check_grads(ja.so3_log, (ja.so3_exp(jnp.asarray([0.3, -0.2, 0.5])),), order=1, modes=("fwd", "rev"))
    g = jax.jacrev(ja.so3_log)(jnp.eye(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_complete_rotation_and_2x2_completion(rng):
    R = np.asarray(ja.random_rotation(jax.random.key(1), shape=(500,)))
    Rc = np.asarray(ja.complete_rotation(jnp.asarray(R[:, :2, :])))
    np.testing.assert_allclose(Rc, R, atol=1e-14)
    pair = np.asarray(jax.jit(ja.complete_rotation_2x2)(jnp.asarray(R[:, :2, :2])))
    assert pair.shape == (500, 2, 3, 3)
    for k in range(2):
        Q = pair[:, k]
        assert np.max(np.abs(np.einsum("nji,njk->nik", Q, Q) - np.eye(3))) < 1e-9
        np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-9)
        np.testing.assert_allclose(Q[:, :2, :2], R[:, :2, :2], atol=1e-15)
    np.testing.assert_allclose(pair[:, 1], pair[:, 0] * np.asarray(rot.FLIP), atol=0)
    # the true rotation is one of the two
    d = np.minimum(np.abs(pair[:, 0] - R).max(axis=(1, 2)), np.abs(pair[:, 1] - R).max(axis=(1, 2)))
    assert np.max(d) < 1e-7


def test_euler_and_tilt():
    a = jnp.asarray([0.3, -0.7, 1.1])
    R = np.asarray(ja.euler_zyx(*a))
    ref = np.asarray(rot.rot_z(a[0]) @ rot.rot_y(a[1]) @ rot.rot_x(a[2]))
    np.testing.assert_allclose(R, ref, atol=1e-15)
    assert abs(np.linalg.det(R) - 1) < 1e-14
    tilt = jnp.linspace(0.0, jnp.pi, 11)
    Rt = ja.rotation_with_tilt(tilt, 0.4 * jnp.ones(11), -1.3 * jnp.ones(11))
    np.testing.assert_allclose(np.asarray(ja.tilt_angle(Rt)), np.asarray(tilt), atol=1e-14)
    Rs, t = ja.random_rotation_with_tilt(jax.random.key(3), 80.0, shape=(20000,))
    t = np.rad2deg(np.asarray(t))
    assert t.min() >= 0 and t.max() <= 80.0
    assert abs(t.mean() - 40.0) < 1.0  # uniform in degrees
    np.testing.assert_allclose(np.rad2deg(np.asarray(ja.tilt_angle(Rs))), t, atol=1e-9)
    _, th = ja.random_rotation_with_tilt(jax.random.key(3), 80.0, shape=(20000,), distribution="haar")
    th = np.rad2deg(np.asarray(th))
    # density ∝ sin(tilt): mean of tilt over [0, 80°] is ≈ 49.4°
    x = np.linspace(0, np.deg2rad(80), 100001)
    mean_ref = np.rad2deg(np.trapezoid(x * np.sin(x), x) / np.trapezoid(np.sin(x), x))
    assert abs(th.mean() - mean_ref) < 1.0
    with pytest.raises(ValueError, match="distribution"):
        ja.random_rotation_with_tilt(jax.random.key(0), distribution="gaussian")


def test_random_rotation_is_haar():
    R = np.asarray(ja.random_rotation(jax.random.key(7), shape=(50000,)))
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-14
    # Haar: E[R] = 0 and E[tr R] = 0
    assert np.max(np.abs(R.mean(0))) < 0.02
    assert abs(np.trace(R, axis1=1, axis2=2).mean()) < 0.03
