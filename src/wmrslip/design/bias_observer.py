"""Gyro bias: its effect on the observer (23), and a bias-estimating variant.

A MEMS gyro reads omega + beta_g with a bias beta_g (constant, or a slow
random walk). Fed to (23) it rotates the estimate away from the truth at the
rate beta_g; derived here:

- the error dynamics (25) with the bias, and, in the robot's heading frame
  (p = R(theta)^T zhat), autonomous dynamics whose equilibrium gives the
  heading-estimate offset in closed form: tan(thetahat - theta) = beta_g/(L v)
  for constant v (any omega);
- the bias-estimating observer: (23) fed omega_gyro - betahat_g, with
  d(betahat_g)/dt = rho_b (Xdot zhat_4 - Ydot zhat_3), which the firmware
  forms from per-sample position increments. Its Lyapunov weight is found,
  not assumed: with V_o = P |ztilde|^2/2 + btilde^2/(2 rho_b) the
  btilde-linear part of V_o-dot vanishes only for P = v (a constant P leaves
  the residual printed by the verifier), and then
  V_o-dot = -(L v^2 - vdot/2) |ztilde|^2 exactly;
- its largest invariant set, the mismatch when (23) is fed the commanded v,
  the Euler bound of its linearisation, and the composite law's V-dot when
  its prediction error uses the bias-corrected gyro.
"""

from dataclasses import dataclass
from functools import cache

import sympy as sp

from wmrslip.design import observer
from wmrslip.design.algebra import canonical
from wmrslip.design.control import composite_design, derive, prediction_error, vdot_under_laws
from wmrslip.design.symbols import (
    L,
    b_til,
    beta_g,
    gamma,
    pred_err,
    rho_b,
    v,
    v_dot,
    w,
    z3_til,
    z4_til,
)
from wmrslip.design.symbols import theta as theta_t

th = sp.Symbol("theta", real=True)

# Firmware quantities in the update: position rates (per-sample increments
# over Ts) and the observer's estimate.
X_dot, Y_dot = sp.symbols("Xdot Ydot", real=True)
zh3, zh4 = sp.symbols("zhat_3 zhat_4", real=True)

ZTIL = (z3_til, z4_til)


def _plain(expr):
    """theta(t) -> a symbol (the derivations below differentiate by hand)."""
    return sp.sympify(expr).subs(theta_t, th)


def _truth():
    """What the measured quantities are along (3): zhat = z - ztilde,
    (Xdot, Ydot) = v (cos theta, sin theta)."""
    return {zh3: sp.cos(th) - z3_til, zh4: sp.sin(th) - z4_til,
            X_dot: v * sp.cos(th), Y_dot: v * sp.sin(th)}


def _ddt(expr, field):
    """Time derivative of `expr` along the vector field {symbol: rate}."""
    return sp.expand(sum(sp.diff(expr, x) * fx for x, fx in field.items()))


# -- the plain observer (23) with a biased gyro --------------------------------

@cache
def biased_error_dynamics(v_fed=v, bias=beta_g) -> tuple[sp.Expr, sp.Expr]:
    """(25) with (23) fed (v_fed, omega + bias): derived by the same code as
    (25) (observer.error_dynamics), in ztilde and theta."""
    return tuple(_plain(e) for e in observer.error_dynamics(v, w, v_fed, w + bias))


def bias_forcing(bias=beta_g):
    """The stated form of the extra term: bias * (zhat_4, -zhat_3)."""
    zt = _truth()
    return (bias * zt[zh4], -bias * zt[zh3])


@cache
def heading_frame_dynamics(v_fed=v, bias=beta_g):
    """p = R(theta)^T zhat: the estimate seen from the robot. Returns
    (p1, p2) symbols and their rates, derived from biased_error_dynamics
    ((23) fed v_fed and a gyro error `bias`).

    ztilde = z - R(theta) p, theta-dot = omega. The rates come out free of
    theta and omega: the offset depends on L, v and beta_g only."""
    p1, p2 = sp.symbols("p_1 p_2", real=True)
    d3, d4 = biased_error_dynamics(v_fed, bias)
    c, s = sp.cos(th), sp.sin(th)
    field = {z3_til: d3, z4_til: d4, th: w}
    # p = R^T (z - ztilde)
    p_expr = (c * (c - z3_til) + s * (s - z4_til), -s * (c - z3_til) + c * (s - z4_til))
    back = {z3_til: c - (c * p1 - s * p2), z4_til: s - (s * p1 + c * p2)}
    rates = tuple(sp.expand(canonical(_ddt(pe, field).subs(back))) for pe in p_expr)
    return (p1, p2), rates


@dataclass(frozen=True)
class HeadingOffset:
    p: tuple[sp.Symbol, sp.Symbol]
    rates: tuple[sp.Expr, sp.Expr]
    equilibrium: dict  # p_i -> value
    tan_offset: sp.Expr  # tan(thetahat - theta) at the equilibrium
    jacobian: sp.Matrix
    charpoly: sp.Expr  # in s


@cache
def heading_offset(v_fed=v) -> HeadingOffset:
    """Steady state of heading_frame_dynamics for constant v, v_fed and
    beta_g: solved exactly (the rates are affine in p).
    thetahat - theta = atan2(p2, p1)."""
    (p1, p2), rates = heading_frame_dynamics(v_fed)
    (eq,) = sp.solve(rates, [p1, p2], dict=True)
    eq = {k: sp.factor(val) for k, val in eq.items()}
    J = sp.Matrix(rates).jacobian([p1, p2])
    s = sp.Symbol("s")
    return HeadingOffset((p1, p2), rates, eq, sp.factor(eq[p2] / eq[p1]), J,
                         sp.factor((s * sp.eye(2) - J).det()))


# -- the bias-estimating observer ------------------------------------------------

def update_law():
    """d(betahat_g)/dt from what firmware has: position rates (per-sample
    increments / Ts) and the estimate zhat. Equals rho_b v (z3 zhat4 - z4 zhat3),
    the unmeasured cross term weighted by the speed."""
    return rho_b * (X_dot * zh4 - Y_dot * zh3)


def period_midpoint(z3h, z4h, half_turn):
    """zhat rotated back by half the period's turn (half_turn = omega Ts/2),
    to first order: the heading estimate at the middle of the period that a
    position increment spans. The step's zhat belongs to the period's end,
    ahead of the increment's mean direction by omega Ts/2; paired with it,
    the update settles where the heading estimate lags by as much, a
    bias-estimate offset of L v omega Ts/2 (claim bias.update.pairing)."""
    return z3h + half_turn * z4h, z4h - half_turn * z3h


@cache
def estimating_error_dynamics(update=None, v_fed=v):
    """d/dt (ztilde_3, ztilde_4, btilde) for (23) fed (v_fed, omega_gyro -
    betahat_g) = (v_fed, omega + btilde) and betahat_g updated by `update`
    (a constant bias: btilde-dot = -betahat-dot)."""
    update = update_law() if update is None else update
    d3, d4 = (_plain(e) for e in observer.error_dynamics(v, w, v_fed, w + b_til))
    return d3, d4, sp.expand(-update.subs(_truth()))


def lyapunov_candidate(P):
    return P * (z3_til**2 + z4_til**2) / 2 + b_til**2 / (2 * rho_b)


def vdot_candidate(P, P_dot, update=None, v_fed=v):
    """V_o-dot of lyapunov_candidate(P) along estimating_error_dynamics; the
    weight P may vary in time at the rate P_dot."""
    d3, d4, db = estimating_error_dynamics(update, v_fed)
    V = lyapunov_candidate(P)
    field = {z3_til: d3, z4_til: d4, b_til: db}
    return sp.expand(_ddt(V, field) + P_dot * (z3_til**2 + z4_til**2) / 2)


def _identity_coefficients(expr):
    """Coefficients of `expr` as a polynomial in the error states and
    (sin, cos) of theta: all must vanish for expr = 0 identically."""
    num = sp.fraction(sp.together(canonical(expr)))[0]
    if num == 0:
        return []
    S, C = sp.Dummy("S"), sp.Dummy("C")
    num = sp.expand(num).xreplace({sp.sin(th): S, sp.cos(th): C})
    return sp.Poly(num, z3_til, z4_til, b_til, S, C).coeffs()


@dataclass(frozen=True)
class WeightSearch:
    constant_residual: sp.Expr  # V_o-dot + L v |ztilde|^2 with P = 1: nonzero
    weight: sp.Expr | None  # the P that cancels every btilde-linear term
    vdot: sp.Expr  # V_o-dot with that weight, P-dot = vdot
    certificate: sp.Expr  # the stated form -(L v^2 - vdot/2) |ztilde|^2


@cache
def find_weight(update=None) -> WeightSearch:
    """Search the Lyapunov weight P with V_o = P |ztilde|^2/2 + btilde^2/(2 rho_b).

    The btilde-linear part of V_o-dot must vanish identically; solving it for
    P gives the weight (None if no P does). The constant weight P = 1 (the
    textbook form) is reported with its residual."""
    P = sp.Symbol("P", real=True)
    vd = vdot_candidate(P, 0, update)
    lin = sp.Poly(vd, b_til).coeff_monomial(b_til)
    sols = sp.solve(_identity_coefficients(lin), P, dict=True) if lin != 0 else [{}]
    weight = sp.factor(sols[0][P]) if sols and P in sols[0] else None
    const = sp.factor(canonical(vdot_candidate(1, 0, update) + L * v * (z3_til**2 + z4_til**2)))
    cert = -(L * v**2 - v_dot / 2) * (z3_til**2 + z4_til**2)
    vdot_w = vdot_candidate(weight, v_dot, update) if weight is not None else sp.nan
    return WeightSearch(const, weight, vdot_w, cert)


def certificate_residual(update=None):
    """V_o-dot - certificate under the found weight; 0 when the certificate holds."""
    ws = find_weight(update)
    if ws.weight is None or ws.weight.free_symbols - {v}:
        return sp.nan
    return sp.factor(canonical(ws.vdot - ws.certificate))


def invariant_set(update=None):
    """On {V_o-dot = 0} = {ztilde = 0} (while L v^2 - vdot/2 > 0), staying
    there needs ztilde-dot = 0. The sum of squares of those rates, at
    ztilde = 0, in canonical form; its zero set is the invariant set's btilde.
    Returns (sum_of_squares, solutions for btilde)."""
    d3, d4, _ = estimating_error_dynamics(update)
    on = {z3_til: 0, z4_til: 0}
    sos = canonical(d3.subs(on) ** 2 + d4.subs(on) ** 2)
    return sos, sp.solve(sos, b_til)


def mismatch(update=None):
    """V_o-dot (weight v) when (23) is fed v + delta_v (commanded instead of
    true under slip), minus the certificate: the extra term. The update uses
    measured increments and gets no mismatch."""
    dv = sp.Symbol("delta_v", real=True)
    ws = find_weight(update)
    vd = vdot_candidate(ws.weight, v_dot, update, v_fed=v + dv)
    return dv, sp.expand(canonical(vd - ws.certificate))


@cache
def linearised_heading_frame(update=None):
    """Error dynamics in the heading frame (eps = R(theta)^T ztilde, btilde)
    and their Jacobian at the equilibrium (0, 0, 0)."""
    e1_, e2_ = sp.symbols("varepsilon_1 varepsilon_2", real=True)
    d3, d4, db = estimating_error_dynamics(update)
    c, s = sp.cos(th), sp.sin(th)
    field = {z3_til: d3, z4_til: d4, b_til: db, th: w}
    eps = (c * z3_til + s * z4_til, -s * z3_til + c * z4_til)
    back = {z3_til: c * e1_ - s * e2_, z4_til: s * e1_ + c * e2_}
    rates = [sp.expand(canonical(_ddt(x, field).subs(back))) for x in eps]
    rates.append(sp.expand(canonical(db.subs(back))))
    states = [e1_, e2_, b_til]
    J = sp.Matrix(rates).jacobian(states).subs({x: 0 for x in states})
    return states, rates, J.applyfunc(sp.factor)


@dataclass(frozen=True)
class EulerBound:
    Ts: sp.Symbol
    charpoly: sp.Expr  # of I + Ts J, in lam
    factors: tuple  # (linear factor root, (a1, a0) of the quadratic factor)
    jury: tuple  # ((label, expression, stated form), ...): each must be > 0
    bound: sp.Expr


@cache
def euler_bound(update=None) -> EulerBound:
    """Largest Ts for which the Euler map I + Ts J of the linearised error
    dynamics is a contraction (spectral radius < 1), by Jury's conditions.

    J has one eigenvalue -L v (the radial error) and the block
    [[-L v, -1], [rho_b v, 0]] coupling the lateral error and the bias. The
    real eigenvalue 1 - L v Ts of the map lies in (-1, 1) iff Ts < 2/(L v);
    the block's quadratic lam^2 + a1 lam + a0 is Schur iff |a0| < 1 and
    1 +- a1 + a0 > 0, each written below in a form whose sign is evident."""
    _, _, J = linearised_heading_frame(update)
    Ts, lam = sp.Symbol("T_s", positive=True), sp.Symbol("lam")
    M = sp.eye(3) + Ts * J
    cp = sp.factor((lam * sp.eye(3) - M).det())
    lin, quad = None, None
    for f, _ in sp.factor_list(cp, lam)[1]:
        deg = sp.degree(f, lam)
        if deg == 1:
            (lin,) = sp.solve(f, lam)
        elif deg == 2:
            q = sp.Poly(f, lam)
            lead = q.LC()
            quad = tuple(sp.expand(c / lead) for c in q.all_coeffs()[1:])
    if lin is None or quad is None:
        raise ArithmeticError(f"unexpected structure of the Euler map: {cp}")
    a1, a0 = quad
    jury = (
        ("1 - lam_radial", 1 - lin, L * v * Ts),
        ("1 + lam_radial", 1 + lin, 2 - L * v * Ts),
        ("1 - a0", 1 - a0, v * Ts * (L - rho_b * Ts)),
        ("1 + a0", 1 + a0, (2 - L * v * Ts) + rho_b * v * Ts**2),
        ("1 + a1 + a0", 1 + a1 + a0, rho_b * v * Ts**2),
        ("1 - a1 + a0", 1 - a1 + a0, 2 * (2 - L * v * Ts) + rho_b * v * Ts**2),
    )
    return EulerBound(Ts, cp, (lin, quad), jury, sp.Min(2 / (L * v), L / rho_b))


@cache
def discrete_map(update=None):
    """The firmware's map, linearised: Euler of the error dynamics in the
    fixed frame (what the step computes), seen in the heading frame of each
    sample, eps_k = R(theta_k)^T ztilde_k with theta_{k+1} = theta_k + omega Ts.

    Returns (Ts, (c, s), M): M is the Jacobian at (0, 0, 0) of the map
    (eps_k, btilde_k) -> (eps_{k+1}, btilde_{k+1}), with c, s standing for
    cos(omega Ts), sin(omega Ts). It is constant (free of theta); at omega = 0
    (c = 1, s = 0) it is I + Ts J of `linearised_heading_frame`. With
    omega != 0 its eigenvalues depend on cos, sin of omega Ts: no closed-form
    bound, the gains check evaluates its spectral radius."""
    e1_, e2_ = sp.symbols("varepsilon_1 varepsilon_2", real=True)
    Ts = sp.Symbol("T_s", positive=True)
    c_, s_ = sp.symbols("c_wT s_wT", real=True)
    d3, d4, db = estimating_error_dynamics(update)
    c, s = sp.cos(th), sp.sin(th)
    zt = {z3_til: c * e1_ - s * e2_, z4_til: s * e1_ + c * e2_}
    z3n, z4n = (z + Ts * d.xreplace(zt) for z, d in zip((zt[z3_til], zt[z4_til]), (d3, d4),
                                                        strict=True))
    # R(theta + omega Ts)^T = R(omega Ts)^T R(theta)^T
    r1, r2 = c * z3n + s * z4n, -s * z3n + c * z4n
    nxt = [c_ * r1 + s_ * r2, -s_ * r1 + c_ * r2, b_til + Ts * db.xreplace(zt)]
    states = [e1_, e2_, b_til]
    M = sp.Matrix([[canonical(sp.diff(f, x).subs({y: 0 for y in states})) for x in states]
                   for f in nxt])
    return Ts, (c_, s_), M.applyfunc(sp.factor)


@cache
def discrete_jury(update=None):
    """Jury's conditions for the cubic characteristic polynomial
    lam^3 + a2 lam^2 + a1 lam + a0 of `discrete_map`: its eigenvalues lie in
    the unit disc iff p(1) > 0, -p(-1) > 0, 1 - a0^2 > 0 and
    (1 - a0^2)^2 - (a0 a2 - a1)^2 > 0. Each is returned reduced with
    s^2 = 1 - c^2 and factored (so that evaluating it does not cancel), as
    (label, expression in L, v, omega, rho_b, T_s, c, s)."""
    Ts, (c_, s_), M = discrete_map(update)
    lam = sp.Symbol("lam")
    a3, a2, a1, a0 = sp.Poly(sp.expand((lam * sp.eye(3) - M).det()), lam).all_coeffs()
    if a3 != 1:
        raise ArithmeticError("characteristic polynomial not monic")
    circle = sp.Poly(s_**2 + c_**2 - 1, s_)

    def reduced(e):
        return sp.factor(sp.rem(sp.Poly(sp.expand(e), s_), circle).as_expr())

    d0 = reduced(1 - a0**2)
    return (("p(1)", reduced(1 + a2 + a1 + a0)), ("-p(-1)", reduced(1 - a2 + a1 - a0)),
            ("1 - a0^2", d0), ("(1 - a0^2)^2 - (a0 a2 - a1)^2",
                                 reduced(d0**2 - (a0 * a2 - a1) ** 2)))


# -- the composite law with the bias-corrected gyro -----------------------------

@cache
def composite_vdot_with_gyro_error(error):
    """V-dot (nominal form) of the composite law when its measured prediction
    error is the true one plus `error` (beta_g for the raw biased gyro,
    btilde for the bias-corrected one): the laws' epsilon -> epsilon + error."""
    der = derive(composite_design())
    laws = [sp.sympify(law).subs(pred_err, pred_err + error) for law in der.laws]
    return vdot_under_laws(der.design, laws), der


def composite_stated(error):
    """Stated: V-dot = certificate - gamma eps error
    = (certificate without the eps term) - gamma (eps + error/2)^2 + gamma error^2/4."""
    der = derive(composite_design())
    eps = prediction_error()
    return (der.certificate.form() - gamma * eps * error,
            -sum(c * m**2 for lab, c, m in der.certificate.terms if lab != "epsilon_omega")
            - gamma * (eps + error / 2) ** 2 + gamma * error**2 / 4)


__all__ = ["HeadingOffset", "WeightSearch", "b_til", "beta_g", "bias_forcing",
           "biased_error_dynamics", "certificate_residual", "composite_stated",
           "composite_vdot_with_gyro_error", "discrete_jury", "discrete_map",
           "estimating_error_dynamics",
           "euler_bound", "find_weight", "heading_frame_dynamics", "heading_offset",
           "invariant_set", "linearised_heading_frame", "lyapunov_candidate", "mismatch",
           "period_midpoint", "rho_b", "update_law", "v_dot", "vdot_candidate"]
