"""Orientation observer (22)-(23), its error dynamics (25) and V_o (26)-(27).

The observer is fed body velocities (v_o, omega_o). In the paper they are
the robot's true velocities; on a slipping robot they are the commanded ones
(or a gyro's omega), and the difference enters V_o-dot, derived here too.
"""

from functools import cache

import sympy as sp

from wmrslip.design.algebra import canonical
from wmrslip.design.symbols import L, t, theta, v, v_obs, w, w_obs, z3_til, z4_til


def observer_rates(z3_hat, z4_hat, v_fed, w_fed):
    """(23): d(alpha)/dt, d(beta)/dt."""
    return (-z4_hat * w_fed - L * z3_hat * v_fed, z3_hat * w_fed - L * z4_hat * v_fed)


def observer_estimates(alpha_, beta_, x_meas, y_meas):
    """(23): zhat_3 = alpha + L z1, zhat_4 = beta + L z2, with z1 = X, z2 = Y (22)."""
    return (alpha_ + L * x_meas, beta_ + L * y_meas)


@cache
def error_dynamics(v_true=v, w_true=w, v_fed=v_obs, w_fed=w_obs) -> tuple[sp.Expr, sp.Expr]:
    """(25) derived: d/dt (z - zhat) along (3)/(24) with true (v, omega) and
    the observer fed (v_fed, w_fed); written in ztilde and the true heading."""
    X = sp.Function("X", real=True)(t)
    Y = sp.Function("Y", real=True)(t)
    a = sp.Function("alpha", real=True)(t)
    bb = sp.Function("beta", real=True)(t)
    z = (X, Y, sp.cos(theta), sp.sin(theta))  # (22)
    z3h, z4h = observer_estimates(a, bb, X, Y)
    da, db = observer_rates(z3h, z4h, v_fed, w_fed)
    motion = {sp.Derivative(X, t): v_true * sp.cos(theta),
              sp.Derivative(Y, t): v_true * sp.sin(theta),
              sp.Derivative(theta, t): w_true,
              sp.Derivative(a, t): da, sp.Derivative(bb, t): db}
    dz3t = (z[2] - z3h).diff(t).subs(motion)
    dz4t = (z[3] - z4h).diff(t).subs(motion)
    # Back to error coordinates: alpha = cos(theta) - ztilde_3 - L X, etc.
    back = {a: z[2] - z3_til - L * X, bb: z[3] - z4_til - L * Y}
    return tuple(sp.expand(canonical(e.subs(back))) for e in (dz3t, dz4t))


def lyapunov_26():
    return (z3_til**2 + z4_til**2) / 2


def vdot_observer(v_fed=v, w_fed=w) -> sp.Expr:
    """(27) derived: V_o-dot along (25) with the observer fed (v_fed, w_fed)."""
    d3, d4 = error_dynamics(v, w, v_fed, w_fed)
    V = lyapunov_26()
    return sp.expand(V.diff(z3_til) * d3 + V.diff(z4_til) * d4)


def euler_contraction_bound():
    """Largest Ts for which the Euler map of (25), z+ = (I + Ts A) z, contracts.

    A = [[-L v, -omega], [omega, -L v]]; (I + Ts A)^T (I + Ts A) = n(Ts) I, so
    the map contracts iff n(Ts) < 1. Returns (n(Ts), Ts_max)."""
    d3, d4 = error_dynamics(v, w, v, w)
    A = sp.Matrix([d3, d4]).jacobian([z3_til, z4_til])
    Ts = sp.Symbol("T_s", positive=True)
    M = sp.eye(2) + Ts * A
    G = (M.T * M).applyfunc(sp.expand)
    if canonical(G[0, 1]) != 0 or canonical(G[0, 0] - G[1, 1]) != 0:
        raise ArithmeticError("Euler map of (25) is not a scaled rotation")
    n = sp.factor(G[0, 0])
    roots = [rt for rt in sp.solve(sp.Eq(n, 1), Ts) if rt != 0]
    (bound,) = roots
    return Ts, A, n, sp.factor(bound)


__all__ = ["error_dynamics", "euler_contraction_bound", "lyapunov_26", "observer_estimates",
           "observer_rates", "vdot_observer"]
