"""Split a step into what depends on parameters alone and the rest.

`wmr_configure` evaluates, once per change of the gains, every subexpression
of the step (and of its initialisation) whose free symbols are parameters
only; `wmr_step` then reads those constants. The split is found on the
expression graph, not from a list: walking each expression, a subtree free
of inputs, state and intermediates is replaced by a configuration symbol,
and within a sum, product, conjunction or disjunction the parameter-only
operands are grouped into one constant (so Ts*rho_L*(...) reads one
constant, and sin_e3/k2 multiplies by a stored 1/k2); a constant factor of
a sum whose every term has a constant factor is distributed into those. An intermediate that
is itself parameter-only becomes a constant too.

Before the split, sums are collected in the step's intermediates (e1,
sin_e3, ...) and common factors pulled out (rho_k of the update laws, a_k/r
of the wheel map (15)), kept only when that has fewer operations.

`finite_checks` lists the values whose finiteness the step must check: a
NaN or infinity propagates through arithmetic but is lost at a comparison,
a min/max, a branch, or as a denominator (1/inf = 0). So the checked
values are the outputs and next state, every operand of those operations,
and the inputs and state themselves; the list is then reduced to values
not already implied by another (x non-finite makes x*y + z non-finite).
"""

from dataclasses import dataclass

import sympy as sp

from wmrslip.program.step import DEFAULT, Step, Variant, build_step, by_design


@dataclass(frozen=True)
class ConstantField:
    """One field of the configuration: `symbol` = `expr` of the parameters;
    a non-finite value is reported as an error of parameter `blame`."""

    symbol: sp.Symbol
    expr: sp.Basic
    blame: sp.Symbol
    is_int: bool


@dataclass(frozen=True)
class Configured:
    """A step after the split: `config` fields (parameters used as they are
    first, in parameter order, then derived constants d0, d1, ...), and the
    step's statements, guard, outputs, next state and initialisation in terms
    of those fields, the inputs, the state and earlier statements."""

    step: Step
    config: tuple[ConstantField, ...]
    statements: tuple[tuple[sp.Symbol, sp.Basic], ...]
    guard_count: int
    guard_ok: sp.Basic
    outputs: tuple[tuple[str, sp.Basic], ...]
    next_state: tuple[tuple[str, sp.Basic], ...]
    init: tuple[tuple[str, sp.Basic], ...]
    shift: tuple[tuple[str, sp.Basic], ...] = ()
    divisors: tuple[sp.Symbol, ...] = ()  # parameters some constant divides by


def factored(expr, intermediates):
    """Sums collected in `intermediates` and common factors pulled out, if
    that has fewer operations. Piecewise: per branch."""
    if isinstance(expr, sp.Piecewise):
        return sp.Piecewise(*[(factored(e, intermediates), c) for e, c in expr.args])
    if not isinstance(expr, sp.Add):
        return expr
    expanded = sp.expand(expr)
    syms = sorted(expanded.free_symbols & intermediates, key=lambda v: (-expanded.count(v), v.name))
    out = sp.factor_terms(sp.collect(expanded, syms))
    return out if sp.count_ops(out) < sp.count_ops(expr) else expr


def _is_boolean(expr) -> bool:
    return isinstance(expr, sp.logic.boolalg.Boolean) and not isinstance(expr, sp.Symbol)


class _Splitter:
    GROUPING = (sp.Add, sp.Mul, sp.And, sp.Or)

    def __init__(self, params):
        self.params = tuple(params)
        self.consts = set(params)
        self.fields: dict[sp.Basic, sp.Symbol] = {}
        self.derived: list[ConstantField] = []
        self.inlined: dict[sp.Symbol, sp.Basic] = {}  # derived field -> its parameter expression
        self.used_params: set[sp.Symbol] = set()

    def constant(self, expr) -> sp.Symbol:
        if isinstance(expr, sp.Symbol):
            if expr in self.params:
                self.used_params.add(expr)
            return expr
        if expr not in self.fields:
            name = f"d{len(self.derived)}"
            is_int = _is_boolean(expr)
            sym = sp.Symbol(name) if is_int else sp.Symbol(name, real=True)
            inlined = self.inlined[sym] = sp.sympify(expr).xreplace(self.inlined)
            blame = next(p for p in self.params if p in inlined.free_symbols)
            self.derived.append(ConstantField(sym, expr, blame, is_int))
            self.fields[expr] = sym
            self.consts.add(sym)
        return self.fields[expr]

    def param_only(self, expr) -> bool:
        fs = expr.free_symbols
        return bool(fs) and fs <= self.consts

    def __call__(self, expr):
        expr = sp.sympify(expr)
        if self.param_only(expr):
            return self.constant(expr)
        if expr.is_Atom:
            return expr
        if isinstance(expr, self.GROUPING):
            const = [a for a in expr.args if self.param_only(a)]
            rest = [a for a in expr.args if a.free_symbols - self.consts]
            if (isinstance(expr, sp.Mul) and const and len(rest) == 1
                    and isinstance(rest[0], sp.Add)
                    and all(any(self.param_only(f) for f in sp.Mul.make_args(t))
                            for t in rest[0].args)):
                # c*(c1 x + c2 y) -> (c c1) x + (c c2) y: one multiply fewer
                coeff = [a for a in expr.args if a not in rest]
                return self(sp.Add(*[sp.Mul(*coeff, t) for t in rest[0].args]))
            if const:
                # numbers join the constant (b/2 is one field, not b times 1/2)
                nums = [a for a in expr.args if not a.free_symbols]
                rest = [self(a) for a in expr.args if a.free_symbols - self.consts]
                return expr.func(self.constant(expr.func(*nums, *const)), *rest)
            return expr.func(*[self(a) for a in expr.args])
        if isinstance(expr, sp.Piecewise):
            return sp.Piecewise(*[(self(e), self(c)) for e, c in expr.args])
        return expr.func(*[self(a) for a in expr.args])


def configure(step: Step) -> Configured:
    intermediates = {s for s, _ in step.assignments}
    split = _Splitter(step.params)
    alias: dict[sp.Symbol, sp.Basic] = {}
    statements = []
    for sym, expr in step.assignments:
        new = split(factored(expr, intermediates).xreplace(alias))
        if new in split.consts:  # the whole intermediate is a constant
            alias[sym] = new
        else:
            statements.append((sym, new))
    guard_count = sum(1 for s, _ in step.assignments[:step.guard_count] if s not in alias)

    def rewrite(pairs):
        return tuple((n, split(sp.sympify(e).xreplace(alias))) for n, e in pairs)

    outputs, next_state, init = rewrite(step.outputs), rewrite(step.next_state), rewrite(step.init)
    shift = rewrite(step.shift)
    guard_ok = split(step.guard_ok.xreplace(alias))
    bare = tuple(ConstantField(p, p, p, bool(p.is_integer)) for p in step.params
                 if p in split.used_params)
    # A parameter the constants divide by must have a finite reciprocal
    # (k2 = 1e-310 is positive and finite, 1/k2 is not): checked first, so
    # the error names it rather than another factor of the same constant.
    divides = {node.base for e in split.inlined.values() for node in sp.preorder_traversal(e)
               if isinstance(node, sp.Pow) and node.exp.is_negative and node.base in step.params}
    divisors = tuple(p for p in step.params if p in divides)
    return Configured(step, bare + tuple(split.derived), tuple(statements), guard_count,
                      guard_ok, outputs, next_state, init, shift, divisors)


@by_design
def configured(variant: Variant = DEFAULT) -> Configured:
    """The split of one build's step, computed once per process (the C
    rendering of each real type, the Python reference, the ctypes structs
    and the range analysis all read it)."""
    return configure(build_step(variant))


# -- which values the step checks for finiteness -------------------------------

def _strict(expr) -> frozenset:
    """Symbols s of `expr` such that a non-finite s makes `expr` non-finite:
    through +, *, positive powers, sqrt and functions; not through
    denominators, min/max, comparisons or branches."""
    if isinstance(expr, sp.Symbol):
        return frozenset({expr})
    if isinstance(expr, sp.Pow):
        return _strict(expr.base) if expr.exp.is_positive else frozenset()
    if isinstance(expr, sp.Add | sp.Mul | sp.Abs) or (
            isinstance(expr, sp.Function)
            and not isinstance(expr, sp.Min | sp.Max | sp.Piecewise)):
        out = frozenset()
        for a in expr.args:
            out |= _strict(a)
        return out
    return frozenset()


def _sensitive_operands(expr):
    """Operands where a non-finite value could be lost: of comparisons,
    min/max, branch conditions, and denominators."""
    out = []
    for node in sp.preorder_traversal(expr):
        if isinstance(node, sp.core.relational.Relational | sp.Min | sp.Max):
            out.extend(node.args)
        elif isinstance(node, sp.Pow) and node.exp.is_negative:
            out.append(node.base)
    return out


def finite_checks(c: Configured) -> tuple[tuple[sp.Basic, ...], tuple[sp.Basic, ...]]:
    """(required, minimal): every value that must be finite on success, and a
    subset implying all of them (each required value is, through strict
    propagation, part of some value of the subset). Constants are excluded:
    wmr_configure has checked them."""
    step = c.step
    consts = {f.symbol for f in c.config}
    closure: dict[sp.Symbol, frozenset] = {}

    def close(expr) -> frozenset:
        out = set()
        for s in _strict(expr):
            out |= closure.get(s, {s})
        return frozenset(out)

    for sym, expr in c.statements:
        closure[sym] = frozenset({sym}) | close(expr)

    flags = set(step.flags)
    required: list = [e for n, e in c.outputs if n not in flags]
    required += [e for _, e in c.next_state]
    for _, e in c.statements:
        required.extend(_sensitive_operands(e))
    required.extend(_sensitive_operands(c.guard_ok))
    required.extend((*step.inputs, *step.state))
    bound = dict(c.statements)

    def expand(e):
        """min/max return one of their operands, which are checked: a
        min/max (or a statement bound to one) needs no check of its own."""
        target = bound.get(e, e) if isinstance(e, sp.Symbol) else e
        if isinstance(target, sp.Min | sp.Max):
            return [x for a in target.args for x in expand(a)]
        return [e]

    required = [x for e in required for x in expand(sp.sympify(e))]
    seen, req = set(), []
    for e in required:
        e = sp.sympify(e)
        if isinstance(e, sp.Abs) or (isinstance(e, sp.Mul) and len(e.args) == 2
                                     and e.args[0] == -1):
            e = e.args[0] if isinstance(e, sp.Abs) else e.args[1]  # |x|, -x: finite iff x is
        if e.free_symbols <= consts or isinstance(e, sp.logic.boolalg.Boolean) and not isinstance(
                e, sp.Symbol) or e in seen:
            continue
        seen.add(e)
        req.append(e)
    # A symbol implied by another checked value is dropped (closures are
    # transitive, so the remaining maximal values imply every dropped one);
    # a compound value can overflow with finite operands and is kept.
    covers = {e: close(e) for e in req}
    minimal = [e for e in req if not isinstance(e, sp.Symbol)
               or not any(e in covers[m] for m in req if m != e)]
    return tuple(req), tuple(minimal)
