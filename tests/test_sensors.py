"""The fix stream of the batch engine (scenario [sensors]): fixes at their
own rate, late, missing in outages, some with an outlier; the same stream
in Python (harness/sensors.py, the Python loop's); its metrics in C equal
to metrics.compute's; and nothing changed when it is off."""

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from wmrslip.config.base import ConfigError
from wmrslip.config.scenario import load_scenario, reference_arrays
from wmrslip.harness import batch, clib, metrics, sensors
from wmrslip.harness.engine_abi import COL
from wmrslip.harness.sim import run_c
from wmrslip.paths import SCENARIOS
from wmrslip.program.step import Variant

SCEN = SCENARIOS


def _sc(name="paper_circle_tuned", duration=20.0, **sensors_):
    sc = load_scenario(SCEN / f"{name}.toml").with_run(duration=duration)
    return sc.with_sensors(**sensors_) if sensors_ else sc


def test_fixes_at_their_own_rate_arrive_late_with_the_pose_they_describe():
    """7 Hz (not a divisor of 1 kHz), 50 ms late, the first at 10 ms: fix j
    describes the first sample at or after 0.01 + j/7 s and arrives 50
    samples later, carrying that sample's true position (no noise here)."""
    sc = _sc(fix_rate=7.0, fix_latency=0.05, fix_phase=0.01)
    res = run_c(sc)
    valid = res.trace[:, COL["fix_valid"]] != 0
    arrived = np.nonzero(valid)[0]
    desc = np.array([int(np.ceil((0.01 + j / 7) / 1e-3 - 1e-9)) for j in range(len(arrived))])
    assert np.array_equal(arrived, desc + 50)
    assert len(arrived) == 140  # those arriving before 20 s: 0.01 + j/7 + 0.05 < 20, j <= 139
    assert np.all(np.diff(arrived) >= 142) and np.all(np.diff(arrived) <= 143)
    assert np.all(res.trace[valid, COL["fix_age"]] == pytest.approx(0.05))
    assert np.all(res.trace[~valid, COL["fix_age"]] == 0)
    X, Y = res.trace[:, COL["X"]], res.trace[:, COL["Y"]]
    assert np.array_equal(res.trace[arrived, COL["X_meas"]], X[desc])
    assert np.array_equal(res.trace[arrived, COL["Y_meas"]], Y[desc])
    # between fixes the engine holds the last one (the start before the first)
    held = res.trace[arrived[0] + 1:arrived[1], COL["X_meas"]]
    assert np.all(held == X[desc[0]])
    assert np.all(res.trace[:arrived[0], COL["X_meas"]] == sc.initial["X"])
    assert res.metrics["fixes"]["delivered"] == len(arrived)


def test_no_fix_describes_an_instant_in_an_outage():
    sc = _sc(fix_rate=10.0, fix_latency=0.03, outage_period=6.0, outage_length=2.0,
             outage_start=3.0)
    res = run_c(sc)
    arrived = np.nonzero(res.trace[:, COL["fix_valid"]] != 0)[0]
    described = (arrived - 30) * 1e-3
    assert not np.any([metrics.in_outage(sc.sensors, t) for t in described])
    # 10 Hz over 20 s is 200 epochs; the outages [3, 5), [9, 11), [15, 17) take 60
    assert len(arrived) == 200 - 60
    gaps = np.diff(described)
    assert np.isclose(np.max(gaps), 2.1)


def test_outliers_are_a_share_of_fixes_with_their_size():
    sc = _sc(duration=100.0, fix_rate=100.0, outlier_share=0.1, outlier_size=1.0)
    res = run_c(sc)
    valid = res.trace[:, COL["fix_valid"]] != 0
    out = res.trace[:, COL["fix_outlier"]] != 0
    k = np.nonzero(valid)[0]
    err = np.hypot(res.trace[k, COL["X_meas"]] - res.trace[k, COL["X"]],
                   res.trace[k, COL["Y_meas"]] - res.trace[k, COL["Y"]])
    n = len(k)
    share = np.count_nonzero(out[k]) / n
    assert abs(share - 0.1) < 4 * np.sqrt(0.1 * 0.9 / n)  # binomial, 4 standard errors
    assert np.allclose(err[out[k]], 1.0, atol=1e-12) and np.all(err[~out[k]] == 0)
    ang = np.arctan2(res.trace[k[out[k]], COL["Y_meas"]] - res.trace[k[out[k]], COL["Y"]],
                     res.trace[k[out[k]], COL["X_meas"]] - res.trace[k[out[k]], COL["X"]])
    assert abs(np.mean(np.cos(ang))) < 0.15 and abs(np.mean(np.sin(ang))) < 0.15
    assert res.metrics["fixes"]["outliers"] == np.count_nonzero(out)


def test_the_python_fix_stream_is_the_engines():
    sc = _sc(fix_rate=12.5, fix_latency=0.047, fix_phase=0.003, outage_period=7.0,
             outage_length=1.5, outage_start=2.0, outlier_share=0.05, outlier_size=0.5)
    sc = sc.with_noise(xy_std=0.02, seed=5)
    res = run_c(sc)
    run = batch.run_of(sc)
    fs = sensors.FixStream(clib.load(Variant("composite", "bias")), run,
                           sc.gains.Ts)
    rows = [fs.next(k, res.trace[k, COL["X"]], res.trace[k, COL["Y"]])
            for k in range(len(res.trace))]
    for col, i in (("fix_valid", 0), ("X_meas", 1), ("Y_meas", 2), ("fix_age", 3),
                   ("fix_outlier", 4)):
        assert np.array_equal(res.trace[:, COL[col]], np.array([r[i] for r in rows], float)), col


# Outliers large enough to push an estimate to a bound (the step's prediction
# through outages leaves 0.3 m outliers without a bound hit on these runs).
@pytest.mark.parametrize("name,size", [("circle_constant_slip", 3.0), ("paper_line", 1.0)])
def test_fix_metrics_in_c_equal_the_python_definitions(name, size):
    """Outliers, outages and the bound hits after outliers: the engine's
    figures are metrics.compute's on the trace of the same run."""
    sc = _sc(name, duration=40.0, fix_rate=1000.0, outage_period=15.0, outage_length=1.0,
             outage_start=4.0, outlier_share=0.001, outlier_size=size)
    res = run_c(sc.with_noise(xy_std=0.001, seed=2))
    ref = metrics.compute(res)
    assert res.metrics["fixes"] == ref["fixes"]
    assert ref["fixes"]["outliers"] > 5 and ref["fixes"]["outlier_bound_hits"] > 0


def _episode_hits(est_L, true_L):
    """metrics.fix_metrics's bound hits on a synthetic 3 s trace at 10 ms
    (a_min = 1, a_max = 5): one outlier at sample 50, so one episode over
    samples 50-150; the right wheel's estimate is right and inside all along."""
    n = 300
    valid = np.zeros(n)
    valid[50] = 1
    cols = {"fix_valid": valid, "fix_outlier": valid.copy()}
    sc = SimpleNamespace(gains=SimpleNamespace(Ts=0.01, a_min=1.0, a_max=5.0),
                         sensors={"outage_period": 0.0})
    res = SimpleNamespace(scenario=sc, col=cols.__getitem__)
    est = np.array([est_L, np.full(n, 1.3)])
    true = np.array([true_L, np.full(n, 1.3)])
    return metrics.fix_metrics(res, metrics.SettleSpec(), est, true, np.zeros(n), None)[
        "outlier_bound_hits"]


def test_a_bound_hit_is_an_estimate_the_outlier_drove_to_a_bound():
    """Counted: an estimate inside the bounds at the outlier that sits at
    a_min while its slip is 1.5. Not counted: an estimate at a_min because
    the slip was 1 until a switch inside the episode (the old rule counted
    it: about 80 episodes of the outage sweep's EKF-fed runs), one already
    at the bound at the outlier, one that reaches it after the episode."""
    n = 300
    t = np.arange(n)
    driven = np.where(t >= 80, 1.0, 1.4)
    assert _episode_hits(driven, np.full(n, 1.5)) == 1
    assert _episode_hits(np.full(n, 1.0), np.where(t >= 90, 1.8, 1.0)) == 0
    assert _episode_hits(np.full(n, 1.0), np.full(n, 1.5)) == 0
    assert _episode_hits(np.where(t >= 160, 1.0, 1.4), np.full(n, 1.5)) == 0
    # a switch of the wheel's slip ends its count: at the bound after it is the switch's
    assert _episode_hits(driven, np.where(t >= 70, 1.5, 1.4)) == 0


def test_the_fix_stream_of_every_sample_on_time_is_the_plain_path():
    """fix_rate = 1/Ts through the fix stream gives the plain path's run,
    to the last bit: the stream adds nothing but its bookkeeping."""
    sc = _sc(duration=10.0).with_noise(xy_std=0.003, seed=9)
    plain = run_c(sc)
    stream = run_c(sc.with_sensors(fix_rate=1000.0))
    assert json.dumps(plain.metrics) == json.dumps(stream.metrics)
    assert np.array_equal(plain.trace, stream.trace)


def test_sensor_bounds_are_one_line_errors_naming_the_key():
    sc = _sc()
    for changes, key in (({"fix_rate": 2000.0}, "[sensors].fix_rate"),
                         ({"fix_latency": 0.5}, "[sensors].fix_latency"),
                         ({"outage_period": 5.0, "outage_length": 5.0}, "outage_length"),
                         ({"outlier_share": 1.5}, "outlier_share")):
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
            sc.with_sensors(**changes)
    # 0.5 s at 1 kHz would hold 501 fixes in flight; at 10 Hz, 6
    assert sc.with_sensors(fix_rate=10.0, fix_latency=0.5).sensors["fix_latency"] == 0.5


def test_many_runs_with_sensors_equal_runs_one_by_one():
    sc = _sc(duration=5.0, fix_rate=20.0, fix_latency=0.02, outlier_share=0.1,
             outlier_size=0.3)
    lib = clib.load(Variant("composite", "bias", "double"))
    ref = batch.reference_matrix(reference_arrays(sc))
    base = batch.run_of(sc)
    runs = [replace(base, xy_std=0.01, noise_seed=i, fix_phase=0.01 * i) for i in range(4)]
    together = batch.run_batch(lib, ref, sc.gains.Ts, runs)
    for i, run in enumerate(runs):
        (alone,) = batch.run_batch(lib, ref, sc.gains.Ts, [run])
        assert alone.metrics == together[i].metrics


SWEEP = f'''name = "gnss_small"
scenarios = ["{SCEN / "paper_line_tuned.toml"}"]
runs = 4
seed = 3
[slip]
by = "scenario"
[noise]
xy_std = [0.0, 0.02]
'''


def test_sweep_draws_the_fix_stream_last(tmp_path):
    """A spec's [sensors] ranges are drawn per run after every other draw:
    the runs of a spec without them are what they were."""
    from wmrslip.config.sweep import load_sweep_spec
    from wmrslip.harness import sweep

    (tmp_path / "a.toml").write_text(SWEEP)
    (tmp_path / "b.toml").write_text(SWEEP + "[sensors]\nfix_rate = [5.0, 20.0]\n"
                                     "fix_latency = 0.05\noutlier_share = [0.0, 0.02]\n"
                                     "outlier_size = 1.0\n")
    (a, base), (b, _) = load_sweep_spec(tmp_path / "a.toml"), load_sweep_spec(tmp_path / "b.toml")
    for i in range(4):
        ra = sweep.draw_run(a, i, str(base), "composite", "gyro")
        rb = sweep.draw_run(b, i, str(base), "composite", "gyro")
        assert 5.0 <= rb.fix_rate <= 20.0 and rb.fix_latency == 0.05 and rb.outlier_size == 1.0
        assert ra.fix_rate == 0.0
        assert replace(rb, fix_rate=0.0, fix_latency=0.0, outlier_share=0.0,
                       outlier_size=0.0) == ra


@pytest.mark.parametrize("extra,key", [
    ("fix_rate = [10.0, 2000.0]\n", "fix_rate"),
    ("outage_period = [5.0, 60.0]\noutage_length = [1.0, 6.0]\n", "outage_length"),
    ("fix_latency = [0.0, 20.0]\n", "fix_latency"),
])
def test_sweep_sensor_ranges_must_make_valid_runs(tmp_path, capsys, extra, key):
    from wmrslip.cli.main import main

    (tmp_path / "s.toml").write_text(SWEEP + "[sensors]\n" + extra)
    assert main(["sweep", str(tmp_path / "s.toml"), "--json", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert key in err and len(err.strip().splitlines()) == 1, err


def test_worst_runs_with_a_fix_stream_replay(tmp_path, capsys):
    from wmrslip.cli.main import main

    (tmp_path / "s.toml").write_text(SWEEP.replace("runs = 4", "runs = 2") + (
        "[sensors]\nfix_rate = [500.0, 1000.0]\noutlier_share = 0.001\noutlier_size = 0.05\n"
        "[report]\nworst = 2\n"))
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"),
                 "--workers", "1", "--json", "--no-progress"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (worst, *_), = [c["worst"] for c in doc["combinations"]]
    text = (tmp_path / "out" / worst["file"]).read_text()
    assert "[sensors]" in text and "fix_rate" in text
