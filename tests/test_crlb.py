"""The Cramér–Rao bound on the slip factors (program.crlb) against least
squares on synthetic fixes: an efficient estimator's spread meets the bound."""

import json

import numpy as np
import pytest

from wmrslip.program import crlb

GEOMETRY = (0.5, 0.125)  # b, r of the paper's robot
SLIP = (1.5, 2.0)


def _fixes(params, wheels, t):
    """The exact arc of (3) at times t, written independently of the model:
    the chord v t sinc(omega t / 2) along the heading at the arc's middle."""
    X0, Y0, th0, uL, uR = params
    b, r = GEOMETRY
    v = r * (uL * wheels[0] + uR * wheels[1]) / 2
    w = r * (uR * wheels[1] - uL * wheels[0]) / b
    chord = v * t * np.sinc(w * t / 2 / np.pi)  # numpy's sinc is sin(pi x)/(pi x)
    mid = th0 + w * t / 2
    return np.concatenate([X0 + chord * np.cos(mid), Y0 + chord * np.sin(mid)])


def _least_squares(z, wheels, t, start, free):
    """Gauss-Newton with a central-difference Jacobian over the `free` parameters."""
    p = np.array(start, float)
    for _ in range(30):
        res = z - _fixes(p, wheels, t)
        Jac = np.zeros((len(z), len(free)))
        for col, i in enumerate(free):
            dp = np.zeros(5)
            dp[i] = 1e-6
            Jac[:, col] = (_fixes(p + dp, wheels, t) - _fixes(p - dp, wheels, t)) / 2e-6
        step = np.linalg.lstsq(Jac, res, rcond=None)[0]
        p[free] += step
        if np.max(np.abs(step)) < 1e-12:
            break
    return p


@pytest.mark.parametrize("v_r, omega_r, known, free", [
    (0.5, 0.5, (), [0, 1, 2, 3, 4]),                       # circle, nothing known
    (0.5, 0.0, ("X0", "Y0", "theta0"), [3, 4]),            # line, the pose known
])
def test_least_squares_spread_meets_the_bound(v_r, omega_r, known, free):
    sensors = crlb.Sensors(sigma_p=0.02, fix_rate=10.0, gyro_std=None)
    window = 4.0
    bound = crlb.bound(GEOMETRY, v_r, omega_r, SLIP, sensors, window, known)
    wheels = crlb.commanded_wheels(GEOMETRY, v_r, omega_r, SLIP)
    truth = np.array([0.0, 0.0, 0.0, 1 / SLIP[0], 1 / SLIP[1]])
    t = np.arange(0, int(window * sensors.fix_rate) + 1) / sensors.fix_rate
    rng = np.random.default_rng(3)
    est = []
    for _ in range(400):
        z = _fixes(truth, wheels, t) + rng.normal(0, sensors.sigma_p, 2 * len(t))
        est.append(_least_squares(z, wheels, t, truth, free)[3:5])
    rel = np.std(np.array(est), axis=0, ddof=1) / truth[3:5]
    # 400 trials: the sample std is within about 3.5 % (1 sigma) of the true one
    assert rel == pytest.approx(bound.at(window), rel=0.15)


def test_bound_scales_with_the_fix_noise_and_falls_with_the_window():
    quiet = crlb.Sensors(0.01, 10.0, None)
    loud = crlb.Sensors(0.02, 10.0, None)
    b1 = crlb.bound(GEOMETRY, 0.5, 0.5, SLIP, quiet, 6.0, ())
    b2 = crlb.bound(GEOMETRY, 0.5, 0.5, SLIP, loud, 6.0, ())
    assert np.allclose(b2.rel_std[5:], 2 * b1.rel_std[5:], rtol=1e-9)
    assert np.all(np.diff(b1.rel_std[5:, 0]) < 0)  # more fixes, a tighter bound
    # with too few fixes for the five parameters nothing is bounded
    assert np.isinf(b1.rel_std[1]).all()
    assert b1.time_to_band() < b2.time_to_band() < np.inf


def test_knowing_the_pose_and_the_gyro_shorten_the_time_to_the_band():
    s = crlb.Sensors(0.02, 10.0, 0.005)
    blind = crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, crlb.Sensors(0.02, 10.0, None), 8.0,
                       ("X0", "Y0", "theta0"))
    with_gyro = crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, s, 8.0, ("X0", "Y0", "theta0", "b_g"))
    unknown_pose = crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, s, 8.0, ("b_g",))
    assert with_gyro.time_to_band() < blind.time_to_band() < unknown_pose.time_to_band()


def test_bad_sensor_values_are_refused():
    with pytest.raises(ValueError, match="sigma_p"):
        crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, crlb.Sensors(0.0, 10.0, None), 4.0)
    with pytest.raises(ValueError, match="gyro_std"):
        crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, crlb.Sensors(0.02, 10.0, float("nan")), 4.0)


def test_cli_prints_the_bound_and_refuses_bad_input(capsys):
    from wmrslip.cli.main import main

    assert main(["crlb", "--json", "--window", "6"]) == 0
    doc = json.loads(capsys.readouterr().out)
    direct = crlb.bound(GEOMETRY, 0.5, 0.0, SLIP, crlb.Sensors(0.02, 10.0, 0.005), 6.0,
                        ("X0", "Y0", "theta0"))
    assert doc["time_to_band_s"] == direct.time_to_band()
    assert np.allclose(doc["rel_std"], direct.rel_std)
    for bad in (["--sigma-p", "nan"], ["--fix-rate", "-1"], ["--slip", "1.5", "0"],
                ["--gyro-std", "-0.1"], ["--label", "a b"]):
        assert main(["crlb", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and bad[0] in err[0]
