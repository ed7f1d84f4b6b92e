"""Issue 11 in the closed loop (the generated C step in the batch engine,
whose simulated gyro has the scenario's `[noise] gyro_bias` and
`gyro_bias_walk`): the plain composite design keeps an offset that matches
the closed form of bias.observer.heading_offset, the bias-estimating variant
removes it and finds the bias."""

import math
import re

import numpy as np
import pytest

from wmrslip.config.scenario import load_scenario
from wmrslip.harness import bias as HB
from wmrslip.harness.sim import run_c
from wmrslip.paths import SCENARIOS
from wmrslip.program.step import Variant

SCEN = SCENARIOS


@pytest.fixture(scope="module")
def circle():
    return load_scenario(SCEN / "paper_circle.toml")


@pytest.fixture(scope="module")
def line():
    return load_scenario(SCEN / "paper_line.toml")


def test_plain_keeps_an_offset_the_bias_variant_removes(circle):
    plain = HB.run(HB.configure(circle, Variant("composite", "plain")), 0.02)
    est = HB.run(HB.configure(circle, Variant("composite", "bias")), 0.02)
    assert plain["completed"] and est["completed"]
    # the plain design settles off: e2 of centimetres, slip estimate off by 0.045
    assert abs(plain["final_e2"]) > 0.02 and abs(plain["final_a_L_error"]) > 0.02
    # the bias variant: e2, estimates and the bias estimate below 1e-3
    for k in ("final_e2", "final_a_L_error", "final_a_R_error", "final_bias_error"):
        assert abs(est[k]) < 1e-3, (k, est[k])
    assert est["final_bias_estimate"] == pytest.approx(0.02, abs=1e-3)


@pytest.mark.parametrize("bias", [0.005, 0.05])
def test_plain_heading_offset_against_the_closed_form(line, circle, bias):
    """Straight line (omega = 0): the settled offset equals atan(b/(L v_o))
    to 1e-4 of itself; on the circle the sampled step adds its Euler lag
    omega Ts / 2 (first order in Ts; the terms of higher order in Ts and
    b/(L v) stay within 20 % of it here)."""
    r = HB.run(HB.configure(line, Variant("composite", "plain")), bias)
    assert r["mean_heading_error_last_10s"] == pytest.approx(r["closed_form_heading_offset"],
                                                             rel=1e-4)
    c = HB.run(HB.configure(circle, Variant("composite", "plain")), bias)
    lag = circle.reference["omega_r"] * circle.gains.Ts / 2
    assert c["mean_heading_error_last_10s"] == pytest.approx(
        c["closed_form_heading_offset"] + lag, abs=0.2 * lag)


def test_bias_update_reads_the_heading_at_the_period_middle(circle):
    """Noise-free circle, constant bias: with the increment paired with zhat
    at the period's middle (bias.update.pairing) the heading estimate settles
    on the truth (paired with zhat at the period's end it lagged by
    omega Ts/2). What the bias estimate keeps, L v omega Ts/2, is the Euler
    lag of (23)'s own correction term, which pairs the period's increment
    with zhat at its start, taken up by the estimate."""
    r = HB.run(HB.configure(circle, Variant("composite", "bias")), 0.05)
    half = circle.reference["omega_r"] * circle.gains.Ts / 2
    assert abs(r["mean_heading_error_last_10s"]) < 1e-3 * half
    assert r["final_bias_error"] == pytest.approx(circle.gains.L * r["v_fed_last_10s"] * half,
                                                  rel=1e-2)


def test_offset_grows_linearly_with_the_bias(circle):
    """What the issue measured: e2 and the slip-estimate error scale with the
    bias for the plain design (ratios within 10 % of the bias ratio)."""
    plain = Variant("composite", "plain")
    rows = [HB.run(HB.configure(circle, plain), b) for b in (0.005, 0.02)]
    for k in ("final_e2", "final_a_L_error"):
        assert rows[1][k] / rows[0][k] == pytest.approx(4.0, rel=0.1), k


def test_bias_estimate_is_read_back_exactly(circle):
    """The trace identity behind bias_estimate: zero for the plain variant
    (to rounding), the constant bias for a converged bias variant."""
    sc = HB.with_bias(HB.configure(circle, Variant("composite", "plain")).with_run(duration=5.0),
                      0.03)
    res = run_c(sc, "double")
    assert np.max(np.abs(HB.bias_estimate(res))) < 1e-14
    # and the engine's gyro really is biased: gyro - true omega of the last period
    offset = res.col("omega_gyro")[1:] - res.col("omega_true")[:-1]
    assert np.allclose(offset, 0.03, atol=1e-12)


def test_bias_random_walk_is_tracked(circle):
    """A random walk on top of the constant bias: the estimate follows it
    (within 1e-3 rad/s at the end) while the bias wandered by 5e-3 and more."""
    walk = 1e-3
    sc = HB.configure(circle, Variant("composite", "bias"))
    truth = HB.bias_series(HB.with_bias(sc, 0.02, walk))
    assert np.max(np.abs(truth - 0.02)) > 5e-3
    r = HB.run(sc, 0.02, walk)
    assert abs(r["final_bias_error"]) < 1e-3
    assert math.isfinite(r["final_e2"]) and abs(r["final_e2"]) < 1e-2


def test_c_loop_matches_python_loop_with_the_bias_variant(circle):
    """The crosscheck's C-vs-Python loop comparison, on the bias variant's
    build, gyro-fed (its b_hat moves: the gyro lags the true omega by one
    sample, which the estimate absorbs)."""
    from wmrslip.harness import crosscheck

    sc = HB.configure(circle, Variant("composite", "bias")).with_run(duration=3.0)
    r = crosscheck.c_vs_python(sc)
    assert r["ok"] and r["same_stop"] and r["observer"] == "bias", r


def test_ctypes_structs_of_the_bias_variant_are_the_headers():
    from wmrslip.codegen.ctypes_api import structs
    from wmrslip.codegen.render import source_dir

    text = (source_dir(Variant("composite", "bias", "double")) / "wmr.h").read_text()
    header = {name: re.findall(r"^\s*\w+ (\w+);", body, re.M)
              for body, name in re.findall(r"typedef struct \{\n(.*?)\} (\w+);", text, re.S)}
    for key, cls in structs(Variant("composite", "bias", "double")).items():
        assert header[f"wmr_{key}"] == [n for n, _ in cls._fields_], key
    assert "b_hat" in text and "rho_b" in text


def test_sweep_shares_with_a_bias_distribution():
    """Over the shipped sweep (a few runs of it): an uncalibrated bias costs
    the plain design converged runs; the bias variant's share does not
    depend on the bias."""
    cases = [c for c in HB.SWEEP_CASES if c[1] in ("no bias", "uncalibrated")]
    rows = {(r["observer"], r["bias"]): r["share_converged"]
            for r in HB.sweep_shares(SCEN / "sweep_paper.toml", runs=60, cases=cases)}
    assert rows["plain", "uncalibrated"] < rows["plain", "no bias"] - 0.2
    assert abs(rows["bias", "uncalibrated"] - rows["bias", "no bias"]) <= 2 / 60
    assert rows["bias", "uncalibrated"] > rows["plain", "uncalibrated"]


def test_last_interval_estimates_are_those_before_the_last_switch():
    """bias.run's end-of-last-interval figures: the S-curve's sand switches
    the slip by position, so the times are not known in advance; they are
    found from the true slip in the trace, and the estimate errors are the
    trace's at the sample before the last switch."""
    sc = HB.configure(load_scenario(SCEN / "paper_s_curve.toml").with_run(duration=12.0),
                      Variant("composite", "bias"))
    r = HB.run(sc, 0.0)
    res = run_c(sc)
    aL = res.col("a_L")
    last = int(np.nonzero(np.diff(aL) != 0)[0][-1]) + 1  # first sample of the last interval
    assert r["since_last_switch"] == pytest.approx(res.t[-1] - res.t[last], abs=1e-12)
    assert r["last_interval_a_L_error"] == res.col("a_hat_L")[last - 1] - aL[last - 1]
    assert HB.last_interval_met(r) == (abs(r["last_interval_a_L_error"]) < HB.GOAL_TOL
                                       and abs(r["last_interval_a_R_error"]) < HB.GOAL_TOL)
