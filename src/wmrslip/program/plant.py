"""The simulated plant: slip kinematics (4), wheel speeds held for one period.

Used by the harness (and the generated example) to move the robot between
samples. With the wheel speeds held over [0, h], (4) gives constant body
velocities v, omega, so the unicycle (3) has the closed-form solution
  theta(h) = theta + omega h,
  X(h) = X + v h sinc(omega h / 2) cos(theta + omega h / 2),
  Y(h) = Y + v h sinc(omega h / 2) sin(theta + omega h / 2),
derived and proved below (`exact_flow_residuals`): one sin/cos pair per
step. sinc(x) = sin(x)/x has a removable singularity at x = 0 (omega -> 0,
driving straight): below SINC_SERIES_THRESHOLD it is its Taylor polynomial
(`sinc_series`), whose truncation error is below half an ulp of 1 there
(`sinc_series_error_bound`); above, sin(x)/x, accurate to a few ulps.
The harness checks the step against CasADi's adaptive integrator.
"""

from functools import cache

import sympy as sp

from wmrslip.design.algebra import canonical
from wmrslip.design.model import body_velocity_a
from wmrslip.design.symbols import a_L, a_R, b, r
from wmrslip.program.step import Program, Step

_r = lambda names: tuple(sp.Symbol(n, real=True) for n in names.split())  # noqa: E731

PLANT_INPUTS = _r("omega_L omega_R a_L a_R")
PLANT_STATE = _r("X Y theta distance")
PLANT_PARAMS = _r("b r h")
PLANT_OUTPUT_NAMES = ("v", "omega")

# |x| below which sinc(x) is the polynomial: there the first omitted term,
# x^8 / 9!, is 1.8e-18 at most, below 2^-53 / 2 (half an ulp of 1).
SINC_SERIES_THRESHOLD = sp.Rational(3, 100)
SINC_SERIES_ORDER = 8  # terms up to x^6


def sinc_series(x):
    """Taylor polynomial of sin(x)/x about 0, up to x^(SINC_SERIES_ORDER - 2),
    derived by SymPy (not typed)."""
    return sp.horner(sp.series(sp.sin(x) / x, x, 0, SINC_SERIES_ORDER).removeO(), x)


def sinc_series_error_bound():
    """|sinc(x) - sinc_series(x)| <= |x|^8/9! for |x| < 1 (alternating series
    with decreasing terms); returned at the threshold, exact rational."""
    x = sp.Symbol("x")
    nxt = sp.series(sp.sin(x) / x, x, 0, SINC_SERIES_ORDER + 2).removeO() - sinc_series(x)
    return sp.Abs(nxt.subs(x, SINC_SERIES_THRESHOLD))


def sinc(x):
    """sinc as the generated C computes it: series near 0, sin(x)/x elsewhere."""
    return sp.Piecewise((sinc_series(x), sp.Abs(x) < SINC_SERIES_THRESHOLD),
                        (sp.sin(x) / x, True))


def closed_form_increment(v, w, theta0, h):
    """(dX, dY) over [0, h] of (3) with constant v, omega, in the sinc form
    (sinc written as sin(x)/x: the form the proof below differentiates)."""
    half = w * h / 2
    s = sp.sin(half) / half
    return v * h * s * sp.cos(theta0 + half), v * h * s * sp.sin(theta0 + half)


def exact_flow_residuals() -> tuple[sp.Expr, sp.Expr]:
    """The closed form solves (3): d/dh of (dX, dY) minus (v cos, v sin) of
    theta0 + omega h, in canonical form (both are 0 exactly). dX, dY vanish
    at h = 0 in the limit (sinc -> 1), checked by `sp.limit` in the tests.
    omega is written as 2 u / h after differentiating, so that the canonical
    form sees one angle u (and theta0) instead of omega h and omega h / 2."""
    v, w, th, h, u = sp.symbols("v omega theta0 h u", real=True)
    dX, dY = closed_form_increment(v, w, th, h)
    res = (sp.diff(dX, h) - v * sp.cos(th + w * h), sp.diff(dY, h) - v * sp.sin(th + w * h))
    return tuple(canonical(sp.expand(e.subs(w, 2 * u / h))) for e in res)


@cache
def build_plant() -> Step:
    S = {s.name: s for s in PLANT_INPUTS + PLANT_STATE + PLANT_PARAMS}
    vel = body_velocity_a(S["omega_L"], S["omega_R"], a_L, a_R)
    vel = vel.subs({a_L: S["a_L"], a_R: S["a_R"], b: S["b"], r: S["r"]})
    P = Program()
    # Each velocity as (its factor free of the wheel speeds) x (the rest):
    # the factor's divisions (by a_L a_R, b) then do not wait for the
    # controller's wheel speeds. A closed loop is one chain, step -> plant ->
    # step, and a division on it costs its whole latency (10 % of a batch run).
    speeds = (S["omega_L"], S["omega_R"])
    gain_v, rest_v = sp.factor(vel[0]).as_independent(*speeds, as_Add=False)
    gain_w, rest_w = sp.factor(vel[1]).as_independent(*speeds, as_Add=False)
    v = P.let("v_body", P.let("v_gain", gain_v) * rest_v)
    w = P.let("omega_body", P.let("omega_gain", gain_w) * rest_w)
    h = S["h"]
    half = P.let("half_turn", w * h / 2)
    # v h sinc(omega h / 2): the chord length of the arc driven in one period.
    chord = P.let("chord", v * h * sinc(half))
    mid = P.let("mid_heading", S["theta"] + half)
    nx = P.let("X_next", S["X"] + chord * sp.cos(mid))
    ny = P.let("Y_next", S["Y"] + chord * sp.sin(mid))
    nth = P.let("theta_next", S["theta"] + w * h)
    nd = P.let("distance_next", S["distance"] + sp.Abs(v) * h)
    P.check_declared(PLANT_INPUTS + PLANT_STATE + PLANT_PARAMS)
    return Step("plant", PLANT_INPUTS, PLANT_STATE, PLANT_PARAMS, tuple(P.assignments), 0, None,
                (("v", v), ("omega", w)),
                (("X", nx), ("Y", ny), ("theta", nth), ("distance", nd)))
