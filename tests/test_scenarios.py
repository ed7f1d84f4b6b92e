"""Scenario files: the paper's load; malformed ones are ConfigErrors naming the key."""

import copy

import numpy as np
import pytest

from wmrslip.config.gains import ConfigError, read_toml
from wmrslip.config.scenario import (
    load_scenario,
    reference_arrays,
    slip_time_schedule,
    validate_scenario,
)
from wmrslip.paths import SCENARIOS

SCEN = SCENARIOS
NAMES = ("paper_line", "paper_circle", "paper_s_curve", "circle_constant_slip")


@pytest.mark.parametrize("name", NAMES)
def test_loads(name):
    sc = load_scenario(SCEN / f"{name}.toml")
    assert sc.samples == round(sc.run["duration"] / sc.run["Ts"])
    assert sc.gains.Ts == sc.run["Ts"] and sc.gains.law == sc.run["law"]


def test_reference_uses_stated_velocities():
    sc = load_scenario(SCEN / "paper_circle.toml")
    ref = reference_arrays(sc)
    # (5) with v_r = 0.5, omega_r = 0.25 from (2, 0) heading pi/2: radius 2 about the origin.
    assert np.allclose(np.hypot(ref["x_ref"], ref["y_ref"]), 2.0, atol=1e-12)
    t = ref["t"]
    assert np.allclose(ref["x_ref"], 2 * np.cos(0.25 * t), atol=1e-12)
    line = reference_arrays(load_scenario(SCEN / "paper_line.toml"))
    assert np.allclose(line["x_ref"], 0.5 * line["t"] / np.sqrt(2), atol=1e-12)


def test_paper_slip_schedule():
    # (the engine applies it sample by sample: tests/test_batch.py)
    sc = load_scenario(SCEN / "paper_line.toml")
    assert slip_time_schedule(sc) == (((0.0, 1.0), (30.0, 1.5), (60.0, 1.0)),
                                      ((0.0, 1.0), (40.0, 2.0), (70.0, 1.0)))


def _data():
    return read_toml(SCEN / "paper_line.toml")


def _expect(data, key):
    with pytest.raises(ConfigError, match=key):
        validate_scenario(data, "x.toml", SCEN)


def test_unknown_key():
    d = _data()
    d["run"]["speed"] = 1.0
    _expect(d, "speed")
    d = _data()
    d["extra"] = {}
    _expect(d, "extra")


def test_missing_key():
    d = _data()
    del d["reference"]["v_r"]
    _expect(d, "v_r")
    d = _data()
    del d["slip"]
    _expect(d, r"\[slip\]")


def test_wrong_type():
    d = _data()
    d["run"]["duration"] = "long"
    _expect(d, "duration")
    d = _data()
    d["initial"]["heading_guess"] = "north"
    _expect(d, "heading_guess")


def test_out_of_range():
    for sec, key, val in (("run", "Ts", 0.0), ("reference", "v_r", -1.0),
                          ("run", "law", "magic"), ("initial", "a_hat_L", 0.0)):
        d = _data()
        d[sec][key] = val
        _expect(d, key)


def test_bad_schedule():
    d = _data()
    d["slip"]["a_L"] = [[0.0, 1.0], [20.0, 0.5]]  # a_k >= 1 by (14)
    _expect(d, "a_L")
    d = _data()
    d["slip"]["a_R"] = [[5.0, 1.0]]  # must start at 0
    _expect(d, "a_R")


def test_gain_override_errors():
    d = copy.deepcopy(_data())
    d["gains"]["overrides"] = {"k9": 1.0}
    _expect(d, "k9")
    d = _data()
    d["gains"]["file"] = "missing.toml"
    _expect(d, "missing.toml")


def test_random_and_position_slip():
    sc = load_scenario(SCEN / "paper_line.toml").with_slip(
        {"kind": "random", "seed": 3, "mean_interval": 10.0, "low": 1.0, "high": 2.0})
    a1, a2 = slip_time_schedule(sc), slip_time_schedule(sc)
    assert a1 == a2 and len({a for _, a in a1[0]}) > 2  # seeded, several values
    with pytest.raises(ConfigError, match="length"):
        sc.with_slip({"kind": "position", "spacing": 1.0, "length": 2.0, "offset": 0.0,
                      "a_L": 1.2, "a_R": 1.2})


def test_noise_keys_and_distance_slip():
    d = _data()
    d["noise"] = {"xy_std": 0.0, "gyro_std": 0.0, "seed": 0, "gyro_bias": 0.02,
                  "gyro_bias_walk": 1e-4}
    assert validate_scenario(d, "x.toml", SCEN).noise["gyro_bias"] == 0.02
    d["noise"]["gyro_bias_walk"] = -1.0
    _expect(d, "gyro_bias_walk")
    d = _data()
    d["slip"] = {"kind": "distance", "a_L": [[0.0, 1.0], [2.0, 1.5]], "a_R": [[1.0, 1.0]]}
    _expect(d, "a_R")
