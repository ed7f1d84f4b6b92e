"""The shipped tuned design (scenarios/gains_tuned.toml, from
scenarios/tune_paper.toml) against issue 10's goal: composite law, gyro-fed
observer, 30 rad/s wheel limit; settling no worse than the paper's Table 1
on the line and circle and Table 2 on the S-curve, estimates back within
2 % within 10 s of every switch; a sample of sweep_paper_tuned converges
(the full 1,000 runs: `make sweep-tuned`)."""


import pytest

from wmrslip.config.conditions import check_gains
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness import sweep
from wmrslip.harness.sim import run_c
from wmrslip.paths import SCENARIOS
from wmrslip.program.step import Variant
from wmrslip.verification import gains_claims

SCEN = SCENARIOS
TABLE_1 = {"paper_line": 2.234, "paper_circle": 4.132}  # s, the paper's settling times
TABLE_2 = 0.613  # s, the S-curve's convergence time (experiment)


def test_tuned_gains_pass_the_design_conditions():
    """The final design: composite law, the gyro-fed bias-estimating
    observer (issue 11), 30 rad/s; every sample-period claim holds."""
    g = load_gains(SCEN / "gains_tuned.toml")
    assert (g.law, g.omega_source, g.variant, g.wheel_limit) == (
        "composite", "gyro", "bias", 30.0)
    assert check_gains(g) == []
    claims = {c.id: c for c in gains_claims(g, "gains_tuned.toml")}
    for cid in ("gains.sample_period", "bias.gains.sample_period",
                "gains.adaptation_sample_period"):
        assert claims[cid].holds, (cid, claims[cid].residual)


def test_tuned_gains_keep_the_sampled_margin_of_their_spec():
    """scenarios/gains_tuned.toml against the [sampled] margin of
    scenarios/tune_paper.toml (period_ratio: T_s / Ts* at most 0.5), with
    room: T_s / Ts* at most half the bound, certified radius below 1 at
    every reference of the envelope (the study was not re-run under the
    margin: the shipped gains keep it as they are)."""
    from wmrslip.harness import tune
    from wmrslip.program import sampled

    t = tune.load_spec(SCEN / "tune_paper.toml")
    bounds = t.spec.sampled
    assert bounds is not None and bounds.period_ratio == 0.5
    g = load_gains(SCEN / "gains_tuned.toml")
    assert tune.rejection(g, bounds) is None
    a = sampled.analysis(g)
    assert a["holds"] and g.Ts / a["ts_critical"] <= bounds.period_ratio / 2
    assert a["radius_line"] < 1 and a["radius_circle"] < 1


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_tuned_meets_table_1(name):
    sc = load_scenario(SCEN / f"{name}_tuned.toml")
    assert (sc.gains.law, sc.gains.omega_source, sc.gains.wheel_limit) == (
        "composite", "gyro", 30.0)
    res = run_c(sc, trace=False)
    m = res.metrics
    assert res.completed and m["settling_time"] is not None
    assert m["settling_time"] <= TABLE_1[name]
    delays = [s["estimate_reentry_delay"] for s in m["switches"][1:]]
    assert delays and all(d is not None and d <= 10.0 for d in delays), delays
    assert m["wheel"]["peak"] <= 30.0 + 1e-9


def test_tuned_s_curve_converges_and_its_estimates_follow_the_sand():
    """The S-curve settles within Table 2's time, and the slip estimates re-enter 2 % after every
    sand switch but at most one (the tune spec's constraint: the first
    patch meets the initial transient, the last can come too close to the
    run's end): the speed prediction error sees what the yaw rate alone
    does not (the design before it: 34 of 34 never re-entered)."""
    res = run_c(load_scenario(SCEN / "paper_s_curve_tuned.toml"), trace=False)
    m = res.metrics
    assert res.completed and m["settling_time"] is not None
    assert m["settling_time"] <= TABLE_2
    delays = [s["estimate_reentry_delay"] for s in m["switches"][1:]]
    assert len(delays) > 20 and sum(d is None for d in delays) <= 1, delays


def test_tuned_s_curve_meets_the_bias_goal_two_seconds_after_a_switch():
    """Issue 11's goal on the S-curve with the tuned design, whose last sand
    patch begins 2 s before the run ends: the slip estimates are within
    1e-3 at the end of the run (and at the end of the last complete slip
    interval), e2 and the bias estimate too. The design before (trial 676)
    ended 9.7e-3 / 5.9e-3 off."""
    from wmrslip.harness import bias as HB

    sc = HB.configure(load_scenario(SCEN / "paper_s_curve_tuned.toml"),
                      Variant("composite", "bias"), HB.MEMS_GYRO_STD)
    r = HB.run(sc, HB.GOAL_BIAS, HB.MEMS_BIAS_WALK)
    assert 1.5 < r["since_last_switch"] < 2.5, r
    assert HB.goal_met(r), r
    assert HB.last_interval_met(r), r


def test_tuned_sweep_sample_tracking_settles():
    """The tuned design's tracking settles in >= 99 % of a sample of
    sweep_paper_tuned (the goal it was tuned for). Its slip estimates under
    that sweep's position noise (0-2 mm) are another matter: a run counts as
    converged only if they re-enter their band after every switch too, and
    the converged share can only be lower (the report gives both)."""
    spec, base = load_sweep_spec(SCEN / "sweep_paper_tuned.toml")
    spec = spec.model_copy(update={"runs": 150})
    jobs = sweep.jobs_for(spec, base)
    (combo,) = sweep.summarise(spec, jobs, sweep.execute(jobs, progress=False)[0])
    assert combo["share_tracking_settled"] >= 0.99, combo["share_tracking_settled"]
    assert combo["share_converged"] <= combo["share_tracking_settled"]


@pytest.mark.parametrize("name", sorted(TABLE_1))
def test_tuned_meets_the_bias_goal(name):
    """Issue 11's goal with the tuned design: a 0.05 rad/s gyro bias plus
    MEMS noise; final e2 and slip-estimate errors below 1e-3, the bias
    estimate within 1e-3 rad/s of the truth."""
    from wmrslip.harness import bias as HB

    sc = HB.configure(load_scenario(SCEN / f"{name}_tuned.toml"), Variant("composite", "bias"),
                      HB.MEMS_GYRO_STD)
    r = HB.run(sc, HB.GOAL_BIAS, HB.MEMS_BIAS_WALK)
    assert HB.goal_met(r), r


def test_tuned_bias_variant_keeps_the_share_under_an_uncalibrated_bias():
    """Issue 11's sweep goal on a sample of sweep_paper_tuned: the bias
    variant under a bias of up to 0.05 rad/s converges no less often than
    the plain observer without bias (the same draws)."""
    from wmrslip.harness import bias as HB

    cases = [c for c in HB.SWEEP_CASES if (c[0], c[1]) in (("plain", "no bias"),
                                                             ("bias", "uncalibrated"))]
    plain, biased = HB.sweep_shares(SCEN / "sweep_paper_tuned.toml", runs=150, cases=cases)
    assert biased["share_converged"] >= plain["share_converged"], (plain, biased)


def test_tuned_gains_meet_every_constraint_of_their_spec():
    """scenarios/gains_tuned.toml against scenarios/tune_paper.toml as a
    trial sees it: every constraint (Table 1 and 2, re-entry after the
    switches, the robust share, issue 11's goal over sweep_goal) holds."""
    from wmrslip.harness import tune

    t = tune.load_spec(SCEN / "tune_paper.toml")
    g = load_gains(SCEN / "gains_tuned.toml")
    summary = tune.evaluate(t, {k: getattr(g, k) for k in t.spec.parameters.ranges()}, None)
    assert any(c.sweep == "goal" for c in t.spec.constraints)
    for c in t.spec.constraints:
        value = tune.metric_value(summary[c.sweep], c.metric)
        assert c.violation(value) <= 0, (c, value)
