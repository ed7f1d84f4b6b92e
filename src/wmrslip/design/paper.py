"""The paper's equations, encoded exactly as printed (typos included).

Nothing here is used as truth: `verify.py` compares each of these with the
toolkit's derivation and reports the residual. Hats, tildes and dots are
spelt out: `ahat` where the paper prints a hat, `dahat` for a dotted hat.
"""

import sympy as sp

from wmrslip.design.symbols import (
    L,
    a_hat_L,
    a_hat_R,
    a_L,
    a_R,
    a_til_L,
    a_til_R,
    b,
    da_L,
    da_R,
    e1,
    e2,
    e3,
    i_L,
    i_R,
    k1,
    k2,
    k3,
    r,
    rho_L,
    rho_R,
    v,
    v_r,
    w,
    w_r,
    z3_til,
    z4_til,
)


def eq9():
    """(9) error dynamics; (v, omega) are the velocities that move the robot."""
    return sp.Matrix([w * e2 + v_r * sp.cos(e3) - v, -w * e1 + v_r * sp.sin(e3), w_r - w])


def eq11_T():
    return r * sp.Matrix([[(1 - i_L) / 2, (1 - i_R) / 2], [-(1 - i_L) / b, (1 - i_R) / b]])


def eq12_T_inverse():
    return (1 / r) * sp.Matrix([[1, b],
                                [(1 - i_L) / (1 - i_R), -2 * (1 - i_L) / (2 * (1 - i_R))]])


def eq15_wheel_map(aL=a_hat_L, aR=a_hat_R):
    return (1 / r) * sp.Matrix([[aL, -b * aL / 2], [aR, b * aR / 2]])


def eq16():
    """(16) as printed: the first bracket of e1-dot is never closed before
    v_r cos e3, and e2-dot, e3-dot carry (ahat_R + atilde_R)/a_R."""
    cL = (a_L + a_til_L) / a_L
    cR = (a_R + a_til_R) / a_R
    cR_printed = (a_hat_R + a_til_R) / a_R
    de1 = cL * (-(e2 * v / b + v / 2) + (e2 * w / 2 + b * w / 4)
                + cR * ((e2 * v / b - v / 2) + (e2 * w / 2 - b * w / 4)) + v_r * sp.cos(e3))
    de2 = cL * (e1 * v / b - e1 * w / 2) - cR_printed * (e1 * v / b + e1 * w / 2) + v_r * sp.sin(e3)
    de3 = w_r + cL * (v / b - w / 2) - cR_printed * (v / b + w / 2)
    return sp.Matrix([de1, de2, de3])


def eq17():
    return ((e1**2 + e2**2) / 2 + (1 - sp.cos(e3)) / k2
            + a_til_L**2 / (2 * rho_L * a_L) + a_til_R**2 / (2 * rho_R * a_R))


def eq18(edot):
    return (e1 * edot[0] + e2 * edot[1] + edot[2] * sp.sin(e3) / k2
            + a_til_L * da_L / (rho_L * a_L) + a_til_R * da_R / (rho_R * a_R))


def eq19():
    """(19) as printed: ahat_k/rho_k where the derivative dahat_k/rho_k belongs."""
    return (-k1 * e1**2 - k3 / k2 * sp.sin(e3)**2
            + a_til_L / a_L * (a_hat_L / rho_L + b * e1 * w / 4 - e1 * v / 2
                               + sp.sin(e3) / k2 * (v / b - w / 2))
            + a_til_R / a_R * (a_hat_R / rho_R - b * e1 * w / 4 - e1 * v / 2
                               - sp.sin(e3) / k2 * (v / b + w / 2)))


def update_law_20():
    """(20) as printed."""
    s = sp.sin(e3)
    dL = rho_L * ((e2 / b + sp.Rational(1, 2)) * e1 * v - (e2 / 2 + b / 4) * e1 * w
                  - s / k2 * (v / b - w / 2))
    dR = rho_R * (-(e2 / b - sp.Rational(1, 2)) * e1 * v - (e2 / 2 - b / 4) * e1 * w
                  + s / k2 * (v / b + w / 2))
    return (dL, dR)


def eq21():
    return -k1 * e1**2 - k3 / k2 * sp.sin(e3)**2


def eq25(v_=v, w_=w):
    return (-z4_til * w_ - L * z3_til * v_, z3_til * w_ - L * z4_til * v_)


def eq27(v_=v):
    return -L * (z3_til**2 + z4_til**2) * v_


def eq33():
    return -k2 * v_r * e2 - k3 * sp.sin(e3)


def eq32(de1, de3):
    return -2 * k1 * e1 * de1 - 2 * k3 / k2 * de3 * sp.sin(e3) * sp.cos(e3)


def eq34(de2, de3):
    return -k2 * v_r * de2 - k3 * de3 * sp.cos(e3)


def e3_after_30(theta_hat, theta_ref):
    """Text after (30): 'e3 = thetahat - theta_r'."""
    return theta_hat - theta_ref


# Section VI-A: the reference trajectories as printed, with their stated
# velocities (v_r, omega_r).
STRAIGHT_LINE = {"x": lambda t: t, "y": lambda t: t, "v_r": sp.Rational(1, 2), "omega_r": 0}
CIRCLE = {"x": lambda t: 2 * sp.cos(t), "y": lambda t: 2 * sp.sin(t), "v_r": sp.Rational(1, 2),
          "omega_r": sp.Rational(1, 4)}
