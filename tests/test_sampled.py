"""Sampled-data stability (program/sampled.py): the reduced map is the loop
that runs, its Jacobian is its derivative, the radius bound is rigorous,
and the critical period Ts* separates convergence from divergence in the
C loop; the claim in verify, generate's refusal, the tuner's margins."""

import math

import numpy as np
import pytest
import sympy as sp

from wmrslip.cli.main import main
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.design.control import TRACKING_S, tracking_polynomial
from wmrslip.design.symbols import k1, k2, k3, v_r, w_r
from wmrslip.harness.sim import run_c
from wmrslip.paths import PAPER_GAINS, SCENARIOS
from wmrslip.program import sampled
from wmrslip.program.evaluate import compiled_plant, compiled_step
from wmrslip.program.step import Variant

TUNED = SCENARIOS / "gains_tuned.toml"


def _reduced(g, names, k, x, state, gyro, ref):
    """The reduced coordinates of the running loop at sample k, computed
    here from their definition (the reference's frame at sample k)."""
    xr, yr, thr = ref(k)
    c, s = math.cos(thr), math.sin(thr)

    def rot(a, b):
        return c * a + s * b, -s * a + c * b

    p1, p2 = rot(x["X"] - xr, x["Y"] - yr)
    q3, q4 = rot(state["alpha"] + g.L * x["X"], state["beta"] + g.L * x["Y"])
    d1, d2 = rot(x["X"] - state["X_prev"], x["Y"] - state["Y_prev"])
    vals = {"p1": p1, "p2": p2, "phi": x["theta"] - thr, "q3": q3, "q4": q4,
            "a_hat_L": state["a_hat_L"], "a_hat_R": state["a_hat_R"],
            "b_hat": state.get("b_hat", 0.0), "d1": d1, "d2": d2, "v_prev": state["v_prev"],
            "omega_prev": state["omega_prev"], "gyro": gyro}
    vals["cos_theta_hat_prev"], vals["sin_theta_hat_prev"] = rot(state["cos_theta_hat_prev"],
                                                                 state["sin_theta_hat_prev"])
    return np.array([vals[n] for n in names])


@pytest.mark.parametrize("gains_file, law, weight", [
    (TUNED, None, 1.0), (PAPER_GAINS, None, 1.0), (PAPER_GAINS, "composite", 1.0),
    (TUNED, None, 0.3)])
def test_reduced_map_is_the_loop_that_runs(gains_file, law, weight):
    """300 samples of the Python evaluation of the step and the plant, off
    the converged motion (heading guess, estimates and slip all wrong, the
    gyro reading the last period's true yaw rate): the reduced map sends
    each sample's coordinates to the next's (an independent assembly of
    the same loop: sim.run_python's order); with fixes read as they are
    and weighted against the prediction (fix_weight)."""
    g = load_gains(gains_file).replace(fix_weight=weight)
    if law:
        g = g.replace(law=law)
    step, plant = compiled_step(Variant.of(g)), compiled_plant()
    _, config = step.configure(g.step_params())
    v_r, w_r, aL, aR = 0.7, 0.6, 1.3, 1.6

    def ref(k):  # (5) with constant v_r, omega_r from (1, 2), heading 0.4
        th = 0.4 + w_r * k * g.Ts
        return (1 + v_r / w_r * (math.sin(th) - math.sin(0.4)),
                2 - v_r / w_r * (math.cos(th) - math.cos(0.4)), th)

    _, state = step.init(config, 1.2, 1.7, 0.6, 1.1, 1.9)
    x = {"X": 1.2, "Y": 1.7, "theta": 0.5, "distance": 0.0}
    prog = sampled.program(Variant.of(g))
    names = [s.name for s in prog.map.state]
    p = {**sampled.parameters(g, v_r, w_r), "a_L": aL, "a_R": aR}
    gyro, worst = 0.0, 0.0
    for k in range(300):
        xi = _reduced(g, names, k, x, state, gyro, ref)
        xr, yr, thr = ref(k)
        inputs = {"X": x["X"], "Y": x["Y"], "x_ref": xr, "y_ref": yr,
                  "cos_theta_ref": math.cos(thr), "sin_theta_ref": math.sin(thr),
                  "v_ref": v_r, "omega_ref": w_r, "omega_gyro": gyro,
                  "fix_valid": 1.0, "fix_age": 0.0}
        status, out, state = step(inputs, state, config)
        assert status >= 0
        _, y, x = plant({"omega_L": out["omega_L"], "omega_R": out["omega_R"],
                         "a_L": aL, "a_R": aR}, x, {"b": g.b, "r": g.r, "h": g.Ts})
        gyro = y["omega"]
        _, nxt = prog.values(xi, p)
        worst = max(worst, float(np.max(np.abs(np.array(nxt) - _reduced(
            g, names, k + 1, x, state, gyro, ref)))))
    assert worst < 1e-12, worst


def test_symbolic_jacobian_against_finite_differences():
    """The chain rule through the code against central differences of the
    map itself, at the converged motion and at a random point off it."""
    g = load_gains(TUNED)
    prog = sampled.program(Variant.of(g))
    p = sampled.parameters(g, 0.8, 1.2)
    eq = sampled.equilibrium(prog, p)
    rng = np.random.default_rng(3)
    for x in (eq.x, eq.x + rng.normal(0, 1e-3, len(eq.x))):
        vals, _ = prog.values(x, p)
        mode = prog.mode_at(vals)
        _, J = mode.floats([*x, *(p[s.name] for s in prog.map.params)])
        fd = np.zeros_like(eq.jacobian)
        for j in range(len(x)):
            d = 1e-7 * (1 + abs(x[j]))
            hi, lo = x.copy(), x.copy()
            hi[j] += d
            lo[j] -= d
            fd[:, j] = (np.array(prog.values(hi, p)[1]) - np.array(prog.values(lo, p)[1])) / (2 * d)
        assert np.max(np.abs(np.array(J) - fd)) < 1e-5 * (1 + np.max(np.abs(fd)))


@pytest.mark.parametrize("name, J", [
    ("rotation", 0.9 * np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3),
                                                                     math.cos(0.3)]])),
    ("jordan at 0 beside a pair", np.array([[0.0, 5.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                                            [0.0, 0.0, 0.5, -0.7], [0.0, 0.0, 0.7, 0.5]])),
    ("non-normal", np.array([[0.999, 40.0], [0.0, 0.2]])),
])
def test_radius_bound_is_an_upper_bound_and_tight(name, J):
    """Matrices whose spectral radius is known in closed form: the bound is
    above it, and within 1e-9 (an interval matrix of one point)."""
    true = max(abs(np.linalg.eigvals(J)))
    best = min(sampled.radius_bound(sampled.IMat(np.linalg.matrix_power(J, k)),
                                    np.linalg.matrix_power(J, k), split) ** (1 / k)
               for k in (1, 2) for split in (False, True))
    assert true <= best <= true * (1 + 1e-9) + 1e-12, (name, true, best)


def test_radius_bound_covers_the_interval():
    """Every matrix of an interval matrix: its radius lies below the bound."""
    J = np.array([[0.6, 0.3], [-0.3, 0.6]])
    box = sampled.IMat(J - 1e-4, J + 1e-4)
    bound = sampled.radius_bound(box, J)
    rng = np.random.default_rng(0)
    for _ in range(200):
        A = J + rng.uniform(-1e-4, 1e-4, J.shape)
        assert max(abs(np.linalg.eigvals(A))) <= bound


def test_certified_bound_brackets_the_float_radius():
    g = load_gains(TUNED)
    prog = sampled.program(Variant.of(g))
    p = sampled.parameters(g, 0.5, 0.25)
    eq = sampled.equilibrium(prog, p)
    cert = sampled.certify(prog, p, eq)
    assert cert.radius_upper is not None, cert.why
    assert eq.radius <= cert.radius_upper <= eq.radius + 1e-6


def _near_converged(sc, Ts, duration):
    """sc's reference at Ts, started near its converged motion: on the
    reference with 1 cm and 0.01 rad off, the estimates 0.01 and 0.02 above
    the true slip (sampled.slip, held for the whole run)."""
    aL, aR = sampled.slip(sc.gains)
    ref = sc.reference
    return (sc.with_slip({"kind": "time", "a_L": [[0.0, aL]], "a_R": [[0.0, aR]]})
            .with_initial(X=ref["x0"] + 0.01, Y=ref["y0"] - 0.01, theta=ref["theta0"] + 0.01,
                          heading_guess=ref["theta0"], a_hat_L=aL + 0.01, a_hat_R=aR + 0.02)
            .with_run(Ts=Ts, duration=duration))


def _settled(res) -> float:
    """How much the run still moves over its last 10 %: the spread of the
    distance to the reference and of both estimates (inf if it stopped)."""
    if not res.completed:
        return math.inf
    n = len(res.t)
    tail = slice(int(0.9 * n), n)
    d = np.hypot(res.col("X") - res.col("x_ref"), res.col("Y") - res.col("y_ref"))[tail]
    return float(max(np.ptp(d), np.ptp(res.col("a_hat_L")[tail]),
                     np.ptp(res.col("a_hat_R")[tail])))


@pytest.mark.parametrize("scenario, law", [("paper_line_tuned", None), ("paper_circle_tuned", None),
                                           ("paper_line", "composite"),
                                           ("paper_circle", "composite")])
def test_the_critical_period_separates_convergence_from_divergence(scenario, law):
    """The C loop started near the converged motion of the scenario's
    reference: at 0.9 Ts* it settles (nothing moves by 1e-6 over the last
    tenth of 200 s); at 1.1 Ts* it does not (it oscillates by more than 1e-3,
    held bounded only by the projection, or leaves). The tuned design and
    the paper's gains with the composite law."""
    sc = load_scenario(SCENARIOS / f"{scenario}.toml", allow_unstable_ts=True)
    if law:
        sc = sc.with_run(law=law)
    g, ref = sc.gains, sc.reference
    prog = sampled.program(Variant.of(g))
    eq = sampled.equilibrium(prog, sampled.parameters(g, ref["v_r"], ref["omega_r"]))
    assert eq.radius < 1
    ts = sampled.critical_period(prog, g, ref["v_r"], ref["omega_r"], True)
    assert g.Ts < ts < 1
    assert _settled(run_c(_near_converged(sc, 0.9 * ts, 200.0))) < 1e-6
    assert _settled(run_c(_near_converged(sc, 1.1 * ts, 200.0))) > 1e-3


def test_the_papers_design_does_not_settle_at_any_period():
    """The paper's gains file (derived law, observer fed the commanded
    omega): the sampled claim finds the radius above 1 at every period
    (Ts* = 0, the continuous loop itself: Theorem 2's erratum); in the C
    loop, from near the converged motion of the line, the estimates leave
    it at 1 ms and at 0.1 ms alike."""
    sc = load_scenario(SCENARIOS / "paper_line.toml")
    g, ref = sc.gains, sc.reference
    prog = sampled.program(Variant.of(g))
    for Ts in (g.Ts, g.Ts / 10):
        eq = sampled.equilibrium(prog, sampled.parameters(g, ref["v_r"], 0.0, Ts))
        assert eq.radius > 1
    assert sampled.critical_period(prog, g, ref["v_r"], 0.0, False) == 0.0
    aL, aR = sampled.slip(g)
    for Ts in (g.Ts, g.Ts / 10):
        res = run_c(_near_converged(sc, Ts, 100.0))
        off = max(abs(res.col("a_hat_L")[-1] - aL), abs(res.col("a_hat_R")[-1] - aR))
        assert not res.completed or off > 0.1, (Ts, off)


def test_verify_reports_the_sampled_claim_and_figures(capsys):
    assert main(["verify", "--gains", str(TUNED)]) == 0
    out = capsys.readouterr().out
    lines = dict(x.split("=", 1) for x in out.splitlines() if x.startswith(("sampled_", "ts_")))
    assert set(lines) == {"sampled_radius_tuned_line", "sampled_radius_tuned_circle",
                          "ts_critical_tuned", "ts_ratio_tuned", "ts_lambda_tuned",
                          "sampled_slowest_rate_tuned"}
    assert 0 < float(lines["sampled_radius_tuned_line"]) < 1
    assert 0 < float(lines["sampled_radius_tuned_circle"]) < 1
    Ts = load_gains(TUNED).Ts
    assert float(lines["ts_critical_tuned"]) >= 2 * Ts
    assert float(lines["ts_ratio_tuned"]) == pytest.approx(Ts / float(lines["ts_critical_tuned"]),
                                                           rel=1e-6)
    assert float(lines["ts_lambda_tuned"]) > 0.1  # the composite terms at the wheel limit
    # the radius is that of the slowest mode: exp(-T_s rate), certified from above
    slowest = math.exp(-Ts * float(lines["sampled_slowest_rate_tuned"]))
    radius = max(float(lines["sampled_radius_tuned_line"]),
                 float(lines["sampled_radius_tuned_circle"]))
    assert slowest <= radius <= slowest + 1e-6
    assert "slowest modes, at the line v_r = 0.1 m/s" in out
    assert "holds    -          design sampled.schur_stable" in out
    # the composite terms at the wheel limit: T_s |lambda| = 0.49
    assert "the continuous certificate does not cover this design at this T_s" in out


def test_verify_reports_the_papers_sampled_claim_as_an_erratum(capsys):
    assert main(["verify", "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    (c,) = [c for c in doc["claims"] if c["id"] == "sampled.schur_stable"]
    assert c["origin"] == "paper" and c["paper_eq"] == "Theorem 2" and not c["holds"]
    assert "Ts* = 0" in c["statement"]
    st = doc["sampled"]["stiffness"]
    assert st["covered"] and st["ts_lambda"] <= 0.1


def _fast_adaptation(tmp_path):
    """The tuned gains with rho_L = rho_R = 400, gamma = 0.5: every
    condition generate checked before holds (the sign conditions, the
    observers' Euler bounds), but the composite terms adapt so fast that
    Ts* (0.66 ms) is below the 1 ms period."""
    g = load_gains(TUNED)
    text = TUNED.read_text()
    for key, val in (("rho_L", 400.0), ("rho_R", 400.0), ("gamma", 0.5)):
        text = text.replace(f"{key} = {getattr(g, key)!r}", f"{key} = {val!r}")
    path = tmp_path / "g.toml"
    path.write_text(text)
    assert load_gains(path).rho_L == 400.0
    return path


def test_generate_refuses_a_period_above_the_critical_one(tmp_path, capsys):
    gains = _fast_adaptation(tmp_path)
    assert main(["generate", "--gains", str(gains), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not Schur stable" in err[0] and "[sampling] Ts = 0.001" in err[0]
    assert "Ts* = 0.00066" in err[0]
    assert not (tmp_path / "gen").exists()
    assert main(["verify", "--gains", str(gains)]) == 1
    assert "FAILS    -          design sampled.schur_stable" in capsys.readouterr().out


def test_generate_says_but_does_not_refuse_a_loop_unstable_at_every_period(tmp_path, capsys):
    """The paper's gains file: its converged motions are unstable at every
    period (Ts* = 0, not the period's doing): generated, with one warning."""
    assert main(["generate", "--out", str(tmp_path / "gen")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "unstable at every period" in err[0]
    assert (tmp_path / "gen" / "double" / "wmr.c").exists()


def test_margin_screen_agrees_with_the_analysis():
    """tune's screen (floats, one point per reference) against the full
    analysis: Ts* of the tuned gains is above 2 T_s, below 30 T_s."""
    g = load_gains(TUNED)
    ts = sampled.analysis(g)["ts_critical"]
    assert sampled.margin_failure(g, period_ratio=0.5) is None
    # period_ratio = T_s / (the period screened): 0.99 Ts* passes, 1.01 Ts* fails
    assert sampled.margin_failure(g, period_ratio=g.Ts / (0.99 * ts)) is None
    assert "Ts* <" in sampled.margin_failure(g, period_ratio=g.Ts / (1.01 * ts))
    assert "sampled radius" in sampled.margin_failure(g, radius=0.999)


def test_tracking_polynomial_is_the_linearisation_of_9_under_10():
    """Derived from (16) under (10); against the Jacobian of the error
    dynamics (9) worked by hand at e = 0, exact estimates: e1' = -k1 e1 +
    omega_r e2, e2' = -omega_r e1 + v_r e3, e3' = -k2 v_r e2 - k3 e3."""
    by_hand = sp.Matrix([[-k1, w_r, 0], [-w_r, 0, v_r], [0, -k2 * v_r, -k3]])
    assert sp.expand(tracking_polynomial() - by_hand.charpoly(TRACKING_S).as_expr()) == 0
    s = TRACKING_S
    assert sp.expand(tracking_polynomial().subs(w_r, 0)
                     - (s + k1) * (s**2 + k3 * s + k2 * v_r**2)) == 0


@pytest.mark.parametrize("gains_file", [TUNED, SCENARIOS / "gains_gnss.toml"])
@pytest.mark.parametrize("k2_scale", [1.0, 3.0])
def test_the_sampled_loop_has_the_tracking_loops_slow_mode(gains_file, k2_scale):
    """At the slowest line of the envelope the sampled linearisation (step
    and exact plant, every state) has a mode at the continuous tracking
    loop's slow root, k2 v_r^2 / k3 to first order, and it moves with k2
    as that root does: the report's slow modes name what they move."""
    g0 = load_gains(gains_file)
    prog = sampled.program(Variant.of(g0))
    g = g0.replace(k2=g0.k2 * k2_scale)
    v = g.reference_speed[0]
    eq = sampled.equilibrium(prog, sampled.parameters(g, v, 0.0))
    modes = sampled.slow_modes(prog, eq, g.Ts, count=8)
    rates = [m["rate"] for m in modes]
    assert rates == sorted(rates)
    assert modes[0]["rate"] == pytest.approx(-math.log(eq.radius) / g.Ts, rel=1e-9)
    want = sampled.tracking_rate(g, v, 0.0)
    assert want == pytest.approx((g.k3 - math.sqrt(g.k3**2 - 4 * g.k2 * v**2)) / 2, rel=1e-9)
    near = min(modes, key=lambda m: abs(m["rate"] - want))
    assert near["rate"] == pytest.approx(want, rel=0.05)
    assert "heading" in near["parts"] and "z_hat" in near["parts"]


def test_the_tuned_designs_slowest_modes_are_its_slip_estimates():
    """What holds the tuned design's radius near 1 at v_r = 0.1 m/s: the
    slip estimates (each wheel's mode moves its own estimate most), then
    the tracking loop's slow root."""
    a = sampled.analysis(load_gains(TUNED))
    row = a["slowest"]
    assert (row["kind"], row["v_r"], row["omega_r"]) == ("line", 0.1, 0.0)
    first, second, third = row["slow_modes"]
    assert {first["parts"][0], second["parts"][0]} == {"a_hat_L", "a_hat_R"}
    assert third["rate"] == pytest.approx(row["tracking_rate"], rel=0.05)
    assert a["radius_line"] >= math.exp(-load_gains(TUNED).Ts * first["rate"])
