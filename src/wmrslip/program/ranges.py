"""Range analysis of the step: interval bounds on every intermediate.

Given the gains (parameters as points) and the operating envelope (the
gains file's speed box [observer] v_min..v_max, omega_max, plus
[envelope] position and reference_speed), every value of the
program the C evaluates (`design.split.Configured`: the derived constants
of wmr_configure, then the step's statements) is bounded node by node by
interval arithmetic (mpmath's `iv`: outward-rounded, arbitrary exponent
range, so the analysis itself never overflows). The bounds are sound: every
value the exact step computes inside the envelope lies inside them. For each
generated real type (float, double) the analysis reports

- overflow: a node whose bound reaches the type's largest finite number
  (or is unbounded: a division by an interval containing 0);
- precision lost: a nonzero value (by design: its interval excludes 0)
  that is below half the type's smallest subnormal, i.e. rounds to 0, or an
  addend that is below half an ulp of the rest of its sum everywhere in
  the envelope, i.e. is absorbed entirely (an Euler update that never moves
  its state);

and the worst-case magnitude of each output and next state with the
headroom (decades below the largest finite number).

The envelope of the quantities that are not inputs of the step: the
observer's zhat components lie in [-ZHAT_MAX, ZHAT_MAX] (|zhat| -> 1 as the
observer converges, (27); 2 allows a 100 % transient), and the step's guard
(|zhat|^2 >= epsilon^2) holds past the guard; a_hat in [a_min, a_max] (the
projection); v_prev, omega_prev in the speed box; the gyro's omega in
[-omega_max, omega_max]; the reference heading as a unit vector.
"""

import math
from dataclasses import dataclass

import mpmath
import sympy as sp
from mpmath import iv


@dataclass(frozen=True)
class RealType:
    name: str
    max: float             # largest finite (FLT_MAX, DBL_MAX)
    min_normal: float      # smallest normal (FLT_MIN, DBL_MIN)
    min_subnormal: float   # smallest positive subnormal
    digits: int            # significand bits, implicit bit included (FLT_MANT_DIG)


# IEEE 754 binary32 / binary64, from their definitions.
REAL_TYPES = {
    "float": RealType("float", (2 - 2.0**-23) * 2.0**127, 2.0**-126, 2.0**-149, 24),
    "double": RealType("double", (2 - 2.0**-52) * 2.0**1023, 2.0**-1022, 2.0**-1074, 53),
}


@dataclass(frozen=True)
class Admissible:
    """The range low <= x < high of a parameter, derived from a real type."""

    low: float
    high: float
    low_reason: str
    high_reason: str


def admissible(real: str) -> dict[str, Admissible]:
    """The parameter ranges that follow from the real type `real`: the one
    table behind wmr_configure of that build (the header's WMR_<NAME>_MIN and
    WMR_<NAME>_MAX, through the render context; program.step.param_conditions
    tests them) and behind the gains model (`admissible_all`)."""
    t = REAL_TYPES[real]
    return {
        # The guard (30) compares |z_hat|^2 with epsilon^2. Both must be normal
        # numbers: a subnormal |z_hat|^2 carries a few bits only, so z_hat/|z_hat|
        # may be far from a unit vector (and e1, e2, e3 scaled with it), and an
        # epsilon^2 that rounds to 0 lets z_hat = 0 reach 1/sqrt(0). Then the
        # heading vector has unit length to a few ulps. epsilon below the
        # observer's operating |z_hat| ~ 1 (27), or the converged observer fails it.
        "epsilon": Admissible(math.sqrt(t.min_normal), 1.0,
                              "square root of the smallest normal: epsilon^2 is normal",
                              "below the observer's operating |z_hat| ~ 1 (27)"),
    }


def admissible_all() -> dict[str, Admissible]:
    """The ranges every generated real type admits: what a gains file, which
    drives the float and the double build alike, must satisfy."""
    tables = [admissible(name) for name in REAL_TYPES]
    return {k: Admissible(max(tb[k].low for tb in tables), min(tb[k].high for tb in tables),
                          tables[0][k].low_reason, tables[0][k].high_reason) for k in tables[0]}


ZHAT_MAX = 2.0
# The oldest position fix the envelope admits (s): GNSS and RFID fixes arrive
# within tens to hundreds of milliseconds of the instant they describe.
FIX_AGE_MAX = 1.0
# (cos, sin) of the heading estimate is zhat/|zhat|, a unit vector by
# construction (30); intervals cannot see that |z3| <= sqrt(z3^2 + z4^2), so
# it is stated (with room for the rounding of the division and sqrt).
UNIT_SLACK = 1e-5
# Margin for the rounding of the generated (float) evaluation on top of the
# exact bounds: ~30 assignments of a few operations at 2^-24 each.
ROUNDING_MARGIN = 1e-5


def _iv(lo, hi=None):
    return iv.mpf([lo, lo if hi is None else hi])


def _lo(x):
    return mpmath.mpf(x.a)


def _hi(x):
    return mpmath.mpf(x.b)


def _mag(x):
    """max |x| over the interval."""
    return max(abs(_lo(x)), abs(_hi(x)))


def _mig(x):
    """min |x| over the interval (0 if it contains 0)."""
    lo, hi = _lo(x), _hi(x)
    return mpmath.mpf(0) if lo <= 0 <= hi else min(abs(lo), abs(hi))


def _hull(a, b):
    return iv.mpf([min(_lo(a), _lo(b)), max(_hi(a), _hi(b))])


def _meet(a, lo, hi):
    lo, hi = max(_lo(a), mpmath.mpf(lo)), min(_hi(a), mpmath.mpf(hi))
    return iv.mpf([lo, hi]) if lo <= hi else a


class _Eval:
    """Interval evaluation of SymPy nodes; `seen` collects (node, interval)
    for every node, `absorbed` the addends lost in their sums."""

    def __init__(self, env, digits_by_type):
        self.env = env
        self.digits = digits_by_type
        self.seen: list[tuple[sp.Basic, object]] = []
        self.absorbed: list[tuple[str, str, sp.Basic, object, object]] = []
        self.current = ""  # the assignment being evaluated

    def __call__(self, e):
        x = self._node(e)
        self.seen.append((e, x))
        return x

    def _node(self, e):
        if e.is_Symbol:
            return self.env[e]
        if e.is_Number:
            return _iv(mpmath.mpf(sp.Rational(e).p) / sp.Rational(e).q)
        if isinstance(e, sp.Add):
            parts = [self(a) for a in e.args]
            total = parts[0]
            for p in parts[1:]:
                total = total + p
            for i, p in enumerate(parts):
                rest = _iv(0)
                for j, q in enumerate(parts):
                    if j != i:
                        rest = rest + q
                if _mag(p) > 0 and _mig(rest) > 0:
                    for name, digits in self.digits.items():
                        if _mag(p) < mpmath.ldexp(_mig(rest), -(digits + 1)):
                            self.absorbed.append((name, self.current, e.args[i], p, rest))
            return total
        if isinstance(e, sp.Mul):
            out = _iv(1)
            for a in e.args:
                out = out * self(a)
            return out
        if isinstance(e, sp.Pow):
            base, ex = self(e.base), sp.Rational(e.exp)
            if ex.q == 2:
                base = iv.sqrt(_meet(base, 0, mpmath.inf))
                ex = ex * 2
            n = int(ex)
            out = _iv(1)
            if abs(n) == 2:
                out = _iv(_mig(base) ** 2, _mag(base) ** 2)
            else:
                for _ in range(abs(n)):
                    out = out * base
            return 1 / out if n < 0 else out
        if isinstance(e, sp.Abs):
            x = self(e.args[0])
            return _iv(_mig(x), _mag(x))
        if isinstance(e, sp.sin | sp.cos):
            return (iv.sin if isinstance(e, sp.sin) else iv.cos)(self(e.args[0]))
        if isinstance(e, sp.Max | sp.Min):
            xs = [self(a) for a in e.args]
            pick = max if isinstance(e, sp.Max) else min
            return iv.mpf([pick(_lo(x) for x in xs), pick(_hi(x) for x in xs)])
        if isinstance(e, sp.Piecewise):
            out = None
            for expr, cond in e.args:
                truth, narrowed = self._cond(cond)
                if truth is False:
                    continue
                saved = dict(self.env)
                self.env.update(narrowed)
                val = self(expr)
                self.env = saved
                out = val if out is None else _hull(out, val)
                if truth is True:
                    break
            return out
        raise TypeError(f"range analysis: no interval rule for {type(e).__name__}")

    def _cond(self, c):
        """(True | False | None, {symbol: narrowed interval}) of a condition."""
        if c is sp.true:
            return True, {}
        if c is sp.false:
            return False, {}
        if isinstance(c, sp.And | sp.Or):
            parts = [self._cond(a) for a in c.args]
            truths = [t for t, _ in parts]
            narrowed = {}
            if isinstance(c, sp.And):
                for _, n in parts:
                    narrowed.update(n)
                t = False if False in truths else (True if all(truths) else None)
            else:
                t = True if True in truths else (False if all(x is False for x in truths)
                                                 else None)
            return t, narrowed
        if isinstance(c, sp.Not):
            truth, _ = self._cond(c.args[0])
            return (None if truth is None else not truth), {}
        if isinstance(c, sp.Eq | sp.Ne):
            a, b = self(c.lhs), self(c.rhs)
            if _lo(a) == _hi(a) == _lo(b) == _hi(b):
                same = True
            elif _hi(a) < _lo(b) or _hi(b) < _lo(a):
                same = False
            else:
                same = None
            if same is None:
                return None, {}
            return (same if isinstance(c, sp.Eq) else not same), {}
        if isinstance(c, sp.StrictLessThan | sp.LessThan | sp.StrictGreaterThan
                      | sp.GreaterThan):
            small, big = (c.lhs, c.rhs) if isinstance(c, sp.StrictLessThan | sp.LessThan) \
                else (c.rhs, c.lhs)
            a, b = self(small), self(big)
            if _hi(a) < _lo(b):
                return True, {}
            if _lo(a) >= _hi(b):
                return False, {}
            narrowed = {}
            # Inside the branch small < big: narrow a symbol side.
            if big.is_Symbol:
                narrowed[big] = _meet(b, _lo(a), mpmath.inf)
            if small.is_Symbol:
                narrowed[small] = _meet(a, -mpmath.inf, _hi(b))
            return None, narrowed
        raise TypeError(f"range analysis: no interval rule for {type(c).__name__}")


def interval_values(assignments, env: dict) -> dict:
    """{symbol: interval} of straight-line code over the boxes `env`
    {symbol: interval} of its free symbols (outward rounded: the exact
    values lie inside)."""
    ev = _Eval(dict(env), {})
    for sym, expr in assignments:
        ev.seen = []
        ev.env[sym] = ev(sp.sympify(expr))
    return ev.env


def condition_truth(cond, env: dict):
    """True if `cond` holds everywhere in the boxes `env`, False if it
    fails everywhere, None if interval arithmetic cannot decide."""
    truth, _ = _Eval(dict(env), {})._cond(sp.sympify(cond))
    return truth


def point(x) -> object:
    """The interval [x, x] of a float, an int or an mpf (exact)."""
    return _iv(mpmath.mpf(x))


def envelope_boxes(step, gains) -> dict:
    """The interval of every input, state and parameter of `step`."""
    pos = _iv(*gains.position)
    vmax, wmax = gains.v_max, gains.omega_max
    z = _iv(-ZHAT_MAX, ZHAT_MAX)
    params = gains.step_params(step.observer or None)
    boxes = {"X": pos, "Y": pos, "x_ref": pos, "y_ref": pos,
             "cos_theta_ref": _iv(-1, 1), "sin_theta_ref": _iv(-1, 1),
             "v_ref": _iv(*gains.reference_speed), "omega_ref": _iv(-wmax, wmax),
             "omega_gyro": _iv(-wmax, wmax),
             # a fix or none; its age up to FIX_AGE_MAX
             "fix_valid": _iv(0, 1), "fix_age": _iv(0, FIX_AGE_MAX),
             "a_hat_L": _iv(gains.a_min, gains.a_max), "a_hat_R": _iv(gains.a_min, gains.a_max),
             # alpha = zhat_3 - L X, beta = zhat_4 - L Y  (23)
             "alpha": z - _iv(params["L"]) * pos, "beta": z - _iv(params["L"]) * pos,
             "v_prev": _iv(-vmax, vmax), "omega_prev": _iv(-wmax, wmax),
             # the previous position in the position box; observer "bias":
             # the bias estimate within the gyro's range
             "X_prev": pos, "Y_prev": pos, "b_hat": _iv(-wmax, wmax),
             # the heading estimate (30) of the sample before: a unit vector
             "cos_theta_hat_prev": _iv(-1 - UNIT_SLACK, 1 + UNIT_SLACK),
             "sin_theta_hat_prev": _iv(-1 - UNIT_SLACK, 1 + UNIT_SLACK)}
    boxes.update({k: _iv(mpmath.mpf(v)) for k, v in params.items()})
    missing = [s.name for s in (*step.inputs, *step.state, *step.params) if s.name not in boxes]
    if missing:
        raise KeyError(f"range analysis: no envelope for {missing}")
    return {s: boxes[s.name] for s in (*step.inputs, *step.state, *step.params)}


def _fmt(x) -> float:
    return float(x) if abs(x) < 1e308 else float("inf")


def analyse(configured, gains) -> dict:
    """Bounds of every value the generated C computes over the envelope of
    `gains`, from `configured` (a `design.split.Configured`: the program the
    C evaluates): the derived configuration constants wmr_configure
    computes, then the step's statements, outputs and next state; problems
    per real type (empty lists: none)."""
    step = configured.step
    # a derived constant (d5 = Ts*rho_L/(2*k2)) is computed, and rounded, on its own
    # (a flag such as d3 = wheel_limit > 0 is read as its condition)
    flags = {f.symbol: f.expr for f in configured.config if f.is_int and f.symbol != f.expr}

    def unflag(pairs):
        return tuple((n, sp.sympify(e).xreplace(flags)) for n, e in pairs)

    fields = unflag((f.symbol, f.expr) for f in configured.config
                    if f.symbol != f.expr and f.symbol not in flags)
    statements, outputs = unflag(configured.statements), unflag(configured.outputs)
    next_state = unflag(configured.next_state)
    labels = {s.name: f"configuration constant {s.name} = {e}" for s, e in fields}
    env = envelope_boxes(step, gains)
    unit = (-1 - UNIT_SLACK, 1 + UNIT_SLACK)
    pins = {"z3_hat": (-ZHAT_MAX, ZHAT_MAX), "z4_hat": (-ZHAT_MAX, ZHAT_MAX),
            "cos_theta_hat": unit, "sin_theta_hat": unit}
    ev = _Eval(env, {n: t.digits for n, t in REAL_TYPES.items()})
    worst: dict[str, object] = {}   # assignment -> largest |node| inside it
    tiny: dict[str, object] = {}    # assignment -> smallest |node| of nodes excluding 0
    bounds = {}
    for sym, expr in (*fields, *statements):
        ev.seen, ev.current = [], sym.name
        x = ev(expr)
        if sym.name in pins:
            x = _meet(x, *pins[sym.name])
        if step.guard is not None and sym == step.guard:
            eps = mpmath.mpf(gains.epsilon)
            x = _meet(x, eps * eps, mpmath.inf)  # past the guard
        ev.env[sym] = x
        bounds[sym.name] = x
        worst[sym.name] = max([_mag(v) for _, v in ev.seen] + [_mag(x)])
        nz = [_mig(v) for _, v in ev.seen if _mig(v) > 0]
        tiny[sym.name] = min(nz) if nz else None
    out_bounds = {}
    for name, expr in (*outputs, *((f"next_{n}", e) for n, e in next_state)):
        ev.seen, ev.current = [], name
        out_bounds[name] = ev(sp.sympify(expr))
    problems = {n: [] for n in REAL_TYPES}
    for tname, t in REAL_TYPES.items():
        for name in bounds:
            label = labels.get(name, name)
            if worst[name] * (1 + ROUNDING_MARGIN) >= t.max:
                problems[tname].append(f"{label} can reach {_fmt(worst[name]):.3g}, beyond the "
                                       f"largest {tname} {t.max:.3g} (overflow)")
            if tiny[name] is not None and tiny[name] < t.min_subnormal / 2:
                problems[tname].append(f"a nonzero term of {label} can be {_fmt(tiny[name]):.3g}"
                                       f", which rounds to 0 in {tname}")
        for tn, where, term, p, rest in ev.absorbed:
            if tn == tname:
                text = str(term)
                text = text if len(text) <= 40 else text[:37] + "..."
                problems[tname].append(
                    f"in {where}, the term {text} (|.| <= {_fmt(_mag(p)):.3g}) is below half an "
                    f"ulp of the rest of its sum (|.| >= {_fmt(_mig(rest)):.3g}) everywhere in "
                    f"the envelope: lost entirely in {tname}")
    outputs = {}
    for name, x in out_bounds.items():
        m = _mag(x)
        outputs[name] = {"low": _fmt(_lo(x)), "high": _fmt(_hi(x)), "max_abs": _fmt(m),
                         "headroom_decades": {
                             tn: (float(mpmath.log10(t.max / m)) if m > 0 else None)
                             for tn, t in REAL_TYPES.items()}}
    return {"envelope": {"position": list(gains.position),
                         "reference_speed": list(gains.reference_speed),
                         "v": [gains.v_min, gains.v_max], "omega_max": gains.omega_max,
                         "zhat_max": ZHAT_MAX},
            "outputs": outputs,
            "intermediates": {n: _fmt(w) for n, w in worst.items()},
            "problems": {n: sorted(set(p)) for n, p in problems.items()},
            "ok": {n: not p for n, p in problems.items()}}
