"""The continuous-time closed loop as a CasADi ODE, built from `design/`.

State (X, Y, theta, X_r, Y_r, theta_r, ahat_L, ahat_R, alpha, beta); the
right-hand side is assembled from the design's expressions (no equation is
re-typed): observer (23) normalised as in (30), tracking errors (8) with
the estimated heading, velocity law (10), wheel map (15), true body
velocities (4), reference (5), the derived update laws (or the composite
/ printed (20) ones) with the gyro prediction error measured as true omega
minus commanded omega, and the projection onto [a_min, a_max] as the
continuous projection operator (rate zeroed when it pushes outwards at a
bound). The sympy expressions are converted by `codegen.to_casadi`."""

from functools import cache

import casadi as ca
import numpy as np
import sympy as sp

from wmrslip.codegen.to_casadi import to_casadi
from wmrslip.design import model, observer, paper
from wmrslip.design.control import composite_design, derive, paper_design
from wmrslip.design.symbols import (
    GAIN_SYMBOLS,
    a_hat_L,
    a_hat_R,
    a_L,
    a_R,
    b,
    e1,
    e2,
    e3,
    pred_err,
    pred_err_v,
    r,
    v,
    v_r,
    w,
    w_r,
)
from wmrslip.design.symbols import X as X_t
from wmrslip.design.symbols import X_r as X_r_t
from wmrslip.design.symbols import Y as Y_t
from wmrslip.design.symbols import Y_r as Y_r_t
from wmrslip.design.symbols import theta as theta_t
from wmrslip.design.symbols import theta_r as theta_r_t

STATE_NAMES = ("X", "Y", "theta", "X_r", "Y_r", "theta_r", "a_hat_L", "a_hat_R", "alpha", "beta")


def _sx(exprs, values: dict):
    """CasADi expressions of sympy `exprs`, each symbol replaced by values[symbol]."""
    names = {sym.name: val for sym, val in values.items()}
    cache: dict = {}
    return [to_casadi(e, names, cache) for e in exprs]


@cache
def closed_loop_rhs(law: str, omega_source: str):
    """Symbolic right-hand side: (state symbols, t, a_L, a_R, rhs list)."""
    S = sp.symbols(" ".join(STATE_NAMES), real=True)
    Xs, Ys, th, Xr, Yr, thr, ahL, ahR, al, be = S
    t = sp.Symbol("t", real=True)
    vr_s, wr_s = sp.symbols("vr_t wr_t", real=True)  # the reference velocities at t
    z3, z4 = observer.observer_estimates(al, be, Xs, Ys)
    n = sp.sqrt(z3**2 + z4**2)
    c, s = z3 / n, z4 / n  # (30) as (cos, sin) of the estimate
    trig = {sp.cos(theta_t): c, sp.sin(theta_t): s, X_t: Xs, Y_t: Ys, X_r_t: Xr, Y_r_t: Yr,
            sp.cos(theta_r_t): sp.cos(thr), sp.sin(theta_r_t): sp.sin(thr)}
    err = model.tracking_error_definition()
    E1, E2 = err[0].xreplace(trig), err[1].xreplace(trig)
    S3 = sp.expand_trig(sp.sin(theta_r_t - theta_t)).xreplace(trig)
    C3 = sp.expand_trig(sp.cos(theta_r_t - theta_t)).xreplace(trig)
    errs = {sp.sin(e3): S3, sp.cos(e3): C3, e1: E1, e2: E2, v_r: vr_s, w_r: wr_s}
    plain = derive(paper_design())
    vc, wc = (x.xreplace(errs) for x in plain.design.velocity_law)
    wheels = model.wheel_speeds(vc, wc, ahL, ahR)
    vb, wb = model.body_velocity_a(wheels[0], wheels[1], a_L, a_R)
    # The step's speed error reads the position increment along the heading
    # estimate; its continuous-time limit is v_body cos(thetahat - theta).
    v_along = vb * (c * sp.cos(th) + s * sp.sin(th))
    applied = {sp.sin(e3): S3, e1: E1, e2: E2, v: vc, w: wc, pred_err: wb - wc,
               pred_err_v: v_along - vc}
    laws = {"derived": plain.laws, "composite": derive(composite_design()).laws,
            "paper_printed": paper.update_law_20(), "fixed": (0, 0)}[law]
    rates = [sp.sympify(x).xreplace(applied) for x in laws]
    w_obs = wb if omega_source == "gyro" else wc
    da, db = observer.observer_rates(z3, z4, vc, w_obs)
    rhs = [vb * sp.cos(th), vb * sp.sin(th), wb,
           vr_s * sp.cos(thr), vr_s * sp.sin(thr), wr_s, rates[0], rates[1], da, db]
    # Make sure the step's symbols ahat_* are not left over.
    rhs = [sp.sympify(x).xreplace({a_hat_L: ahL, a_hat_R: ahR}) for x in rhs]
    return S, t, (vr_s, wr_s), rhs




def _closed_loop_ode(sc):
    """The closed loop of scenario `sc` as CasADi SX: (x, t, p = (a_L, a_R),
    ode, ode without the projection). The second is the field the sampled
    step's Euler update evaluates before it clamps."""
    g = sc.gains
    S, t, (vr_s, wr_s), rhs = closed_loop_rhs(g.law, g.omega_source)
    sub = {sym: getattr(g, name) for name, sym in GAIN_SYMBOLS.items()}
    aLs, aRs = sp.symbols("aL_seg aR_seg", positive=True)
    rhs = [x.xreplace({a_L: aLs, a_R: aRs}).subs(sub) for x in rhs]
    xs = ca.SX.sym("x", len(S))
    ts, pa = ca.SX.sym("t"), ca.SX.sym("a", 2)
    ref = sc.reference
    wr = ref["omega_r"]
    if ref["omega_period"] > 0:
        wr = wr + ref["omega_amplitude"] * ca.sin(2 * np.pi * ts / ref["omega_period"])
    values = {**{sym: xs[i] for i, sym in enumerate(S)}, aLs: pa[0], aRs: pa[1],
              vr_s: ca.SX(ref["v_r"]), wr_s: ca.SX(wr)}
    raw = ca.vertcat(*_sx(rhs, values))
    ode = ca.SX(raw)
    # Projection onto [a_min, a_max] (continuous form of the step's clamp).
    for i in (6, 7):
        out = ca.logic_or(ca.logic_and(xs[i] <= g.a_min, ode[i] < 0),
                          ca.logic_and(xs[i] >= g.a_max, ode[i] > 0))
        ode[i] = ca.if_else(out, 0, ode[i]) if g.law != "fixed" else 0
    return xs, ts, pa, ode, raw


def _slip_at(segments, t: float):
    return [s for s in segments if s[0] <= t][-1][1:]


def fastest_rate(sc, t_out: np.ndarray, states: np.ndarray, segments) -> tuple[float, float]:
    """(max |eigenvalue| of the closed loop's Jacobian, the t where it is
    largest) along `states` (rows at `t_out`, as `integrate` returns them).

    The Jacobian is the one of the field without the projection: the sampled
    step takes its Euler step on that field and clamps afterwards, so an
    estimate held at a bound by an outward rate still has the rate's
    stiffness in the sampled loop. Only sampled at `t_out`: a lower bound."""
    xs, ts, pa, _, raw = _closed_loop_ode(sc)
    jac = ca.Function("J", [ts, xs, pa], [ca.jacobian(raw, xs)])
    rates = [float(np.max(np.abs(np.linalg.eigvals(np.array(jac(t, x, _slip_at(segments, t)))))))
             for t, x in zip(t_out, states, strict=True)]
    i = int(np.argmax(rates))
    return rates[i], float(t_out[i])


def integrate(sc, t_out: np.ndarray, segments, x0, rtol=1e-12, atol=1e-12):
    """Integrate the closed loop of scenario `sc` through `t_out` (increasing,
    t_out[0] = 0), piecewise over `segments` [(t_start, a_L, a_R), ...] so
    that no slip switch falls inside one integrator call. Returns (len(t_out), 10)."""
    xs, ts, pa, ode, _ = _closed_loop_ode(sc)
    dae = {"x": xs, "t": ts, "p": pa, "ode": ode}
    result = np.zeros((len(t_out), xs.numel()))
    result[0] = x0
    x = np.asarray(x0, float)
    bounds = [s[0] for s in segments] + [float(t_out[-1]) + 1.0]
    for (t0, aL, aR), t1 in zip(segments, bounds[1:], strict=True):
        idx = np.nonzero((t_out > t0) & (t_out <= t1))[0]
        if len(idx) == 0:
            continue
        grid = list(t_out[idx])
        F = ca.integrator("F", "cvodes", dae, t0, grid,
                          {"reltol": rtol, "abstol": atol, "max_num_steps": 200000})
        sol = np.array(F(x0=x, p=[aL, aR])["xf"]).T
        result[idx] = sol
        x = sol[-1]
        if t1 < t_out[-1] + 1.0 and t1 not in grid:
            F1 = ca.integrator("F1", "cvodes", dae, grid[-1], t1,
                               {"reltol": rtol, "abstol": atol, "max_num_steps": 200000})
            x = np.array(F1(x0=x, p=[aL, aR])["xf"]).ravel()
    return result


def plant_integrator(h: float, rtol=1e-13, atol=1e-14):
    """(4) with held wheel speeds, integrated by CVODES over one period h.
    x = (X, Y, theta), p = (omega_L, omega_R, a_L, a_R, b, r)."""
    xs, ps = ca.SX.sym("x", 3), ca.SX.sym("p", 6)
    wl, wr_, aL, aR, bb, rr = sp.symbols("wl wr aL aR bb rr", real=True)
    vb, wb = model.body_velocity_a(wl, wr_, aL, aR).subs({b: bb, r: rr})
    vel = _sx([vb, wb], {sym: ps[i] for i, sym in enumerate((wl, wr_, aL, aR, bb, rr))})
    ode = ca.vertcat(vel[0] * ca.cos(xs[2]), vel[0] * ca.sin(xs[2]), vel[1])
    return ca.integrator("P", "cvodes", {"x": xs, "p": ps, "ode": ode}, 0, h,
                         {"reltol": rtol, "abstol": atol})
