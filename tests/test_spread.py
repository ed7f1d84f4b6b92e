"""The predicted steady-state spread (program.noise: the linearised sampled
loop's periodic Lyapunov equation) against the Monte Carlo of the C engine,
and the pieces it is built from."""

import json

import numpy as np
import pytest

from wmrslip import paths
from wmrslip.cli.main import main
from wmrslip.config.base import ConfigError
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import spread
from wmrslip.program import noise, sampled
from wmrslip.program.step import Variant


@pytest.fixture(scope="module")
def line():
    """The tuned design on the paper's line at its converged motion, slip
    (1.5, 2.0) held (inside the box: the projection inactive), 60 s."""
    sc = load_scenario(paths.SCENARIOS / "paper_line_tuned.toml")
    return sc.with_slip({"kind": "time", "a_L": [[0.0, 1.5]], "a_R": [[0.0, 2.0]]}) \
             .with_run(duration=60.0)


def test_lyapunov_solution_is_the_sum_of_the_series():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(5, 5))
    M *= 0.9 / np.max(np.abs(np.linalg.eigvals(M)))
    B = rng.normal(size=(5, 2))
    W = B @ B.T
    P = noise.solve_lyapunov(M, W)
    series, term = np.zeros((5, 5)), W
    for _ in range(2000):
        series += term
        term = M @ term @ M.T
    assert np.allclose(P, series, rtol=1e-9, atol=1e-12)
    assert np.allclose(P, M @ P @ M.T + W, rtol=1e-10, atol=1e-12)


def test_a_fix_every_sample_is_the_verified_sampled_loop():
    """The multi-rate map with an on-time fix every sample and no noise has
    the spectral radius of the map verify's sampled claim analyses (a
    different map: ON_TIME_FIX substituted before the chain rule)."""
    g = load_gains(paths.SCENARIOS / "gains_tuned.toml")
    p = sampled.parameters(g, 0.5, 0.0)
    verified = sampled.equilibrium(sampled.program(Variant.of(g)), p).radius
    predicted = noise.spread(g, 0.5, 0.0, noise.SensorSpec(0.0, 1, 0, 0.0))
    assert predicted.period == 1
    assert predicted.radius == pytest.approx(verified, abs=1e-12)
    assert all(s == 0 for s in predicted.std.values())   # no noise, no spread
    assert all(b == 0 for b in predicted.bias.values())


def test_spread_scales_with_the_noise(line):
    """Linear in the noise: ten times the noise, ten times every std."""
    g = line.gains
    small, large = (noise.spread(g, 0.5, 0.0, noise.SensorSpec(s, 100, 50, s), (1.5, 2.0))
                    for s in (1e-4, 1e-3))
    for k in small.std:
        assert large.std[k] == pytest.approx(10 * small.std[k], rel=1e-9), k


@pytest.mark.parametrize("sensors, xy_std", [
    ({}, 5e-5),                                        # a fix every sample, on time
    ({"fix_rate": 10.0, "fix_latency": 0.05}, 2e-4),   # GNSS-like: 10 Hz, 50 ms late
], ids=["every-sample", "10Hz-50ms"])
def test_predicted_std_matches_the_monte_carlo(line, sensors, xy_std):
    """Within 20 % for every quantity, where the noise is small enough for the
    loop to be linear about its motion (measured: within 7 %)."""
    sc = line.with_sensors(**sensors).with_noise(xy_std=xy_std, gyro_std=2e-4)
    pred, meas = spread.predicted(sc), spread.measured(sc, 4, 10.0)
    assert set(meas.std) <= set(pred.std)
    for k, m in meas.std.items():
        assert 0.8 <= m / pred.std[k] <= 1.2, (k, m, pred.std[k])
    for k in ("a_hat_L", "a_hat_R"):   # and the slip estimates are unbiased there
        assert meas.mean[k] == pytest.approx(pred.mean[k], rel=2e-3)


def test_predicted_noise_bias_matches_the_monte_carlo(line):
    """0.5 mm fixes every sample move the slip estimates' means by -3 % to -4 %
    (a second-order effect: the linear spread is 2x short of the measured
    one here); the predicted shift matches the measured one within 20 %
    (measured: 8 %). Without noise the same runs sit at the motion."""
    sc = line.with_noise(xy_std=5e-4, gyro_std=2e-3)
    pred, meas = spread.predicted(sc), spread.measured(sc, 4, 10.0)
    for k in ("a_hat_L", "a_hat_R", "along_track"):
        shift = meas.mean[k] - pred.mean[k]
        assert pred.bias[k] < 0 and 0.8 <= shift / pred.bias[k] <= 1.2, (k, shift, pred.bias[k])
    assert pred.bias["a_hat_L"] < -0.03 * 1.5
    quiet = spread.measured(line, 1, 10.0)   # the line without noise
    assert abs(quiet.mean["a_hat_L"] - 1.5) < 1e-3 * abs(pred.bias["a_hat_L"])


def test_the_spread_refuses_what_it_leaves_out(line):
    with pytest.raises(ConfigError, match="outliers"):
        spread.sensor_spec(line.with_sensors(outlier_share=0.01, outlier_size=1.0))
    with pytest.raises(ConfigError, match="gyro bias"):
        spread.sensor_spec(line.with_noise(gyro_bias=0.01))
    with pytest.raises(ValueError, match="strictly inside"):
        noise.spread(line.gains, 0.5, 0.0, noise.SensorSpec(1e-3), (1.0, 2.0))
    with pytest.raises(ValueError, match="xy_std"):
        noise.SensorSpec(float("nan"))


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main(["spread", str(paths.SCENARIOS / "paper_line_tuned.toml"), "--measure",
                 "-1"]) == 2
    assert "--measure" in capsys.readouterr().err
    # the paper's line switches the slip from a_min = 1 on: the projection is active
    assert main(["spread", str(paths.SCENARIOS / "paper_line_tuned.toml")]) == 2
    assert "strictly inside" in capsys.readouterr().err
    # two finite factors > 0, checked before the scenario is read
    assert main(["spread", str(paths.SCENARIOS / "paper_line_tuned.toml"), "--slip", "nan",
                 "2"]) == 2
    assert "--slip" in capsys.readouterr().err


def test_cli_slip_holds_the_slip_given(capsys):
    """`--slip A_L A_R` predicts at that slip: the shipped GNSS line, whose
    schedule starts at a_min = 1 (refused without it: the projection is
    active there), gives the prediction of the same scenario with the slip
    held at (1.5, 2.0)."""
    path = str(paths.SCENARIOS / "paper_line_gnss.toml")
    assert main(["spread", path]) == 2
    assert "strictly inside" in capsys.readouterr().err
    assert main(["spread", path, "--json", "--slip", "1.5", "2.0"]) == 0
    got = json.loads(capsys.readouterr().out)
    want = spread.predicted(load_scenario(path).with_slip(
        {"kind": "time", "a_L": [[0.0, 1.5]], "a_R": [[0.0, 2.0]]}))
    assert want.std["a_hat_L"] > 0 and want.std["omega_R"] > 0   # 2 cm fixes: noise to see
    for k, v in want.std.items():
        assert got["predicted_std"][k] == pytest.approx(v, rel=1e-12), k
    assert got["predicted_mean"]["a_hat_L"] == pytest.approx(1.5, rel=0.05)


def test_cli_peak_gains_bound_the_predicted_std(capsys):
    """The peak gains `spread` prints are those of the scenario's own fix
    schedule (10 Hz, 50 ms late), and they bound the white-noise std from
    above, as the l2 norm of an impulse response is below its l1 norm:
    std <= sigma_p g_p + sigma_g g_g (the Lyapunov equation and the l1 sum
    computed apart)."""
    path = paths.SCENARIOS / "paper_line_gnss.toml"
    assert main(["spread", str(path), "--json", "--slip", "1.5", "2.0"]) == 0
    got = json.loads(capsys.readouterr().out)
    sc = load_scenario(path).with_slip({"kind": "time", "a_L": [[0.0, 1.5]], "a_R": [[0.0, 2.0]]})
    want = noise.peak_gains(spread.linearised(sc))
    assert want.period == 100
    sigma_p, sigma_g = sc.noise["xy_std"], sc.noise["gyro_std"]
    assert sigma_p > 0 and sigma_g > 0
    for k, std in got["predicted_std"].items():
        assert got["peak_gain_position"][k] == pytest.approx(want.position[k], rel=1e-12), k
        assert got["peak_gain_gyro"][k] == pytest.approx(want.gyro[k], rel=1e-12), k
        assert 0 < std <= sigma_p * want.position[k] + sigma_g * want.gyro[k], k
