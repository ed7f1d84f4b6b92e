"""Independent numeric checks of the symbolic machinery: integrate the closed
loop from random states and compare the symbolic V-dot with a finite-difference
derivative of V along the trajectory; evaluate identities at random points."""

import numpy as np
import pytest
import sympy as sp

from wmrslip.design import observer, symbols
from wmrslip.design.control import (
    closed_loop_vector_field,
    composite_design,
    derive,
    paper_design,
    vdot_under_laws,
)

NUM = {
    symbols.b: 0.5,
    symbols.k1: 2.0,
    symbols.k2: 6.0,
    symbols.k3: 3.0,
    symbols.rho_L: 20.0,
    symbols.rho_R: 20.0,
    symbols.gamma: 0.5,
    symbols.gamma_v: 0.3,
    symbols.a_L: 1.5,
    symbols.a_R: 2.0,
    symbols.v_r: 0.5,
    symbols.w_r: 0.25,
}
STATE = (symbols.e1, symbols.e2, symbols.e3, symbols.a_til_L, symbols.a_til_R)


def _rk4(f, x, h):
    k1_ = f(x)
    k2_ = f(x + h / 2 * k1_)
    k3_ = f(x + h / 2 * k2_)
    k4_ = f(x + h * k3_)
    return x + h / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)


@pytest.mark.parametrize("design", [paper_design(), composite_design()], ids=lambda d: d.name)
def test_vdot_matches_finite_difference_along_trajectories(design):
    der = derive(design)
    field = closed_loop_vector_field(design, der.laws)
    f = sp.lambdify([STATE], [field[x].subs(NUM) for x in STATE], "numpy")
    V = sp.lambdify([STATE], design.lyapunov.subs(NUM), "numpy")
    cert = sp.lambdify(
        [STATE],
        sp.sympify(der.certificate.form())
        .subs({symbols.v: design.velocity_law[0], symbols.w: design.velocity_law[1]})
        .subs(NUM),
        "numpy",
    )
    rng = np.random.default_rng(7)
    h = 1e-4
    for _ in range(5):
        x = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-2, 2), *rng.uniform(-0.3, 0.3, 2)])
        for _ in range(200):  # march, then compare at the current point
            x = _rk4(lambda s: np.array(f(s)), x, 1e-3)
        fwd = _rk4(lambda s: np.array(f(s)), x, h)
        bwd = _rk4(lambda s: np.array(f(s)), x, -h)
        fd = (V(fwd) - V(bwd)) / (2 * h)
        assert fd == pytest.approx(cert(x), rel=1e-6, abs=1e-9)
        assert cert(x) <= 0


def test_certificate_at_random_points():
    der = derive(composite_design())
    lhs = vdot_under_laws(der.design, der.laws)
    rhs = der.certificate.form()
    syms = sorted((lhs - rhs).free_symbols, key=str)
    fn = sp.lambdify(syms, lhs - rhs, "numpy")
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.2, 2.0, size=(len(syms), 1000))
    assert np.max(np.abs(fn(*pts))) < 1e-10


def test_observer_euler_bound_is_sharp():
    Ts, A, _, bound = observer.euler_contraction_bound()
    vals = {symbols.L: 1.2, symbols.v: 0.5, symbols.w: 0.25}
    tmax = float(bound.subs(vals))
    An = np.array(A.subs(vals), dtype=float)
    for factor, contracts in ((0.99, True), (1.01, False)):
        M = np.eye(2) + factor * tmax * An
        assert (np.linalg.norm(M, 2) < 1) == contracts


def test_observer_vdot_with_mismatch_at_random_points():
    dv, dw = 0.3, -0.2
    expr = observer.vdot_observer(symbols.v + dv, symbols.w + dw)
    theta = sp.Function("theta", real=True)(sp.Symbol("t", real=True))
    rng = np.random.default_rng(5)
    for _ in range(50):
        z3t, z4t, th, vv, ww, LL = rng.uniform(-1, 1, 6)
        z3h, z4h = np.cos(th) - z3t, np.sin(th) - z4t
        expect = (
            -LL * vv * (z3t**2 + z4t**2)
            + dw * (z3t * z4h - z4t * z3h)
            + LL * dv * (z3t * z3h + z4t * z4h)
        )
        got = float(
            expr.subs(
                {
                    theta: th,
                    symbols.z3_til: z3t,
                    symbols.z4_til: z4t,
                    symbols.v: vv,
                    symbols.w: ww,
                    symbols.L: LL,
                }
            )
        )
        assert got == pytest.approx(expect, abs=1e-12)
