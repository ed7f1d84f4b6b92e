"""Turn every claim of the design, and every printed equation it uses, into
an exact check.

A claim compares a derived expression with a stated one; its residual is the
canonical difference (`algebra.canonical`), "0" where it holds. Claims of
origin "paper" check an equation as printed; a failing one is an erratum and
does not fail the run. Claims of origin "design" are the toolkit's own
design; any failure makes `ok` false.
"""

import math
import multiprocessing
import re
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import cache
from itertools import product
from pathlib import Path

import numpy as np
import sympy as sp

from wmrslip.config.conditions import check_gains, sample_period_bound
from wmrslip.config.gains import Gains
from wmrslip.design import bias_observer, invariant, model, observer, paper
from wmrslip.design.algebra import residual
from wmrslip.design.control import (
    Derivation,
    composite_design,
    derive,
    measured_errors,
    paper_design,
    prediction_rate,
    substitute_velocity_law,
    tracking_polynomial,
    vdot_nominal_form,
    vdot_under_laws,
)
from wmrslip.design.symbols import (
    L,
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
    gamma,
    gamma_v,
    r,
    rho_L,
    rho_R,
    t,
    v,
    v_obs,
    v_r,
    w,
    w_obs,
    w_r,
    z3_til,
    z4_til,
)
from wmrslip.program import continuous, diskcache, ekf, noise, ranges, sampled
from wmrslip.program.hoist import configured
from wmrslip.program.plant import closed_form_increment
from wmrslip.program.step import Variant


@dataclass(frozen=True)
class Claim:
    id: str
    paper_eq: str | None
    origin: str  # "design" or "paper"
    holds: bool
    statement: str
    residual: str

    def as_dict(self):
        return {"id": self.id, "paper_eq": self.paper_eq, "origin": self.origin,
                "holds": self.holds, "statement": self.statement, "residual": self.residual}


def _flat(x) -> list:
    return list(x) if isinstance(x, sp.MatrixBase | tuple | list) else [x]


def _identity(cid, eq, origin, statement, lhs, rhs) -> Claim:
    res = [residual(a, c) for a, c in zip(_flat(lhs), _flat(rhs), strict=True)]
    holds = all(x == 0 for x in res)
    text = "0" if holds else (str(res[0]) if len(res) == 1 else
                              "; ".join(f"[{i}] {x}" for i, x in enumerate(res) if x != 0))
    return Claim(cid, eq, origin, holds, statement, text)


def _fact(cid, eq, origin, statement, holds, residual_text) -> Claim:
    return Claim(cid, eq, origin, bool(holds), statement, "0" if holds else residual_text)


# -- the paper's printed equations, checked as printed -------------------------

def paper_claims(plain: Derivation) -> list[Claim]:
    out = []
    # (6) from (5): omega_r = (x' y'' - x'' y') / (x'^2 + y'^2).
    vr_t, th_t = sp.Function("v_r", real=True)(t), sp.Function("theta_r", real=True)(t)
    xd, yd = vr_t * sp.cos(th_t), vr_t * sp.sin(th_t)
    wr6 = (xd * yd.diff(t) - xd.diff(t) * yd) / (xd**2 + yd**2)
    out.append(_identity("reference.omega_r", "(6)", "paper",
                         "omega_r of (6) equals d(theta_r)/dt along (5)", wr6, th_t.diff(t)))
    out.append(_identity("error_dynamics", "(9)", "paper",
                         "(9) is d/dt of (8) along (3) and (5)",
                         paper.eq9(), model.error_dynamics()))
    out.append(_identity("T", "(11)", "paper", "T of (11) is the Jacobian of (4)",
                         paper.eq11_T(), model.T_matrix()))
    out.append(_identity("T_inverse", "(12)", "paper", "(12) is the inverse of T",
                         paper.eq12_T_inverse(), model.T_inverse()))
    out.append(_identity("wheel_map", "(15)", "paper",
                         "(15) is T^-1 in a_k = 1/(1 - i_k)",
                         paper.eq15_wheel_map(a_L, a_R), model.wheel_map_matrix()))
    cl = model.closed_loop_error_dynamics()
    hat_is = {sp.Symbol("ahat_R", positive=True): a_R + a_til_R}
    out.append(_identity("closed_loop", "(16)", "paper",
                         "(16) is (9) with the true velocities of (4) under the wheel map (15)",
                         paper.eq16().subs(hat_is), cl))
    out.append(_identity("vdot_chain_rule", "(18)", "paper",
                         "(18) is the time derivative of (17) along (16)",
                         paper.eq18(cl), plain.vdot_unknown_rates))
    nominal = vdot_nominal_form(plain.vdot_unknown_rates, plain.design)
    out.append(_identity("vdot_substituted", "(19)", "paper",
                         "(19) is (18) with (10) and (16) substituted",
                         paper.eq19(), nominal))
    printed = paper.update_law_20()
    out.append(_identity("update_laws", "(20)", "paper",
                         "(20) equals the laws that cancel every atilde term of (19)",
                         sp.Matrix(printed), sp.Matrix(plain.laws)))
    out.append(_identity("vdot_under_printed_laws", "(21)", "paper",
                         "substituting (20) into (19) gives (21)",
                         vdot_under_laws(plain.design, printed), paper.eq21()))
    de = sp.symbols("de1 de3")
    dV21 = sp.Function("e1")(t), sp.Function("e3")(t)
    v21 = paper.eq21().subs({e1: dV21[0], e3: dV21[1]}).diff(t)
    v21 = v21.subs({dV21[0].diff(t): de[0], dV21[1].diff(t): de[1]}).subs(
        {dV21[0]: e1, dV21[1]: e3})
    out.append(_identity("vddot", "(32)", "paper", "(32) is the time derivative of (21)",
                         paper.eq32(*de), v21))
    e3dot = substitute_velocity_law(cl[2], plain.design)
    out.append(_identity("e3_dot", "(33)", "paper",
                         "(33) is e3-dot of the closed loop (9), (10) under slip (16)",
                         paper.eq33(), e3dot))
    # (34): d/dt of (33) with v_r(t) as Assumption 2 allows.
    e2f, e3f = sp.Function("e2")(t), sp.Function("e3")(t)
    d33 = paper.eq33().subs({v_r: vr_t, e2: e2f, e3: e3f}).diff(t)
    d34 = paper.eq34(e2f.diff(t), e3f.diff(t)).subs({v_r: vr_t, e3: e3f})
    out.append(_identity("e3_ddot", "(34)", "paper",
                         "(34) is the time derivative of (33) (v_r may vary, Assumption 2)",
                         d34, d33))
    d3, d4 = observer.error_dynamics(v, w, v, w)
    out.append(_identity("observer_error", "(25)", "paper",
                         "(25) is d/dt of z - zhat along (24) and (23)",
                         sp.Matrix(paper.eq25()), sp.Matrix([d3, d4])))
    out.append(_identity("observer_vdot", "(27)", "paper",
                         "(27) is d/dt of (26) along (25)", paper.eq27(), observer.vdot_observer()))
    th_hat, th_r = sp.symbols("thetahat theta_r", real=True)
    out.append(_identity("e3_from_estimate", "(30)", "paper",
                         "'e3 = thetahat - theta_r' (after (30)) agrees with (8)",
                         paper.e3_after_30(th_hat, th_r), th_r - th_hat))
    # Remark 3: the observer is fed the commanded (v, omega), not the true ones.
    out.append(_identity("separation", "Remark 3", "paper",
                         "(27) still holds when the observer is fed the commanded (v, omega) "
                         "while slip makes the true ones differ",
                         observer.vdot_observer(v_obs, w_obs), observer.vdot_observer()))
    # Section VI-A: trajectory equations against the stated velocities.
    for name, traj in (("line", paper.STRAIGHT_LINE), ("circle", paper.CIRCLE)):
        x, y = traj["x"](t), traj["y"](t)
        vr6 = sp.sqrt(x.diff(t) ** 2 + y.diff(t) ** 2)
        wr = (x.diff(t) * y.diff(t, 2) - x.diff(t, 2) * y.diff(t)) / vr6**2
        got = sp.Matrix([sp.simplify(vr6), sp.simplify(wr)])
        out.append(_identity(f"reference_{name}", "Sec. VI-A", "paper",
                             f"the {name} x = {x}, y = {y} has the stated v_r = {traj['v_r']}, "
                             f"omega_r = {traj['omega_r']} (by (6))",
                             sp.Matrix([traj["v_r"], traj["omega_r"]]), got))
    return out


# -- the toolkit's own design ---------------------------------------------------

def _law_text(derivation: Derivation) -> str:
    return "; ".join(f"d(ahat_{s})/dt = {sp.factor(law)}"
                     for s, law in zip("LR", derivation.laws, strict=True))


def design_claims(der: Derivation, label: str) -> list[Claim]:
    out = []
    lin = sp.Poly(sp.expand(vdot_under_laws(der.design, der.laws)), a_til_L, a_til_R)
    linear = [lin.coeff_monomial(a_til_L), lin.coeff_monomial(a_til_R)]
    out.append(_identity(f"{label}.laws_cancel", None, "design",
                         f"[{label}] the derived laws cancel every atilde-linear term of V-dot: "
                         + _law_text(der), sp.Matrix(linear), sp.Matrix([0, 0])))
    cert = der.certificate
    form = " ".join(f"- ({sp.factor(c)}) ({m})^2" for _, c, m in cert.terms if c != 0) or "0"
    out.append(_fact(f"{label}.certificate", "(21)", "design",
                     f"[{label}] V-dot = {form} exactly under the derived laws",
                     cert.found and cert.remainder == 0,
                     str(cert.remainder)))
    conds, nonneg = der.conditions(), der.weight_conditions()
    symbolic = (all(sp.sympify(c).is_positive for _, c in conds)
                and all(sp.sympify(c).is_nonnegative for _, c in nonneg))
    out.append(_fact(f"{label}.sign_conditions", None, "design",
                     f"[{label}] V > 0 and V-dot <= 0 when " +
                     ", ".join([f"{sp.factor(c)} > 0" for _, c in conds]
                               + [f"{sp.factor(c)} >= 0" for _, c in nonneg])
                     + " (true under the assumptions gains > 0, a_k > 0)",
                     symbolic, "not implied by the symbol assumptions"))
    out += projection_claims(der, label)
    for ref in invariant.REFERENCES:
        inv = invariant.largest_invariant_set(der, ref)
        out.append(_fact(f"{label}.invariant_set.{ref}", "Theorem 2", "design",
                         f"[{label}] largest invariant set in {{V-dot = 0}}, {ref} reference: "
                         f"{inv.describe()}", inv.equilibria,
                         "family found is not made of equilibria; LaSalle not resolved"))
    if der.design.prediction_errors:
        out += regressor_claims(label)
    return out


def regressor_claims(label: str) -> list[Claim]:
    """Where the trivial invariant set loses isolation (invariant.
    degeneracy_conditions), with both prediction errors and with the yaw
    rate's alone (gamma_v = 0): the factors in (v_r, omega_r) must be the
    stated ones. The speed error removes v_r = 0 (turning on the spot, both
    wheels move) from the list."""
    vr, wr = sp.Symbol("v_r", positive=True), sp.Symbol("omega_r", real=True)
    wheels = [sp.expand(b * wr - 2 * vr), sp.expand(b * wr + 2 * vr)]
    out = []
    for cid, with_speed, stated, text in (
            ("regressor_conditions", True, wheels,
             "b omega_r = +-2 v_r (a wheel's reference speed is 0)"),
            ("regressor_conditions_yaw_only", False, [vr, *wheels],
             "v_r = 0 or b omega_r = +-2 v_r (gamma_v = 0: the yaw rate alone sees only the "
             "estimates' difference)")):
        det = invariant.degeneracy_conditions(derive(composite_design(with_speed)))
        factors = [] if det is None else [
            f for f, _ in sp.factor_list(det.subs(sp.Symbol("v_r", real=True), vr))[1]
            if f.has(vr) or f.has(wr)]
        same = det is not None and (
            {sp.expand(f) for f in factors} | {sp.expand(-f) for f in factors}
            >= set(stated) and len(factors) == len(stated))
        out.append(_fact(f"{label}.{cid}", None, "design",
                         f"[{label}] the trivial invariant set is isolated unless {det} = 0, "
                         f"i.e. {text}", same, f"factors {factors}, stated {stated}"))
    return out


def projection_claims(der: Derivation, label: str) -> list[Claim]:
    """Step 7: with ahat_k projected onto [a_min, a_max] (a_min <= a_k <= a_max),
    every active-set case keeps V-dot <= 0.

    Active at the lower bound: atilde_k <= 0 and the law pushes down (u_k <= 0),
    the rate is set to 0; at the upper bound the signs flip. The exact identity
    V-dot = certificate - sum_active atilde_k u_k / (rho_k a_k) is checked,
    then the sign of each extra term under its case's sign assumptions."""
    out = []
    cert = der.certificate.form()
    true_laws = [sp.sympify(u).subs(measured_errors()) for u in der.laws]
    rhos, aks, atil = (rho_L, rho_R), (a_L, a_R), (a_til_L, a_til_R)
    vdot_cache = {}
    for cases in product(("interior", "lower", "upper"), repeat=2):
        active = tuple(c != "interior" for c in cases)
        if active not in vdot_cache:
            rates = [0 if act else u for act, u in zip(active, der.laws, strict=True)]
            vdot_cache[active] = vdot_under_laws(der.design, rates)
        extra = sum(-atil[k] * true_laws[k] / (rhos[k] * aks[k]) for k in range(2) if active[k])
        ident = residual(vdot_cache[active], cert + extra)
        signs_ok = True
        for k, case in enumerate(cases):
            if case == "interior":
                continue
            d, g = sp.Symbol("d", nonnegative=True), sp.Symbol("g", nonnegative=True)
            sgn = -1 if case == "lower" else 1
            term = -(sgn * d) * (sgn * g) / (rhos[k] * aks[k])
            signs_ok &= bool(term.is_nonpositive)
        desc = ", ".join(f"{s}: {c}" for s, c in zip("LR", cases, strict=True))
        out.append(_fact(f"{label}.projection.{cases[0]}_{cases[1]}", None, "design",
                         f"[{label}] projection ({desc}) keeps V-dot <= 0: V-dot = certificate"
                         + "".join(f" - atilde_{s} u_{s}/(rho_{s} a_{s})"
                                   for s, act in zip("LR", active, strict=True) if act),
                         ident == 0 and signs_ok,
                         str(ident) if ident != 0 else "sign of the extra term not definite"))
    return out


def observer_claims() -> list[Claim]:
    out = []
    dv, dw = sp.symbols("delta_v delta_omega", real=True)
    fed = observer.vdot_observer(v + dv, w + dw)
    z3h, z4h = sp.symbols("zhat_3 zhat_4", real=True)
    th = sp.Symbol("theta", real=True)
    extra = dw * (z3_til * z4h - z4_til * z3h) + L * dv * (z3_til * z3h + z4_til * z4h)
    rhs = -L * v * (z3_til**2 + z4_til**2) + extra
    back = {z3h: sp.cos(th) - z3_til, z4h: sp.sin(th) - z4_til}
    lhs = fed.subs(sp.Function("theta", real=True)(t), th)
    out.append(_identity("observer.mismatch", "(27)", "design",
                         "fed v + delta_v, omega + delta_omega, V_o-dot = -L v |ztilde|^2 "
                         "+ delta_omega (ztilde_3 zhat_4 - ztilde_4 zhat_3) "
                         "+ L delta_v (ztilde_3 zhat_3 + ztilde_4 zhat_4): sign-indefinite, so "
                         "the separation of Remark 3 needs the slip estimates to converge",
                         lhs, rhs.subs(back)))
    Ts, _, n, bound = observer.euler_contraction_bound()
    out.append(_identity("observer.euler_bound", None, "design",
                         f"the Euler map of (25) scales |ztilde|^2 by {n}; it contracts iff "
                         f"0 < T_s < {bound}", n.subs(Ts, bound), 1))
    return out


def bias_claims() -> list[Claim]:
    """The gyro bias in (23), and the bias-estimating observer.

    Ids under `bias.`; each has an unbiased counterpart named after it
    (bias.observer.mismatch <-> observer.mismatch, ...)."""
    B = bias_observer
    out = []
    zt = B._truth()
    stated25 = [-L * v * z3_til - w * z4_til, w * z3_til - L * v * z4_til]
    forcing = B.bias_forcing()
    out.append(_identity("bias.observer.error", "(25)", "design",
                         "(23) fed a gyro reading omega + beta_g: ztilde-dot = (25) + beta_g "
                         "(zhat_4, -zhat_3)", sp.Matrix(B.biased_error_dynamics()),
                         sp.Matrix([a + f for a, f in zip(stated25, forcing, strict=True)])))
    (p1, p2), rates = B.heading_frame_dynamics()
    bg = B.beta_g
    out.append(_identity("bias.observer.heading_frame", "(25)", "design",
                         "in the robot's frame, p = R(theta)^T zhat obeys p1-dot = L v (1 - p1) "
                         "- beta_g p2, p2-dot = beta_g p1 - L v p2: free of theta and omega",
                         sp.Matrix(rates), sp.Matrix([L * v * (1 - p1) - bg * p2,
                                                      bg * p1 - L * v * p2])))
    off = B.heading_offset()
    fed = B.heading_offset(v_obs)
    (f1, f2) = fed.p
    s = sp.Symbol("s")
    den = L**2 * v**2 + bg**2
    den_o = L**2 * v_obs**2 + bg**2
    out.append(_identity("bias.observer.heading_offset", None, "design",
                         "with constant v and bias the plain observer settles at p = (L^2 v^2, "
                         "L v beta_g)/(L^2 v^2 + beta_g^2): heading-estimate offset "
                         "thetahat - theta = atan(beta_g/(L v)), |zhat| = L v/sqrt(L^2 v^2 + "
                         "beta_g^2), for any omega; eigenvalues -L v +- i beta_g (stable for "
                         "L v > 0). Fed the commanded v_o while moving at v (slip): p = "
                         "(L^2 v v_o, L v beta_g)/(L^2 v_o^2 + beta_g^2), offset "
                         "atan(beta_g/(L v_o))",
                         sp.Matrix([off.equilibrium[p1], off.equilibrium[p2], off.tan_offset,
                                    off.charpoly, fed.equilibrium[f1], fed.equilibrium[f2],
                                    fed.tan_offset]),
                         sp.Matrix([L**2 * v**2 / den, L * v * bg / den, bg / (L * v),
                                    (s + L * v) ** 2 + bg**2, L**2 * v * v_obs / den_o,
                                    L * v * bg / den_o, bg / (L * v_obs)])))
    upd = B.update_law()
    out.append(_identity("bias.update.measurable", None, "design",
                         f"the bias update d(betahat_g)/dt = {upd} (position rates, i.e. "
                         "per-sample increments over Ts) equals rho_b v (ztilde_3 zhat_4 - "
                         "ztilde_4 zhat_3) along (3): the unmeasured cross term, weighted by v",
                         upd.subs(zt), (B.rho_b * v * (z3_til * B.zh4 - z4_til * B.zh3)).subs(zt)))
    out.append(pairing_claim())
    ws = B.find_weight()
    out.append(_fact("bias.lyapunov_weight", None, "design",
                     "V_o = P |ztilde|^2/2 + btilde^2/(2 rho_b): the btilde-linear part of "
                     f"V_o-dot vanishes iff P = {ws.weight}; a constant weight (P = 1) leaves "
                     f"V_o-dot + L v |ztilde|^2 = {ws.constant_residual}, so no time-invariant "
                     "V_o of this form has a certificate; V_o uses P = v (> 0 while moving)",
                     ws.weight == v, f"weight found: {ws.weight}"))
    res = B.certificate_residual()
    out.append(_fact("bias.observer.certificate", "(27)", "design",
                     "V_o = v |ztilde|^2/2 + btilde^2/(2 rho_b) along the bias-estimating "
                     "observer: V_o-dot = -(L v^2 - vdot/2) |ztilde|^2 exactly; V_o > 0 and "
                     "V_o-dot <= 0 when v > 0 and vdot < 2 L v^2 (counterpart of (27))",
                     res == 0, str(res)))
    sos, sols = B.invariant_set()
    standing = sp.expand(upd.subs(zt).subs(v, 0))
    out.append(_fact("bias.observer.invariant_set", "Theorem 1", "design",
                     "largest invariant set in {V_o-dot = 0}: staying at ztilde = 0 needs "
                     f"|ztilde-dot|^2 = {sos} = 0, so {{ztilde = 0, btilde = 0}} only, while "
                     "v > 0 and vdot < 2 L v^2; at v = 0 the update is identically 0 (no "
                     "heading information in the positions: the bias is unobservable)",
                     sos == B.b_til**2 and sols == [0] and standing == 0,
                     f"sum of squares {sos}, solutions {sols}, update at v = 0: {standing}"))
    dv, extra = B.mismatch()
    (q1, q2), fed_rates = B.heading_frame_dynamics(v_obs, 0)
    at_rest = [r.subs({q1: v / v_obs, q2: 0}) for r in fed_rates]
    out.append(_identity("bias.observer.mismatch", "(27)", "design",
                         "fed the commanded v_o = v + delta_v under slip (the update uses "
                         "measured increments), V_o-dot = certificate + L v delta_v (ztilde_3 "
                         "zhat_3 + ztilde_4 zhat_4), sign-indefinite as for (23), but radial: "
                         "with the bias matched the heading-frame estimate rests at "
                         "p = (v/v_o, 0), heading exact",
                         sp.Matrix([extra, *at_rest]),
                         sp.Matrix([(L * v * dv * (z3_til * B.zh3 + z4_til * B.zh4)).subs(zt),
                                    0, 0])))
    eb = B.euler_bound()
    Ts_, (c_, s_), M = B.discrete_map()
    _, _, J = B.linearised_heading_frame()
    line = {c_: 1, s_: 0, w: 0}
    out.append(_identity("bias.observer.euler_bound", None, "design",
                         "straight line (omega = 0): the step's Euler map, linearised in the "
                         "heading frame (radial, lateral, btilde), is I + T_s J with "
                         "eigenvalue 1 - L v T_s and the block [[1 - L v T_s, -T_s], "
                         "[rho_b v T_s, 1]]; Jury's conditions: "
                         + "; ".join(f"{lab} = {sp.factor(st)}" for lab, _, st in eb.jury)
                         + f" > 0, i.e. a contraction iff 0 < T_s < {eb.bound}. With omega != 0 "
                         "the map's eigenvalues depend on cos, sin of omega T_s (no closed "
                         "form); the gains check evaluates them",
                         sp.Matrix([*[e for _, e, _ in eb.jury], *(M.subs(line) - sp.eye(3))]),
                         sp.Matrix([*[st for _, _, st in eb.jury], *(Ts_ * J.subs(w, 0))])))
    for cid, err, what, consequence in (
            ("bias.composite.raw_gyro", bg, "the raw gyro (bias beta_g)",
             "at e1 = sin e3 = 0, V-dot = -gamma epsilon (epsilon + beta_g) > 0 while epsilon "
             "lies between 0 and -beta_g: the estimates are pushed off the truth"),
            ("bias.composite.certificate", B.b_til, "the bias-corrected gyro (error btilde)",
             "the excess gamma btilde^2/4 vanishes as the bias estimate converges")):
        vd, _ = B.composite_vdot_with_gyro_error(err)
        first, second = B.composite_stated(err)
        out.append(_identity(cid, "(21)", "design",
                             f"[composite] prediction error from {what}: V-dot = certificate - "
                             f"gamma epsilon {err} = -k1 e1^2 - (k3/k2) sin^2 e3 - gamma_v "
                             f"epsilon_v^2 - gamma (epsilon + {err}/2)^2 + gamma {err}^2/4: "
                             f"{consequence}",
                             sp.Matrix([vd, vd]), sp.Matrix([first, second])))
    return out


def range_claims(gains: Gains, source: str, analysis: dict) -> list[Claim]:
    """One claim per generated real type: no overflow and no precision lost
    anywhere in the step inside the gains file's envelope (design.ranges)."""
    out = []
    for tname in ranges.REAL_TYPES:
        probs = analysis["problems"][tname]
        wheel = max(analysis["outputs"][n]["max_abs"] for n in ("omega_L", "omega_R"))
        out.append(_fact(f"gains.range_{tname}", None, "design",
                         f"inside the [envelope] of {source}, every intermediate of the "
                         f"{tname} step is finite and keeps precision (worst wheel command "
                         f"{wheel:.3g} rad/s)", not probs, "; ".join(probs)))
    return out


def gains_claims(gains: Gains, source: str) -> list[Claim]:
    out = []
    errs = check_gains(gains)
    out.append(_fact("gains.sign_conditions", None, "design",
                     f"the gains of {source} ({gains.law} law) satisfy the derived sign "
                     "conditions", not errs, "; ".join(errs)))
    worst = sample_period_bound(gains)
    out.append(_fact("gains.sample_period", None, "design",
                     f"T_s = {gains.Ts} s is below the Euler contraction bound of the "
                     f"observer over v in [{gains.v_min}, {gains.v_max}], |omega| <= "
                     f"{gains.omega_max}: {worst:.6g} s", gains.Ts < worst,
                     f"T_s = {gains.Ts} >= {worst:.6g} ([sampling] Ts)"))
    out.append(bias_sample_period_claim(gains, worst))
    out.append(adaptation_sample_period_claim(gains))
    return out


def adaptation_period_load(gains: Gains) -> tuple[float, str]:
    """mu = Ts |rate| of control.prediction_rate at its largest over what
    the gains admit: the applied wheel speeds at the wheel limit with a_k =
    ahat_k = a_min (each term of the rate in wheel speeds is increasing in
    omega_k^2 and decreasing in a_k, ahat_k); without a limit, the speed
    box's corners (v in {v_min, v_max}, omega = +-omega_max) with a_k = a_min."""
    p = prediction_rate()
    at = {gamma: gains.gamma, gamma_v: gains.gamma_v, rho_L: gains.rho_L, rho_R: gains.rho_R,
          b: gains.b, r: gains.r,
          a_L: gains.a_min, a_R: gains.a_min, a_hat_L: gains.a_min, a_hat_R: gains.a_min}
    if gains.wheel_limit > 0:
        rate = float(p.in_wheels.subs(at).subs({wk: gains.wheel_limit for wk in p.wheels}))
        where = f"both wheels at the {gains.wheel_limit:g} rad/s limit, a_k = ahat_k = a_min"
    else:
        rate = min(float(p.rate.subs(at).subs({v: vv, w: ww}))
                   for vv in (gains.v_min, gains.v_max)
                   for ww in (-gains.omega_max, gains.omega_max))
        where = (f"the speed box's corners (v <= {gains.v_max:g} m/s, |omega| <= "
                 f"{gains.omega_max:g} rad/s; no wheel limit), a_k = a_min")
    return gains.Ts * -rate, where


def adaptation_sample_period_claim(gains: Gains) -> Claim:
    """The composite term's discrete contraction (control.prediction_rate):
    mu < 1 wherever the gains let the robot go."""
    if gains.law != "composite":
        return _fact("gains.adaptation_sample_period", None, "design",
                     f"the {gains.law} law has no prediction-error term: no condition on T_s "
                     "from the adaptation", True, "")
    mu, where = adaptation_period_load(gains)
    return _fact("gains.adaptation_sample_period", None, "design",
                 f"T_s = {gains.Ts} s: the composite terms' discrete update (the errors "
                 "of the period just ended, x_(k+1) = x_k - mu_i x_(k-1)) contracts, mu = T_s "
                 "(gamma / b^2 + gamma_v / 4) r^2 sum rho_k omega_k^2 / (a_k ahat_k^2) = "
                 f"{mu:.4g} < 1 at its largest ({where})", mu < 1,
                 f"mu = {mu:.4g} >= 1: the estimates chatter between a_min and a_max whenever "
                 "the wheels run that fast; lower Ts, gamma, gamma_v, rho_L, rho_R or "
                 "[sampling] wheel_limit")


def bias_sample_period_claim(gains: Gains, plain_bound: float, grid: int = 25) -> Claim:
    """The bias observer's Euler map (bias_observer.discrete_map) at the
    gains: Jury's conditions on its characteristic polynomial
    (bias_observer.discrete_jury) must hold on a grid of the speed box
    (v in [v_min, v_max], |omega| <= omega_max), and T_s must lie below the
    straight-line bound; with omega != 0 there is no closed form."""
    Ts_, (c_, s_), _ = bias_observer.discrete_map()
    eb = bias_observer.euler_bound()
    at = {L: gains.L, bias_observer.rho_b: gains.rho_b, Ts_: gains.Ts}
    jury = [(lab, sp.lambdify([v, w, c_, s_], e.subs(at), "math"))
            for lab, e in bias_observer.discrete_jury()]
    failed = []
    for i in range(grid):
        vv = gains.v_min + (gains.v_max - gains.v_min) * i / (grid - 1)
        for j in range(2 * grid + 1):
            ww = gains.omega_max * (j - grid) / grid
            args = (vv, ww, math.cos(ww * gains.Ts), math.sin(ww * gains.Ts))
            failed += [f"{lab} at v = {vv:.3g}, omega = {ww:.3g}" for lab, fn in jury
                       if not fn(*args) > 0]
    line = min(float(eb.bound.subs({L: gains.L, bias_observer.rho_b: gains.rho_b, v: vv}))
               for vv in (gains.v_min, gains.v_max))
    used = " (the variant in use)" if gains.variant == "bias" else ""
    ok = not failed and gains.Ts < min(line, plain_bound)
    return _fact("bias.gains.sample_period", None, "design",
                 f"T_s = {gains.Ts} s, rho_b = {gains.rho_b}{used}: the bias observer's "
                 "linearised Euler map is a contraction (Jury's conditions on its "
                 f"characteristic polynomial) on a {grid} x {2 * grid + 1} grid of v in "
                 f"[{gains.v_min}, {gains.v_max}], |omega| <= {gains.omega_max}; straight-line "
                 f"bound min(2/(L v), L/rho_b) = {line:.6g} s, bound of (25) {plain_bound:.6g} s",
                 ok, "; ".join(failed[:3]) or f"T_s = {gains.Ts} >= {min(line, plain_bound):.6g}"
                 " ([sampling] Ts, [observer] rho_b)")

def theorem2_claim(plain: Derivation) -> Claim:
    sets = {ref: invariant.largest_invariant_set(plain, ref) for ref in invariant.REFERENCES}
    bad = [f"{ref}: {s.describe()}" for ref, s in sets.items() if not s.trivial]
    return _fact("theorem2", "Theorem 2", "paper",
                 "with (10), (15) and the update laws, e -> 0 (LaSalle: the largest invariant "
                 "set in {V-dot = 0} is e = 0 with exact estimates)",
                 not bad, "non-trivial invariant sets (e2 and estimates settle off zero): "
                 + "; ".join(bad))


def _symbolic_rows() -> list[dict]:
    """Every claim that does not depend on the gains, as rows, kept on disk
    by the hash of the design code (`program.diskcache`)."""
    return diskcache.cached("symbolic", {}, lambda: [c.as_dict() for c in _derive_claims()])


def _claims_of(rows) -> tuple["Claim", ...]:
    return tuple(Claim(**{k: r[k] for k in ("id", "paper_eq", "origin", "holds", "statement",
                                            "residual")}) for r in rows)


@cache
def _symbolic_claims():
    return _claims_of(_symbolic_rows())


def _derive_claims():
    plain = derive(paper_design())
    comp = derive(composite_design())
    claims = paper_claims(plain) + [theorem2_claim(plain)]
    claims += design_claims(plain, "derived") + design_claims(comp, "composite")
    claims += observer_claims() + bias_claims() + prediction_rate_claims() + ekf_claims()
    return tuple(claims)


def prediction_rate_claims() -> list[Claim]:
    """control.prediction_rate: the composite terms' eigenvalues (real, <= 0,
    their sum in closed form), and the discrete condition they set (Jury)."""
    p = prediction_rate()
    P = sp.diag(rho_L * a_L, rho_R * a_R)
    out = [_identity("composite.prediction_rate", None, "design",
                     "[composite] the prediction-error terms sum_j W_j eps_j = M atilde with "
                     "M = -diag(rho_k a_k) G, G = sum_j gamma_j c_j c_j^T >= 0 (so M's "
                     "eigenvalues are real and <= 0); trace M = -(gamma / b^2 + gamma_v / 4) "
                     "(rho_L (v - b omega/2)^2 / a_L + rho_R (v + b omega/2)^2 / a_R), in the "
                     "applied wheel speeds (15) -(gamma / b^2 + gamma_v / 4) r^2 (rho_L "
                     "omega_L^2 / (a_L ahat_L^2) + rho_R omega_R^2 / (a_R ahat_R^2)); with "
                     "gamma_v = 0, rank one (det M = 0)",
                     sp.Matrix([*(p.matrix + P * p.gram), p.gram[0, 1] - p.gram[1, 0],
                                p.rate, p.in_wheels, p.matrix.det().subs(gamma_v, 0)]),
                     sp.Matrix([0, 0, 0, 0, 0, p.stated, p.stated_in_wheels, 0]))]
    out.append(speed_measurement_claim())
    region = sp.reduce_inequalities([e > 0 for _, e in p.jury] + [p.mu > 0], p.mu)
    want = sp.And(p.mu > 0, p.mu < 1)
    out.append(_fact("composite.discrete_condition", None, "design",
                     "[composite] the step pairs the errors of the period just ended with "
                     "the command that produced them: along each eigenvector of M, x_(k+1) = "
                     "x_k - mu x_(k-1), mu = -T_s (eigenvalue) > 0; Jury's conditions on z^2 - z "
                     "+ mu (" + ", ".join(
                         f"{lab} = {e}" for lab, e in p.jury) + ") hold iff 0 < mu < 1",
                     sp.simplify(sp.Equivalent(region, want)) == sp.true, str(region)))
    return out


def ekf_claims() -> list[Claim]:
    """What is proved of the EKF peer's model (program/ekf.py): its slip
    states u_k = 1/a_k enter (4) linearly, and its prediction is the exact
    arc of (3) that the plant integrates. Not a claim, and printed as such
    by `verify`: the closed loop of the law fed by the EKF (certainty
    equivalence) has no certificate."""
    stmts, f, _ = ekf.process_statements()
    X, Y, th, uL, uR, _bg = ekf.STATE
    wL, wR = ekf.INPUTS
    h = ekf.PERIOD
    # the arc with sinc written as sin(x)/x, the form plant.closed_form_increment proves
    exact = [(sym, sp.sin(ekf.HALF_TURN) / ekf.HALF_TURN if sym == ekf.SINC_HALF else e)
             for sym, e in stmts]
    pose = ekf.inline(exact, sp.Matrix(f[:3]))
    v, w = ekf.body_velocity_u(wL, wR, uL, uR)
    dX, dY = closed_form_increment(v, w, th, h)
    u = sp.Symbol("u", real=True)
    one_angle = {wL: sp.solve(sp.Eq(w * h / 2, u), wL)[0]}  # one angle u, as the proofs above
    return [
        _fact("ekf.velocity_linear_in_u", "(4)", "design",
              "[EKF] with u_k = 1/a_k as the slip states, the body velocities (4) are linear "
              "in u_L, u_R (every second derivative is 0): the filter's slip states carry no "
              "linearisation error", ekf.velocity_is_linear_in_u(),
              "a second derivative of (4) in u is not 0"),
        _identity("ekf.prediction_is_the_exact_arc", "(3)", "design",
                  "[EKF] the prediction moves the pose by the exact arc of (3) over the "
                  "period, the wheel speeds held (plant.closed_form_increment), and turns it "
                  "by omega h",
                  sp.Matrix([pose[0] - X, pose[1] - Y, pose[2] - th]).subs(one_angle),
                  sp.Matrix([dX, dY, w * h]).subs(one_angle)),
    ]


def speed_measurement_claim() -> Claim:
    """What the step's speed error reads: the increment of (3) over one
    period with (v, omega) held (plant.closed_form_increment), projected on
    the heading estimate at the period's end (theta_1 + thetatilde), over
    T_s. Exactly v sinc(omega T_s/2) cos(omega T_s/2 + thetatilde): with an
    exact heading estimate v sin(omega T_s)/(omega T_s), a relative bias of
    (omega T_s)^2/6 to leading order (1.7e-5 at 10 rad/s, 1 ms)."""
    vv, ww, th0, h, th_err = sp.symbols("v omega theta0 T_s thetatilde", real=True)
    dX, dY = closed_form_increment(vv, ww, th0, h)
    heading = th0 + ww * h + th_err
    measured = (dX * sp.cos(heading) + dY * sp.sin(heading)) / h
    half = ww * h / 2
    stated = vv * sp.sin(half) / half * sp.cos(half + th_err)
    x, u = sp.symbols("x u", real=True)
    bias = sp.series(1 - sp.sin(x) / x, x, 0, 4).removeO()
    # omega = 2 u / T_s, so that the canonical form sees one angle u (as
    # plant.exact_flow_residuals does)
    one_angle = {ww: 2 * u / h}
    return _identity("composite.speed_measurement", None, "design",
                     "[composite] the speed error's measurement, the position increment of "
                     "the period along the heading estimate over T_s, is v sinc(omega T_s/2) "
                     "cos(omega T_s/2 + thetatilde) exactly; with thetatilde = 0, v sin(omega "
                     "T_s)/(omega T_s), relative bias (omega T_s)^2/6 + O((omega T_s)^4)",
                     sp.Matrix([measured, measured.subs(th_err, 0), bias]).subs(one_angle),
                     sp.Matrix([stated, vv * sp.sin(2 * half) / (2 * half), x**2 / 6]
                               ).subs(one_angle))


def pairing_claim() -> Claim:
    """What the step's bias update reads: the increment of (3) over one
    period with (v, omega) held (plant.closed_form_increment), crossed with
    zhat = (cos, sin)(theta_1 + thetatilde) at the period's end rotated back
    by u = omega T_s/2 to first order (bias_observer.period_midpoint), over
    T_s. Exactly v sinc(u) (sin(thetatilde + u) - u cos(thetatilde + u)): it
    vanishes at thetatilde = atan(u) - u = -u^3/3 + O(u^5), where zhat at the
    end alone would settle at thetatilde = -u."""
    vv, ww, th0, h, th_err = sp.symbols("v omega theta0 T_s thetatilde", real=True)
    x, u = sp.symbols("x u", real=True)
    dX, dY = closed_form_increment(vv, ww, th0, h)
    heading = th0 + ww * h + th_err
    m3, m4 = bias_observer.period_midpoint(sp.cos(heading), sp.sin(heading), ww * h / 2)
    measured = (dX * m4 - dY * m3) / h
    stated = vv * sp.sin(u) / u * (sp.sin(th_err + u) - u * sp.cos(th_err + u))
    rest = sp.series(sp.atan(x) - x, x, 0, 5).removeO()
    one_angle = {ww: 2 * u / h}
    return _identity("bias.update.pairing", None, "design",
                     "the bias update's measurement, the position increment of the period "
                     "crossed with zhat rotated back by u = omega T_s/2 (the period's middle), "
                     "over T_s, is v sinc(u) (sin(thetatilde + u) - u cos(thetatilde + u)) "
                     "exactly: zero at thetatilde = atan(u) - u = -u^3/3 + O(u^5) (with zhat "
                     "at the period's end, at thetatilde = -u: a bias-estimate offset of "
                     "L v omega T_s/2)",
                     sp.Matrix([measured.subs(one_angle), stated.subs(th_err, sp.atan(u) - u),
                                rest]),
                     sp.Matrix([stated, 0, -x**3 / 3]))


# -- the sampled loop -------------------------------------------------------------

# T_s |lambda| up to which the continuous-time certificate describes the
# sampled loop: Euler's second-order term (T_s lambda)^2 / 2 is then at most
# 5 % of its first-order one.
COVER = 0.1
# The laws whose stability is the paper's claim (Theorem 2): their sampled
# claim is of origin "paper" (a failure is an erratum of the paper's design).
PAPER_LAWS = ("derived", "paper_printed")


def figure_label(source: str) -> str:
    """The name figures of a gains file go by: gains_tuned.toml -> tuned."""
    stem = Path(source).stem
    stem = stem[len("gains_"):] if stem.startswith("gains_") else stem
    return re.sub(r"[^A-Za-z0-9_]", "_", stem) or "gains"


def continuous_stiffness(gains: Gains, points) -> dict:
    """The continuous loop's fastest rate over the envelope: the largest
    |eigenvalue| of its Jacobian at the envelope's converged motions
    (`continuous.converged_rates`), and for the composite law the
    prediction-error terms at their largest wherever the gains let the robot
    go (`adaptation_period_load`: in a transient at the wheel limit)."""
    rates = []
    for row in points:
        if row.get("feasible"):
            ev = continuous.converged_rates(gains, row["v_r"], row["omega_r"], row["a"])
            rates.append((float(max(abs(ev))), f"the converged motion of the {row['kind']} "
                          f"v_r = {row['v_r']:g} m/s, omega_r = {row['omega_r']:.4g} rad/s"))
    if gains.law == "composite":
        mu, where = adaptation_period_load(gains)
        rates.append((mu / gains.Ts, f"the composite terms at their largest ({where})"))
    if not rates:
        return {"fastest_rate": None, "where": None, "ts_lambda": None, "covered": None}
    rate, where = max(rates)
    return {"fastest_rate": rate, "where": where, "ts_lambda": gains.Ts * rate,
            "covered": gains.Ts * rate <= COVER}


# The errors the noise bound reports: (the quantity of program.noise, its
# name in the statement, the unit of its gain per m of fix error and per
# rad/s of gyro error).
NOISE_BOUND_ROWS = (("along_track", "along-track error", "m/m", "m s/rad"),
                    ("cross_track", "cross-track error", "m/m", "m s/rad"),
                    ("heading_estimate", "heading estimate error", "rad/m", "s"),
                    ("a_hat_L", "a_hat_L - a_L", "1/m", "s/rad"),
                    ("a_hat_R", "a_hat_R - a_R", "1/m", "s/rad"),
                    ("b_hat", "b_hat - b", "rad/(s m)", "1"),
                    ("omega_L", "omega_L command", "rad/(s m)", "1"),
                    ("omega_R", "omega_R command", "rad/(s m)", "1"))


def noise_gains(gains: Gains, points) -> dict:
    """The peak noise gains (`noise.peak_gains`) of the sampled loop at the
    converged motion of every feasible reference of the sampled claim, a
    fix every sample on time (the loop that claim analyses), and the worst
    of each quantity over the envelope: {"position": {q: gain}, "gyro":
    {q: gain}, "where": {q: reference}, "failed": [why, ...]}."""
    worst_p, worst_g, where, failed = {}, {}, {}, []
    for row in points:
        if not row.get("feasible"):
            continue
        ref = f"{row['kind']} v_r = {row['v_r']:g} m/s, omega_r = {row['omega_r']:.4g} rad/s"
        try:
            got = noise.peak_gains(noise.linearise(gains, row["v_r"], row["omega_r"],
                                                   noise.SensorSpec(0.0)))
        except (sampled.NoEquilibrium, ArithmeticError, ValueError,
                np.linalg.LinAlgError) as exc:
            failed.append(f"{ref}: {exc}")
            continue
        for q, g in got.position.items():
            if g > worst_p.get(q, -1.0):
                worst_p[q], where[q] = g, ref
            worst_g[q] = max(worst_g.get(q, 0.0), got.gyro[q])
    return {"position": worst_p, "gyro": worst_g, "where": where, "failed": failed}


def _sampled_analysis(gains: Gains) -> dict:
    """{analysis, stiffness, noise}: the sampled claims' numbers (each kept
    on disk by content)."""
    if check_gains(gains):
        return {"error": "not evaluated: the gains violate the derived sign conditions"}
    try:
        a = sampled.analysis(gains)
        stiff = diskcache.cached("stiffness", sampled.gains_key(gains),
                                 lambda: continuous_stiffness(gains, a["points"]))
        bound = diskcache.cached("noise_gains", sampled.gains_key(gains),
                                 lambda: noise_gains(gains, a["points"]))
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        return {"error": f"not evaluated: {exc}"}
    return {"analysis": a, "stiffness": stiff, "noise": bound}


def sampled_claim(gains: Gains, source: str, sec: dict) -> Claim:
    """sampled.schur_stable: the sampled loop, linearised at the converged
    motion of every line and circle of the envelope, has spectral radius
    < 1 (certified: program.sampled.certify)."""
    origin = "paper" if gains.law in PAPER_LAWS else "design"
    eq = "Theorem 2" if origin == "paper" else None
    sl = sampled.slip(gains)
    where = (f"the sampled loop of {source} ({gains.law} law, {gains.variant} observer fed the "
             f"{gains.omega_source} omega, T_s = {gains.Ts:g} s, wheel limit "
             f"{gains.wheel_limit:g} rad/s: the step and the exact one-period plant) linearised "
             f"at the converged motion of the line and the circles of the envelope (v_r in "
             f"[{gains.reference_speed[0]:g}, {gains.reference_speed[1]:g}] m/s, both wheels "
             f"at v_min = {gains.v_min:g} m/s or more and within the wheel limit, true slip "
             f"(a_L, a_R) = ({sl[0]:g}, {sl[1]:g}), inside [a_min, a_max]: the projection "
             f"inactive)")
    if "error" in sec:
        return _fact("sampled.schur_stable", eq, origin, f"{where} is Schur stable", False,
                     sec["error"])
    a = sec["analysis"]
    fmt = lambda x: "-" if x is None else ("unbounded" if not math.isfinite(x)  # noqa: E731
                                           else f"{x:.8f}")
    ts = a["ts_critical"]
    ts_text = ("the radius stays below 1 at every period (Ts* unbounded)"
               if ts is not None and not math.isfinite(ts) else
               "no critical period found" if ts is None else
               "the radius exceeds 1 at every period (Ts* = 0: the continuous loop's "
               "linearisation is itself unstable)" if ts == 0
               else f"the radius reaches 1 at Ts* = {ts * 1e3:.4g} ms = {ts / gains.Ts:.3g} T_s")
    statement = (f"{where} is Schur stable: certified spectral radius <= {fmt(a['radius_line'])} "
                 f"(line), <= {fmt(a['radius_circle'])} (circles) < 1; {ts_text}")
    bad = [f"{r['kind']} v_r = {r['v_r']:g}, omega_r = {r['omega_r']:.4g}: "
           + (f"radius {r['radius']:.8f}" if r.get("radius") is not None else "")
           + (f" ({r['why']})" if r.get("why") else "")
           for r in a["points"] if r["feasible"] and not r.get("stable")]
    return _fact("sampled.schur_stable", eq, origin, statement, a["holds"],
                 "; ".join(bad[:4]) + (f"; and {len(bad) - 4} more" if len(bad) > 4 else ""))


def noise_bound_claim(gains: Gains, source: str, sec: dict) -> Claim:
    """sampled.noise_bound: the sampled loop is locally input-to-state
    stable in the measurement noise, with its gains: under fix errors of
    length <= delta_p and gyro errors <= delta_g, limsup |e| <= g_p delta_p
    + g_g delta_g + O(delta^2) for each error e (`noise.peak_gains`)."""
    origin = "paper" if gains.law in PAPER_LAWS else "design"
    # for the paper's law: Theorem 2's stability carried to noisy measurements
    eq = "Theorem 2" if origin == "paper" else None
    where = (f"the sampled loop of {source} (a fix every sample, on time) at the converged "
             f"motion of the line and the circles of the envelope")
    head = (f"{where}, under any measurement noise with fix errors of length <= delta_p and "
            "gyro errors <= delta_g, has every error ultimately bounded by g_p delta_p + g_g "
            "delta_g to first order in the noise (the l1 norm of the linearised loop's "
            "impulse response, reached by the worst noise sequence)")
    if "error" in sec:
        return _fact("sampled.noise_bound", eq, origin, head, False, sec["error"])
    ng = sec["noise"]
    if ng["failed"] or not ng["position"]:
        return _fact("sampled.noise_bound", eq, origin, head, False,
                     "; ".join(ng["failed"][:4]) or "no feasible reference")
    worst = "; ".join(f"{name}: g_p = {ng['position'][q]:.3g} {up}, g_g = {ng['gyro'][q]:.3g} "
                      f"{ug}" for q, name, up, ug in NOISE_BOUND_ROWS if q in ng["position"])
    return _fact("sampled.noise_bound", eq, origin,
                 f"{head}; at their worst over the envelope, {worst}", True, "")


def sampled_section(gains: Gains, source: str, analysis: dict | None = None) -> dict:
    """The sampled claim's numbers: the analysis (every point), the
    continuous loop's stiffness, and the key=value figures."""
    done = _sampled_analysis(gains) if analysis is None else analysis
    if "error" in done:
        return {"error": done["error"], "figures": {}}
    a, stiff, ng = done["analysis"], done["stiffness"], done["noise"]
    label = figure_label(source)
    ts = a["ts_critical"]
    figures = {f"sampled_radius_{label}_line": a["radius_line"],
               f"sampled_radius_{label}_circle": a["radius_circle"],
               f"ts_critical_{label}": ts,
               # the margin, T_s / Ts*, and the continuous loop's stiffness at T_s
               f"ts_ratio_{label}": gains.Ts / ts if ts else None,
               f"ts_lambda_{label}": stiff["ts_lambda"],
               # the slowest mode's rate over the envelope (the radius is exp(-T_s x it))
               f"sampled_slowest_rate_{label}": (a["slowest"]["slow_modes"][0]["rate"]
                                                 if a.get("slowest") else None)}
    # the noise bound's gains of the slip estimates (the worse wheel) and the cross-track error
    if ng["position"] and not ng["failed"]:
        for channel in ("position", "gyro"):
            g = ng[channel]
            figures[f"noise_gain_{label}_a_hat_{channel}"] = max(g["a_hat_L"], g["a_hat_R"])
            figures[f"noise_gain_{label}_cross_track_{channel}"] = g["cross_track"]
    return {"analysis": a, "stiffness": stiff, "noise": ng, "figures": figures}


def _fork_pool():
    """A one-process pool for the sampled analysis, run beside the rest:
    forked, so that it inherits the step already built. None (run it here)
    where forking is not safe: on a platform without fork, or in a process
    with other threads (a forked copy holds their locks, and inherits the
    finalizers of a Dask cluster the process ran, which signal its
    processes at exit)."""
    if threading.active_count() > 1:
        return None
    try:
        return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
    except (ValueError, OSError):
        return None


def run_verification(gains: Gains, source: str = "gains") -> dict:
    """Every claim for `gains` (named `source` in the statements): kept on
    disk by content (`program.diskcache`), so a second run of the same
    design code on the same gains reads it back."""
    return diskcache.cached("verify", {"gains": gains.as_dict(), "source": source},
                            lambda: _run_verification(gains, source))


def _run_verification(gains: Gains, source: str) -> dict:
    # the program the C evaluates: the build's law and observer variant, after the split
    # (built first: the second process inherits the step)
    program = configured(Variant.of(gains))
    # Two processes where there is work for both (2 cores): the symbolic
    # claims (the longest part, about 5 s) in the second, the gains' claims
    # and the sampled analysis (about 2 s each) here; with the symbolic
    # claims on disk already, the sampled analysis goes to the second.
    symbolic_due = diskcache.load("symbolic", {}) is None
    sampled_due = (any(diskcache.load(kind, sampled.gains_key(gains)) is None
                       for kind in ("stiffness", "noise_gains"))
                   and not check_gains(gains))
    pool = _fork_pool() if symbolic_due or sampled_due else None
    task = (_symbolic_rows if symbolic_due else _sampled_analysis if sampled_due else None)
    future = pool.submit(task, *(() if symbolic_due else (gains,))) if pool else None
    try:
        analysis = ranges.analyse(program, gains)
        g_claims = gains_claims(gains, source) + range_claims(gains, source, analysis)
        laws = update_law_text()
        elsewhere = future.result() if future is not None and not symbolic_due else None
        sec = sampled_section(gains, source, elsewhere)
        symbolic = (_claims_of(future.result()) if future is not None and symbolic_due
                    else _symbolic_claims())
    finally:
        if pool:
            pool.shutdown()
    claims = [*symbolic, *g_claims]
    claims += [sampled_claim(gains, source, sec), noise_bound_claim(gains, source, sec)]
    ok = all(c.holds for c in claims if c.origin == "design")
    return {"ok": ok, "claims": [c.as_dict() for c in claims], "range": analysis,
            "sampled": sec, "update_laws": laws}


def sampled_report(sec: dict) -> list[str]:
    """The sampled loop's lines of the report: one per reference of the
    envelope, the continuous loop's stiffness and which claim covers the
    design, and the key=value figures."""
    if "error" in sec:
        return [f"Sampled loop: {sec['error']}"]
    a, st = sec["analysis"], sec["stiffness"]
    out = [f"Sampled loop at T_s = {a['Ts']:g} s (the step and the exact one-period plant, "
           f"linearised at the converged motion; true slip (a_L, a_R) = "
           f"({a['slip'][0]:g}, {a['slip'][1]:g})): spectral radius "
           "(float; certified upper bound) and Ts*, the period at which it reaches 1:"]
    for row in a["points"]:
        head = f"  {row['kind']:6} v_r = {row['v_r']:<5.3g} omega_r = {row['omega_r']:<+8.4g}"
        if not row["feasible"] or row.get("radius") is None:
            out.append(f"{head} not evaluated: {row['why']}")
            continue
        up = "not certified" if row["radius_upper"] is None else f"<= {row['radius_upper']:.8f}"
        ts = row["ts_critical"]
        ts_text = ("unbounded" if not math.isfinite(ts) else
                   "0 (unstable at every period)" if ts == 0 else f"{ts * 1e3:.4g} ms")
        out.append(f"{head} radius {row['radius']:.8f} ({up})   Ts* = {ts_text}"
                   + (f"   [{row['why']}]" if row.get("why") else ""))
    if a.get("slowest"):
        row = a["slowest"]
        line_polynomial = str(sp.factor(tracking_polynomial().subs(w_r, 0))).replace("**", "^")
        modes = ", ".join(f"{m['rate']:.4g} /s" + (f" oscillating at {m['oscillation']:.3g} rad/s"
                                                   if m["oscillation"] > 0 else "")
                          + f" ({', '.join(m['parts'])})" for m in row["slow_modes"])
        out.append(f"  slowest modes, at the {row['kind']} v_r = {row['v_r']:g} m/s, omega_r = "
                   f"{row['omega_r']:.4g} rad/s: {modes}; the radius there is exp(-T_s x "
                   f"{row['slow_modes'][0]['rate']:.4g} /s). The tracking loop alone ((16) "
                   f"under (10), exact estimates, continuous) decays there at "
                   f"{row['tracking_rate']:.4g} /s at the slowest: on the line its "
                   f"characteristic polynomial is {line_polynomial}, whose slow root ~ "
                   "k2 v_r^2 / k3 falls with v_r^2")
    if st["fastest_rate"] is not None:
        verdict = "holds" if a["holds"] else "FAILS"
        cover = (f"T_s |lambda| = {st['ts_lambda']:.3g} <= {COVER:g}: Euler is a small "
                 "perturbation of the continuous loop at this T_s, and what the continuous "
                 "certificate ((21), Theorem 2, the composite law's) says of that loop carries "
                 f"over; the sampled claim sampled.schur_stable {verdict}"
                 + ("" if a["holds"] or a["ts_critical"] != 0 else
                    " at every period, as the continuous loop is unstable at these converged "
                    "motions")
                 if st["covered"] else
                 f"T_s |lambda| = {st['ts_lambda']:.3g} > {COVER:g}: the continuous certificate "
                 "does not cover this design at this T_s (Euler is not a small perturbation of "
                 "the continuous loop there); the sampled claim sampled.schur_stable is the one "
                 f"that covers it, and it {verdict}")
        out.append(f"  continuous loop's fastest rate over the envelope: |lambda| = "
                   f"{st['fastest_rate']:.4g} /s, at {st['where']}; {cover}")
    ng = sec["noise"]
    if ng["position"]:
        out.append("  noise bound, limsup |error| <= g_p delta_p + g_g delta_g (fix errors of "
                   "length <= delta_p, gyro errors <= delta_g; a fix every sample, on time; "
                   "worst over the envelope):")
        for q, name, up, ug in NOISE_BOUND_ROWS:
            if q in ng["position"]:
                out.append(f"    {name:24} g_p = {ng['position'][q]:<10.4g} {up:10} "
                           f"g_g = {ng['gyro'][q]:<10.4g} {ug:8} (g_p worst at the "
                           f"{ng['where'][q]})")
    for why in ng["failed"][:2]:
        out.append(f"  noise bound not found: {why}")
    if len(ng["failed"]) > 2:
        out.append(f"  noise bound not found at {len(ng['failed']) - 2} more references")
    for key, val in sec["figures"].items():
        out.append(f"{key}=" + ("" if val is None else "inf" if not math.isfinite(val)
                                else f"{val:.8g}"))
    return out


def update_law_text() -> dict[str, list[str]]:
    return diskcache.cached("update_laws", {}, _derive_law_text)


def _derive_law_text() -> dict[str, list[str]]:
    out = {}
    for label, design in (("derived", paper_design()), ("composite", composite_design())):
        der = derive(design)
        out[label] = [f"d(ahat_{s})/dt = {sp.factor(law)}"
                      for s, law in zip("LR", der.laws, strict=True)]
    return out


def format_report(result: dict) -> str:
    lines = []
    for c in result["claims"]:
        eq = c["paper_eq"] or "-"
        mark = "holds" if c["holds"] else ("FAILS" if c["origin"] == "design" else "ERRATUM")
        lines.append(f"{mark:8} {eq:10} {c['origin']:6} {c['id']}: {c['statement']}")
        if not c["holds"]:
            lines.append(f"{'':8}   residual: {c['residual']}")
    lines.append("")
    lines.append("Derived update laws (v, omega: commanded; epsilon_omega: gyro minus commanded "
                 "omega):")
    for label, laws in (result.get("update_laws") or update_law_text()).items():
        for law in laws:
            lines.append(f"  [{label}] {law}")
    rng = result.get("range")
    if rng is not None:
        env = rng["envelope"]
        lines.append("")
        lines.append(f"Range analysis of the step over the envelope (X, Y in {env['position']} m, "
                     f"v_r in {env['reference_speed']} m/s, v in {env['v']} m/s, |omega| <= "
                     f"{env['omega_max']} rad/s, |zhat_k| <= {env['zhat_max']}): worst |output|, "
                     "headroom to the largest float / double (decades):")
        for name, o in rng["outputs"].items():
            h = o["headroom_decades"]
            fmt = lambda x: "-" if x is None else f"{x:.1f}"  # noqa: E731
            lines.append(f"  {name:18} {o['max_abs']:10.3g}   float {fmt(h['float']):>6}   "
                         f"double {fmt(h['double']):>6}")
    sec = result.get("sampled")
    if sec is not None:
        lines.append("")
        lines += sampled_report(sec)
    design = [c for c in result["claims"] if c["origin"] == "design"]
    errata = [c for c in result["claims"] if c["origin"] == "paper" and not c["holds"]]
    lines.append("")
    lines.append("The law fed by the EKF ([run] estimator = \"ekf\"): the claims above that "
                 "hold for it are the law's own algebra and the EKF's model (ekf.*); the "
                 "Lyapunov certificate, the sampled claim and the bias observer's claims are "
                 "for the observer (23) and the update law, not for a loop closed through a "
                 "Kalman filter: that loop is measured (sweeps), not proved.")
    lines.append(f"summary: {sum(c['holds'] for c in design)}/{len(design)} design claims hold; "
                 f"{len(errata)} of {len(result['claims']) - len(design)} printed equations "
                 f"disagree with the derivation (errata: "
                 f"{', '.join(c['paper_eq'] for c in errata)}); "
                 f"{'OK' if result['ok'] else 'DESIGN FAILS'}")
    return "\n".join(lines)

