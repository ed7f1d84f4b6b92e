"""The update-law derivation reacts to the design: wrong laws are caught, a
changed control law changes the certificate, the composite law adds -gamma eps^2."""

import pytest
import sympy as sp

from wmrslip.design import invariant, symbols
from wmrslip.design.algebra import canonical, is_zero
from wmrslip.design.control import (
    composite_design,
    derive,
    paper_design,
    prediction_error,
    speed_prediction_error,
    vdot_under_laws,
)
from wmrslip.design.paper import eq21, update_law_20


def test_derived_laws_give_exact_certificate():
    der = derive(paper_design())
    vdot = vdot_under_laws(der.design, der.laws)
    assert is_zero(vdot - eq21())
    # Hand derivation: dahat_L = rho_L (v/2 - b w/4) (e1 - 2 sin e3/(b k2)), etc.
    rho_L, rho_R = der.design.gains[3], der.design.gains[4]
    by_hand_L = (
        rho_L
        * (symbols.v / 2 - symbols.b * symbols.w / 4)
        * (symbols.e1 - 2 * sp.sin(symbols.e3) / (symbols.b * symbols.k2))
    )
    by_hand_R = (
        rho_R
        * (symbols.v / 2 + symbols.b * symbols.w / 4)
        * (symbols.e1 + 2 * sp.sin(symbols.e3) / (symbols.b * symbols.k2))
    )
    assert is_zero(der.laws[0] - by_hand_L) and is_zero(der.laws[1] - by_hand_R)


def test_sign_flipped_law_is_detected():
    der = derive(paper_design())
    flipped = (-der.laws[0], der.laws[1])
    res = canonical(vdot_under_laws(der.design, flipped) - eq21())
    assert res != 0
    assert res.has(symbols.a_til_L) and not res.has(symbols.a_til_R)


def test_printed_law_20_fails_with_nonzero_residual():
    der = derive(paper_design())
    res = canonical(vdot_under_laws(der.design, update_law_20()) - eq21())
    assert res != 0 and res.has(sp.Symbol("e2", real=True))


def test_dropping_k3_changes_the_certificate():
    full = derive(paper_design())
    no_k3 = derive(paper_design(with_k3=False))
    coeffs = {label: c for label, c, _ in no_k3.certificate.terms}
    assert no_k3.certificate.found
    assert coeffs["e1"] == symbols.k1
    assert coeffs["sin(e3)"] == 0
    assert {label: c for label, c, _ in full.certificate.terms}[
        "sin(e3)"
    ] == symbols.k3 / symbols.k2
    assert is_zero(vdot_under_laws(no_k3.design, no_k3.laws) + symbols.k1 * symbols.e1**2)
    # The laws themselves do not depend on k3: it only enters the nominal part.
    assert all(is_zero(a - c) for a, c in zip(full.laws, no_k3.laws, strict=True))


def test_composite_certificate_adds_minus_gamma_eps_squared():
    der = derive(composite_design())
    eps, eps_v = prediction_error(), speed_prediction_error()
    target = eq21() - symbols.gamma * eps**2 - symbols.gamma_v * eps_v**2
    assert is_zero(vdot_under_laws(der.design, der.laws) - target)
    yaw = derive(composite_design(with_speed=False))
    assert is_zero(vdot_under_laws(yaw.design, yaw.laws) - (eq21() - symbols.gamma * eps**2))
    # each eps is linear in the estimation errors and vanishes with them
    for e in (eps, eps_v):
        assert is_zero(e.subs({symbols.a_til_L: 0, symbols.a_til_R: 0}))
        assert sp.Poly(e, symbols.a_til_L, symbols.a_til_R).total_degree() == 1
    # and together they see each estimate: their coefficient rows are independent
    rows = sp.Matrix(
        [[sp.diff(e, a) for a in (symbols.a_til_L, symbols.a_til_R)] for e in (eps, eps_v)]
    )
    assert sp.factor(rows.det()) != 0


def test_composite_invariant_set_trivial_where_paper_law_is_not():
    plain, comp = derive(paper_design()), derive(composite_design())
    for ref in ("straight", "circle"):
        assert not invariant.largest_invariant_set(plain, ref).trivial
        assert invariant.largest_invariant_set(plain, ref).equilibria
        assert invariant.largest_invariant_set(comp, ref).trivial


def test_paper_law_equilibrium_family_is_an_equilibrium_numerically():
    """Independent check of the LaSalle family: at e1 = e3 = 0, e2 = 0.1 and the
    family's estimates, the closed-loop vector field vanishes numerically."""
    from wmrslip.design.control import closed_loop_vector_field
    from wmrslip.design.symbols import v_r, w_r

    plain = derive(paper_design())
    inv = invariant.largest_invariant_set(plain, "circle")
    (sol,) = inv.solutions
    vals = {
        symbols.b: 0.5,
        symbols.k1: 2.0,
        symbols.k2: 6.0,
        symbols.k3: 3.0,
        symbols.a_L: 1.5,
        symbols.a_R: 2.0,
        sp.Symbol("v_r", positive=True): 0.5,
        w_r: 0.25,
        sp.Symbol("e2", real=True): 0.1,
    }
    point = {k: float(sp.sympify(x).subs(vals)) for k, x in sol.items()}
    field = closed_loop_vector_field(plain.design, plain.laws)
    for f in field.values():
        num = f.subs(v_r, sp.Symbol("v_r", positive=True)).subs(point).subs(vals)
        num = num.subs(plain.design.gains[3], 20.0).subs(plain.design.gains[4], 20.0)
        assert abs(float(num)) < 1e-12


@pytest.mark.parametrize("with_speed", [True, False])
def test_regressor_conditions_for_composite(with_speed):
    det = invariant.degeneracy_conditions(derive(composite_design(with_speed)))
    v_r = sp.Symbol("v_r", real=True)
    w_r = sp.Symbol("omega_r", real=True)
    det = det.subs(sp.Symbol("v_r", positive=True), v_r)
    # turning on the spot (v_r = 0, omega_r != 0) is degenerate only for the
    # yaw rate alone: it sees the estimates' difference, not each one
    assert (sp.simplify(det.subs({v_r: 0, w_r: 0.25, symbols.b: 0.5})) == 0) is (not with_speed)
    assert sp.simplify(det.subs(w_r, 2 * v_r / symbols.b)) == 0
    assert sp.simplify(det.subs(w_r, -2 * v_r / symbols.b)) == 0
    assert sp.simplify(det.subs({w_r: 0.25, v_r: 0.5, symbols.b: 0.5})) != 0
