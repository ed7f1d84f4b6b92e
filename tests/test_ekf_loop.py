"""The control law fed by the generated EKF ([run] estimator = "ekf";
harness/csrc/batch.c, `controller_step`): certainty equivalence checked
against the NumPy filter on the engine's own streams, the commands reading
only the EKF's estimates, and the sweeps running both estimators on the
same draws."""

import dataclasses
import math

import numpy as np
import pytest

from wmrslip.cli.sweep import label_lines
from wmrslip.config.base import ConfigError
from wmrslip.config.ekf import R_FIX_FLOOR, R_GYRO_FLOOR, engine_settings
from wmrslip.config.gains import read_toml
from wmrslip.config.scenario import load_scenario, reference_arrays, validate_scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness import batch, clib, sim, sweep
from wmrslip.paths import SCENARIOS
from wmrslip.program import ekf

SWITCH = 2.0  # s: the left wheel's slip goes from 1 to 1.6


@pytest.fixture(scope="module")
def scenario():
    """The shipped line under GNSS fixes (10 Hz, 50 ms late, 2 cm) for 6 s,
    a left-wheel slip switch at 2 s, a gyro bias, the EKF feeding the law."""
    sc = load_scenario(SCENARIOS / "paper_line_gnss.toml")
    sc = sc.with_slip({"kind": "time", "a_L": [[0.0, 1.0], [SWITCH, 1.6]], "a_R": [[0.0, 1.0]]})
    return sc.with_run(duration=6.0, estimator="ekf")


def _run(sc, **ekf_changes):
    lib = clib.load(sim.build_of(sc))
    run = batch.run_of(sc)
    if ekf_changes:
        run = dataclasses.replace(run, ekf={**run.ekf, **ekf_changes})
    (res,) = batch.run_batch(lib, batch.reference_matrix(reference_arrays(sc)), sc.gains.Ts,
                             [run], trace=True)
    return res, run


def _col(res, name):
    from wmrslip.harness.engine_abi import TRACE_COLUMNS
    return res.trace[:, TRACE_COLUMNS.index(name)]


@pytest.fixture(scope="module")
def heading_off():
    """The shipped circle under GNSS fixes for 30 s, the heading guess 1 rad
    off the true heading (0.21 rad more than the scenario's own error)."""
    sc = load_scenario(SCENARIOS / "paper_circle_gnss.toml").with_run(duration=30.0,
                                                                       estimator="ekf")
    return sc.with_initial(heading_guess=sc.initial["theta"] + 1.0)


@pytest.mark.parametrize("case", ["scenario", "heading_off"])
def test_the_law_reads_the_numpy_filter_run_on_the_engine_streams(case, request):
    """The engine's EKF-fed run, replayed in NumPy: program.ekf.trace on the
    trace's own wheel speeds (the ones applied over each period), gyro and
    late fixes gives, every sample, the heading the law used (cos, sin to
    1e-9) and the slip estimates it used (1/u projected onto [a_min,
    a_max], to 1e-9). The filter is the generated one, the streams are
    the engine's: what is checked is the composition. Two drives, 6 s each:
    a slip switch (the detector's slip alarm), and a heading guess 1 rad
    off (the fixes' alarm, which widens the pose's variances)."""
    scenario = request.getfixturevalue(case).with_run(duration=6.0)
    res, run = _run(scenario)
    assert res.stop_reason == 0
    g, s = scenario.gains, engine_settings(run.ekf, run.xy_std, run.gyro_std)
    n = len(res.trace)
    wheels = np.zeros((n, 2))
    wheels[1:, 0], wheels[1:, 1] = _col(res, "omega_L")[:-1], _col(res, "omega_R")[:-1]
    h = np.full(n, g.Ts)
    h[0] = 0.0
    valid = _col(res, "fix_valid") > 0
    fixes = np.where(valid[:, None], np.column_stack([_col(res, "X_meas"), _col(res, "Y_meas")]),
                     np.nan)
    noise = ekf.Noise(s["q_pose"], s["q_u"], s["q_b"], s["r_fix"], s["r_gyro"])
    detector = ekf.Detector(s["switch_variance"], s["switch_refractory"],
                            s["switch_gate_gyro"], s["switch_gate_fix"],
                            s["switch_variance_position"], s["switch_variance_heading"])
    x0 = [run.X0, run.Y0, run.heading_guess, 1 / run.a_hat_L0, 1 / run.a_hat_R0, 0.0]
    P0 = np.diag([s["var_position"]] * 2 + [s["var_theta"], s["var_u"], s["var_u"],
                                            s["var_b"]])
    with np.errstate(invalid="ignore", divide="ignore"):  # sinc's unselected branch at h = 0
        tr = ekf.trace((g.b, g.r), h, wheels, _col(res, "omega_gyro"), fixes, x0, P0, noise,
                       gate=s["gate_fix"], detector=detector, ages=_col(res, "fix_age"))
    np.testing.assert_allclose(_col(res, "cos_theta_hat"), np.cos(tr.x[:, 2]), atol=1e-9)
    np.testing.assert_allclose(_col(res, "sin_theta_hat"), np.sin(tr.x[:, 2]), atol=1e-9)
    for k, side in ((3, "L"), (4, "R")):
        np.testing.assert_allclose(_col(res, f"a_hat_{side}"),
                                   np.clip(1 / tr.x[:, k], g.a_min, g.a_max), atol=1e-9)
    # the stream is the one the observer would see: fixes at 10 Hz, 50 ms late
    assert valid.sum() == pytest.approx(6.0 * 10, abs=1)
    assert set(np.round(_col(res, "fix_age")[valid], 9)) == {0.05}
    if case == "scenario":
        assert tr.switched[(np.arange(n) * g.Ts >= SWITCH)].any()
    else:  # released: the heading estimate within 0.05 rad of the truth by 6 s
        assert abs(math.remainder(tr.x[-1, 2] - _col(res, "theta")[-1], 2 * math.pi)) < 0.05


def test_the_fixes_alarm_releases_the_fix_gate_lock_out(heading_off):
    """A heading guess 1 rad off: the filter's heading settles far off, and
    the fix gate then rejects every true fix. With the pose's variances
    widened on the fixes' alarm (the default) the tracking settles within
    5 s; without (both 0, and the bias's widening 0 too) it has not settled
    after 30 s with the [ekf] defaults, and only after 10 s with the
    scenario's own [ekf]. The bias's widening alone releases it too, but
    more than twice as late."""
    from wmrslip.config.ekf import EkfTuning

    narrow = {"switch_variance_position": 0.0, "switch_variance_heading": 0.0,
              "switch_variance_bias": 0.0}
    defaults = EkfTuning().model_dump()
    res, _ = _run(heading_off, **defaults)
    locked, _ = _run(heading_off, **{**defaults, **narrow})
    assert res.metrics["settling_time"] is not None and res.metrics["settling_time"] < 5.0
    assert locked.metrics["settling_time"] is None
    assert locked.metrics["rms_over_run"] > 2 * res.metrics["rms_over_run"]
    bias_only, _ = _run(heading_off, **{**defaults, **narrow,
                                        "switch_variance_bias": defaults["switch_variance_bias"]})
    assert bias_only.metrics["settling_time"] > 2 * res.metrics["settling_time"]
    own, _ = _run(heading_off)
    own_locked, _ = _run(heading_off, **narrow)
    assert own.metrics["settling_time"] < 5.0 < 10.0 < own_locked.metrics["settling_time"]


def test_the_left_slip_switch_is_followed_within_a_second(scenario):
    """The EKF's estimate of a_L re-enters the 2 % band around 1.6 within
    1 s of the switch (the detector; the observer design needs tens of
    seconds at these sensors), and a_R stays within 2 % of 1."""
    res, _ = _run(scenario)
    t = np.arange(len(res.trace)) * scenario.gains.Ts
    after = t >= SWITCH + 1.0
    assert np.all(np.abs(_col(res, "a_hat_L")[after] / 1.6 - 1) <= 0.02)
    assert np.all(np.abs(_col(res, "a_hat_R") - 1) <= 0.02)


def test_the_bias_widening_gives_a_switch_back_to_the_slip():
    """A run of sweep_gnss (run 213's initial pose and heading guess; the
    sensors' noise off): both wheels' slip switches at 5 s on the straight
    line (1 -> 1.8 left, 1 -> 1.48 right, 55 ms apart). Without the bias's
    widening on the alarm, the gyro's jump goes partly into b_g at its tight
    variance, and both slip estimates are still 3-4 % off 20 s later; with
    it (the default) they are within 0.2 %."""
    sc = load_scenario(SCENARIOS / "paper_line_gnss.toml")
    sc = sc.with_noise(xy_std=0.0, gyro_std=0.0, gyro_bias=0.0, gyro_bias_walk=0.0)
    sc = sc.with_slip({"kind": "time", "a_L": [[0.0, 1.0], [5.055, 1.8]],
                       "a_R": [[0.0, 1.0], [5.0, 1.48]]})
    sc = sc.with_initial(X=-1.9137, Y=-1.8587, theta=0.6172, heading_guess=0.8152)
    sc = sc.with_run(duration=25.0, estimator="ekf")

    def final_errors(**changes):
        res, _ = _run(sc, **changes)
        return (abs(_col(res, "a_hat_L")[-1] / 1.8 - 1), abs(_col(res, "a_hat_R")[-1] / 1.48 - 1))

    assert max(final_errors()) < 0.002
    assert min(final_errors(switch_variance_bias=0.0)) > 0.02


@pytest.mark.parametrize("law,observer", [("fixed", "plain"), ("derived", "bias"),
                                          ("composite", "plain")])
def test_the_commands_read_only_the_ekf(scenario, law, observer):
    """Fed by the EKF, the step's own observer variant and update law do not
    reach the commands: every build gives the same trace, bit for bit
    (wmr_init overwrites what they computed before it is read)."""
    ref, _ = _run(scenario)
    other, _ = _run(scenario.with_run(law=law).with_gains(variant=observer))
    assert np.array_equal(ref.trace, other.trace)


def test_the_observer_run_is_not_the_ekf_run(scenario):
    """The estimator switch does reach the engine (not the same trace)."""
    a, _ = _run(scenario)
    b, _ = _run(scenario.with_run(estimator="observer"))
    assert not np.allclose(_col(a, "a_hat_L"), _col(b, "a_hat_L"))


def test_a_refused_ekf_setting_stops_the_run_with_a_status(scenario):
    """A setting the generated filter refuses (a zero fix variance past the
    schema, as a caller of the engine could pass) stops the run before any
    sample: a step error, no sample run."""
    res, _ = _run(scenario, r_fix=0.0)
    assert res.stop_reason == 1 and res.stop_index == 0


def test_sensor_variances_resolve_against_the_run():
    tuning = {"r_fix": "sensor", "r_gyro": "sensor", "q_u": 1e-5}
    assert engine_settings(tuning, 0.02, 0.005) == pytest.approx(
        {"r_fix": 4e-4, "r_gyro": 2.5e-5, "q_u": 1e-5})
    assert engine_settings(tuning, 0.0, 0.0) == {"r_fix": R_FIX_FLOOR, "r_gyro": R_GYRO_FLOOR,
                                                 "q_u": 1e-5}
    assert engine_settings({**tuning, "r_fix": 1e-3}, 0.02, 0.0)["r_fix"] == 1e-3


@pytest.mark.parametrize("section,key,value,needle", [
    ("ekf", "q_u", -1.0, "[ekf].q_u"), ("ekf", "r_fix", "navsatfix", "[ekf].r_fix"),
    ("run", "estimator", "kalman", "estimator")])
def test_a_bad_ekf_setting_is_one_line_naming_it(section, key, value, needle):
    data = read_toml(SCENARIOS / "paper_line_gnss.toml")
    data.setdefault(section, {})[key] = value
    with pytest.raises(ConfigError) as exc:
        validate_scenario(data, "bad.toml", SCENARIOS)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_a_sweep_runs_both_estimators_on_the_same_draws(tmp_path):
    """One row per estimator over the same runs (the same scenarios, slip
    schedules and noise seeds); the EKF's worst runs are written as
    scenario files with [run] estimator = "ekf" that replay to the same
    metrics (write_worst raises otherwise)."""
    from wmrslip.harness.sweep_run import run_sweep

    spec, base = load_sweep_spec(SCENARIOS / "sweep_gnss.toml")
    assert spec.estimators == ["observer", "ekf"]
    draws = {est: sweep.draw_run(spec, 7, str(base), "composite", "gyro", (), est)
             for est in spec.estimators}
    fields = ("X0", "heading_guess", "slip", "noise_seed", "xy_std", "fix_phase")
    assert all(getattr(draws["observer"], f) == getattr(draws["ekf"], f) for f in fields)
    assert (draws["observer"].estimator, draws["ekf"].estimator) == ("observer", "ekf")
    res = run_sweep(SCENARIOS / "sweep_gnss.toml", runs=6, seed=None, workers=1,
                    scheduler=None, out=tmp_path, progress=False)
    rows = {c["estimator"]: c for c in res.doc["combinations"]}
    assert set(rows) == {"observer", "ekf"} and all(c["runs"] == 6 for c in rows.values())
    worst = list((tmp_path / "worst").glob("*_ekf_run*.toml"))
    assert worst and all(load_scenario(p).run["estimator"] == "ekf" for p in worst)
    assert "| EKF |" in (tmp_path / "summary.md").read_text()


def test_label_lines_give_the_ratio_of_the_reentry_medians():
    def combo(est, p50):
        return {"estimator": est, "share_reentered": 1.0, "share_diverged": 0.0,
                "share_tracking_settled": 1.0,
                "percentiles": {"reentry": {"p50": p50, "p95": p50},
                                "rms_position_after_settling": {"p95": 0.01},
                                "outage_position_max": {"p95": None},
                                "steady_slip_rms": {"p50": 0.001, "p95": 0.002},
                                "steady_wheel_std": {"p50": 0.2, "p95": 0.3}},
                "outlier_bound_hits": 0,
                "steady": {"slip_rms": 0.001, "wheel_std": 0.2}}
    lines = label_lines([combo("observer", 3.0), combo("ekf", 1.5)], 10.0, "g", "e")
    assert "g_reentry_p50_s=3" in lines and "e_reentry_p50_s=1.5" in lines
    assert "e_vs_observer_reentry_ratio=2" in lines
    never = label_lines([combo("observer", None), combo("ekf", 1.5)], 10.0, "g", "e")
    assert "e_vs_observer_reentry_ratio=inf" in never
    assert not any("_vs_" in x for x in label_lines([combo("observer", 3.0)], 1.0, "g", "e"))
    assert math.isinf(float(never[1].split("=")[1]))


def test_the_report_names_the_better_estimator_of_each_figure():
    from wmrslip.harness.report import estimator_comparison

    def combo(est, reentered, slip, diverged):
        return {"estimator": est, "share_reentered": reentered, "share_diverged": diverged,
                "share_tracking_settled": 0.9,
                "steady": {"slip_rms": slip, "wheel_std": None},
                "percentiles": {"rms_position_after_settling": {"p95": 0.02}}}
    text = estimator_comparison([combo("observer", 0.5, 0.001, 0.0),
                                 combo("ekf", 0.99, 0.002, 0.01)])[0]
    assert "observer: steady slip RMS, diverged;" in text
    assert "EKF: switches re-entered;" in text
    assert ("tied or not measured: steady wheel-speed std, position RMS after settling p95, "
            "tracking settled.") in text
    assert estimator_comparison([combo("observer", 0.5, 0.001, 0.0)]) == []


def test_the_float_filter_holds_on_the_gnss_sweeps():
    """The float build (EKF and step in float, as on the M4F) over the first
    24 runs of each GNSS sweep, the scenarios' [ekf]: no run stops on a
    status (ERR_INNOVATION: S not positive definite; ERR_COVARIANCE: a
    variance <= 0 after an update), and each ends with the double run's
    slip estimates to within 1 %."""
    for name in ("sweep_gnss.toml", "sweep_gnss_outages.toml"):
        spec, base = load_sweep_spec(SCENARIOS / name)
        by = {}
        for i in range(24):
            run = sweep.draw_run(spec, i, str(base), "composite", "gyro", (), "ekf")
            by.setdefault(run.tag["scenario"], []).append(run)
        for file, runs in by.items():
            sc, _ = sweep._base(str(base), file, "composite", "gyro", (), "ekf")
            ref, Ts = sweep._reference(str(base), file)
            out = {real: batch.run_batch(clib.load(sim.build_of(sc, real)), ref, Ts, runs,
                                         heading=False) for real in ("float", "double")}
            for f, d in zip(out["float"], out["double"], strict=True):
                assert f.stop_reason == 0, (name, f.run.tag["index"], f.last_status)
                for side in ("a_L", "a_R"):
                    assert abs(f.metrics["final_estimate_errors"][side]
                               - d.metrics["final_estimate_errors"][side]) < 0.01
