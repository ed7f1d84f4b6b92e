"""SymPy -> CasADi SX, for the expressions the design produces.

Supported: numbers (Integer, Rational, Float, pi, E), symbols (through a
name -> SX map), Add, Mul, Pow (any exponent; sqrt and negative powers
included), the elementary functions below, Abs, Min, Max, Piecewise
(a right-nested if_else chain, so the first true condition wins as in
SymPy), relationals, And, Or, Not, true/false. Anything else raises
TypeError naming the node, rather than being silently approximated.
"""

from functools import reduce

import casadi as ca
import sympy as sp

_FUNCTIONS = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.asin: ca.asin, sp.acos: ca.acos,
    sp.atan: ca.atan, sp.exp: ca.exp, sp.log: ca.log, sp.sinh: ca.sinh, sp.cosh: ca.cosh,
    sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign, sp.floor: ca.floor,
    sp.ceiling: ca.ceil,
}
_RELATIONS = {sp.Eq: lambda a, b: a == b, sp.Ne: lambda a, b: a != b,
              sp.Lt: lambda a, b: a < b, sp.Le: lambda a, b: a <= b,
              sp.Gt: lambda a, b: a > b, sp.Ge: lambda a, b: a >= b}


def to_casadi(expr, symbols: dict[str, ca.SX], cache: dict | None = None) -> ca.SX:
    """CasADi expression of `expr`; `symbols` maps SymPy symbol names to SX.
    Pass the same `cache` dict across calls to share converted subtrees."""
    cache = {} if cache is None else cache

    def conv(e):
        if e in cache:
            return cache[e]
        out = _convert(e, conv, symbols)
        cache[e] = out
        return out

    return conv(sp.sympify(expr))


def _convert(e, conv, symbols):
    if isinstance(e, sp.Symbol):
        if e.name not in symbols:
            raise KeyError(f"no CasADi symbol for {e.name}")
        return symbols[e.name]
    if e is sp.true or e == sp.true:
        return ca.SX(1)
    if e is sp.false or e == sp.false:
        return ca.SX(0)
    if e.is_Number or e in (sp.pi, sp.E):
        return ca.SX(float(e))
    if isinstance(e, sp.Add):
        return reduce(lambda a, b: a + b, map(conv, e.args))
    if isinstance(e, sp.Mul):
        return reduce(lambda a, b: a * b, map(conv, e.args))
    if isinstance(e, sp.Pow):
        base, exp = conv(e.base), e.exp
        if exp == sp.Rational(1, 2):
            return ca.sqrt(base)
        if exp == -sp.Rational(1, 2):
            return 1 / ca.sqrt(base)
        if exp.is_Integer:
            n = int(exp)
            if n == 0:
                return ca.SX(1)
            pos = reduce(lambda a, b: a * b, [base] * abs(n)) if abs(n) <= 4 else \
                ca.power(base, abs(n))
            return pos if n > 0 else 1 / pos
        return ca.power(base, conv(exp))
    if isinstance(e, sp.atan2):
        return ca.atan2(conv(e.args[0]), conv(e.args[1]))
    if isinstance(e, sp.Min | sp.Max):
        f = ca.fmin if isinstance(e, sp.Min) else ca.fmax
        return reduce(f, map(conv, e.args))
    if isinstance(e, sp.Piecewise):
        out = conv(e.args[-1].expr) if e.args[-1].cond == sp.true else ca.SX(float("nan"))
        pieces = e.args[:-1] if e.args[-1].cond == sp.true else e.args
        for val, cond in reversed(pieces):
            out = ca.if_else(conv(cond), conv(val), out)
        return out
    for cls, rel in _RELATIONS.items():
        if isinstance(e, cls):
            return rel(conv(e.lhs), conv(e.rhs))
    if isinstance(e, sp.And):
        return reduce(ca.logic_and, map(conv, e.args))
    if isinstance(e, sp.Or):
        return reduce(ca.logic_or, map(conv, e.args))
    if isinstance(e, sp.Not):
        return ca.logic_not(conv(e.args[0]))
    if isinstance(e, sp.Function) and e.func in _FUNCTIONS:
        return _FUNCTIONS[e.func](*map(conv, e.args))
    raise TypeError(f"to_casadi: unsupported {type(e).__name__}: {e}")


def step_function(step, name: str = "step", inlined: bool = False) -> ca.Function:
    """A CasADi Function (inputs, state, params) -> (outputs..., next state...)
    of a design `Step`, assignments converted in order (shared subtrees)."""
    syms = {s.name: ca.SX.sym(s.name) for s in (*step.inputs, *step.state, *step.params)}
    cache: dict = {}
    env = dict(syms)
    for sym, expr in step.assignments:
        env[sym.name] = to_casadi(expr, env, cache)
    outs = [to_casadi(e, env, cache) for _, e in step.outputs]
    nxt = [to_casadi(e, env, cache) for _, e in step.next_state]
    args = [ca.vertcat(*[syms[s.name] for s in group])
            for group in (step.inputs, step.state, step.params)]
    return ca.Function(name, args, [ca.vertcat(*outs), ca.vertcat(*nxt)],
                       ["inputs", "state", "params"], ["outputs", "next_state"])
