"""The closed-form plant step (design.plant): exact proof that it solves the
unicycle (3) with held body velocities, the sinc series' error bound, and
the generated C at and around the singular point omega = 0 against the
exact solution in 50-digit arithmetic."""

import math

import mpmath
import pytest
import sympy as sp

from wmrslip.codegen.ctypes_api import load_plant_library
from wmrslip.program import plant


def test_closed_form_solves_the_unicycle_exactly():
    assert plant.exact_flow_residuals() == (0, 0)


def test_closed_form_starts_at_the_initial_pose():
    v, w, th, h = sp.symbols("v omega theta0 h", real=True)
    dX, dY = plant.closed_form_increment(v, w, th, h)
    assert sp.limit(dX, h, 0) == 0 and sp.limit(dY, h, 0) == 0


def test_sinc_series_error_below_half_an_ulp():
    bound = plant.sinc_series_error_bound()
    assert bound < sp.Rational(1, 2**54)
    x = sp.Symbol("x")
    # The polynomial is the Taylor polynomial of sin(x)/x (not a typed copy).
    assert sp.expand(plant.sinc_series(x) - sp.series(sp.sin(x) / x, x, 0, 8).removeO()) == 0


def _exact(inputs, state, params):
    """The closed form in 50-digit arithmetic (with sinc's limit at 0)."""
    with mpmath.workdps(50):
        wl, wr, aL, aR = (mpmath.mpf(inputs[k]) for k in ("omega_L", "omega_R", "a_L", "a_R"))
        b, r, h = (mpmath.mpf(params[k]) for k in ("b", "r", "h"))
        v = r / 2 * (wr / aR + wl / aL)
        w = r / b * (wr / aR - wl / aL)
        x = w * h / 2
        s = mpmath.mpf(1) if x == 0 else mpmath.sin(x) / x
        th = mpmath.mpf(state["theta"])
        return (float(state["X"] + v * h * s * mpmath.cos(th + x)),
                float(state["Y"] + v * h * s * mpmath.sin(th + x)),
                float(th + w * h))


@pytest.mark.parametrize("half_turn", [0.0, 1e-300, 1e-9, 0.02999, 0.03, 0.03001, 0.5, -0.03])
def test_generated_plant_at_and_around_the_singular_point(half_turn):
    lib = load_plant_library()
    params = {"b": 0.5, "r": 0.125, "h": 0.001}
    # omega_R chosen so that omega h / 2 = half_turn with omega_L = 10, equal slip.
    a = 1.25
    omega_R = 10.0 + half_turn * 2 / params["h"] * params["b"] / params["r"] * a
    inputs = {"omega_L": 10.0, "omega_R": omega_R, "a_L": a, "a_R": a}
    state = {"X": 1.5, "Y": -2.0, "theta": 0.7, "distance": 3.0}
    _, nxt = lib.step_dicts(inputs, state, params)
    X, Y, th = _exact(inputs, state, params)
    for got, want in ((nxt["X"], X), (nxt["Y"], Y), (nxt["theta"], th)):
        assert math.isfinite(got)
        assert abs(got - want) <= 4e-16 * max(1.0, abs(want))


def test_straight_line_step_is_exact():
    """omega = 0 exactly (the series branch): X += v h cos(theta)."""
    lib = load_plant_library()
    params = {"b": 0.5, "r": 0.125, "h": 0.001}
    inputs = {"omega_L": 8.0, "omega_R": 8.0, "a_L": 1.0, "a_R": 1.0}
    state = {"X": 0.0, "Y": 0.0, "theta": 0.3, "distance": 0.0}
    out, nxt = lib.step_dicts(inputs, state, params)
    assert out["omega"] == 0.0 and nxt["theta"] == 0.3
    assert nxt["X"] == pytest.approx(1.0 * 1e-3 * math.cos(0.3), rel=1e-15)
    assert nxt["Y"] == pytest.approx(1.0 * 1e-3 * math.sin(0.3), rel=1e-15)
