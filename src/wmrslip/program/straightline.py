"""Straight-line code (a list of `symbol = expression` statements, as the
step and the plant are written) with nonsmooth nodes: resolving them at a
point, the chain rule through the code, and compiled evaluation.

- `resolve`: each Piecewise, Max, Min and Abs that a value depends on is
  replaced by the branch active at a point, and the condition selecting
  that branch is kept (`Resolution.conditions`, as SymPy relations; their
  relational sides are the switching functions a hybrid integration
  watches). The step's clamp of an estimate onto [a_min, a_max] is never
  resolved: callers take the update before the clamp and treat the
  projection themselves.
- `chain_rule`: the derivative of the outputs with respect to chosen
  symbols, as new statements ds/dx_j = sum_a (df/da) (da/dx_j) (forward
  mode, symbolically, each statement differentiated by `sympy.diff`).
- `compile_code`: a Python function evaluating statements and outputs in
  floats (`math`) or in mpmath's interval arithmetic (`iv`, outward
  rounding).
"""

import math
from dataclasses import dataclass

import mpmath
import sympy as sp
from mpmath import iv
from sympy.printing.pycode import MpmathPrinter, PythonCodePrinter

NONSMOOTH = (sp.Piecewise, sp.Max, sp.Min, sp.Abs)


def is_projection(e) -> bool:
    """Min(Max(x, a_min), a_max): the step's clamp of an estimate."""
    return (isinstance(e, sp.Min) and any(isinstance(a, sp.Max) for a in e.args)
            and {s.name for s in e.free_symbols} >= {"a_min", "a_max"})


def unclamped(e):
    """x of the clamp Min(Max(x, a_min), a_max)."""
    (inner,) = [a for a in e.args if isinstance(a, sp.Max)]
    (x,) = [a for a in inner.args if not (a.is_Symbol and a.name == "a_min")]
    return x


def _lambda_cache():
    cache: dict = {}

    def fn(expr):
        f = cache.get(expr)
        if f is None:
            args = sorted(expr.free_symbols, key=lambda s: s.name)
            g = sp.lambdify(args, expr, modules="math")
            f = cache[expr] = (args, g)
        return f
    return fn


_LAMBDA = _lambda_cache()


def value_at(expr, values: dict):
    """`expr` evaluated in floats at `values` {symbol: float}."""
    args, g = _LAMBDA(sp.sympify(expr))
    return g(*[values[a] for a in args])


@dataclass(frozen=True)
class Resolution:
    """Statements and outputs with their nonsmooth nodes resolved. `key`
    names the branches taken (equal keys: the same smooth code),
    `conditions` the relations that select them."""

    key: tuple
    assignments: tuple[tuple[sp.Symbol, sp.Expr], ...]
    outputs: tuple[sp.Expr, ...]
    conditions: tuple[sp.Basic, ...]


def resolve(assignments, outputs, values: dict, fixed=frozenset()) -> Resolution:
    """The smooth code active at `values` (every symbol of the code, in
    floats): only the statements the outputs need are kept (the conditions
    read the original statements: evaluate them on the unresolved code).
    Conditions on the symbols in `fixed` alone (parameters) are decided
    there and not kept."""
    stmts = dict(assignments)
    order = {s: i for i, (s, _) in enumerate(assignments)}
    decisions, conditions = [], []

    def keep(cond):
        cond = sp.sympify(cond)
        if cond in (sp.true, sp.false) or cond.free_symbols <= fixed:
            return
        conditions.append(cond)

    def smooth(e):
        if not e.has(*NONSMOOTH):
            return e
        if is_projection(e):
            decisions.append("unclamped")
            return smooth(unclamped(e))
        if isinstance(e, sp.Piecewise):
            for i, (expr, cond) in enumerate(e.args):
                if cond == sp.true or bool(value_at(cond, values)):
                    decisions.append(("branch", i))
                    for _, earlier in e.args[:i]:
                        keep(sp.Not(earlier))
                    keep(cond)
                    return smooth(expr)
            raise ValueError(f"no branch of {e} holds at the point")
        if isinstance(e, sp.Max | sp.Min):
            vals = [value_at(a, values) for a in e.args]
            i = vals.index(max(vals) if isinstance(e, sp.Max) else min(vals))
            decisions.append(("arg", i))
            for j, a in enumerate(e.args):
                if j != i:
                    keep(e.args[i] >= a if isinstance(e, sp.Max) else e.args[i] <= a)
            return smooth(e.args[i])
        if isinstance(e, sp.Abs):
            x = e.args[0]
            positive = value_at(x, values) >= 0
            decisions.append(("sign", positive))
            keep(x >= 0 if positive else x <= 0)
            return smooth(x if positive else -x)
        return e.func(*[smooth(a) for a in e.args])

    outs = tuple(smooth(sp.sympify(o)) for o in outputs)
    need = set().union(*(o.free_symbols for o in outs)) if outs else set()
    done: dict = {}
    # statements in reverse order: a statement is resolved once something kept reads it
    for sym in sorted(stmts, key=order.get, reverse=True):
        if sym in need:
            done[sym] = smooth(stmts[sym])
            need |= done[sym].free_symbols
    kept = tuple((s, done.get(s, stmts[s])) for s, _ in assignments if s in need)
    return Resolution(tuple(decisions), kept, outs, tuple(conditions))


def relations(cond) -> list:
    """The relational atoms of a condition (And / Or / Not of them)."""
    cond = sp.sympify(cond)
    if isinstance(cond, sp.core.relational.Relational):
        return [cond]
    return [r for a in cond.args for r in relations(a)]


def chain_rule(assignments, outputs, wrt):
    """(statements, jacobian): the statements interleaved with the nonzero
    derivatives ds/dx_j of each (symbols d_<s>__<j>), and d(output_i)/dx_j
    as rows of expressions in them. `wrt`: the symbols x_j."""
    grads: dict = {x: {j: sp.Integer(1)} for j, x in enumerate(wrt)}

    def grad_of(expr):
        g: dict = {}
        for a in sorted(expr.free_symbols, key=lambda s: s.name):
            ga = grads.get(a)
            if not ga:
                continue
            d = sp.diff(expr, a)
            if d == 0:
                continue
            for j, gj in ga.items():
                g[j] = g.get(j, 0) + d * gj
        return {j: e for j, e in g.items() if e != 0}

    code = []
    for sym, expr in assignments:
        code.append((sym, expr))
        gs = {}
        for j, e in sorted(grad_of(sp.sympify(expr)).items()):
            d = sp.Symbol(f"d_{sym.name}__{j}", real=True)
            code.append((d, e))
            gs[j] = d
        grads[sym] = gs
    rows = []
    for f in outputs:
        g = grad_of(sp.sympify(f))
        rows.append(tuple(g.get(j, sp.Integer(0)) for j in range(len(wrt))))
    return tuple(code), tuple(rows)


class _Interval:
    """What MpmathPrinter's code calls, as mpmath's interval context."""

    mpf = staticmethod(iv.mpf)
    sin = staticmethod(iv.sin)
    cos = staticmethod(iv.cos)
    sqrt = staticmethod(iv.sqrt)
    pi = iv.pi


def compile_code(args, assignments, returns, kind: str = "float", name: str = "code"):
    """A function of `args` (a list of symbols, given positionally as one
    sequence) evaluating `assignments` in order and returning `returns` (a
    list of expressions, or of lists of them), in floats or intervals."""
    printer = PythonCodePrinter() if kind == "float" else MpmathPrinter()
    names = {}
    lines = ["def f(x):"]
    for i, s in enumerate(args):
        names[s] = sp.Symbol(f"x{i}")
        lines.append(f"    x{i} = x[{i}]")
    for k, (s, _) in enumerate(assignments):
        names[s] = sp.Symbol(f"t{k}")

    def pr(e):
        return printer.doprint(sp.sympify(e).xreplace(names))

    for k, (_, e) in enumerate(assignments):
        lines.append(f"    t{k} = {pr(e)}")

    def ret(r):
        return "[" + ", ".join(ret(x) for x in r) + "]" if isinstance(r, list | tuple) else pr(r)

    lines.append(f"    return {ret(list(returns))}")
    ns = {"math": math, "mpmath": _Interval if kind == "interval" else mpmath}
    exec(compile("\n".join(lines), f"<{name} {kind}>", "exec"), ns)  # noqa: S102
    return ns["f"]
