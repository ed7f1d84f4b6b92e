"""The replay's metrics on synthetic data whose answer is known in closed
form: heading RMS (offset-free, speed-masked, unit-vector interpolation),
dead reckoning against fixes (the unicycle's arcs), the slip estimates'
spread, the effective track width and the odometry's lag."""

import math

import numpy as np
import pytest

from wmrslip.harness import replay_metrics as rm


def test_heading_rms_is_the_amplitude_over_root_two():
    """theta_hat = yaw + c + A sin(2 pi t / P) on whole periods: the
    circular mean is c exactly (the sine's odd symmetry), the RMS A / sqrt 2;
    where the speed is below 0.2 m/s the error is huge and must not count;
    yaw turns through +-pi several times and c = 3 rad wraps too."""
    t = np.arange(0, 100.0001, 0.02)
    yaw = 0.3 * t                                # ~4.8 turns: wraps through +-pi
    A, P, c = math.radians(4.0), 5.0, 3.0
    theta = rm.wrap(yaw + c + A * np.sin(2 * np.pi * t / P))
    speed = np.where(t < 50, 1.0, 0.05)          # the second half standing still
    theta = np.where(t < 50, theta, theta + 1.0)
    h = rm.heading_rms(t, theta, t, rm.wrap(yaw), t, speed, (0.0, 100.0))
    # kept: the 0.1 s grid on [0, 50) where interpolated speed >= 0.2, plus
    # the point inside the ramp between 49.98 and 50.0 that still reads >= 0.2
    assert h["points"] == 500
    assert h["offset_deg"] == pytest.approx(math.degrees(c), abs=1e-6)
    assert h["value_deg"] == pytest.approx(4.0 / math.sqrt(2), rel=2e-3)


def test_heading_interpolates_as_unit_vectors():
    """A heading sampled coarsely across the +-pi seam: interpolating the
    raw angles would put a ~180 deg spike between the samples."""
    t_hat = np.array([0.0, 1.0, 2.0])
    theta = np.array([math.pi - 0.05, -math.pi + 0.05, -math.pi + 0.15])
    t = np.arange(0, 2.0001, 0.1)
    yaw = rm.interp_angle(t, t_hat, theta)
    assert np.abs(rm.wrap(yaw - (math.pi - 0.05 + 0.1 * t))).max() < 1e-3
    h = rm.heading_rms(t_hat, theta, t, yaw, t, np.ones_like(t), (0.0, 2.0))
    assert h["value_deg"] < 0.01


def test_heading_window_and_grid():
    t = np.arange(0, 20.0001, 0.05)
    yaw = np.zeros_like(t)
    theta = np.where(t < 10, 0.0, np.radians(3.0))   # 3 deg off in the second half only
    h = rm.heading_rms(t, theta, t, yaw, t, np.ones_like(t), (10.0, 30.0))
    assert h["window"] == [10.0, 20.0]   # clipped to the series
    assert h["points"] == 101            # 10.0, 10.1, ..., 20.0
    assert h["value_deg"] == pytest.approx(0.0, abs=1e-9)  # a constant is an offset
    h = rm.heading_rms(t, theta, t, yaw, t, np.ones_like(t), (0.0, 20.0))
    assert h["value_deg"] == pytest.approx(1.5, abs=0.02)  # +-1.5 deg about the mean


def _arc(v, w, th0, t):
    if abs(w) < 1e-12:
        return v * t * math.cos(th0), v * t * math.sin(th0), th0
    return (v / w * (math.sin(th0 + w * t) - math.sin(th0)),
            -v / w * (math.cos(th0 + w * t) - math.cos(th0)), th0 + w * t)


def test_predict_divides_the_rim_speeds_by_the_factors():
    """u_L = u_R = 1 m/s with a = 2: 0.5 m/s straight; the turn of (4)."""
    u = np.ones(100)
    x, y, th = rm.predict(0.0, 0.0, 0.0, 2.0, 2.0, u, u, 0.01, 0.5)
    assert (x[-1], y[-1], th[-1]) == pytest.approx((0.5, 0.0, 0.0))
    x, y, th = rm.predict(0.0, 0.0, 0.0, 1.0, 1.0, 0.0 * u, u, 0.01, 0.5)
    assert th[-1] == pytest.approx(2.0)   # omega = (1 - 0)/0.5 for 1 s


def test_dead_reckoning_on_a_slipping_circle():
    """Rim speeds u_L = 0.9, u_R = 1.1 m/s, true factors a_L = 1.2, a_R =
    1.1, b = 0.5: the robot drives the arc of v = (0.75 + 1)/2, omega =
    (1 - 0.75)/0.5. With the true factors the prediction is that arc
    (error ~0, the midpoint rule only); with factors 1 it is the arc of the
    rim speeds, whose distance from the truth after H s is the closed form."""
    b, Ts, uL, uR, aL, aR = 0.5, 0.01, 0.9, 1.1, 1.2, 1.1
    v, w = (uL / aL + uR / aR) / 2, (uR / aR - uL / aL) / b
    v1, w1 = (uL + uR) / 2, (uR - uL) / b
    t = np.arange(0, 80.0001, Ts)
    x, y, th = (np.array(c) for c in zip(*(_arc(v, w, 0.4, tk) for tk in t), strict=True))
    trace = {"X_hat": x, "Y_hat": y, "theta_hat": th, "a_hat_L": np.full(t.size, aL),
             "a_hat_R": np.full(t.size, aR)}
    t_fix = np.arange(0, 80.0001, 0.4)
    fx, fy, _ = (np.array(c) for c in zip(*(_arc(v, w, 0.4, tk) for tk in t_fix),
                                          strict=True))
    n = t.size
    dr = rm.dead_reckoning(trace, t, np.full(n, uL), np.full(n, uR), Ts, b, t_fix, fx, fy,
                           (0.0, 70.0))
    # start fixes 1 s apart in [0, 70]: 0, 1.2, 2.4, ... (every third fix), t + H <= 70
    assert dr["10"]["estimated"]["n"] == len(np.arange(0, 60.0001, 1.2))
    assert dr["30"]["estimated"]["n"] == len(np.arange(0, 40.0001, 1.2))
    for H in (10.0, 30.0):
        d = dr[f"{H:g}"]
        assert d["estimated"]["p90_m"] < 1e-5
        # raw: both arcs start at the same pose; at H their positions differ by
        # the distance between the arc of (v1, w1) and the true one, in the
        # start's frame (the same for every start on a circle)
        xr, yr, _ = _arc(v1, w1, 0.0, H)
        xt, yt, _ = _arc(v, w, 0.0, H)
        expect = math.hypot(xr - xt, yr - yt)
        assert d["raw"]["median_m"] == pytest.approx(expect, rel=1e-4)
        assert d["raw"]["p90_m"] == pytest.approx(expect, rel=1e-4)


def test_raw_dead_reckoning_turns_with_the_odometry_track():
    """(4)'s b = 0.5 with rim speeds u_R - u_L = 0.2 from an odometry whose
    track is b_raw = 0.8: the estimate (factors 1) turns at 0.2 / 0.5 =
    0.4 rad/s, the raw odometry at 0.2 / 0.8 = 0.25 rad/s; a robot turning
    at 0.4 rad/s is reached by the first, and the second misses it by the
    distance of the two closed-form arcs."""
    Ts, uL, uR = 0.01, 0.9, 1.1
    t = np.arange(0, 50.0001, Ts)
    x, y, th = (np.array(c) for c in zip(*(_arc(1.0, 0.4, 0.0, tk) for tk in t), strict=True))
    n = t.size
    trace = {"X_hat": x, "Y_hat": y, "theta_hat": th, "a_hat_L": np.ones(n),
             "a_hat_R": np.ones(n)}
    t_fix = np.arange(0, 50.0001, 0.5)
    fx, fy, _ = (np.array(c) for c in zip(*(_arc(1.0, 0.4, 0.0, tk) for tk in t_fix),
                                          strict=True))
    args = (trace, t, np.full(n, uL), np.full(n, uR), Ts, 0.5, t_fix, fx, fy, (0.0, 50.0))
    d = rm.dead_reckoning(*args, horizons=(10.0,), b_raw=0.8)["10"]
    assert d["estimated"]["p90_m"] < 1e-5
    xr, yr, _ = _arc(1.0, 0.25, 0.0, 10.0)
    xt, yt, _ = _arc(1.0, 0.4, 0.0, 10.0)
    assert d["raw"]["median_m"] == pytest.approx(math.hypot(xr - xt, yr - yt), rel=1e-4)
    # b_raw absent: raw is (4) with b, the estimate's own arc (factors 1 both)
    same = rm.dead_reckoning(*args, horizons=(10.0,))["10"]
    assert same["raw"] == same["estimated"]


def test_measured_yaw_scale_is_the_regression_slope():
    """gyro = 1.1 omega(t) + 0.003 exactly, the odometry at 10 Hz and the
    gyro at 100 Hz (the odometry interpolated to the gyro): slope 1.1;
    too few samples or a constant omega: None."""
    t_odo = np.arange(0, 60.0001, 0.1)
    omega = 0.3 * np.sin(0.2 * t_odo)
    t = np.arange(0, 60.0001, 0.01)
    gyro = 1.1 * np.interp(t, t_odo, omega) + 0.003
    assert rm.measured_yaw_scale(t, gyro, t_odo, omega, (5.0, 55.0)) == \
        pytest.approx(1.1, rel=1e-9)
    assert rm.measured_yaw_scale(t, gyro, t_odo, omega, (5.0, 5.05)) is None
    assert rm.measured_yaw_scale(t, gyro, t_odo, 0 * omega + 0.2, (5.0, 55.0)) is None


def test_dead_reckoning_needs_a_fix_near_t_plus_h():
    t = np.arange(0, 50.0001, 0.1)
    n = t.size
    trace = {"X_hat": t.copy(), "Y_hat": 0 * t, "theta_hat": 0 * t, "a_hat_L": np.ones(n),
             "a_hat_R": np.ones(n)}
    t_fix = np.array([0.0, 1.5, 2.0, 10.0, 25.0])   # 2.0 is no start (0.5 s after 1.5);
    # nothing lies within 1 s of 11.5 s, 20 s or 35 s
    dr = rm.dead_reckoning(trace, t, np.ones(n), np.ones(n), 0.1, 0.5, t_fix, t_fix,
                           0 * t_fix, (0.0, 50.0), horizons=(10.0,))
    assert dr["10"]["estimated"]["n"] == 1 and dr["10"]["estimated"]["median_m"] < 1e-9


def test_slip_spread_over_the_last_minute():
    t = np.arange(0, 200.0001, 0.25)
    a_L = np.where(t < 130, 2.0, 1.1 + 0.01 * np.sin(2 * np.pi * t / 4))  # peaks on the grid
    a_R = np.full(t.size, 1.3)
    s = rm.slip_spread(t, a_L, a_R, (0.0, 190.0))
    assert s["window"] == [130.0, 190.0]
    assert s["a_L"]["mean"] == pytest.approx(1.1, abs=1e-9)
    assert s["a_L"]["spread_rel"] == pytest.approx(0.02 / 1.1, rel=1e-9)
    assert s["a_R"]["spread_rel"] == 0.0


def test_effective_track_width():
    assert rm.effective_track(0.5, 1.25, 1.25) == pytest.approx(0.625)
    assert rm.effective_track(0.5, 1.0, 1.0) == 0.5
    assert rm.effective_track(0.6, 1.0, 3.0) == pytest.approx(0.6 * 2 / (1 + 1 / 3))


def test_measured_lag():
    t = np.arange(0, 60, 0.01)
    gyro = np.sin(0.7 * t) + 0.5 * np.sin(2.3 * t)
    t_odo = np.arange(0, 60, 0.1)
    omega = np.interp(t_odo - 0.4, t, gyro)      # the odometry shows each turn 0.4 s late
    assert rm.measured_lag(t, gyro, t_odo, omega, (5.0, 50.0)) == pytest.approx(0.4)
