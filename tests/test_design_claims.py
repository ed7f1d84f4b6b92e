"""Every claim the verifier makes, as a test, plus the outcomes we expect from
our own hand derivation of the paper (independent of the verifier's code)."""

import pytest
from wmrslip.design.config import load_gains
from wmrslip.design.verify import run_verification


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
#   velocities; Theorem 2 overlooks a family of equilibria.
HOLDS = ["reference.omega_r", "error_dynamics", "T", "wheel_map", "vdot_chain_rule",
         "observer_error", "observer_vdot", "vddot"]
ERRATA = ["T_inverse", "closed_loop", "vdot_substituted", "update_laws",
          "vdot_under_printed_laws", "e3_dot", "e3_ddot", "e3_from_estimate", "separation",
          "reference_line", "reference_circle", "theorem2"]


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
