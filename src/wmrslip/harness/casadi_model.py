"""The continuous-time closed loop in CasADi: what the crosscheck compares
the sampled loop with.

`HybridLoop` (`integrate`, `fastest_rate`) is the loop the sampled one
tends to as Ts -> 0, `program.continuous` (derived from the step: the same
wheel limit, projection, observer variant and gyro), integrated by CVODES
mode by mode with the switches located.

`closed_loop_rhs` is the same loop assembled from `design/` instead, for
the plain observer without a wheel limit (no equation is re-typed):
observer (23) normalised as in (30), tracking errors (8) with the estimated
heading, velocity law (10), wheel map (15), true body velocities (4),
reference (5), the derived update laws (or the composite / printed (20)
ones) with the gyro prediction error measured as true omega minus
commanded omega. The two derivations must agree where both apply (tested).
The sympy expressions are converted by `codegen.to_casadi`."""

from functools import cache

import casadi as ca
import numpy as np
import sympy as sp

from wmrslip.codegen.to_casadi import to_casadi
from wmrslip.design import model, observer, paper
from wmrslip.design.control import composite_design, derive, paper_design
from wmrslip.design.symbols import X as X_t
from wmrslip.design.symbols import X_r as X_r_t
from wmrslip.design.symbols import Y as Y_t
from wmrslip.design.symbols import Y_r as Y_r_t
from wmrslip.design.symbols import (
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
from wmrslip.design.symbols import theta as theta_t
from wmrslip.design.symbols import theta_r as theta_r_t
from wmrslip.program import continuous, straightline
from wmrslip.program.step import Variant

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




class HybridLoop:
    """The continuous loop of scenario `sc` as the step's Ts -> 0 limit
    (`program.continuous`), integrated by CVODES mode by mode.

    A mode is a set of branches of the loop's nonsmooth nodes (the wheel
    limit's common scaling active or not, which wheel is the peak and its
    sign: `straightline.resolve`) and a status per estimate: free, or held
    at a_min / a_max by the projection. Within a mode the field is smooth
    (each branch continued analytically past its switch), so CVODES keeps
    its order; the switching functions (the relations that select the
    branches; the estimate minus its bound while free; its unprojected rate
    while held) are watched on a 1 ms grid and each sign change is located
    by the Illinois method on re-integrations, to |dt| <= EVENT_TOL. The
    integration restarts there in the mode the state then lies in."""

    def __init__(self, sc, rtol=1e-12, atol=1e-12):
        g = sc.gains
        self.sc, self.rtol, self.atol = sc, rtol, atol
        self.loop = continuous.continuous_loop(Variant.of(g))
        lp = self.loop
        params = g.step_params(g.variant)
        self.fixed = {s: float(params[s.name]) for s in lp.inputs if s.name in params}
        ref = sc.reference
        self.ref = ref
        self.n = len(lp.state)
        self._full = straightline.compile_code(
            [*lp.state, *lp.inputs], lp.assignments,
            [[s for s, _ in lp.assignments], list(lp.rates)], "float", "continuous loop")
        self.bounds = {i: (self.fixed[lo], self.fixed[hi]) for i, (lo, hi) in lp.projected.items()}
        self.modes: dict = {}

    # -- inputs at t ------------------------------------------------------------
    def omega_r(self, t):
        ref = self.ref
        w = ref["omega_r"]
        if ref["omega_period"] > 0:
            w = w + ref["omega_amplitude"] * np.sin(2 * np.pi * t / ref["omega_period"])
        return w

    def _inputs(self, t, a):
        named = {"a_L": a[0], "a_R": a[1], "v_r": self.ref["v_r"], "omega_r": self.omega_r(t)}
        return [self.fixed[s] if s in self.fixed else named[s.name] for s in self.loop.inputs]

    def values(self, t, x, a):
        """{symbol: float} of the loop's code at (t, x), and its rates."""
        lp = self.loop
        args = [*x, *self._inputs(t, a)]
        stmts, rates = self._full(args)
        vals = dict(zip((*lp.state, *lp.inputs), args, strict=True))
        vals.update(zip((s for s, _ in lp.assignments), stmts, strict=True))
        return vals, rates

    # -- modes ------------------------------------------------------------------
    def mode(self, t, x, a, held: tuple):
        """The mode at (t, x): its branches and the estimates' statuses
        (held: one of "free", "low", "high" per projected estimate)."""
        vals, _ = self.values(t, x, a)
        res = straightline.resolve(self.loop.assignments, self.loop.rates, vals,
                                   fixed=frozenset(self.fixed))
        key = (res.key, held)
        if key not in self.modes:
            self.modes[key] = _Mode(self, res, held)
        return self.modes[key]

    def mode_ahead(self, t, x, a, held: tuple):
        """The mode the loop enters from (t, x): where a switching function
        is zero there (a tie at the start, or the switch just located),
        the branches are those at a state LOOKAHEAD later."""
        mode = self.mode(t, x, a, held)
        for _ in range(3):
            ahead = self.mode(t + LOOKAHEAD, mode.short(t, LOOKAHEAD, x, a), a, held)
            if ahead is mode:
                break
            mode = ahead
        return mode

    def initial_held(self, t, x, a) -> tuple:
        _, rates = self.values(t, x, a)
        out = []
        for i, (lo, hi) in self.bounds.items():
            if x[i] <= lo and rates[i] < 0:
                out.append("low")
            elif x[i] >= hi and rates[i] > 0:
                out.append("high")
            else:
                out.append("free")
        return tuple(out)

    # -- integration --------------------------------------------------------------
    def integrate(self, t_out: np.ndarray, segments, x0) -> np.ndarray:
        """States at t_out (increasing, t_out[0] = 0, on the DETECT grid),
        through the slip schedule `segments` [(t_start, a_L, a_R), ...]."""
        t_end = float(t_out[-1])
        steps = int(round(t_end / DETECT))
        want = {int(round(t / DETECT)): i for i, t in enumerate(t_out)}
        out = np.full((len(t_out), self.n), np.nan)
        x = np.asarray(x0, float).copy()
        out[want[0]] = x
        switch = sorted({int(round(s[0] / DETECT)) for s in segments} | {steps})
        k, self.events, self.chatter = 0, [], []
        while k < steps:
            a = _slip_at(segments, k * DETECT)
            held = self.initial_held(k * DETECT, x, a)
            stop = min(j for j in switch if j > k)
            size = 8
            while k < stop:
                block = min(size, stop - k)
                try:
                    k2, x, held = self._block(k, block, x, a, held, want, out)
                except RuntimeError:  # CVODES past a switch, in a field continued too far
                    if block == 1:
                        raise
                    size = max(1, block // 2)
                    continue
                size = min(BLOCK, 2 * size) if k2 == k + block else 8
                k = k2
        return out

    def _block(self, k, block, x, a, held, want, out):
        """Integrate DETECT-steps k .. k + block from x; at the first switch
        inside, locate it, change mode and go on to the next grid point.
        Returns (step reached, state there, estimates' statuses)."""
        t0 = k * DETECT
        x, held = self._enforce(t0, x, a, held)
        mode = self.mode_ahead(t0, x, a, held)
        xs = mode.run(t0, block, x, a)          # (block, n): states at t0 + j DETECT
        gs = np.array([mode.guard_values(t0, x, a)]
                      + [mode.guard_values(t0 + (j + 1) * DETECT, xs[j], a)
                         for j in range(block)])
        signs = mode.sides(gs)
        flips = np.nonzero(np.any(np.sign(gs[1:]) != signs, axis=1))[0]
        last = block if len(flips) == 0 else int(flips[0])
        for i in range(last):
            if k + i + 1 in want:
                out[want[k + i + 1]] = xs[i]
        if len(flips) == 0:
            return k + block, xs[-1], held
        xa = x if last == 0 else xs[last - 1]
        ta = (k + last) * DETECT
        t1 = ta + DETECT
        x1, held = self._through(mode, signs, ta, t1, xa, a, held)
        if k + last + 1 in want:
            out[want[k + last + 1]] = x1
        return k + last + 1, x1, held

    def _through(self, mode, signs, ta, t1, xa, a, held):
        """From (ta, xa) in `mode` to t1 across the switches in between."""
        for _ in range(MAX_BRIDGE):
            t_ev, x_ev, which = mode.locate(ta, xa, a, t1, signs)
            if t_ev is None:
                return mode.short(ta, t1 - ta, xa, a), held
            self.events.append((t_ev, mode.kinds[which][0]))
            held = self._after(mode, which, t_ev, x_ev, a)
            xa, ta = self._pin(x_ev, held), t_ev
            xa, held = self._enforce(ta, xa, a, held)
            mode = self.mode_ahead(ta, xa, a, held)
            signs = mode.sides(np.array([mode.guard_values(ta, xa, a)]))
        # An estimate resting on its bound with a rate that hovers about 0
        # switches without end (the sampled loop's clamp chatters there
        # too): the rest of the step is taken in the last mode; the error
        # is at most the hovering rate times DETECT.
        self.chatter.append(ta)
        return mode.short(ta, t1 - ta, xa, a), held

    def _after(self, mode, which, t, x, a) -> tuple:
        """The estimates' statuses after switching function `which` fired."""
        held = list(mode.held)
        kind, i = mode.kinds[which]
        if kind == "bound":
            pos = list(self.bounds).index(i)
            lo, hi = self.bounds[i]
            _, rates = self.values(t, self._pin(x, tuple(held)), a)
            if held[pos] == "free":
                if x[i] <= lo and rates[i] < 0:
                    held[pos] = "low"
                elif x[i] >= hi and rates[i] > 0:
                    held[pos] = "high"
            else:
                held[pos] = "free"
        return tuple(held)

    def _enforce(self, t, x, a, held):
        """A free estimate found past its bound (two switches inside one
        location bracket) is put on the bound, and held there if its rate
        points outwards."""
        held = list(held)
        x = np.array(x, float)
        for pos, (i, (lo, hi)) in enumerate(self.bounds.items()):
            if held[pos] == "free" and not lo <= x[i] <= hi:
                x[i] = min(max(x[i], lo), hi)
                _, rates = self.values(t, x, a)
                if (x[i] == lo and rates[i] < 0) or (x[i] == hi and rates[i] > 0):
                    held[pos] = "low" if x[i] == lo else "high"
        return x, tuple(held)

    def _pin(self, x, held):
        x = np.array(x, float)
        for (i, (lo, hi)), h in zip(self.bounds.items(), held, strict=True):
            if h == "low":
                x[i] = lo
            elif h == "high":
                x[i] = hi
        return x

    # -- stiffness ------------------------------------------------------------------
    def fastest_rate(self, t_out, states, segments) -> tuple[float, float]:
        best, where = 0.0, 0.0
        for t, x in zip(t_out, states, strict=True):
            if not np.all(np.isfinite(x)):
                continue
            a = _slip_at(segments, t)
            mode = self.mode(t, x, a, tuple("free" for _ in self.bounds))
            J = np.array(mode.jac(t, x, a))
            r = float(np.max(np.abs(np.linalg.eigvals(J))))
            if r > best:
                best, where = r, float(t)
        return best, where


# The switching functions are watched on this grid (s); a run's output
# times must lie on it.
DETECT = 0.001
BLOCK = 1000          # DETECT-steps per CVODES call between switches
EVENT_TOL = 1e-12     # s: the located switch time's bracket
MAX_BRIDGE = 50       # switches located inside one DETECT-step at most
LOOKAHEAD = 1e-9      # s: where a mode is decided when a switching function is 0
# An estimate held at a bound is released once its unprojected rate points
# inwards by more than this (1/s): without the margin an estimate resting
# on its bound with a rate hovering about 0 (true slip at the bound) would
# switch without end; held, it lags by at most RELEASE times the time held.
RELEASE = 1e-9
# CVODES steps per call: a block that runs a mode's field far past its
# switch fails fast and is retried shorter.
MAX_STEPS = 20000


class _Mode:
    """One mode's smooth field and switching functions as CasADi functions."""

    def __init__(self, hl: HybridLoop, res, held: tuple):
        lp = hl.loop
        self.hl, self.held = hl, held
        xs, ts, pa = ca.SX.sym("x", hl.n), ca.SX.sym("t"), ca.SX.sym("a", 2)
        names = {s.name: xs[i] for i, s in enumerate(lp.state)}
        for s in lp.inputs:
            if s in hl.fixed:
                names[s.name] = ca.SX(hl.fixed[s])
        ref = hl.ref
        wr = ref["omega_r"]
        if ref["omega_period"] > 0:
            wr = wr + ref["omega_amplitude"] * ca.sin(2 * np.pi * ts / ref["omega_period"])
        names.update({"a_L": pa[0], "a_R": pa[1], "v_r": ca.SX(ref["v_r"]), "omega_r": wr})
        cache: dict = {}
        for sym, e in res.assignments:
            names[sym.name] = to_casadi(e, names, cache)
        free = [to_casadi(e, names, cache) for e in res.outputs]
        rates = list(free)
        for (i, _), h in zip(hl.bounds.items(), held, strict=True):
            if h != "free":
                rates[i] = ca.SX(0)
        raw = ca.vertcat(*free)
        ode = ca.vertcat(*rates)
        # switching functions: the branch relations on the whole code's values
        full = {s.name: xs[i] for i, s in enumerate(lp.state)}
        full.update({k: v for k, v in names.items() if k in {s.name for s in lp.inputs}})
        fcache: dict = {}
        for sym, e in lp.assignments:
            full[sym.name] = to_casadi(e, full, fcache)
        gs, self.kinds = [], []
        for cond in res.conditions:
            for rel in straightline.relations(cond):
                if rel.free_symbols <= set(hl.fixed):
                    continue
                gs.append(to_casadi(rel.lhs - rel.rhs, full, fcache))
                self.kinds.append(("branch", None))
        for (i, (lo, hi)), h in zip(hl.bounds.items(), held, strict=True):
            if h == "free":
                gs += [xs[i] - lo, hi - xs[i]]
                self.kinds += [("bound", i), ("bound", i)]
            else:
                # held while the rate points out (by less than RELEASE inwards)
                gs.append(RELEASE - free[i] if h == "low" else free[i] + RELEASE)
                self.kinds.append(("bound", i))
        gvec = ca.vertcat(*gs) if gs else ca.SX.zeros(0)
        self.g = ca.Function("g", [ts, xs, pa], [gvec])
        self.jac = ca.Function("J", [ts, xs, pa], [ca.jacobian(raw, xs)])
        # time-scaled: tau in [0, 1], t = t0 + dur tau
        t0, dur = ca.SX.sym("t0"), ca.SX.sym("dur")
        f = ca.Function("f", [ts, xs, pa], [ode])
        tau = ca.SX.sym("tau")
        scaled = dur * f(t0 + dur * tau, xs, pa)
        self.dae = {"x": xs, "t": tau, "p": ca.vertcat(t0, dur, pa), "ode": scaled}
        self.opts = {"reltol": hl.rtol, "abstol": hl.atol, "max_num_steps": MAX_STEPS}
        self._seg: dict = {}
        self._short = ca.integrator("short", "cvodes", self.dae, 0.0, 1.0, self.opts)

    def _segment(self, block):
        if block not in self._seg:
            grid = [j / block for j in range(1, block + 1)]
            self._seg[block] = ca.integrator("seg", "cvodes", self.dae, 0.0, grid, self.opts)
        return self._seg[block]

    def run(self, t0, block, x, a):
        F = self._segment(block)
        xf = F(x0=x, p=[t0, block * DETECT, *a])["xf"]
        return np.array(xf).T

    def short(self, t0, dur, x, a):
        if dur <= 0:
            return np.asarray(x, float)
        return np.array(self._short(x0=x, p=[t0, dur, *a])["xf"]).ravel()

    def guard_values(self, t, x, a):
        return np.array(self.g(t, x, a)).ravel()

    def sides(self, gs: np.ndarray) -> np.ndarray:
        """The side each switching function must keep in this mode: +1 for
        the projection's (an estimate inside its box, a held one's rate
        pointing out), the side at the mode's start for a branch's."""
        out = _sides(gs)
        for j, (kind, _) in enumerate(self.kinds):
            if kind == "bound":
                out[j] = 1.0
        return out

    def locate(self, ta, xa, a, tb, signs):
        """The first switch in (ta, tb]: (a time just past it, the state
        there, index of the switching function), or (None, None, None), by
        the Illinois method on each function that leaves its side `signs`."""
        xb = self.short(ta, tb - ta, xa, a)
        ga, gb = self.guard_values(ta, xa, a), self.guard_values(tb, xb, a)
        ga = np.where(np.sign(ga) == signs, ga, signs * _TINY)
        best = None
        for i in np.nonzero(np.sign(gb) != signs)[0]:
            lo, hi, flo, fhi, side = ta, tb, ga[i], gb[i], 0
            while hi - lo > EVENT_TOL * max(1.0, abs(hi)):
                m = hi - fhi * (hi - lo) / (fhi - flo) if fhi != flo else (lo + hi) / 2
                if not lo < m < hi:
                    m = (lo + hi) / 2
                fm = self.guard_values(m, self.short(ta, m - ta, xa, a), a)[i]
                if np.sign(fm) == signs[i]:
                    lo, flo = m, fm
                    if side == -1:
                        fhi /= 2
                    side = -1
                else:
                    hi, fhi = m, fm
                    if side == 1:
                        flo /= 2
                    side = 1
            if best is None or hi < best[0]:
                best = (hi, int(i))
        if best is None:
            return None, None, None
        t_ev, which = best
        return t_ev, self.short(ta, t_ev - ta, xa, a), which


_TINY = 1e-300


def _sides(gs: np.ndarray) -> np.ndarray:
    """The side (sign) of each switching function at the first row where it
    is not exactly zero (+1 if never)."""
    out = np.ones(gs.shape[1])
    for j in range(gs.shape[1]):
        nz = np.nonzero(gs[:, j])[0]
        if len(nz):
            out[j] = np.sign(gs[nz[0], j])
    return out


def _slip_at(segments, t: float):
    return [s for s in segments if s[0] <= t + 1e-9][-1][1:]


def fastest_rate(sc, t_out: np.ndarray, states: np.ndarray, segments) -> tuple[float, float]:
    """(max |eigenvalue| of the closed loop's Jacobian, the t where it is
    largest) along `states` (rows at `t_out`, as `integrate` returns them).

    The Jacobian is the one of the mode's field without the projection:
    the sampled step takes its Euler step before it clamps, so an estimate
    held at a bound by an outward rate still has the rate's stiffness in
    the sampled loop. Only sampled at `t_out`: a lower bound."""
    return HybridLoop(sc).fastest_rate(t_out, states, segments)


def integrate(sc, t_out: np.ndarray, segments, x0, rtol=1e-12, atol=1e-12):
    """The continuous loop of scenario `sc` (HybridLoop) at `t_out`
    (increasing, t_out[0] = 0, multiples of DETECT), through the slip
    schedule `segments` [(t_start, a_L, a_R), ...]. Returns
    (len(t_out), len(state))."""
    return HybridLoop(sc, rtol, atol).integrate(t_out, segments, x0)


def initial_state(sc, step_state: dict) -> list[float]:
    """The continuous loop's state at t = 0 from the step's initial state
    (wmr_init: the observer fields from the heading guess)."""
    lp = continuous.continuous_loop(Variant.of(sc.gains))
    known = {"X": sc.initial["X"], "Y": sc.initial["Y"], "theta": sc.initial["theta"],
             "X_r": sc.reference["x0"], "Y_r": sc.reference["y0"],
             "theta_r": sc.reference["theta0"], **step_state}
    return [float(known[s.name]) for s in lp.state]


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
