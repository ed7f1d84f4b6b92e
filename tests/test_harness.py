"""The harness: C loop vs Python loop, convergence to the continuous loop,
divergence as a result, figures, the CLI's JSON, issue 5's closed loop."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from wmrslip.cli import main as cli
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import crosscheck, metrics
from wmrslip.harness.sim import loop_arrays, run_c, run_python
from wmrslip.harness.simulate import simulate
from wmrslip.paths import SCENARIOS

SCEN = SCENARIOS


def _sc(name, **run):
    sc = load_scenario(SCEN / f"{name}.toml")
    return sc.with_run(**run) if run else sc


@pytest.mark.parametrize("name", ["paper_line", "paper_s_curve"])
def test_c_loop_matches_python_loop(name):
    r = crosscheck.c_vs_python(_sc(name, duration=2.0))
    assert r["ok"] and r["max_trajectory_diff"] <= 1e-9, r


def test_float_close_to_double():
    r = crosscheck.float_vs_double(_sc("paper_circle", duration=5.0, law="composite"))
    assert r["ok"] and r["max_diff"] < 1e-3, r


def test_sampled_loop_converges_to_continuous_loop():
    r = crosscheck.convergence(_sc("paper_line"), 3.0)
    errs = r["errors"]
    assert all(a > b for a, b in zip(errs, errs[1:], strict=False)), errs
    assert 0.8 <= r["observed_order"] <= 1.3 and r["ok"], r


# Gains of an earlier tuning study (fixed here, not the shipped file, so the
# figures below stay what they were measured for): with no wheel-speed limit
# (as the crosscheck runs them) 19 m/s in the initial transient, where the
# composite law's prediction-error term contracts at ~2e4 /s.
LARGE_GAINS = {"k1": 6.476725132770117, "k2": 52.543765103197195, "k3": 0.9856210691064754,
               "rho_L": 165.4369244684095, "rho_R": 84.39423158955599,
               "gamma": 0.06670884815865565, "L": 5.52273924884798}


def _tuned_line_composite():
    return _sc("paper_line").with_gains(**LARGE_GAINS).with_run(law="composite")


def test_convergence_order_is_taken_where_ts_resolves_the_fastest_rate():
    # Above Ts = 1/|lambda| the sampled loop's estimates chatter between
    # a_min and a_max; the order is measured only at Ts that resolve lambda
    # (before, the listed Ts alone gave order 0 and the check failed).
    r = crosscheck.convergence(_tuned_line_composite(), 1.0)
    assert r["ok"] and r["required"], r
    rate, ts, errs = r["fastest_rate"], r["Ts"], r["errors"]
    assert rate * crosscheck.TS_LIST[-1] > 1  # the listed Ts do not resolve it
    assert ts[: len(crosscheck.TS_LIST)] == list(crosscheck.TS_LIST)
    assert rate * ts[-2] <= crosscheck.RESOLVED < rate * ts[-3]
    a_span = 5.0 - 1.0  # a_max - a_min
    # the finest Ts still twice too coarse: chatter, not a discretisation error
    assert errs[ts.index(min(t for t in ts if rate * t > 2))] > a_span / 2
    assert errs[-1] < 1e-3 and errs[-1] < errs[-2]
    assert r["required"] and r["resolved"] and r["reason"] is None
    assert 0.8 <= r["observed_order"] <= 1.3 and r["ok"], r


def test_unresolved_order_is_checked_over_the_run_start_or_reported():
    sc = _tuned_line_composite()
    # The budget affords the resolving Ts over the first 0.62 s only: the
    # order is required there, and said so.
    r = crosscheck.convergence(sc, 1.0, max_samples=40_000)
    assert not r["resolved"] and r["observed_order"] is not None
    assert not 0.7 <= r["observed_order"] <= 1.6  # over the run, at the listed Ts
    pre = r["prefix"]
    assert pre["duration"] < 1.0 and pre["resolved"] and pre["required"] and pre["ok"]
    assert 0.8 <= pre["observed_order"] <= 1.3
    assert r["required"] and r["ok"] and "Ts not resolved" in r["reason"]
    assert "required over the first 0.62 s instead" in _convergence_row(r)
    # Too small a budget for any start that holds the fastest rate (t = 0):
    # not required, and the row says why instead of failing.
    r = crosscheck.convergence(sc, 1.0, max_samples=500)
    assert r["prefix"] is None and not r["required"] and r["ok"]
    assert f"{1e3 / r['fastest_rate']:.3g} ms" in r["reason"]
    assert "(not required: Ts not resolved over 1 s" in _convergence_row(r)


def _convergence_row(r):
    doc = {"c_vs_python": [], "float_vs_double": [], "convergence": [r],
           "plant": {"cases": 0, "h": [], "max_abs_diff": [], "tolerance": [], "ok": True}}
    (row,) = [x for x in crosscheck.markdown(doc).splitlines() if "continuous" in x]
    return row


def test_every_shipped_design_is_named_and_judged():
    """The crosscheck names the design each scenario runs (its gains file)
    and prints one key=value verdict per design: 1 only if all its checks
    pass."""
    assert crosscheck.design_label("paper_line") == "paper"
    assert crosscheck.design_label("paper_circle_tuned") == "tuned"
    assert set(crosscheck.SHIPPED_SCENARIOS) == {"paper_line_tuned", "paper_circle_tuned"}
    doc = {"c_vs_python": [{"scenario": "a", "law": "composite", "design": "tuned", "ok": True},
                           {"scenario": "b", "law": "derived", "design": "paper", "ok": True}],
           "float_vs_double": [], "convergence": [
               {"scenario": "b", "law": "derived", "design": "paper", "ok": False}],
           "plant": {"ok": True}, "designs": {"tuned": True, "paper": False}}
    assert crosscheck.figures(doc) == ["crosscheck_paper_ok=0", "crosscheck_tuned_ok=1"]
    assert crosscheck.failures(doc) == ["convergence: b, derived"]


def test_plant_against_cvodes():
    assert crosscheck.plant_check(cases=10)["ok"]


def test_diverging_run_is_a_result():
    # The paper's (20) as printed on the circle leaves the 50 m bound (see report).
    doc = simulate(SCEN / "paper_circle.toml", law="paper_printed", compare=False).doc
    assert doc["run"]["completed"] is False
    assert doc["run"]["stop_reason"] == "left the divergence bound"
    assert doc["verdict"].startswith("diverged")
    json.dumps(doc)


def test_refused_parameters_stop_before_the_first_step():
    # The gains model refuses epsilon >= 1; bypass the loader so the C step's own
    # wmr_configure has to refuse it (the batch engine reports -1, the Python
    # evaluation names the parameter).
    sc = _sc("paper_line", duration=1.0)
    sc = dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, epsilon=2.0))
    res = run_c(sc)
    assert (res.stop_reason, res.stop_index, res.last_status) == (1, 0, -1)
    with pytest.raises(ValueError, match="invalid parameter epsilon"):
        run_python(sc)


def test_step_error_stops_the_run():
    # A NaN reference at sample 7 makes wmr_step return WMR_ERR_INPUT (-2) there:
    # both loops stop at that sample, with the 7 good samples kept.
    sc = _sc("paper_line", duration=1.0)
    arrays = loop_arrays(sc)
    arrays["ref"]["v_ref"] = arrays["ref"]["v_ref"].copy()
    arrays["ref"]["v_ref"][7] = float("nan")
    for res in (run_c(sc, arrays=arrays), run_python(sc, arrays=arrays)):
        assert (res.stop_reason, res.stop_index, res.last_status) == (1, 7, -2)
        assert np.isfinite(res.trace[:7, 0]).all()


def test_figures_are_png(tmp_path):
    doc = simulate(SCEN / "paper_line.toml", out=tmp_path, compare=False).doc
    (png,) = doc["plots"]
    data = Path(png).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_cli_simulate_json_and_trace(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    assert cli.main(["simulate", str(SCEN / "paper_s_curve.toml"), "--json",
                     "--trace", str(trace)]) == 0
    doc = json.loads(capsys.readouterr().out)
    # 4 laws x 2 omega sources with the plain observer, 4 laws with the gyro-fed bias
    # variant, and the law fed by the EKF
    assert doc["scenario"] == "paper_s_curve" and len(doc["comparison"]) == 13
    assert [r["observer"] for r in doc["comparison"]].count("bias") == 4
    assert [r["estimator"] for r in doc["comparison"]].count("ekf") == 1
    assert doc["estimator"] == "observer"
    assert doc["observer"] == "plain"
    assert {"rms_over_run", "settling_time", "wheel", "heading_error", "switches"} <= set(
        doc["metrics"])
    assert doc["metrics"]["wheel"]["peak"] <= 30.0 + 1e-9  # the 30 rad/s limit holds
    lines = trace.read_text().splitlines()
    assert lines[0].startswith("t,X,Y,theta") and len(lines) == 100_001


def test_cli_bad_scenario_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((SCEN / "paper_line.toml").read_text().replace("duration = 100.0",
                                                                  "duration = -1.0"))
    assert cli.main(["simulate", str(bad)]) == 2
    assert "duration" in capsys.readouterr().err


def _offsets(res):
    _, e2, _ = metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                       res.col("X"), res.col("Y"), res.col("theta"))
    est = np.maximum(np.abs(res.col("a_hat_L") - res.col("a_L")),
                     np.abs(res.col("a_hat_R") - res.col("a_R")))
    return np.abs(e2), est


def test_issue5_composite_removes_the_offset():
    """On a curved reference the composite law's e2 and estimation errors fall
    below 1e-3 within the scenario; the derived (paper) law keeps an offset,
    with the observer fed the commanded omega and (cleanly, e1 and e3 -> 0)
    with the gyro's."""
    sc = _sc("circle_constant_slip")
    comp = run_c(sc.with_run(law="composite"))
    assert comp.completed
    e2, est = _offsets(comp)
    tail = comp.t >= 30.0
    assert np.max(e2[tail]) < 1e-3 and np.max(est[tail]) < 1e-3
    for src, e2_min, est_min in (("commanded", 1e-2, 0.1), ("gyro", 5e-3, 0.02)):
        plain = run_c(sc.with_run(law="derived", omega_source=src))
        assert plain.completed
        e2p, estp = _offsets(plain)
        assert np.mean(e2p[tail]) > e2_min and np.min(estp[tail]) > est_min, src
