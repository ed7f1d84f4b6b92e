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


def _values(x, P, wheels, h, gyro=0.0, fix=(0.0, 0.0), age=0.0):
    v = {s.name: float(x[i]) for i, s in enumerate(ekf.STATE)}
    v.update({s.name: float(P[i, j]) for (i, j), s in zip(ep.P_INDEX, ep.P_SYMBOLS,
                                                            strict=True)})
    v.update(omega_L=float(wheels[0]), omega_R=float(wheels[1]), h=float(h),
             omega_gyro=float(gyro), X_fix=float(fix[0]), Y_fix=float(fix[1]), fix_age=float(age))
    v.update(b=GEOMETRY[0], r=GEOMETRY[1], q_pose=NOISE.q_pose, q_u=NOISE.q_u, q_b=NOISE.q_b,
             r_fix=NOISE.r_fix, r_gyro=NOISE.r_gyro, gate_fix=ekf.FIX_GATE)
    d = ekf.Detector()
    v.update(switch_timer=0.0, switch_fix_count=0.0, fix_timer=0.0, switch_variance=d.variance,
             switch_refractory=d.refractory, switch_gate_gyro=d.gate_gyro,
             switch_gate_fix=d.gate_fix, switch_variance_position=d.variance_position,
             switch_variance_heading=d.variance_heading, switch_variance_bias=d.variance_bias,
             switch_bias_fix_window=d.bias_fix_window)
    return v


def _unpack(res):
    x = np.array([res[s.name] for s in ekf.STATE])
    P = np.zeros((6, 6))
    for (i, j), s in zip(ep.P_INDEX, ep.P_SYMBOLS, strict=True):
        P[i, j] = P[j, i] = res[s.name]
    return x, P


def _close(a, b, tol=1e-10):
    assert np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.maximum(1, np.abs(b))) < tol


def test_state_is_the_pose_slip_bias_the_covariance_upper_triangle_and_the_detector():
    assert len(ep.STATE) == 6 + 21 + 3 and len(set(ep.STATE)) == 30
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
        age = rng.uniform(0, 0.2)
        v = _values(x, P, wheels, h, gyro, fix, age)
        for name, ref in (("gyro", ekf.update_gyro(fns, x, P, wheels, h, gyro, NOISE)),
                          ("fix", ekf.update_fix(fns, x, P, wheels, h, fix, NOISE, age))):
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


@pytest.mark.parametrize("name", ["switch_timer", "fix_timer"])
def test_predict_counts_the_detectors_timers_down_to_zero(name):
    rng = np.random.default_rng(8)
    x, P = _point(rng)
    for timer, h, left in ((0.5, 0.01, 0.49), (0.005, 0.01, 0.0), (0.0, 0.01, 0.0)):
        v = _values(x, P, (1.0, 1.0), h)
        v[name] = timer
        assert ep.evaluate("predict", v)[name] == pytest.approx(left, abs=1e-15)


def test_detector_fires_on_an_alarm_outside_the_refractory_time():
    """The gyro's NIS above its gate, or a second consecutive fix above its
    gate, with the timer at 0: the slip variances grow by switch_variance,
    and the bias's by switch_variance_bias while fixes arrive (a fix this
    step or the fix timer not run out), the timer restarts, the count
    resets, the flag is 1; when the fixes alarm, the variances of X, Y grow
    by switch_variance_position and theta's by switch_variance_heading
    (not when the gyro alarms); otherwise nothing changes but the count of
    consecutive high fixes."""
    rng = np.random.default_rng(9)
    x, P = _point(rng)
    d = ekf.Detector()
    base = _values(x, P, (1.0, 1.0), 0.01)

    def run(**kw):
        return ep.evaluate("detect", {**base, **kw})

    quiet = run(nis_gyro=1.0, nis_fix=1.0, fix_valid=1, switch_fix_count=1.0)
    assert quiet["switch"] == 0 and quiet["switch_fix_count"] == 0 and quiet["P33"] == P[3, 3]
    gyro = run(nis_gyro=2 * d.gate_gyro, fix_timer=0.5)
    assert gyro["switch"] == 1 and gyro["switch_timer"] == d.refractory
    assert gyro["P33"] == pytest.approx(P[3, 3] + d.variance)
    assert gyro["P44"] == pytest.approx(P[4, 4] + d.variance)
    assert gyro["P55"] == pytest.approx(P[5, 5] + d.variance_bias) and d.variance_bias > 0
    assert (gyro["P00"], gyro["P11"], gyro["P22"]) == (P[0, 0], P[1, 1], P[2, 2])
    one = run(nis_fix=2 * d.gate_fix, fix_valid=1)  # an isolated outlier: counted only
    assert one["switch"] == 0 and one["switch_fix_count"] == 1
    two = run(nis_fix=2 * d.gate_fix, fix_valid=1, switch_fix_count=1.0)
    assert two["switch"] == 1 and two["switch_fix_count"] == 0
    assert two["P00"] == pytest.approx(P[0, 0] + d.variance_position)
    assert two["P11"] == pytest.approx(P[1, 1] + d.variance_position)
    assert two["P22"] == pytest.approx(P[2, 2] + d.variance_heading)
    assert two["P33"] == pytest.approx(P[3, 3] + d.variance) and two["P01"] == P[0, 1]
    assert two["P55"] == pytest.approx(P[5, 5] + d.variance_bias)
    assert quiet["P55"] == P[5, 5]
    assert run(nis_gyro=2 * d.gate_gyro, fix_timer=0.5, switch_variance_bias=0.0)["P55"] == P[5, 5]
    # no fix for switch_bias_fix_window: the slip widens, the bias does not
    unfixed = run(nis_gyro=2 * d.gate_gyro)
    assert unfixed["switch"] == 1 and unfixed["P33"] == gyro["P33"] and unfixed["P55"] == P[5, 5]
    # a fix this step restarts the fix timer, and the bias widens with it
    fixed = run(nis_gyro=2 * d.gate_gyro, nis_fix=1.0, fix_valid=1)
    assert fixed["fix_timer"] == d.bias_fix_window > 0 and gyro["fix_timer"] == 0.5
    assert fixed["P55"] == pytest.approx(P[5, 5] + d.variance_bias)
    assert run(nis_fix=3 * d.gate_fix, fix_valid=1)["fix_timer"] == d.bias_fix_window  # gated
    assert run(nis_gyro=2 * d.gate_gyro, nis_fix=1.0, fix_valid=1,
               switch_bias_fix_window=0.0)["P55"] == P[5, 5]  # 0: never
    narrow = run(nis_fix=2 * d.gate_fix, fix_valid=1, switch_fix_count=1.0,
                 switch_variance_position=0.0, switch_variance_heading=0.0)
    assert (narrow["P00"], narrow["P22"]) == (P[0, 0], P[2, 2]) and narrow["switch"] == 1
    no_fix = run(nis_fix=2 * d.gate_fix, fix_valid=0, switch_fix_count=1.0)
    assert no_fix["switch"] == 0 and no_fix["switch_fix_count"] == 1
    assert run(nis_gyro=2 * d.gate_gyro, switch_timer=0.3)["switch"] == 0  # refractory
    assert run(nis_gyro=2 * d.gate_gyro, switch_variance=0.0)["switch"] == 0  # off


def test_detector_gates_are_their_chi2_quantiles():
    rng = np.random.default_rng(10)
    d = ekf.Detector()
    z = rng.normal(size=4_000_000)
    # 1 dof at 1 - 1e-6: about 4 of 4e6 samples above
    assert np.sum(z**2 > d.gate_gyro) <= 15
    assert ekf.chi2_1dof_quantile(0.95) == pytest.approx(1.959963984540054**2, rel=1e-9)
    assert d.gate_fix == pytest.approx(-2 * np.log(1e-6))  # 2 dof: P(X > x) = exp(-x/2)


@pytest.mark.parametrize("wheels", [(6.0, 6.5), (5.0, 5.0), (-3.0, 40.0)])
def test_a_late_fix_is_predicted_as_the_pose_it_describes(wheels):
    """The fix update's predicted fix is where the process model puts the
    robot `age` seconds ago: predicting from there over `age` returns to
    the current pose (both sinc branches); with age 0 it is the pose."""
    f, _, _, gyro, _ = ekf.compiled(GEOMETRY)
    rng = np.random.default_rng(11)
    x, P = _point(rng)
    omega = gyro(*x, *wheels, 0.0)[0][0] - x[5]  # the model's yaw rate (gyro minus bias)
    for age in (0.0, 0.05, 0.4):
        res = ep.evaluate("fix", _values(x, P, wheels, 0.01, fix=x[:2], age=age))
        then = x[:2] - np.array([res["innovation_fix_X"], res["innovation_fix_Y"]])
        start = np.array([*then, x[2] - omega * age, *x[3:]])
        with np.errstate(invalid="ignore", divide="ignore"):  # sin(x)/x unselected at 0
            back = np.asarray(f(*start, *wheels, age), float).ravel()
        assert np.max(np.abs(back[:2] - x[:2])) < 1e-12
        if age == 0.0:
            assert np.array_equal(then, x[:2])
