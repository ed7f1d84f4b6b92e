"""The plant: slip kinematics, the T matrix, the wheel map, error dynamics.

Everything is derived from the definitions (1)-(3), (5), (8), (14); the
paper's printed forms are encoded separately in `paper.py` and compared.
"""

from functools import cache

import sympy as sp

from wmrslip.design.algebra import canonical
from wmrslip.design.symbols import (
    X,
    X_r,
    Y,
    Y_r,
    a_hat_L,
    a_hat_R,
    a_L,
    a_R,
    a_til_L,
    a_til_R,
    b,
    e1,
    e2,
    e3,
    i_L,
    i_R,
    omega_L,
    omega_R,
    r,
    t,
    theta,
    theta_r,
    v,
    v_r,
    w,
    w_r,
)

_vs = sp.Symbol("v_s", real=True)


def slip_wheel_speed(omega_k: sp.Expr, i_k: sp.Expr) -> sp.Expr:
    """(2) solved for the slipping rim speed v_k^s, with (1) v_k = r omega_k."""
    (sol,) = sp.solve(sp.Eq(i_k, (r * omega_k - _vs) / (r * omega_k)), _vs)
    return sol


def body_velocity(wheel_L, wheel_R, slip_L=i_L, slip_R=i_R):
    """(4): the body (v, omega) of a differential drive from its rim speeds.

    The centre moves with the mean rim speed, the heading turns with their
    difference over b: the rigid-body kinematics behind (3).
    """
    vl, vr = slip_wheel_speed(wheel_L, slip_L), slip_wheel_speed(wheel_R, slip_R)
    return sp.Matrix([(vl + vr) / 2, (vr - vl) / b])


def slip_ratio_of(a_k):
    """(14) inverted: i_k = 1 - 1/a_k."""
    return 1 - 1 / a_k


def body_velocity_a(wheel_L, wheel_R, aL=a_L, aR=a_R):
    """(4) in the slip parameters a_k of (14)."""
    return body_velocity(wheel_L, wheel_R, slip_ratio_of(aL), slip_ratio_of(aR))


@cache
def T_matrix() -> sp.Matrix:
    """(11): T = d(v, omega)/d(omega_L, omega_R), derived from (4)."""
    return body_velocity(omega_L, omega_R).jacobian([omega_L, omega_R]).applyfunc(sp.factor)


@cache
def T_inverse() -> sp.Matrix:
    """(12): T^-1, computed symbolically."""
    return T_matrix().inv().applyfunc(sp.factor)


@cache
def wheel_map_matrix(aL=a_L, aR=a_R) -> sp.Matrix:
    """(15): T^-1 written in a_k = 1/(1 - i_k); with estimates it is the
    slip-compensating wheel map."""
    m = T_inverse().subs({i_L: slip_ratio_of(aL), i_R: slip_ratio_of(aR)})
    return m.applyfunc(sp.factor)


def wheel_speeds(v_cmd, w_cmd, aL=a_hat_L, aR=a_hat_R) -> sp.Matrix:
    """(15) applied: wheel speeds that realise (v, omega) if slip were aL, aR."""
    return wheel_map_matrix(aL, aR) * sp.Matrix([v_cmd, w_cmd])


def actual_body_velocity(v_cmd=v, w_cmd=w) -> sp.Matrix:
    """True body velocities when (15) uses ahat = a + atilde but slip is a."""
    wheels = wheel_speeds(v_cmd, w_cmd, a_L + a_til_L, a_R + a_til_R)
    return body_velocity_a(wheels[0], wheels[1]).applyfunc(sp.expand)


# -- tracking error ---------------------------------------------------------

def tracking_error_definition() -> sp.Matrix:
    """(8): e = R(theta)^T (q_r - q), in the robot's frame."""
    rot = sp.Matrix([[sp.cos(theta), sp.sin(theta), 0],
                     [-sp.sin(theta), sp.cos(theta), 0],
                     [0, 0, 1]])
    return rot * sp.Matrix([X_r - X, Y_r - Y, theta_r - theta])


@cache
def error_dynamics(v_body=v, w_body=w) -> sp.Matrix:
    """(9) derived: d/dt of (8) along the unicycle (3) driven by the body
    velocities (v_body, w_body) and the reference (5), rewritten in e.

    `v_body`, `w_body` are whatever actually moves the robot; with slip they
    are (4), not the commanded (10).
    """
    de = tracking_error_definition().diff(t)
    motion = {
        sp.Derivative(X, t): v_body * sp.cos(theta), sp.Derivative(Y, t): v_body * sp.sin(theta),
        sp.Derivative(theta, t): w_body,
        sp.Derivative(X_r, t): v_r * sp.cos(theta_r), sp.Derivative(Y_r, t): v_r * sp.sin(theta_r),
        sp.Derivative(theta_r, t): w_r,
    }
    de = de.subs(motion)
    # Change of variables: (8) inverted expresses q_r through q and e.
    inverse = {
        theta_r: theta + e3,
        X_r: X + sp.cos(theta) * e1 - sp.sin(theta) * e2,
        Y_r: Y + sp.sin(theta) * e1 + sp.cos(theta) * e2,
    }
    de = de.subs(inverse)
    return de.applyfunc(lambda x: sp.expand(canonical(x)))


@cache
def closed_loop_error_dynamics() -> sp.Matrix:
    """(16) derived: (9) with the true body velocities produced by the wheel
    map (15) using estimates ahat_k = a_k + atilde_k; (v, omega) commanded."""
    vb, wb = actual_body_velocity()
    return error_dynamics(vb, wb).applyfunc(sp.expand)


__all__ = [
    "T_inverse", "T_matrix", "actual_body_velocity", "body_velocity", "body_velocity_a",
    "closed_loop_error_dynamics", "error_dynamics", "slip_ratio_of", "tracking_error_definition",
    "wheel_map_matrix", "wheel_speeds",
]
