"""Every claim the verifier makes, as a test, plus the outcomes we expect from
our own hand derivation of the paper (independent of the verifier's code)."""

import pytest

from wmrslip.config.gains import load_gains
from wmrslip.verification import run_verification


@pytest.fixture(scope="module")
def claims():
    return {c["id"]: c for c in run_verification(load_gains())["claims"]}


def _design_ids():
    return [c["id"] for c in run_verification(load_gains())["claims"] if c["origin"] == "design"]


@pytest.mark.parametrize("cid", _design_ids())
def test_design_claim_holds(claims, cid):
    c = claims[cid]
    assert c["holds"], f"{cid}: {c['statement']}\nresidual: {c['residual']}"
    assert c["residual"] == "0"


# Printed equations that are right (by hand): (6), (9), (11), (15), (18), (25),
# (27), (32). Printed equations that are wrong, and why:
#   (12) T^-1 mistyped; (16) misplaced bracket and ahat_R for a_R; (19) ahat_k
#   where dahat_k belongs; (20) keeps e1 e2 terms that cancel against e2 e2-dot;
#   (21) therefore fails under (20); (33) ignores slip in omega; (34) drops
#   v_r-dot; text after (30) flips the sign of e3; Remark 3 assumes the observer
#   sees the true velocities; Sec. VI-A trajectories contradict the stated
#   velocities; Theorem 2 overlooks a family of equilibria, and its design
#   (observer fed the commanded omega, Remark 3) is not even locally stable at
#   the converged motion under slip: the sampled loop's radius exceeds 1 at
#   every period (sampled.schur_stable, origin paper for the paper's law).
HOLDS = ["reference.omega_r", "error_dynamics", "T", "wheel_map", "vdot_chain_rule",
         "observer_error", "observer_vdot", "vddot"]
ERRATA = ["T_inverse", "closed_loop", "vdot_substituted", "update_laws",
          "vdot_under_printed_laws", "e3_dot", "e3_ddot", "e3_from_estimate", "separation",
          "reference_line", "reference_circle", "theorem2", "sampled.schur_stable"]


@pytest.mark.parametrize("cid", HOLDS)
def test_printed_equation_that_holds(claims, cid):
    assert claims[cid]["origin"] == "paper"
    assert claims[cid]["holds"] and claims[cid]["residual"] == "0"


@pytest.mark.parametrize("cid", ERRATA)
def test_printed_equation_that_fails(claims, cid):
    assert claims[cid]["origin"] == "paper"
    assert not claims[cid]["holds"]
    assert claims[cid]["residual"] not in ("", "0")


def test_printed_law_residual_is_the_uncancelled_e1_e2_terms(claims):
    res = claims["update_laws"]["residual"]
    assert "e1*e2" in res and "sin" not in res


def test_every_encoded_equation_is_reported(claims):
    eqs = {c["paper_eq"] for c in claims.values()}
    for eq in ("(9)", "(11)", "(12)", "(15)", "(16)", "(19)", "(20)", "(21)", "(25)", "(27)",
               "(33)", "Theorem 2"):
        assert eq in eqs


def test_theorem2_names_the_equilibria(claims):
    c = claims["theorem2"]
    assert "free: e2" in c["residual"] and "straight" in c["residual"]
    assert "circle" in c["residual"]


def test_errata_do_not_fail_the_run():
    assert run_verification(load_gains())["ok"] is True


def _recursion_peak(mu, steps=400):
    """|x| after `steps` of x_(k+1) = x_k - mu x_(k-1), from x_0 = x_1 = 1."""
    x0, x1 = 1.0, 1.0
    for _ in range(steps):
        x0, x1 = x1, x1 - mu * x0
    return max(abs(x0), abs(x1))


@pytest.mark.parametrize("mu,decays", [(0.2, True), (0.9, True), (1.1, False), (3.0, False)])
def test_discrete_condition_matches_the_recursion(claims, mu, decays):
    """composite.discrete_condition (Jury, exact) against the recursion it
    is about, iterated: it decays for mu < 1 and grows beyond."""
    assert claims["composite.discrete_condition"]["holds"]
    assert (_recursion_peak(mu) < 1e-6) == decays


def test_prediction_rate_at_random_points():
    """The eigenvalues of control.prediction_rate's M, evaluated from its
    pieces (W from the derivation, c from the prediction errors) at random
    points, against the closed forms typed here from the README: real and
    <= 0, summing to -(gamma/b^2 + gamma_v/4) (rho_L (v - b w/2)^2 / a_L +
    rho_R (v + b w/2)^2 / a_R); one of them 0 when gamma_v = 0."""
    import random

    import numpy as np

    from wmrslip.design.control import prediction_rate
    from wmrslip.design.symbols import a_L, a_R, b, gamma, gamma_v, rho_L, rho_R, v, w

    p = prediction_rate()
    rnd = random.Random(5)
    for i in range(40):
        at = {gamma: rnd.uniform(0.01, 5), gamma_v: 0.0 if i % 2 else rnd.uniform(0.01, 5),
              rho_L: rnd.uniform(0.1, 100), rho_R: rnd.uniform(0.1, 100),
              a_L: rnd.uniform(1, 5), a_R: rnd.uniform(1, 5),
              b: rnd.uniform(0.1, 1), v: rnd.uniform(-3, 3), w: rnd.uniform(-10, 10)}
        eig = np.linalg.eigvals(np.array(p.matrix.subs(at).evalf(), dtype=float))
        g, gv, rl, rr, aL, aR, bb, vv, ww = (at[s] for s in (gamma, gamma_v, rho_L, rho_R,
                                                             a_L, a_R, b, v, w))
        trace = -(g / bb**2 + gv / 4) * (rl * (vv - bb * ww / 2) ** 2 / aL
                                          + rr * (vv + bb * ww / 2) ** 2 / aR)
        scale = abs(trace)
        assert np.all(np.abs(eig.imag) < 1e-9 * scale) and np.all(eig.real < 1e-9 * scale)
        assert eig.real.sum() == pytest.approx(trace, rel=1e-9)
        if gv == 0.0:
            assert min(abs(eig.real)) < 1e-9 * scale


@pytest.mark.parametrize("mu", [0.99, 1.01])
def test_adaptation_sample_period_claim_at_its_threshold(mu):
    """gains.adaptation_sample_period holds just below mu = 1 and fails just
    above, with mu = Ts gamma r^2 w_lim^2 (rho_L + rho_R) / (b^2 a_min^3)
    (both wheels at the limit, a_k = ahat_k = a_min), and names the keys."""
    import dataclasses

    g = dataclasses.replace(load_gains(), law="composite", wheel_limit=30.0)
    unit = g.Ts * g.r**2 * 30.0**2 * (g.rho_L + g.rho_R) / (g.b**2 * g.a_min**3)
    g = dataclasses.replace(g, gamma=mu / unit)
    (c,) = [c for c in run_verification(g, "g")["claims"]
            if c["id"] == "gains.adaptation_sample_period"]
    assert c["holds"] == (mu < 1), c
    assert f"{mu:.4g}" in (c["statement"] if mu < 1 else c["residual"])
    if mu > 1:
        assert "gamma" in c["residual"] and "wheel_limit" in c["residual"]


def test_the_ekf_arc_claim_fails_for_a_chord_along_the_initial_heading(monkeypatch):
    """ekf.prediction_is_the_exact_arc can fail: with the chord laid along
    the period's initial heading instead of its middle one (a first-order
    prediction), the residual is not 0."""
    from wmrslip.program import ekf
    from wmrslip.verification import ekf_claims

    real = ekf.process_statements

    def first_order():
        stmts, f, gyro = real()
        stmts = tuple((s, ekf.STATE[2] if s == ekf.MID_HEADING else e) for s, e in stmts)
        return stmts, f, gyro
    assert {c.id: c.holds for c in ekf_claims()}["ekf.prediction_is_the_exact_arc"]
    monkeypatch.setattr(ekf, "process_statements", first_order)
    (c,) = [c for c in ekf_claims() if c.id == "ekf.prediction_is_the_exact_arc"]
    assert not c.holds and c.residual != "0"
