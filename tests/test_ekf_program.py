"""The EKF's straight-line programs (program.ekf_program) against the
model they are derived from (program.ekf): the forward-mode Jacobian equals
SymPy's Jacobian of the inlined model, and each program, evaluated in
Python, equals the NumPy reference's matrix form of the same update
(np.linalg.solve, the Joseph form as matrix products)."""

import numpy as np
import pytest

from wmrslip.program import ekf
from wmrslip.program import ekf_program as ep

GEOMETRY = (0.555, 0.165)
NOISE = ekf.Noise(q_pose=2e-4, q_u=3e-3, q_b=1e-7, r_fix=9e-4, r_gyro=4e-5)


def _point(rng):
    x = np.concatenate([rng.uniform(-5, 5, 2), rng.uniform(-3, 3, 1), rng.uniform(0.5, 1.0, 2),
                        rng.uniform(-0.05, 0.05, 1)])
    A = rng.normal(size=(6, 6)) * np.array([0.1, 0.1, 0.05, 0.02, 0.02, 0.002])[:, None]
    return x, A @ A.T + 1e-6 * np.eye(6)


def _values(x, P, wheels, h, gyro=0.0, fix=(0.0, 0.0)):
    v = {s.name: float(x[i]) for i, s in enumerate(ekf.STATE)}
    v.update({s.name: float(P[i, j]) for (i, j), s in zip(ep.P_INDEX, ep.P_SYMBOLS,
                                                            strict=True)})
    v.update(omega_L=float(wheels[0]), omega_R=float(wheels[1]), h=float(h),
             omega_gyro=float(gyro), X_fix=float(fix[0]), Y_fix=float(fix[1]))
    v.update(b=GEOMETRY[0], r=GEOMETRY[1], q_pose=NOISE.q_pose, q_u=NOISE.q_u, q_b=NOISE.q_b,
             r_fix=NOISE.r_fix, r_gyro=NOISE.r_gyro, gate_fix=ekf.FIX_GATE)
    return v


def _unpack(res):
    x = np.array([res[s.name] for s in ekf.STATE])
    P = np.zeros((6, 6))
    for (i, j), s in zip(ep.P_INDEX, ep.P_SYMBOLS, strict=True):
        P[i, j] = P[j, i] = res[s.name]
    return x, P


def _close(a, b, tol=1e-10):
    assert np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.maximum(1, np.abs(b))) < tol


def test_state_is_the_pose_slip_bias_and_the_covariance_upper_triangle():
    assert len(ep.STATE) == 6 + 21 and len(set(ep.STATE)) == 27
    assert ep.covariance().is_symmetric()


@pytest.mark.parametrize("wheels", [(6.0, 6.5), (5.0, 5.0), (-3.0, 4.0), (6.0, 6.0 + 1e-9),
                                    (2.0, 40.0)])
def test_predict_is_the_model_and_its_jacobian(wheels):
    """Both sinc branches (|omega h / 2| below and above the series' threshold)."""
    fns = ekf.compiled(GEOMETRY)
    rng = np.random.default_rng(4)
    for h in (0.01, 0.1):
        x, P = _point(rng)
        res = ep.evaluate("predict", _values(x, P, wheels, h))
        x_ref, P_ref = ekf.predict(fns, x, P, wheels, h, NOISE)
        xn, Pn = _unpack(res)
        _close(xn, x_ref)
        _close(Pn, P_ref)
        assert res["guard_ok"] and res["positive"]


def test_updates_equal_the_matrix_form():
    fns = ekf.compiled(GEOMETRY)
    rng = np.random.default_rng(5)
    for _ in range(10):
        x, P = _point(rng)
        wheels, h = rng.uniform(-8, 8, 2), 0.01
        gyro = rng.normal(0, 0.3)
        fix = x[:2] + rng.normal(0, 0.05, 2)
        v = _values(x, P, wheels, h, gyro, fix)
        for name, ref in (("gyro", ekf.update_gyro(fns, x, P, wheels, h, gyro, NOISE)),
                          ("fix", ekf.update_fix(fns, x, P, wheels, h, fix, NOISE))):
            res = ep.evaluate(name, v)
            xn, Pn = _unpack(res)
            _close(xn, ref[0])
            _close(Pn, ref[1])
            _close(res[f"nis_{name}"], ref[2])
            nu = [res[n] for n, _ in {p.name: p for p in ep.programs()}[name].outputs[1:]]
            _close(nu, np.atleast_1d(ref[3]))
            assert res["guard_ok"] and res["positive"]
            assert res["gate_ok"] == (name == "gyro" or ref[2] <= ekf.FIX_GATE)


def test_guards_and_gate_fail_where_they_should():
    rng = np.random.default_rng(6)
    x, P = _point(rng)
    # an indefinite position block: S = P_xy + r_fix I singular
    Pbad = P.copy()
    Pbad[0, 0] = Pbad[1, 1] = 0.0
    Pbad[0, 1] = Pbad[1, 0] = NOISE.r_fix
    assert not ep.evaluate("fix", _values(x, Pbad, (1.0, 1.0), 0.01))["guard_ok"]
    # a fix 20 sigma away is gated; its own position is not
    sd = np.sqrt(P[0, 0] + NOISE.r_fix)
    far = ep.evaluate("fix", _values(x, P, (1.0, 1.0), 0.01, fix=(x[0] + 20 * sd, x[1])))
    assert not far["gate_ok"] and far["nis_fix"] > ekf.FIX_GATE
    assert ep.evaluate("fix", _values(x, P, (1.0, 1.0), 0.01, fix=x[:2]))["gate_ok"]
    assert not ep.evaluate("predict", _values(x, P, (1.0, 1.0), -0.01))["guard_ok"]


def test_fix_gate_is_the_chi2_quantile():
    # chi^2 with 2 dof: P(NIS > g) = exp(-g/2), checked by sampling
    rng = np.random.default_rng(7)
    nis = np.sum(rng.normal(size=(400_000, 2)) ** 2, axis=1)
    assert np.mean(nis > ekf.FIX_GATE) == pytest.approx(1e-3, rel=0.15)
