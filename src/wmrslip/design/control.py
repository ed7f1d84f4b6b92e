"""The control design as data, and the derivation of its update laws.

A `Design` holds the pieces a user may change: the velocity law (10), the
Lyapunov candidate (17), the basis in which V-dot is expected to be a
negative sum of squares, and (for the composite law) the prediction errors
and their weights: the gyro's yaw rate and the odometric speed.
`derive(design)` does the rest: V-dot along the closed loop (18)-(19), the
update laws that cancel every estimation-error term, the certificate
V-dot = -sum c_i m_i^2 and its sign conditions.
"""

from dataclasses import dataclass, field
from functools import cache

import sympy as sp

from wmrslip.design.algebra import canonical
from wmrslip.design.model import actual_body_velocity, closed_loop_error_dynamics, wheel_speeds
from wmrslip.design.symbols import (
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
    gamma,
    gamma_v,
    k1,
    k2,
    k3,
    pred_err,
    pred_err_v,
    r,
    rho_L,
    rho_R,
    v,
    v_r,
    w,
    w_r,
)

ESTIMATION_ERRORS = (a_til_L, a_til_R)
ERROR_STATES = (e1, e2, e3)


@dataclass(frozen=True)
class Design:
    """One adaptive tracking design. Every field is an expression a user may edit."""

    name: str
    velocity_law: tuple[sp.Expr, sp.Expr]
    lyapunov: sp.Expr
    # (label, m_i): V-dot is sought as -sum c_i m_i^2 over these terms.
    certificate_basis: tuple[tuple[str, sp.Expr], ...]
    # (label, b_j): V is sought as sum p_j b_j, each b_j >= 0 and p_j > 0.
    lyapunov_basis: tuple[tuple[str, sp.Expr], ...]
    # (measured symbol, its expression in atilde, weight of its square in
    # -V-dot); empty: plain law.
    prediction_errors: tuple[tuple[sp.Symbol, sp.Expr, sp.Expr], ...] = ()
    gains: tuple[sp.Symbol, ...] = field(default=(k1, k2, k3, rho_L, rho_R))


def velocity_law_10(with_k3: bool = True):
    """(10): backstepping velocity law."""
    v_c = v_r * sp.cos(e3) + k1 * e1
    w_c = w_r + k2 * v_r * e2 + (k3 * sp.sin(e3) if with_k3 else 0)
    return (v_c, w_c)


def lyapunov_17():
    """(17): Lyapunov candidate with parameter-error terms weighted by 1/(rho_k a_k)."""
    return ((e1**2 + e2**2) / 2 + (1 - sp.cos(e3)) / k2
            + a_til_L**2 / (2 * rho_L * a_L) + a_til_R**2 / (2 * rho_R * a_R))


LYAPUNOV_BASIS = (("e1^2", e1**2), ("e2^2", e2**2), ("1-cos(e3)", 1 - sp.cos(e3)),
                  ("atilde_L^2", a_til_L**2), ("atilde_R^2", a_til_R**2))


@cache
def prediction_error() -> sp.Expr:
    """Yaw-rate prediction error: true omega (4) minus commanded omega, derived.

    Linear in atilde_k; it is what a gyro minus the commanded omega measures."""
    return sp.expand(actual_body_velocity()[1] - w)


@cache
def speed_prediction_error() -> sp.Expr:
    """Speed prediction error: true v (4) minus commanded v, derived.

    Linear in atilde_k, and independent of the yaw-rate error: the two
    together see each wheel's estimate, where the yaw rate alone sees one
    combination (their difference). It is what the position increment
    along the heading, over the period, minus the commanded v measures."""
    return sp.expand(actual_body_velocity()[0] - v)


def measured_errors() -> dict[sp.Symbol, sp.Expr]:
    """Each measured prediction-error symbol and what it measures, in atilde."""
    return {pred_err: prediction_error(), pred_err_v: speed_prediction_error()}


def paper_design(with_k3: bool = True) -> Design:
    """The paper's design: (10), (15), (17); update laws derived, not (20)."""
    return Design(
        name="paper",
        velocity_law=velocity_law_10(with_k3),
        lyapunov=lyapunov_17(),
        certificate_basis=(("e1", e1), ("sin(e3)", sp.sin(e3))),
        lyapunov_basis=LYAPUNOV_BASIS,
    )


def composite_design(with_speed: bool = True) -> Design:
    """The composite law: the paper's design plus gradient terms in the gyro and the
    speed prediction errors, weighted so that V-dot gains -gamma eps_omega^2
    - gamma_v eps_v^2. `with_speed=False`: the yaw-rate term alone (what
    gamma_v = 0 runs; the invariant-set analysis needs it as its own design)."""
    d = paper_design()
    errors = (("epsilon_omega", pred_err, prediction_error(), gamma),)
    if with_speed:
        errors += (("epsilon_v", pred_err_v, speed_prediction_error(), gamma_v),)
    return Design(
        name="composite" if with_speed else "composite_yaw_only",
        velocity_law=d.velocity_law,
        lyapunov=d.lyapunov,
        certificate_basis=d.certificate_basis + tuple((lab, eps) for lab, _, eps, _ in errors),
        lyapunov_basis=d.lyapunov_basis,
        prediction_errors=tuple((sym, eps, wt) for _, sym, eps, wt in errors),
        gains=d.gains + tuple(wt for *_, wt in errors),
    )


# -- derivation --------------------------------------------------------------

def vdot_along_closed_loop(design: Design, rates=(da_L, da_R)) -> sp.Expr:
    """(18): V-dot along (16), with the update rates as given (symbols by default).

    d(atilde_k)/dt = d(ahat_k)/dt because a_k is constant between switches."""
    edot = closed_loop_error_dynamics()
    V = design.lyapunov
    vdot = sum(V.diff(x) * dx for x, dx in zip(ERROR_STATES, edot, strict=True))
    vdot += V.diff(a_til_L) * rates[0] + V.diff(a_til_R) * rates[1]
    return sp.expand(vdot)


def substitute_velocity_law(expr: sp.Expr, design: Design) -> sp.Expr:
    return expr.subs({v: design.velocity_law[0], w: design.velocity_law[1]}, simultaneous=True)


def split_by_estimation_error(expr: sp.Expr) -> dict[int, sp.Expr]:
    """Parts of `expr` by total degree in (atilde_L, atilde_R)."""
    poly = sp.Poly(sp.expand(expr), *ESTIMATION_ERRORS)
    parts: dict[int, sp.Expr] = {}
    for (pL, pR), coeff in poly.terms():
        parts[pL + pR] = parts.get(pL + pR, 0) + coeff * a_til_L**pL * a_til_R**pR
    return parts


def vdot_nominal_form(vdot: sp.Expr, design: Design) -> sp.Expr:
    """V-dot with the velocity law substituted where it was designed to act:
    in the estimation-error-free part. This is how (19) and (21) are written:
    (v, omega) in the atilde terms stay the commanded values."""
    parts = split_by_estimation_error(vdot)
    nominal = substitute_velocity_law(parts.pop(0, sp.S.Zero), design)
    return sp.expand(nominal + sum(parts.values()))


@dataclass(frozen=True)
class Certificate:
    """V-dot = -sum c_i m_i^2; `found` is False if V-dot is not of that form."""

    found: bool
    terms: tuple[tuple[str, sp.Expr, sp.Expr], ...]  # (label, c_i, m_i)
    remainder: sp.Expr  # V-dot + sum c_i m_i^2, canonical (0 when found)

    def form(self) -> sp.Expr:
        return -sum(c * m**2 for _, c, m in self.terms)


def _solve_sum_of_terms(expr, basis, sign):
    """Find constants p_j (free of the state) with expr = sign * sum p_j * b_j."""
    coeffs = sp.symbols(f"p0:{len(basis)}")
    target = sign * sum(p * bj for p, (_, bj) in zip(coeffs, basis, strict=True))
    diff = canonical(expr - target)
    num, _ = sp.fraction(sp.together(diff))
    state = sp.Dummy("S"), sp.Dummy("C")
    num = sp.expand(num).xreplace({sp.sin(e3): state[0], sp.cos(e3): state[1]})
    gens = [e1, e2, *state, a_til_L, a_til_R, v, w, v_r, w_r]
    eqs = sp.Poly(num, *gens).coeffs() if num != 0 else []
    sol = sp.solve(eqs, coeffs, dict=True) if eqs else [{}]
    if not sol:
        return None
    values = [sp.factor(sol[0].get(p, p)) for p in coeffs]
    if any(val.free_symbols & set(coeffs) for val in values):
        return None
    return values


@dataclass(frozen=True)
class Derivation:
    design: Design
    vdot_unknown_rates: sp.Expr  # (18)/(19) with the rates still unknown
    base_laws: tuple[sp.Expr, sp.Expr]  # rates cancelling every atilde term
    # measured symbol -> its multipliers (W_L, W_R) in the laws
    weights: dict[sp.Symbol, tuple[sp.Expr, sp.Expr]] = field(compare=False)
    laws: tuple[sp.Expr, sp.Expr]  # implementable laws, prediction errors measured
    vdot: sp.Expr  # V-dot under the laws, nominal form
    certificate: Certificate
    lyapunov_weights: tuple[sp.Expr, ...] | None

    def conditions(self) -> list[tuple[str, sp.Expr]]:
        """Sign conditions: each expression must be > 0 (V p.d., V-dot <= 0).

        A certificate coefficient that is identically zero is no condition; it
        only makes {V-dot = 0} larger (see invariant.py)."""
        out = []
        if self.lyapunov_weights is not None:
            basis = self.design.lyapunov_basis
            for (label, _), p in zip(basis, self.lyapunov_weights, strict=True):
                out.append((f"V weight of {label}", p))
        weights = self._prediction_labels()
        for label, c, _ in self.certificate.terms:
            if c != 0 and label not in weights:
                out.append((f"-V-dot weight of ({label})^2", c))
        return out

    def _prediction_labels(self) -> set[str]:
        return {str(sym) for sym, _, _ in self.design.prediction_errors}

    def weight_conditions(self) -> list[tuple[str, sp.Expr]]:
        """Each expression must be >= 0: a prediction error's weight in
        -V-dot. Zero drops that term (V-dot <= 0 still holds; only the
        invariant set grows)."""
        weights = self._prediction_labels()
        return [(f"-V-dot weight of ({label})^2", c) for label, c, _ in self.certificate.terms
                if label in weights]


def _laws_closing(vdot_with_rates):
    """Solve the atilde-linear part of V-dot = 0 for the two update rates."""
    linear = split_by_estimation_error(vdot_with_rates).get(1, sp.S.Zero)
    poly = sp.Poly(linear, *ESTIMATION_ERRORS)
    eqs = [poly.coeff_monomial(a_til_L), poly.coeff_monomial(a_til_R)]
    (sol,) = sp.solve(eqs, [da_L, da_R], dict=True)
    return sp.expand(sol[da_L]), sp.expand(sol[da_R])


def _prediction_weights(design: Design, base, eps, weight):
    """W_k such that adding W_k eps to each law makes the part of V-dot
    quadratic in atilde exactly -weight eps^2 (eps linear in atilde)."""
    WL, WR = sp.symbols("W_L W_R")
    vdot_w = vdot_along_closed_loop(design, (base[0] + WL * eps, base[1] + WR * eps))
    quad = split_by_estimation_error(vdot_w).get(2, sp.S.Zero)
    eqs = sp.Poly(sp.expand(quad + weight * eps**2), *ESTIMATION_ERRORS).coeffs()
    (sol,) = sp.solve(eqs, [WL, WR], dict=True)
    return sp.factor(sol[WL]), sp.factor(sol[WR])


@cache
def derive(design: Design) -> Derivation:
    vdot0 = vdot_along_closed_loop(design)
    base = _laws_closing(vdot0)
    # Each prediction error gets its own term; their V-dot parts add, since
    # the Lyapunov function is linear in the rates.
    weights = {sym: _prediction_weights(design, base, eps, wt)
               for sym, eps, wt in design.prediction_errors}
    measured = measured_errors()
    laws = tuple(sp.expand(bk + sum(wts[k] * sym for sym, wts in weights.items()))
                 for k, bk in enumerate(base))
    rates_true = tuple(sp.sympify(law).subs(measured) for law in laws)
    vdot = vdot_nominal_form(vdot_along_closed_loop(design, rates_true), design)
    squares = tuple((lab, m**2) for lab, m in design.certificate_basis)
    values = _solve_sum_of_terms(vdot, squares, -1)
    if values is None:
        cert = Certificate(False, (), canonical(vdot))
    else:
        terms = tuple((lab, c, m) for (lab, m), c in zip(design.certificate_basis, values,
                                                         strict=True))
        cert = Certificate(True, terms, canonical(vdot - (-sum(c * m**2 for _, c, m in terms))))
    lyap = _solve_sum_of_terms(design.lyapunov, design.lyapunov_basis, 1)
    return Derivation(design, vdot0, base, weights, laws, vdot, cert,
                      tuple(lyap) if lyap is not None else None)


def vdot_under_laws(design: Design, laws) -> sp.Expr:
    """V-dot (nominal form) under arbitrary update laws in (e, v, omega, epsilon_*)."""
    rates = tuple(sp.sympify(law).subs(measured_errors()) for law in laws)
    return vdot_nominal_form(vdot_along_closed_loop(design, rates), design)


def closed_loop_vector_field(design: Design, laws) -> dict[sp.Symbol, sp.Expr]:
    """d/dt of (e1, e2, e3, atilde_L, atilde_R) with (10) in force everywhere."""
    edot = closed_loop_error_dynamics()
    field_ = dict(zip(ERROR_STATES, edot, strict=True))
    field_[a_til_L] = sp.sympify(laws[0]).subs(measured_errors())
    field_[a_til_R] = sp.sympify(laws[1]).subs(measured_errors())
    return {x: sp.expand(substitute_velocity_law(f, design)) for x, f in field_.items()}


TRACKING_S = sp.Symbol("s")


@cache
def tracking_polynomial(design: Design | None = None) -> sp.Expr:
    """The tracking loop alone: (16) under the design's velocity law with
    exact estimates (atilde = 0), linearised at e = 0; the characteristic
    polynomial of that Jacobian in `TRACKING_S`, factored. For (10) on the
    line (omega_r = 0) it is (s + k1)(s^2 + k3 s + k2 v_r^2): (10) corrects
    the cross-track error e2 only through v_r (k2 v_r e2), so the slower
    root of the quadratic, (k3 - sqrt(k3^2 - 4 k2 v_r^2)) / 2 ~ k2 v_r^2 /
    k3, falls with v_r^2: at low reference speeds it is a slow mode of the
    loop whatever the estimator does."""
    design = paper_design() if design is None else design
    edot = closed_loop_error_dynamics().applyfunc(lambda f: substitute_velocity_law(f, design))
    edot = edot.subs({a: 0 for a in ESTIMATION_ERRORS})
    J = edot.jacobian(ERROR_STATES).subs({e: 0 for e in ERROR_STATES})
    return sp.factor(J.charpoly(TRACKING_S).as_expr())


# -- the composite term in discrete time -------------------------------------

@dataclass(frozen=True)
class PredictionRate:
    """How fast the composite terms alone move the estimates, and what that
    asks of the sample period.

    Each prediction error is eps_j = c_j . atilde (linear in atilde) and its
    term atilde-dot = W_j eps_j; together they are the map M = sum_j W_j
    c_j^T. M = -P G with P = diag(rho_k a_k) > 0 and G = sum_j gamma_j c_j
    c_j^T >= 0 (`gram`), so M is similar to -P^(1/2) G P^(1/2): its
    eigenvalues are real, <= 0, and their sum is `rate` = trace M =
    -(gamma / b^2 + gamma_v / 4) (rho_L (v - b w/2)^2 / a_L + rho_R (v + b
    w/2)^2 / a_R) (`stated`). With gamma_v = 0 M has rank one (the yaw rate
    sees only the estimates' difference). The step pairs each error of the
    period just ended with the command that produced it, so along each
    eigenvector x_{k+1} = x_k - mu_i x_{k-1}, 0 <= mu_i <= mu = -Ts rate:
    z^2 - z + mu_i, whose roots are in the unit disc iff `jury` (0 < mu_i <
    1); mu < 1 bounds them all. Beyond 1 the estimates chatter between a_min
    and a_max. In the applied wheel speeds (15) (v -/+ b w/2 = r omega_k /
    ahat_k) the rate is `in_wheels`, largest in size at the wheel limit with
    a_k = ahat_k = a_min."""

    matrix: sp.Matrix                        # M = sum_j W_j c_j^T
    gram: sp.Matrix                          # G, with M = -diag(rho_k a_k) G
    rate: sp.Expr                            # trace M, in (v, omega) applied
    stated: sp.Expr                          # the closed form above
    in_wheels: sp.Expr                       # rate in (omega_L, omega_R, ahat_k)
    wheels: tuple[sp.Symbol, sp.Symbol]      # the omega_L, omega_R of in_wheels
    stated_in_wheels: sp.Expr
    mu: sp.Symbol
    jury: tuple[tuple[str, sp.Expr], ...]    # each > 0 iff |roots| < 1


@cache
def prediction_rate() -> PredictionRate:
    comp = derive(composite_design())
    M, G = sp.zeros(2, 2), sp.zeros(2, 2)
    for sym, eps, weight in comp.design.prediction_errors:
        c = sp.Matrix([[sp.diff(eps, a) for a in ESTIMATION_ERRORS]])
        M += sp.Matrix(comp.weights[sym]) * c
        G += weight * c.T * c
    rate = sp.factor(M.trace())
    wheel_sum = rho_L * (v - b * w / 2) ** 2 / a_L + rho_R * (v + b * w / 2) ** 2 / a_R
    stated = -(gamma / b**2 + gamma_v / 4) * wheel_sum
    wl, wr = sp.symbols("omega_L omega_R", real=True)
    # (v, omega) that the wheel speeds (wl, wr) realise through (15) with ahat
    sol = sp.solve(list(wheel_speeds(v, w, a_hat_L, a_hat_R) - sp.Matrix([wl, wr])), [v, w],
                   dict=True)[0]
    in_wheels = sp.factor(rate.subs(sol))
    stated_in_wheels = -(gamma / b**2 + gamma_v / 4) * r**2 * (
        rho_L * wl**2 / (a_L * a_hat_L**2) + rho_R * wr**2 / (a_R * a_hat_R**2))
    mu, z = sp.symbols("mu z", real=True)
    a2, a1, a0 = sp.Poly(z**2 - z + mu, z).all_coeffs()
    jury = (("p(1)", sp.factor(a2 + a1 + a0)), ("p(-1)", sp.factor(a2 - a1 + a0)),
            ("1 - a0^2", sp.factor(a2**2 - a0**2)))
    return PredictionRate(M, G, rate, stated, in_wheels, (wl, wr), stated_in_wheels, mu, jury)
