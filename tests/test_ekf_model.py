"""The EKF peer's model (program.ekf): derived from the design's (4) and the
plant's exact arc, checked against independent numerics (finite
differences, a fine Runge-Kutta integration of (3)), and the filter on
synthetic fixes and gyro readings with a known slip."""

import numpy as np
import pytest
import sympy as sp

from wmrslip.design.model import body_velocity_a
from wmrslip.design.symbols import a_L, a_R
from wmrslip.program import ekf

GEOMETRY = (0.555, 0.165)  # b, r (m)


def test_body_velocity_is_linear_in_the_inverse_slip_factors():
    assert ekf.velocity_is_linear_in_u() is True
    # and it is (4) at a_k = 1/u_k: compared at random points
    wL, wR = ekf.INPUTS
    uL, uR = ekf.STATE[3:5]
    ours = ekf.body_velocity_u(wL, wR, uL, uR)
    ref = body_velocity_a(wL, wR, a_L, a_R)
    rng = np.random.default_rng(0)
    for _ in range(20):
        pt = dict(zip((wL, wR, uL, uR), rng.uniform(0.2, 3.0, 4), strict=True))
        geo = {sp.Symbol("b", positive=True): 0.5, sp.Symbol("r", positive=True): 0.1}
        a = ours.subs(pt).subs(geo)
        c = ref.subs({**pt, a_L: 1 / pt[uL], a_R: 1 / pt[uR]}).subs(geo)
        assert float(a[0]) == pytest.approx(float(c[0]), rel=1e-12)
        assert float(a[1]) == pytest.approx(float(c[1]), rel=1e-12)


def _rk4_truth(x, wheels, h, a, steps=400):
    """(3) driven by (4) with slip factors a, integrated by RK4 (typed from
    the paper: v = r (omega_L / a_L + omega_R / a_R) / 2, omega = r
    (omega_R / a_R - omega_L / a_L) / b)."""
    b, r = GEOMETRY
    v = r * (wheels[0] / a[0] + wheels[1] / a[1]) / 2
    w = r * (wheels[1] / a[1] - wheels[0] / a[0]) / b
    X, Y, th = x
    dt = h / steps

    def d(s):
        return np.array([v * np.cos(s[2]), v * np.sin(s[2]), w])

    s = np.array([X, Y, th], float)
    for _ in range(steps):
        k1 = d(s)
        k2 = d(s + dt / 2 * k1)
        k3 = d(s + dt / 2 * k2)
        k4 = d(s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@pytest.mark.parametrize("wheels", [(6.0, 6.5), (5.0, 5.0), (-3.0, 4.0), (6.0, 6.0 + 1e-9)])
def test_process_model_is_the_exact_arc(wheels):
    f, *_ = ekf.compiled(GEOMETRY)
    x = np.array([1.0, -2.0, 0.7, 1 / 1.25, 1 / 1.6, 0.01])
    h = 0.1
    nxt = np.asarray(f(*x, *wheels, h), float).ravel()
    truth = _rk4_truth(x[:3], wheels, h, 1 / x[3:5])
    assert np.max(np.abs(nxt[:3] - truth)) < 1e-10
    assert np.array_equal(nxt[3:], x[3:])  # random walks: predicted unchanged


def test_jacobians_match_finite_differences():
    f, F, H_fix, g, H_g = ekf.compiled(GEOMETRY)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-5, 5, 2), rng.uniform(-3, 3, 1),
                            rng.uniform(0.5, 1.0, 2), rng.uniform(-0.05, 0.05, 1)])
        wheels = rng.uniform(-8, 8, 2)
        h = 0.01
        for fun, jac in ((f, F), (g, H_g)):
            J = np.asarray(jac(*x, *wheels, h), float)
            num = np.zeros_like(J)
            for j in range(6):
                e = np.zeros(6)
                e[j] = 1e-6
                up = np.asarray(fun(*(x + e), *wheels, h), float).ravel()
                dn = np.asarray(fun(*(x - e), *wheels, h), float).ravel()
                num[:, j] = (up - dn) / 2e-6
            assert np.max(np.abs(J - num)) < 1e-6
        Hf = np.asarray(H_fix(*x, *wheels, h), float)
        assert np.array_equal(Hf, np.eye(2, 6))


def test_joseph_update_keeps_the_covariance_symmetric_and_positive():
    rng = np.random.default_rng(2)
    for _ in range(50):
        A = rng.normal(size=(6, 6))
        P = A @ A.T + 1e-6 * np.eye(6)
        H = rng.normal(size=(2, 6))
        R = np.diag(rng.uniform(1e-6, 1e-2, 2))
        x, P2, nis = ekf.joseph_update(np.zeros(6), P, rng.normal(size=2), np.zeros(2), H, R)
        assert np.array_equal(P2, P2.T)
        assert np.min(np.linalg.eigvalsh(P2)) > 0
        assert nis >= 0
        # with the optimal gain, Joseph's form equals the textbook (I - K H) P
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        assert np.allclose(P2, (np.eye(6) - K @ H) @ P, atol=1e-9 * np.max(np.abs(P)))


def test_filter_estimates_a_known_slip_from_noisy_fixes():
    """A circle at ~1 m/s, true u = (0.8, 0.9) and a 0.02 rad/s gyro bias;
    2 cm fixes at 10 Hz, a 100 Hz gyro with 5e-3 rad/s noise.
    After 40 s the inverse slip factors are within 1 % and within 4 sigma of
    the filter's own covariance, and the fixes' mean NIS is near 2 (chi^2
    with 2 degrees of freedom): the filter is consistent."""
    rng = np.random.default_rng(3)
    b, r = GEOMETRY
    h, n = 0.01, 4000
    u_true, bias = np.array([0.8, 0.9]), 0.02
    wheels = np.tile([5.6, 6.4], (n, 1))
    truth = np.zeros((n, 3))
    s = np.array([0.0, 0.0, 0.3])
    gyro = np.zeros(n)
    fixes = np.full((n, 2), np.nan)
    for k in range(n):
        s = _rk4_truth(s, wheels[k], h, 1 / u_true, steps=20)
        truth[k] = s
        w = r * (wheels[k, 1] * u_true[1] - wheels[k, 0] * u_true[0]) / b
        gyro[k] = w + bias + rng.normal(0, 5e-3)
        if k % 10 == 9:
            fixes[k] = s[:2] + rng.normal(0, 0.02, 2)
    noise = ekf.Noise(q_pose=1e-6, q_u=1e-6, q_b=1e-8, r_fix=0.02**2, r_gyro=5e-3**2)
    x0 = [0.05, -0.05, 0.3, 1.0, 1.0, 0.0]
    P0 = np.diag([0.1, 0.1, 0.1, 0.1, 0.1, 0.01])
    xs, var, nis = ekf.run(GEOMETRY, h, wheels, gyro, fixes, x0, P0, noise)
    u_hat, sd = xs[-1, 3:5], np.sqrt(var[-1, 3:5])
    assert np.all(np.abs(u_hat - u_true) < 0.01 * u_true)
    assert np.all(np.abs(u_hat - u_true) < 4 * sd)
    assert abs(xs[-1, 5] - bias) < 5e-3
    assert np.max(np.abs(xs[-200:, :2] - truth[-200:, :2])) < 0.05
    assert 1.5 < np.mean(nis[len(nis) // 2:]) < 2.6
