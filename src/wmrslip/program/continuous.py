"""The continuous-time loop that the sampled one tends to as Ts -> 0,
derived from the generated step and the plant (no equation re-typed).

One sample of the sampled loop is the step (`step.build_step`) followed by
the plant over one period (`plant.build_plant`); the gyro reads the true
yaw rate of the period just ended and the step remembers the last measured
position and the (v, omega) it applied. As Ts -> 0 those memories tend to
the present: X_prev = X - Ts Xdot, Y_prev = Y - Ts Ydot (the true velocity
of (3), from the plant), v_prev and omega_prev the (v, omega) applied now,
the gyro the true yaw rate now (4). Every next state of the step is its
state plus Ts times a rate (Euler) or plus an increment over the period
(the bias update), so each rate is d(next state)/dTs at Ts = 0, taken
by the chain rule through the step's code (`straightline.chain_rule`); the
step's speed prediction error, an increment over Ts, is a quotient that
cancels first. The plant's rates are d/dTs of its closed form at Ts = 0,
the reference's those of the same arc (5).

Kept as the step has them: the wheel-speed limit (one factor for both
wheels, (15) scaled), the observer variant's state and yaw-rate source
(the gyro: the true yaw rate; the bias variant's correction), the
composite law's prediction errors. The estimates' rates are those before
the step's clamp onto [a_min, a_max] (`projected`): the projection is the
integrator's (an estimate is held at a bound while its rate points out).
"""

from dataclasses import dataclass

import numpy as np
import sympy as sp

from wmrslip.program import plant as plant_module
from wmrslip.program import straightline
from wmrslip.program.step import DEFAULT, OBSERVERS, Variant, build_step, by_design, on_time_fix

V_R, W_R, A_L, A_R = (sp.Symbol(n, real=True) for n in ("v_r", "omega_r", "a_L", "a_R"))


def _real(name: str) -> sp.Symbol:
    return sp.Symbol(name, real=True)


@dataclass(frozen=True)
class ContinuousLoop:
    """d(state)/dt = rates, after `assignments` (straight-line code in the
    state and `inputs`: the step's parameters but Ts, the true slip a_L,
    a_R and the reference's v_r, omega_r at t). `projected`: {index of an
    estimate in `state`: (its lower bound, its upper bound) as symbols}."""

    law: str
    observer: str
    state: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    assignments: tuple[tuple[sp.Symbol, sp.Expr], ...]
    rates: tuple[sp.Expr, ...]
    projected: dict

    def index(self, name: str) -> int:
        return [s.name for s in self.state].index(name)


def _topological(statements):
    """The statements ordered so that each follows those it reads (stable)."""
    defined = {s for s, _ in statements}
    done, out, pending = set(), [], list(statements)
    while pending:
        for i, (s, e) in enumerate(pending):
            if not (e.free_symbols & defined) - done:
                out.append((s, e))
                done.add(s)
                del pending[i]
                break
        else:
            raise ValueError("the continuous loop's statements read each other in a circle")
    return out


@by_design
def continuous_loop(variant: Variant = DEFAULT) -> ContinuousLoop:
    law, observer = variant.law, variant.observer
    step, plant = build_step(variant), plant_module.build_plant()
    obs = OBSERVERS[observer]
    S = {s.name: s for s in (*step.inputs, *step.state, *step.params)}
    h = S["Ts"]
    X, Y, th = _real("X"), _real("Y"), _real("theta")
    Xr, Yr, thr = _real("X_r"), _real("Y_r"), _real("theta_r")
    Xd, Yd, w_true = _real("X_dot"), _real("Y_dot"), _real("omega_true")
    stmts = {s.name: s for s, _ in step.assignments}
    memory = {S["X"]: X, S["Y"]: Y, S["x_ref"]: Xr, S["y_ref"]: Yr,
              S["cos_theta_ref"]: sp.cos(thr), S["sin_theta_ref"]: sp.sin(thr),
              S["v_ref"]: V_R, S["omega_ref"]: W_R, S["omega_gyro"]: w_true,
              **on_time_fix(S),
              S["X_prev"]: X - h * Xd, S["Y_prev"]: Y - h * Yd,
              S["v_prev"]: stmts["v_applied"], S["omega_prev"]: stmts["omega_applied"],
              # the position read (step 0) is the measured one, so that the
              # increments below cancel with it (the fix gate does not act:
              # with a fix every sample, on time, the innovation is O(Ts); a
              # fix_weight w < 1 lags the read by O(Ts (1 - w) / w), which
              # vanishes with Ts as well)
              stmts["X_read"]: X, stmts["Y_read"]: Y, stmts["X_gated"]: X, stmts["Y_gated"]: Y}

    def limit_form(e):
        e = sp.sympify(e).xreplace(memory)
        # an increment over the period divided by Ts: cancel before Ts -> 0
        if any(p.exp.is_negative and p.base == h for p in e.atoms(sp.Pow)):
            e = sp.cancel(e)
        return e

    code = [(s, limit_form(e)) for s, e in step.assignments]
    outputs = {n: limit_form(e) for n, e in step.outputs}
    nxt = {n: limit_form(e) for n, e in step.next_state}
    # The plant: body velocities (4) of the applied wheel speeds, and the
    # rates of its closed form at h = 0.
    P = {s.name: s for s in (*plant.inputs, *plant.state, *plant.params)}
    into = {P["omega_L"]: outputs["omega_L"], P["omega_R"]: outputs["omega_R"],
            P["a_L"]: A_L, P["a_R"]: A_R, P["X"]: X, P["Y"]: Y, P["theta"]: th,
            P["distance"]: 0, P["b"]: S["b"], P["r"]: S["r"], P["h"]: h}
    env = dict(into)
    for s, e in plant.assignments:
        e = e.xreplace(env)
        if s.name in ("v_gain", "v_body", "omega_gain", "omega_body"):
            sym = _real(f"plant_{s.name}")
            code.append((sym, e))
            env[s] = sym
        else:
            env[s] = e  # the closed form in h, inlined
    moved = {n: sp.sympify(e).xreplace(env) for n, e in plant.next_state}
    at0 = {h: 0}
    rate_X = sp.diff(moved["X"], h).xreplace(at0)
    rate_Y = sp.diff(moved["Y"], h).xreplace(at0)
    rate_th = sp.diff(moved["theta"], h).xreplace(at0)
    code += [(Xd, rate_X), (Yd, rate_Y), (w_true, rate_th)]
    # The reference: (5), the same arc as (3), from (X_r, Y_r, theta_r).
    half = W_R * h / 2
    chord = V_R * h * plant_module.sinc(half)
    ref = (Xr + chord * sp.cos(thr + half), Yr + chord * sp.sin(thr + half), thr + W_R * h)
    ref_rates = [sp.diff(e, h).xreplace(at0) for e in ref]
    code = _topological(code)
    # d(next)/dh at h = 0 through the code
    fields = [*("a_hat_L", "a_hat_R"), *(x.name for x in obs.state)]
    targets = []
    for name in fields:
        if name.startswith("a_hat_") and f"{name}_euler" in stmts:
            targets.append(stmts[f"{name}_euler"])
        else:
            targets.append(nxt[name])
    dcode, jac = straightline.chain_rule(code, targets, (h,))
    zero = {h: sp.Integer(0)}
    dcode = tuple((s, sp.sympify(e).xreplace(zero)) for s, e in dcode)
    rates = [row[0].xreplace(zero) for row in jac]
    state = (X, Y, th, Xr, Yr, thr, S["a_hat_L"], S["a_hat_R"], *obs.state)
    all_rates = (Xd, Yd, w_true, *ref_rates, *rates)
    inputs = tuple(p for p in (*step.params, A_L, A_R, V_R, W_R) if p != h)
    for s, e in dcode:
        if e.has(h):
            raise ArithmeticError(f"{s} keeps Ts in the limit")
    # only what the rates need
    need = set().union(*(sp.sympify(r).free_symbols for r in all_rates))
    kept = []
    for s, e in reversed(dcode):
        if s in need:
            kept.append((s, e))
            need |= sp.sympify(e).free_symbols
    kept.reverse()
    projected = {}
    if law != "fixed":
        projected = {6: (S["a_min"], S["a_max"]), 7: (S["a_min"], S["a_max"])}
    return ContinuousLoop(law, observer, state, inputs, tuple(kept), all_rates, projected)


@by_design
def _compiled(variant: Variant):
    loop = continuous_loop(variant)
    return loop, straightline.compile_code([*loop.state, *loop.inputs], loop.assignments,
                                           list(loop.rates), "float", "continuous loop")


def converged_rates(gains, v_r: float, omega_r: float, slip: tuple[float, float],
                    step: float = 1e-6):
    """Eigenvalues of the continuous loop's Jacobian at the converged motion
    of a reference of constant v_r, omega_r (robot on the reference,
    heading estimate exact, estimates equal to the true slip (a_L, a_R), no
    bias), by central differences of its rates (relative step `step`)."""
    loop, f = _compiled(Variant.of(gains))
    params = gains.step_params(gains.variant)
    named = {**params, "a_L": slip[0], "a_R": slip[1], "v_r": v_r, "omega_r": omega_r}
    inputs = [float(named[s.name]) for s in loop.inputs]
    at = {"X": 0.0, "Y": 0.0, "theta": 0.0, "X_r": 0.0, "Y_r": 0.0, "theta_r": 0.0,
          "a_hat_L": slip[0], "a_hat_R": slip[1], "alpha": 1.0, "beta": 0.0,
          "b_hat": 0.0}
    x = np.array([at[s.name] for s in loop.state], float)
    J = np.zeros((len(x), len(x)))
    for j in range(len(x)):
        d = step * (1 + abs(x[j]))
        hi, lo = x.copy(), x.copy()
        hi[j] += d
        lo[j] -= d
        J[:, j] = (np.array(f([*hi, *inputs])) - np.array(f([*lo, *inputs]))) / (2 * d)
    return np.linalg.eigvals(J)
