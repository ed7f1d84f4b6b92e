"""The render context: the design's step as plain, sorted data for the
templates (statements already printed as C, one list per block).

Statements: the step's named assignments, then one per output and next-state
expression that is not already a bare symbol. `sympy.cse` runs over all of
them at once (temporaries `_tmp0, _tmp1, ...` in SymPy's canonical order, so
the numbering is deterministic), and each temporary is emitted just before
its first use, so the observer guard block computes only what the guard needs.
"""

import hashlib
import json

import sympy as sp

from wmrslip.design.config import Gains
from wmrslip.design.plant import build_plant
from wmrslip.design.step import FLAG_OUTPUTS, LAWS, OMEGA_SOURCES, STATUS, build_step, param_conditions

from .printer import printer

API_VERSION = (0, 1, 0)
PREFIX = "wmr"
STRUCT_POINTERS = {"inputs": "in", "state": "s", "params": "p"}


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def canonical_json(data) -> str:
    return json.dumps(data, sort_keys=True, indent=1) + "\n"


def _is_int_valued(expr, int_symbols=frozenset()) -> bool:
    """Conditions, and Piecewise flags whose every value is an integer, are C ints."""
    if isinstance(expr, sp.Symbol):
        return expr in int_symbols
    if isinstance(expr, sp.logic.boolalg.BooleanFunction | sp.core.relational.Relational
                  | sp.logic.boolalg.BooleanAtom):
        return True
    return isinstance(expr, sp.Piecewise) and all(e.is_Integer for e, _ in expr.args)


def _names(step) -> dict[str, str]:
    names = {}
    for group in ("inputs", "state", "params"):
        for s in getattr(step, group):
            names[s.name] = f"{STRUCT_POINTERS[group]}->{s.name}"
    return names


def _live(statements, roots):
    """Names of the statements the roots depend on (dead code would be an
    -Wunused-variable error under -Werror)."""
    by_name = {sym.name: expr for sym, expr in statements}
    live, todo = set(), [r.name for r in roots if isinstance(r, sp.Symbol)]
    while todo:
        n = todo.pop()
        if n in live or n not in by_name:
            continue
        live.add(n)
        todo.extend(s.name for s in by_name[n].free_symbols)
    return live


def _factored(expr, intermediates):
    """Sums collected in the step's intermediates (e1, sin_e3, ...) and common
    factors pulled out (rho_k of the update laws, a_k/r of the wheel map
    (15)); kept only when it has fewer operations. Piecewise: per branch."""
    if isinstance(expr, sp.Piecewise):
        return sp.Piecewise(*[(_factored(e, intermediates), c) for e, c in expr.args])
    if not isinstance(expr, sp.Add):
        return expr
    expanded = sp.expand(expr)
    syms = sorted(expanded.free_symbols & intermediates, key=lambda v: (-expanded.count(v), v.name))
    out = sp.factor_terms(sp.collect(expanded, syms))
    return out if sp.count_ops(out) < sp.count_ops(expr) else expr


def lower(step):
    """Straight-line statements of `step` after CSE, split at the guard.

    Returns (guard_statements, body_statements, outputs, next_state), each
    statement as (symbol, expr); outputs / next_state as (field, symbol or
    expr) pairs where the value is a symbol bound by a statement or a
    declared input/state/parameter."""
    intermediates = {s for s, _ in step.assignments}
    stmts = [(s, _factored(e, intermediates)) for s, e in step.assignments]
    guard_names = {s.name for s, _ in stmts[:step.guard_count]}

    def bind(prefix, pairs):
        out = []
        for name, expr in pairs:
            expr = sp.sympify(expr)
            if not isinstance(expr, sp.Symbol):
                sym = sp.Symbol(f"{prefix}_{name}", real=True)
                stmts.append((sym, expr))
                expr = sym
            out.append((name, expr))
        return out

    outputs = bind("out", step.outputs)
    next_state = bind("next", step.next_state)
    roots = [e for _, e in outputs + next_state] + ([step.guard] if step.guard else [])
    live = _live(stmts, roots)
    stmts = [(s, e) for s, e in stmts if s.name in live]

    tmps, reduced = sp.cse([e for _, e in stmts], symbols=sp.numbered_symbols("_tmp", real=True))
    tmp_expr = dict(tmps)
    emitted: set = set()
    guard, body = [], []

    def emit(expr, into):
        for t in sorted(expr.free_symbols & tmp_expr.keys() - emitted, key=lambda s: s.name):
            if t in emitted:  # emitted meanwhile, as a dependency of an earlier one
                continue
            emitted.add(t)
            emit(tmp_expr[t], into)
            into.append((t, tmp_expr[t]))

    for (sym, _), expr in zip(stmts, reduced, strict=True):
        into = guard if sym.name in guard_names else body
        emit(expr, into)
        into.append((sym, expr))
    return guard, body, outputs, next_state


def _statement_data(pr, stmts, real_c):
    ints, out = set(), []
    for s, e in stmts:
        is_int = _is_int_valued(e, ints)
        if is_int:
            ints.add(s)
        out.append({"name": s.name, "type": "int32_t" if is_int else real_c,
                    "expr": pr.doprint(e)})
    return out


def finite_residue(values: list[str]) -> str:
    """C expression that is 0 when every value is finite and NaN otherwise:
    x - x per value, summed as a balanced tree (short dependency chain)."""
    terms = [f"({v} - {v})" for v in values]
    while len(terms) > 1:
        terms = [f"({a} + {b})" if b else a
                 for a, b in zip(terms[::2], [*terms[1::2], None], strict=False)]
    return terms[0]


def total_ops(stmts) -> int:
    return int(sum(sp.count_ops(e) for _, e in stmts))


def _exact_literal(pr, x: float) -> str:
    """Shortest round-trip decimal of a double, with the printer's suffix."""
    text = repr(float(x))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("F" if pr.real_type == "float" else "")


def step_context(real_c: str, gains: Gains) -> dict:
    step = build_step()
    names = _names(step)
    pr = printer(real_c, names)
    guard, body, outputs, next_state = lower(step)
    known = set(names)
    flags = [n for n in FLAG_OUTPUTS]
    eps = next(s for s in step.params if s.name == "epsilon")

    def value(v):
        return pr.doprint(v)

    # Every result the reference evaluation checks (each once), and |z_hat|^2:
    # its overflow (Python raises OverflowError on z**2) would otherwise
    # give a finite, wrong heading (0, 0).
    finite = list(dict.fromkeys([value(step.guard)] + [
        value(v) for n, v in outputs + next_state if n not in flags and v.name not in known]))
    defaults = [{"name": n, "value": str(v) if isinstance(v, int) else _exact_literal(pr, v)}
                for n, v in gains.step_params().items()]

    # wmr_init: solve the observer estimate (23) z_hat = (cos g, sin g) at
    # (X0, Y0) for (alpha, beta); estimates start at the no-slip value a = 1.
    S = {x.name: x for x in step.inputs + step.state + step.params}
    X0, Y0, g = sp.symbols("X0 Y0 heading_guess", real=True)
    zhat = dict((sym.name, e) for sym, e in step.assignments[:2])
    at0 = {S["X"]: X0, S["Y"]: Y0}
    alpha0 = sp.solve(sp.Eq(zhat["z3_hat"].xreplace(at0), sp.cos(g)), S["alpha"])[0]
    beta0 = sp.solve(sp.Eq(zhat["z4_hat"].xreplace(at0), sp.sin(g)), S["beta"])[0]
    a0 = sp.Min(sp.Max(sp.Integer(1), S["a_min"]), S["a_max"])
    init = {"a_hat_L": a0, "a_hat_R": a0, "alpha": alpha0, "beta": beta0,
            "v_prev": sp.Integer(0), "omega_prev": sp.Integer(0)}
    assert tuple(init) == tuple(s.name for s in step.state)
    zero = _exact_literal(pr, 0.0)

    return {
        "real": real_c,
        "real_max": {"double": "DBL_MAX", "float": "FLT_MAX"}[real_c],
        "zero": zero,
        "guard": _statement_data(pr, guard, real_c),
        "guard_check": pr.doprint(sp.GreaterThan(step.guard, eps * eps)),
        "body": _statement_data(pr, body, real_c),
        "ops": total_ops(guard + body),
        "outputs": [{"name": n, "value": value(v)} for n, v in outputs if n not in flags],
        "flags": [{"name": value(v), "macro": f"WMR_FLAG_{n.removesuffix('_active').upper()}"
                   .replace("PROJECTION", "PROJECTED").replace("LIMIT", "LIMITED")}
                  for n, v in outputs if n in flags],
        "next_state": [{"name": n, "value": value(v)} for n, v in next_state],
        "output_residue": finite_residue(finite),
        "input_residue": finite_residue([names[s.name] for s in step.inputs]),
        "state_residue": finite_residue([names[s.name] for s in step.state]),
        "param_checks": [{"macro": f"WMR_PARAM_{s.name.upper()}", "cond": pr.doprint(c)}
                         for s, c in param_conditions()],
        "param_defaults": defaults,
        "init": [{"name": n, "value": pr.doprint(e)} for n, e in init.items()],
        "heading": pr.doprint(sp.atan2(sp.Symbol("out->sin_theta_hat"),
                                       sp.Symbol("out->cos_theta_hat"))),
        "e3": pr.doprint(sp.atan2(sp.Symbol("out->sin_e3"), sp.Symbol("out->cos_e3"))),
    }


def plant_context() -> dict:
    plant = build_plant()
    names = {}
    for group, ptr in (("inputs", "in"), ("state", "x"), ("params", "p")):
        for s in getattr(plant, group):
            names[s.name] = f"{ptr}->{s.name}"
    pr = printer("double", names)
    guard, body, outputs, next_state = lower(plant)
    stmts = guard + body
    return {
        "body": _statement_data(pr, stmts, "double"),
        "ops": total_ops(stmts),
        "outputs": [{"name": n, "value": pr.doprint(v)} for n, v in outputs],
        "next_state": [{"name": n, "value": pr.doprint(v)} for n, v in next_state],
        "inputs": [s.name for s in plant.inputs],
        "state": [s.name for s in plant.state],
        "params": [s.name for s in plant.params],
    }


def design_hash() -> str:
    """Hash of the design's expressions (step and plant, in order)."""
    parts = []
    for st in (build_step(), build_plant()):
        parts.append(sp.srepr((st.inputs, st.state, st.params, st.assignments, st.guard_count,
                               st.guard, st.outputs, st.next_state)))
    parts.append(sp.srepr(param_conditions()))
    return sha256_text("\n".join(parts))


def gains_hash(gains: Gains) -> str:
    return sha256_text(canonical_json(gains.as_dict()))


def render_context(gains: Gains) -> dict:
    step = build_step()
    flag_names = set(FLAG_OUTPUTS)
    real_outputs = [n for n in (n for n, _ in step.outputs) if n not in flag_names]
    return {
        "prefix": PREFIX,
        "version": list(API_VERSION),
        "design_hash": design_hash(),
        "gains_hash": gains_hash(gains),
        "inputs": [s.name for s in step.inputs],
        "state": [s.name for s in step.state],
        "real_params": [s.name for s in step.params if not s.is_integer],
        "int_params": [s.name for s in step.params if s.is_integer],
        "param_macros": [{"macro": f"WMR_PARAM_{s.name.upper()}", "index": i}
                         for i, s in enumerate(step.params, start=1)],
        "real_outputs": real_outputs,
        "status": [{"macro": f"WMR_{k}", "value": v} for k, v in STATUS.items()],
        "laws": [{"macro": f"WMR_LAW_{k.upper()}", "value": v} for k, v in LAWS.items()],
        "omega_sources": [{"macro": f"WMR_OMEGA_{k.upper()}", "value": v}
                          for k, v in OMEGA_SOURCES.items()],
        "variants": {real: step_context(real, gains) for real in ("double", "float")},
        "plant": plant_context(),
    }
