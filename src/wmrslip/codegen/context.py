"""The render context: one build of the step (update law, observer variant,
real type) as plain, sorted data for the templates, statements already
printed as C.

The step arrives split (`design.split.configure`): the configuration
fields and their expressions (printed into `wmr_configure`), the statements
of the step proper in terms of them. Statements: the step's named
assignments, then one per output and next-state expression that is not a
bare symbol. `sympy.cse` runs over all of them at once (temporaries `_tmp0,
_tmp1, ...` in SymPy's canonical order, so the numbering is deterministic),
and each temporary is emitted just before its first use, so the observer
guard block computes only what the guard needs.
"""

import hashlib
import json

import sympy as sp

from wmrslip.codegen.printer import printer
from wmrslip.config.gains import Gains
from wmrslip.program.hoist import configured, factored, finite_checks
from wmrslip.program.plant import build_plant
from wmrslip.program.ranges import admissible
from wmrslip.program.step import (
    DEFAULT,
    INPUT_DOMAIN,
    OMEGA_SOURCES,
    REALS,
    STATUS,
    Variant,
    build_step,
    by_design,
)

# 0.3.0: wmr_inputs gained fix_valid, fix_age and wmr_state the heading of the
# sample before (position fixes at their own rate). 0.4.0: wmr_params gained
# fix_gate and fix_weight.
API_VERSION = (0, 4, 0)
PREFIX = "wmr"
# Units of the user's parameters (header comments).
UNITS = {"b": "m, wheel separation", "r": "m, wheel radius", "k1": "1/s, (10)",
         "k2": "1/m^2, (10)", "k3": "1/s, (10)", "rho_L": "adaptation gain, (20)",
         "rho_R": "adaptation gain, (20)", "gamma": "composite-law weight, gyro error",
         "gamma_v": "s^2/m^2, composite-law weight, speed error",
         "L": "1/m, observer gain (23)", "a_min": "lower bound of a_hat (1: no slip)",
         "a_max": "upper bound of a_hat", "wheel_limit": "rad/s, 0: none",
         "Ts": "s, sample period", "epsilon": "threshold on |z_hat|, (30)",
         "fix_gate": "m, a fix's largest move of the read position, 0: none",
         "fix_weight": "(0, 1], share of the way to a new fix the read position moves",
         "omega_source": "WMR_OMEGA_COMMANDED or WMR_OMEGA_GYRO",
         "rho_b": "rad/(s m), gyro-bias update gain (observer bias)"}
INPUT_UNITS = {"X": "m, position fix (read only if fix_valid)",
               "Y": "m, position fix (read only if fix_valid)",
               "x_ref": "m, reference position", "y_ref": "m, reference position",
               "cos_theta_ref": "cos of the reference heading", "sin_theta_ref":
               "sin of the reference heading", "v_ref": "m/s, reference speed",
               "omega_ref": "rad/s, reference yaw rate", "omega_gyro": "rad/s, gyro reading",
               "fix_valid": "1: X, Y is a new fix this sample; 0: none, the step predicts",
               "fix_age": "s, the fix describes the pose this long before the sample"}
OUTPUT_UNITS = {"omega_L": "rad/s, left wheel command", "omega_R": "rad/s, right wheel command",
                "v": "m/s, applied body speed", "omega": "rad/s, applied yaw rate",
                "e1": "m, (8) with the estimated heading", "e2": "m, (8)",
                "sin_e3": "(8)", "cos_e3": "(8)", "cos_theta_hat": "(30)",
                "sin_theta_hat": "(30)", "a_hat_L": "estimate used this sample",
                "a_hat_R": "estimate used this sample",
                "prediction_error": "rad/s, gyro minus the previous command's omega"}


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


def _cse_keeping_divisions(exprs):
    """`sympy.cse` (temporaries _tmp0, _tmp1, ... in its canonical order), but
    a division stays a division: CSE would share 1/x between a/x and b/x,
    rounding twice instead of once (|a/x| <= 1 for |a| <= |x| holds for the
    quotient, not for a*(1/x)), and 1/x can overflow where a/x does not. A
    reciprocal temporary is put back into its uses and the rest renumbered."""
    tmps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("_tmp", real=True))
    recip = {}
    for t, e in tmps:  # in order: a reciprocal's base may use earlier temporaries
        e = e.xreplace(recip)
        if isinstance(e, sp.Pow) and e.exp.is_negative:
            recip[t] = e
    kept = [(t, e.xreplace(recip)) for t, e in tmps if t not in recip]
    rename = {t: sp.Symbol(f"_tmp{i}", real=True) for i, (t, _) in enumerate(kept)}
    return ([(rename[t], e.xreplace(rename)) for t, e in kept],
            [e.xreplace(recip).xreplace(rename) for e in reduced])


def lower(statements, guard_count, outputs, next_state, extra=(), guard_roots=()):
    """Straight-line statements after CSE, split at the guard.

    Returns (guard_statements, body_statements, outputs, next_state, extra),
    each statement as (symbol, expr); outputs / next_state as (field,
    symbol) pairs, `extra` as symbols (values to check), every expression
    that is not a bare symbol bound to a statement (identical ones share)."""
    stmts = list(statements)
    guard_names = {s.name for s, _ in stmts[:guard_count]}
    bound: dict = {}

    def bind(prefix, name, expr):
        expr = sp.sympify(expr)
        if isinstance(expr, sp.Symbol) or expr.is_Number:
            return expr
        if expr not in bound:
            sym = sp.Symbol(f"{prefix}_{name}", real=True)
            stmts.append((sym, expr))
            bound[expr] = sym
        return bound[expr]

    outputs = [(n, bind("out", n, e)) for n, e in outputs]
    next_state = [(n, bind("next", n, e)) for n, e in next_state]
    extra = [bind("check", str(i), e) for i, e in enumerate(extra)]
    roots = [e for _, e in outputs + next_state] + extra + list(guard_roots)
    live = _live(stmts, roots)
    stmts = [(s, e) for s, e in stmts if s.name in live]

    tmps, reduced = _cse_keeping_divisions([e for _, e in stmts])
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
    return guard, body, outputs, next_state, extra


def _int_text(pr, e) -> str:
    """A 0/1 int32_t value: a flag Piecewise((1, cond), (0, True)) or a condition."""
    if isinstance(e, sp.Piecewise):
        (one, cond), (zero, _) = e.args
        if (one, zero) != (1, 0):
            raise ValueError(f"not a 0/1 flag: {e}")
        e = cond
    # int32_t operands: the ternary is not of a narrower essential type (10.6)
    return f"(({pr.doprint(e)}) ? (int32_t)1 : (int32_t)0)"


def _statement_data(pr, stmts, real_c):
    """Statements as C; a 0/1 int32_t temporary is declared a flag of the
    printer, so the conditions after it use it as `(t != 0)` (an essentially
    Boolean controlling expression, 14.4)."""
    ints, out = set(), []
    for s, e in stmts:
        is_int = _is_int_valued(e, ints)
        out.append({"name": s.name, "type": "int32_t" if is_int else real_c,
                    "expr": _int_text(pr, e) if is_int else pr.doprint(e)})
        if is_int:
            ints.add(s)
            pr.flags.add(s.name)
    return out


def finite_residue(values: list[str], zero: str) -> str:
    """C expression that is 0 when every value is finite and NaN otherwise:
    x - x per value, summed as a balanced tree (short dependency chain)."""
    terms = [f"({v} - {v})" for v in values]
    if not terms:
        return zero
    while len(terms) > 1:
        terms = [f"({a} + {b})" if b else a
                 for a, b in zip(terms[::2], [*terms[1::2], None], strict=False)]
    return terms[0]


def total_ops(stmts) -> int:
    return int(sum(sp.count_ops(e) for _, e in stmts))


def _exact_literal(real_c: str, x: float) -> str:
    """Shortest round-trip decimal of a double, with the printer's suffix."""
    text = repr(float(x))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("F" if real_c == "float" else "")


def _flag_macro(name: str) -> str:
    return {"limit_active": "WMR_FLAG_LIMITED", "projection_active": "WMR_FLAG_PROJECTED"}[name]


@by_design
def _lowered(variant: Variant):
    """The real-type-independent part of a build: the split step and its
    statements after CSE (computed once, printed per real type)."""
    c = configured(variant)
    _, minimal = finite_checks(c)
    return c, lower(c.statements, c.guard_count, c.outputs, c.next_state, extra=minimal,
                    guard_roots=list(c.guard_ok.free_symbols))


def step_context(variant: Variant, gains: Gains) -> dict:
    """Everything one build's wmr.h and wmr.c need."""
    law, observer, real_c = variant.law, variant.observer, variant.real
    c, (guard, body, outputs, next_state, checks) = _lowered(variant)
    step = c.step
    cfg_syms = {f.symbol.name for f in c.config}
    names = {s.name: f"in->{s.name}" for s in step.inputs}
    names.update({s.name: f"s->{s.name}" for s in step.state})
    names.update({n: f"c->{n}" for n in cfg_syms})
    # the 0/1 constants of wmr_configure (d3 = wheel_limit > 0, ...) are flags
    int_fields = {f.symbol.name for f in c.config if f.is_int and f.symbol not in step.params}
    pr = printer(real_c, names, flags=int_fields)
    zero = _exact_literal(real_c, 0.0)
    flags = set(step.flags)
    value = pr.doprint

    # wmr_configure: parameter conditions, then the constants in order.
    ppr = printer(real_c, {**{s.name: f"p->{s.name}" for s in step.params},
                           **{f.symbol.name: f"t.{f.symbol.name}" for f in c.config
                              if f.symbol not in step.params}})
    param_index = {s: i for i, s in enumerate(step.params, start=1)}
    one = _exact_literal(real_c, 1.0)
    # Parameter by parameter: its condition, then (a divisor of the constants)
    # a finite reciprocal, so the first invalid parameter is the one named.
    checks_p, ranges_doc = [], []
    dpr = printer("double", {})  # the header's list of ranges, the same in both builds
    for s, cond in step.conditions:
        macro = f"WMR_PARAM_{s.name.upper()}"
        checks_p.append({"macro": macro, "cond": ppr.doprint(cond)})
        doc = dpr.doprint(cond)
        if s in c.divisors:
            checks_p.append({"macro": macro, "cond": f"isfinite({one}/p->{s.name})"})
            doc += f", 1/{s.name} finite"
        ranges_doc.append({"name": s.name, "cond": doc})
    derived_ranges = [{"macro": f"WMR_{name.upper()}_{end}", "value": _exact_literal(real_c, x),
                       "reason": why}
                      for name, r in admissible(real_c).items()
                      for end, x, why in (("MIN", r.low, r.low_reason),
                                          ("MAX", r.high, r.high_reason))]
    fields = []
    for f in c.config:
        if f.symbol in step.params:
            expr = f"p->{f.symbol.name}"
        elif f.is_int:
            expr = _int_text(ppr, f.expr)
        else:
            expr = ppr.doprint(f.expr)
        fields.append({"name": f.symbol.name, "type": "int32_t" if f.is_int else "wmr_real",
                       "expr": expr, "derived": f.symbol not in step.params,
                       "check": not f.is_int and f.symbol not in step.params,
                       "comment": str(f.expr) if f.symbol not in step.params
                       else UNITS.get(f.symbol.name, ""),
                       "blame": f"WMR_PARAM_{f.blame.name.upper()}",
                       "blame_index": param_index[f.blame]})
    ipr = printer(real_c, {**{n: f"c->{n}" for n in cfg_syms},
                           **{a.name: a.name for a in step.init_args}})
    spr = printer(real_c, {**{n: f"c->{n}" for n in cfg_syms},
                           **{x.name: f"s->{x.name}" for x in step.state},
                           **{a.name: a.name for a in step.shift_args}})
    values = gains.step_params(observer)
    missing = [x.name for x in step.params if x.name not in values]
    if missing:
        raise ValueError(f"the gains give no value for {', '.join(missing)} "
                         f"(a parameter of the {observer!r} observer variant)")
    defaults = [{"name": x.name, "value": str(values[x.name]) if x.is_integer
                 else _exact_literal(real_c, values[x.name])} for x in step.params]
    real_outputs = [n for n, _ in step.outputs if n not in flags]
    guard_data = _statement_data(pr, guard, "wmr_real")
    body_data = _statement_data(pr, body, "wmr_real")
    # wmr_heading, wmr_e3: (30) and e3 of (8) as angles, from the outputs
    opr = printer(real_c, {n: f"out->{n}" for n in real_outputs})
    out_sym = {n: sp.Symbol(n, real=True) for n in real_outputs}
    used = " ".join(st["expr"] for st in body_data)
    helpers = [h for h in ({"name": "wmr_min", "py": "min", "word": "smaller", "op": "<"},
                           {"name": "wmr_max", "py": "max", "word": "larger", "op": ">"})
               if f"{h['name']}(" in used]
    return {
        "helpers": helpers,
        "real": real_c,
        "real_max": {"double": "DBL_MAX", "float": "FLT_MAX"}[real_c],
        "zero": zero,
        "law": law,
        "observer": observer,
        "guard": guard_data,
        "guard_check": value(c.guard_ok),
        "body": body_data,
        "ops": total_ops(guard + body),
        "outputs": [{"name": n, "value": value(v)} for n, v in outputs if n not in flags],
        "flags": [{"name": v.name, "macro": _flag_macro(n)} for n, v in outputs
                  if n in flags and not (isinstance(v, sp.Number) and v == 0)],
        "next_state": [{"name": n, "value": value(v)} for n, v in next_state],
        "output_residue": finite_residue([value(v) for v in checks], zero),
        "input_residue": finite_residue([names[s.name] for s in step.inputs], zero),
        "input_domain": value(INPUT_DOMAIN),
        "state_residue": finite_residue([names[s.name] for s in step.state], zero),
        "init_residue": finite_residue([a.name for a in step.init_args], zero),
        "init_result_residue": finite_residue([f"next_{n}" for n, _ in c.init], zero),
        "param_checks": checks_p,
        "param_ranges": ranges_doc,
        "derived_ranges": derived_ranges,
        "param_defaults": defaults,
        "config": fields,
        "config_checks": [f for f in fields if f["check"]],
        "init_args": [a.name for a in step.init_args],
        "init": [{"name": n, "value": ipr.doprint(e)} for n, e in c.init],
        "shift_args": [a.name for a in step.shift_args],
        "shift_residue": finite_residue([a.name for a in step.shift_args], zero),
        "shift": [{"name": n, "value": spr.doprint(e)} for n, e in c.shift],
        "shift_result_residue": finite_residue([f"next_{n}" for n, _ in c.shift], zero),
        "heading": opr.doprint(sp.atan2(out_sym["sin_theta_hat"], out_sym["cos_theta_hat"])),
        "e3": opr.doprint(sp.atan2(out_sym["sin_e3"], out_sym["cos_e3"])),
        "inputs": [{"name": s.name, "unit": INPUT_UNITS.get(s.name, "")} for s in step.inputs],
        "state": [s.name for s in step.state],
        "real_params": [{"name": s.name, "unit": UNITS.get(s.name, "")} for s in step.params
                        if not s.is_integer],
        "int_params": [{"name": s.name, "unit": UNITS.get(s.name, "")} for s in step.params
                       if s.is_integer],
        "param_macros": [{"macro": f"WMR_PARAM_{s.name.upper()}", "index": i}
                         for i, s in enumerate(step.params, start=1)],
        "real_outputs": [{"name": n, "unit": OUTPUT_UNITS.get(n, "")} for n in real_outputs],
    }


def plant_context() -> dict:
    plant = build_plant()
    names = {}
    for group, ptr in (("inputs", "in"), ("state", "x"), ("params", "p")):
        for s in getattr(plant, group):
            names[s.name] = f"{ptr}->{s.name}"
    pr = printer("double", names)
    inter = {s for s, _ in plant.assignments}
    stmts_in = [(s, factored(e, inter)) for s, e in plant.assignments]
    guard, body, outputs, next_state, _ = lower(stmts_in, 0, plant.outputs, plant.next_state)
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


@by_design
def design_hash(variant: Variant = DEFAULT) -> str:
    """Hash of the design's expressions (this build's step, and the plant)."""
    parts = []
    for st in (build_step(variant), build_plant()):
        parts.append(sp.srepr((st.inputs, st.state, st.params, st.assignments, st.guard_count,
                               st.guard, st.outputs, st.next_state, st.guard_ok, st.init,
                               st.conditions)))
    return sha256_text("\n".join(parts))


def gains_hash(gains: Gains) -> str:
    return sha256_text(canonical_json(gains.as_dict()))


def render_context(gains: Gains, variant: Variant = DEFAULT, reals=REALS,
                   whole: bool = True) -> dict:
    """The context of every generated file of `variant`'s law and observer,
    one step context per real type of `reals`; `whole=False`: of wmr.h and
    wmr.c only (no plant), what one build of the cache needs."""
    ctx = {
        "prefix": PREFIX,
        "version": list(API_VERSION),
        "law": variant.law,
        "observer": variant.observer,
        "design_hash": design_hash(variant),
        "gains_hash": gains_hash(gains),
        "status": [{"macro": f"WMR_{k}", "value": v} for k, v in STATUS.items()],
        "omega_sources": [{"macro": f"WMR_OMEGA_{k.upper()}", "value": v}
                          for k, v in OMEGA_SOURCES.items()],
        "variants": {real: step_context(variant.with_real(real), gains) for real in reals},
    }
    if whole:
        ctx["plant"] = plant_context()
    return ctx
