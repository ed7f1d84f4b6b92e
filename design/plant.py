"""The simulated plant: slip kinematics (4), wheel speeds held for one period.

Used by the harness (and the generated example) to move the robot between
samples. One classical RK4 step of (4) with constant inputs; because
theta-dot is then constant, RK4 is Simpson's rule on the exact integral and
its error is O(h^5 omega^4) per step (3e-19 m at h = 1 ms, omega = 1 rad/s).
The harness checks it against CasADi's adaptive integrator.
"""

from functools import cache

import sympy as sp

from .model import body_velocity_a
from .step import Program, Step

_r = lambda names: tuple(sp.Symbol(n, real=True) for n in names.split())  # noqa: E731

PLANT_INPUTS = _r("omega_L omega_R a_L a_R")
PLANT_STATE = _r("X Y theta distance")
PLANT_PARAMS = _r("b r h")
PLANT_OUTPUT_NAMES = ("v", "omega")


@cache
def build_plant() -> Step:
    from .symbols import a_L, a_R, b, r

    S = {s.name: s for s in PLANT_INPUTS + PLANT_STATE + PLANT_PARAMS}
    vel = body_velocity_a(S["omega_L"], S["omega_R"], a_L, a_R)
    vel = vel.subs({a_L: S["a_L"], a_R: S["a_R"], b: S["b"], r: S["r"]})
    P = Program()
    v = P.let("v_body", sp.factor(vel[0]))
    w = P.let("omega_body", sp.factor(vel[1]))

    def f(th):  # (3)/(4): d(X, Y, theta)/dt at heading th
        return sp.Matrix([v * sp.cos(th), v * sp.sin(th), w])

    h = S["h"]
    th0 = S["theta"]
    k1 = f(th0)
    k2 = f(th0 + h / 2 * k1[2])
    k3 = f(th0 + h / 2 * k2[2])
    k4 = f(th0 + h * k3[2])
    inc = (k1 + 2 * k2 + 2 * k3 + k4) * h / 6
    nx = P.let("X_next", S["X"] + inc[0])
    ny = P.let("Y_next", S["Y"] + inc[1])
    nth = P.let("theta_next", S["theta"] + inc[2])
    nd = P.let("distance_next", S["distance"] + sp.Abs(v) * h)
    P.check_declared(PLANT_INPUTS + PLANT_STATE + PLANT_PARAMS)
    return Step("plant", PLANT_INPUTS, PLANT_STATE, PLANT_PARAMS, tuple(P.assignments), 0, None,
                (("v", v), ("omega", w)),
                (("X", nx), ("Y", ny), ("theta", nth), ("distance", nd)))
