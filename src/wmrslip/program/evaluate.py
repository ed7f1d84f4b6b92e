"""Numeric evaluation of a step in Python: the reference the C is checked
against. Each statement is lambdified once (math module, float64) and run in
order. For the controller step the structure is the generated C's:
`configure` (parameter conditions, then the parameter-only constants of
`design.split`, each of which must be finite), `init`, and the step proper,
whose status logic mirrors the C exactly."""

import math
import sys
from functools import cache

import sympy as sp
from sympy.printing.precedence import precedence
from sympy.printing.pycode import PythonCodePrinter

from wmrslip.program.hoist import Configured, configured, finite_checks
from wmrslip.program.plant import build_plant
from wmrslip.program.ranges import admissible
from wmrslip.program.step import (
    DEFAULT,
    INPUT_DOMAIN,
    REAL_MAX,
    STATUS,
    Step,
    Variant,
    by_design,
    range_bounds,
)


class _Printer(PythonCodePrinter):
    """Python as the C printer writes it where the two could round apart: a
    square is x*x (the C printer's), not x**2 (which calls pow)."""

    def _print_Pow(self, expr, rational=False):
        if expr.exp == 2:
            base = self.parenthesize(expr.base, precedence(expr))
            return f"({base}*{base})"
        return super()._print_Pow(expr, rational=rational)


def _lambdify(args, expr):
    return sp.lambdify(list(args), expr, modules="math",
                       printer=_Printer({"fully_qualified_modules": False,
                                         "inline": True, "allow_unknown_functions": True,
                                         "user_functions": {}}))


class CompiledPlant:
    """A step without configuration (the simulated plant)."""

    def __init__(self, step: Step):
        self.step = step
        known = [*step.inputs, *step.state, *step.params]
        self._assign = []
        for sym, expr in step.assignments:
            self._assign.append(_lambdify(known, expr))
            known.append(sym)
        self._outputs = [(n, _lambdify(known, e)) for n, e in step.outputs]
        self._next = [(n, _lambdify(known, e)) for n, e in step.next_state]

    def __call__(self, inputs: dict, state: dict, params: dict):
        s = self.step
        vals = [inputs[x.name] for x in s.inputs] + [state[x.name] for x in s.state]
        vals += [params[x.name] for x in s.params]
        for fn in self._assign:
            vals.append(fn(*vals))
        return (STATUS["OK"], {n: float(fn(*vals)) for n, fn in self._outputs},
                {n: float(fn(*vals)) for n, fn in self._next})


class CompiledStep:
    """configure / init / step of one (law, observer) build."""

    def __init__(self, configured: Configured):
        c = self.configured = configured
        step = self.step = c.step
        params = list(step.params)
        # the double build's bounds: WMR_REAL_MAX, the derived ranges' WMR_<NAME>_MIN/_MAX
        ranged = admissible("double")
        bounds = [b for name in ranged for b in range_bounds(name)]
        self._bound_values = [sys.float_info.max] + [x for name in ranged
                                                     for x in (ranged[name].low, ranged[name].high)]
        self._conds = [_lambdify([*params, REAL_MAX, *bounds], cond)
                       for _, cond in step.conditions]
        known = list(params)
        self._fields = []
        for f in c.config:
            bare = f.symbol in params
            self._fields.append((f.symbol.name, _lambdify(known, f.expr), f.is_int,
                                 1 + params.index(f.blame), bare))
            if not bare:
                known.append(f.symbol)
        self.config_names = [f.symbol.name for f in c.config]
        cfg = [f.symbol for f in c.config]
        self._init = [(n, _lambdify([*cfg, *step.init_args], e)) for n, e in c.init]
        self._shift = [(n, _lambdify([*cfg, *step.state, *step.shift_args], e))
                       for n, e in c.shift]
        known = [*step.inputs, *step.state, *cfg]
        self._n_guard = c.guard_count
        self._assign = []
        for sym, expr in c.statements:
            self._assign.append(_lambdify(known, expr))
            known.append(sym)
        self._input_domain = _lambdify(step.inputs, INPUT_DOMAIN)
        self._guard = _lambdify(known[:len(known) - len(c.statements) + c.guard_count],
                                c.guard_ok)
        self._outputs = [(n, _lambdify(known, e)) for n, e in c.outputs]
        self._next = [(n, _lambdify(known, e)) for n, e in c.next_state]
        self._checks = [_lambdify(known, e) for e in finite_checks(c)[0]]

    def check_params(self, params: dict, reciprocals: bool = False) -> int:
        """0, or the 1-based index of the first parameter whose condition
        fails (with `reciprocals`: or, for a parameter the constants divide
        by, whose reciprocal is not finite; each parameter's checks in turn)."""
        values = [params[s.name] for s in self.step.params] + self._bound_values
        divisors = set(self.configured.divisors) if reciprocals else set()
        for i, (sym, cond) in enumerate(zip(self.step.params, self._conds, strict=True), start=1):
            try:
                ok = bool(cond(*values))
            except (ValueError, ZeroDivisionError):
                ok = False
            if ok and sym in divisors:
                x = params[sym.name]
                ok = x != 0 and math.isfinite(1.0 / x)
            if not ok:
                return i
        return 0

    def configure(self, params: dict):
        """(status, config): status 0, or the 1-based index of the first
        invalid parameter (its condition, or a reciprocal the constants need),
        else of the first parameter of the first derived constant that is not
        finite."""
        bad = self.check_params(params, reciprocals=True)
        if bad:
            return bad, None
        vals = [params[s.name] for s in self.step.params]
        config = {}
        for name, fn, is_int, blame, bare in self._fields:
            try:
                x = fn(*vals)
            except (OverflowError, ZeroDivisionError, ValueError):
                return blame, None
            x = int(bool(x)) if is_int else float(x)
            if not is_int and not math.isfinite(x):
                return blame, None
            config[name] = x
            if not bare:
                vals.append(x)
        return STATUS["OK"], config

    def init(self, config: dict, X0, Y0, heading_guess, a_hat_L0, a_hat_R0):
        """(status, state): ERR_INPUT for a non-finite argument."""
        args = (X0, Y0, heading_guess, a_hat_L0, a_hat_R0)
        if not all(math.isfinite(a) for a in args):
            return STATUS["ERR_INPUT"], None
        vals = [config[n] for n in self.config_names] + list(args)
        state = {n: float(fn(*vals)) for n, fn in self._init}
        if not all(math.isfinite(x) for x in state.values()):
            return STATUS["ERR_OUTPUT"], None
        return STATUS["OK"], state

    def shift_origin(self, config: dict, state: dict, dX, dY):
        """(status, state) in a local origin moved by (dX, dY) (positions
        then measured as X - dX, Y - dY): the heading estimate is unchanged."""
        if not all(math.isfinite(a) for a in (dX, dY)):
            return STATUS["ERR_INPUT"], dict(state)
        if not all(math.isfinite(state[s.name]) for s in self.step.state):
            return STATUS["ERR_STATE"], dict(state)
        vals = [config[n] for n in self.config_names] + [state[s.name] for s in self.step.state]
        new = dict(state)
        new.update({n: float(fn(*vals, dX, dY)) for n, fn in self._shift})
        if not all(math.isfinite(x) for x in new.values()):
            return STATUS["ERR_OUTPUT"], dict(state)
        return STATUS["OK"], new

    def __call__(self, inputs: dict, state: dict, config: dict):
        """(status, outputs, next_state). On error, outputs are the C step's
        error outputs (all zero) and next_state is `state` unchanged."""
        def fail(code):
            return code, {n: 0.0 for n, _ in self.step.outputs}, dict(state)

        step = self.step
        given = [inputs[s.name] for s in step.inputs]
        if not all(math.isfinite(x) for x in given) or not self._input_domain(*given):
            return fail(STATUS["ERR_INPUT"])
        if not all(math.isfinite(state[s.name]) for s in step.state):
            return fail(STATUS["ERR_STATE"])
        vals = given + [state[s.name] for s in step.state]
        vals += [config[n] for n in self.config_names]
        try:
            for i, fn in enumerate(self._assign):
                if i == self._n_guard and not self._guard(*vals):
                    return fail(STATUS["ERR_OBSERVER"])
                vals.append(fn(*vals))
            outputs = {n: float(fn(*vals)) for n, fn in self._outputs}
            nxt = {n: float(fn(*vals)) for n, fn in self._next}
            finite = all(math.isfinite(fn(*vals)) for fn in self._checks)
        except (OverflowError, ZeroDivisionError, ValueError):
            return fail(STATUS["ERR_OUTPUT"])
        if not finite:
            return fail(STATUS["ERR_OUTPUT"])
        status = STATUS["OK"]
        if outputs["limit_active"] != 0:
            status |= STATUS["FLAG_LIMITED"]
        if outputs["projection_active"] != 0:
            status |= STATUS["FLAG_PROJECTED"]
        return status, outputs, nxt

    def run(self, inputs: dict, state: dict, params: dict):
        """configure then one step; a configuration error raises ValueError
        naming the parameter."""
        status, config = self.configure(params)
        if status:
            raise ValueError(f"invalid parameter {self.step.params[status - 1].name}")
        return self(inputs, state, config)


@by_design
def compiled_step(variant: Variant = DEFAULT) -> CompiledStep:
    return CompiledStep(configured(variant))


@cache
def compiled_plant() -> CompiledPlant:
    return CompiledPlant(build_plant())


__all__ = ["CompiledPlant", "CompiledStep", "compiled_plant", "compiled_step"]
