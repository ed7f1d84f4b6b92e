"""Numeric evaluation of a `Step` in Python: the reference the C is checked
against. Each assignment is lambdified once (math module, float64) and run in
order; the status logic mirrors the generated C step exactly."""

import math
import sys
from functools import cache

import sympy as sp

from .step import FLAG_OUTPUTS, REAL_MAX, STATUS, Step, build_step, param_conditions


class CompiledStep:
    def __init__(self, step: Step):
        self.step = step
        self._assign = []
        known = [*step.inputs, *step.state, *step.params]
        for sym, expr in step.assignments:
            self._assign.append((sym.name, sp.lambdify(known, expr, modules="math")))
            known.append(sym)
        self._known_names = [s.name for s in known]
        args = [*step.inputs, *step.state, *step.params] + [s for s, _ in step.assignments]
        self._outputs = [(n, sp.lambdify(args, e, modules="math")) for n, e in step.outputs]
        self._next = [(n, sp.lambdify(args, e, modules="math")) for n, e in step.next_state]
        # REAL_MAX is passed as an argument: printed as a literal it would round
        # up to inf.
        self._conds = [(sym.name, sp.lambdify([*step.params, REAL_MAX], cond, "math"))
                       for sym, cond in (param_conditions() if step.name == "step" else ())]

    def check_params(self, params: dict) -> int:
        values = [params[s.name] for s in self.step.params] + [sys.float_info.max]
        for i, (_, cond) in enumerate(self._conds, start=1):
            try:
                ok = bool(cond(*values))
            except (ValueError, ZeroDivisionError):
                ok = False
            if not ok:
                return i
        return 0

    def _run(self, inputs, state, params, stop_after=None):
        vals = [inputs[s.name] for s in self.step.inputs] + [state[s.name] for s in self.step.state]
        vals += [params[s.name] for s in self.step.params]
        for i, (_, fn) in enumerate(self._assign):
            if stop_after is not None and i == stop_after:
                break
            vals.append(fn(*vals))
        return vals

    def __call__(self, inputs: dict, state: dict, params: dict):
        """(status, outputs, next_state). On error, outputs are the C step's
        error outputs (zero wheel speeds, everything else zero) and
        next_state is `state` unchanged."""
        def fail(code):
            zero = {n: 0.0 for n, _ in self.step.outputs}
            return code, zero, dict(state)

        if self.step.name == "step":
            if self.check_params(params):
                return fail(STATUS["ERR_PARAMS"])
            if not all(math.isfinite(inputs[s.name]) for s in self.step.inputs):
                return fail(STATUS["ERR_INPUT"])
            if not all(math.isfinite(state[s.name]) for s in self.step.state):
                return fail(STATUS["ERR_STATE"])
        try:
            vals = self._run(inputs, state, params, stop_after=self.step.guard_count)
            if self.step.guard is not None:
                guard = vals[-1]
                if not (guard >= params["epsilon"] ** 2):
                    return fail(STATUS["ERR_OBSERVER"])
            vals = self._run(inputs, state, params)
        except (OverflowError, ZeroDivisionError, ValueError):
            return fail(STATUS["ERR_OUTPUT"])
        outputs = {n: float(fn(*vals)) for n, fn in self._outputs}
        nxt = {n: float(fn(*vals)) for n, fn in self._next}
        if not all(math.isfinite(x) for x in (*outputs.values(), *nxt.values())):
            return fail(STATUS["ERR_OUTPUT"])
        status = STATUS["OK"]
        if self.step.name == "step":
            if outputs["limit_active"] != 0:
                status |= STATUS["FLAG_LIMITED"]
            if outputs["projection_active"] != 0:
                status |= STATUS["FLAG_PROJECTED"]
        return status, outputs, nxt


@cache
def compiled_step() -> CompiledStep:
    return CompiledStep(build_step())


@cache
def compiled_plant() -> CompiledStep:
    from .plant import build_plant
    return CompiledStep(build_plant())


__all__ = ["FLAG_OUTPUTS", "CompiledStep", "compiled_plant", "compiled_step"]
