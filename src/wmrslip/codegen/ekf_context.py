"""The render context of the EKF peer (wmr_ekf.h / wmr_ekf.c): the filter's
straight-line programs (`program.ekf_program`) lowered and printed as C by
the step's own machinery (`context.lower`: CSE over each program, each
temporary emitted before its first use, the guard's statements first;
`context._statement_data` and the printer), one context per real type."""

from functools import cache

import sympy as sp

from wmrslip.codegen.context import (
    _exact_literal,
    _statement_data,
    finite_residue,
    lower,
    sha256_text,
    total_ops,
)
from wmrslip.codegen.printer import printer
from wmrslip.config.gains import Gains
from wmrslip.program import ekf
from wmrslip.program import ekf_program as ep
from wmrslip.program.step import REALS

PREFIX = "wmr_ekf"
REAL_MAX = {"double": "DBL_MAX", "float": "FLT_MAX"}
PARAM_UNITS = {"b": "m, wheel separation", "r": "m, wheel radius",
               "q_pose": "m^2/s and rad^2/s, density of unmodelled motion on X, Y, theta",
               "q_u": "1/s, density of the random walk of u_L, u_R",
               "q_b": "(rad/s)^2/s, density of the gyro bias walk",
               "r_fix": "m^2, variance of a fix per axis",
               "r_gyro": "(rad/s)^2, variance of a gyro reading",
               "gate_fix": "a fix whose NIS exceeds it is not used (chi^2, 2 dof)",
               "switch_variance": "added to the variances of u_L, u_R on a detected "
                                  "switch (0: no detector)",
               "switch_refractory": "s, no second detection within it",
               "switch_gate_gyro": "gyro NIS that alarms the detector (chi^2, 1 dof)",
               "switch_gate_fix": "fix NIS that, twice in a row, alarms the detector "
                                  "(chi^2, 2 dof)",
               "switch_variance_position": "m^2, added to the variances of X, Y when the "
                                           "fixes alarm the detector",
               "switch_variance_heading": "rad^2, added to the variance of theta when the "
                                          "fixes alarm the detector",
               "switch_variance_bias": "(rad/s)^2, added to the variance of b_g when the "
                                       "detector alarms within switch_bias_fix_window "
                                       "of a fix",
               "switch_bias_fix_window": "s, the bias is widened only within it of a fix "
                                         "(0: never)"}
INPUT_UNITS = {"fix_age": "s, how long before this step the fix was taken (>= 0)",
               "omega_L": "rad/s, left wheel speed held over the period",
               "omega_R": "rad/s, right wheel speed held over the period",
               "h": "s, period since the last step (>= 0)",
               "omega_gyro": "rad/s, gyro reading at the end of the period",
               "X_fix": "m, position fix (read when fix_valid != 0)",
               "Y_fix": "m, position fix (read when fix_valid != 0)"}
STATE_UNITS = {"X": "m", "Y": "m", "theta": "rad, heading",
               "u_L": "1/a_L = 1 - i_L of (14)", "u_R": "1/a_R = 1 - i_R of (14)",
               "b_g": "rad/s, gyro bias",
               "switch_timer": "s, left of the switch detector's refractory time",
               "switch_fix_count": "consecutive fixes with a NIS above switch_gate_fix",
               "fix_timer": "s, left of switch_bias_fix_window since the last fix"}
OUTPUT_UNITS = {"nis_gyro": "gyro innovation squared over its variance",
                "innovation_gyro": "rad/s, gyro minus its prediction",
                "nis_fix": "fix NIS, chi^2 with 2 dof when consistent (0: no fix)",
                "innovation_fix_X": "m, fix minus the predicted position",
                "innovation_fix_Y": "m, fix minus the predicted position"}


def _condition(pr, sym: sp.Symbol, ptr: str) -> str:
    """The validity condition of a parameter or argument from its symbol's
    assumptions (positive: > 0, nonnegative: >= 0) and finiteness, written
    so that NaN fails it."""
    op = ">" if sym.is_positive else ">="
    zero = pr.doprint(sp.Integer(0))
    return f"({ptr}{sym.name} {op} {zero}) && ({ptr}{sym.name} <= WMR_EKF_REAL_MAX)"


@cache
def _lowered(name: str):
    """The program after CSE: (program, early, guard, pre, post, outputs,
    next state): `guard` what guard_ok reads, `early` and `pre` the rest of
    the statements up to the outputs (what the gate reads), `post` the
    others; `early` reads nothing of the guard."""
    prog = {p.name: p for p in ep.programs()}[name]
    roots = [*prog.guard_ok.free_symbols, *prog.gate_ok.free_symbols,
             *prog.positive.free_symbols]
    head, post, outputs, next_state, _ = lower(prog.assignments, prog.pre_count, prog.outputs,
                                               prog.next_state, guard_roots=roots)
    by_name = dict(head)
    need, todo = set(), [s for s in prog.guard_ok.free_symbols if s in by_name]
    while todo:
        sym = todo.pop()
        if sym not in need:
            need.add(sym)
            todo.extend(s for s in by_name[sym].free_symbols if s in by_name)
    guard = [st for st in head if st[0] in need]
    # what the outputs need and the guard does not, first those that read
    # nothing of the guard (the fix's retrodiction and its sin/cos: no value
    # waits across the calls), then the rest
    after = set(need)
    for sym, expr in head:
        if sym not in need and expr.free_symbols & after:
            after.add(sym)
    early = [st for st in head if st[0] not in after]
    pre = [st for st in head if st[0] in after - need]
    # CSE numbered its temporaries in its own order; the blocks above emit
    # them in another: renumber in the order the C declares them
    emitted = [sym for sym, _ in (*early, *guard, *pre, *post) if sym.name.startswith("_tmp")]
    rename = {t: sp.Symbol(f"_tmp{i}", real=True) for i, t in enumerate(emitted)}

    def ren(block):
        return [(rename.get(sym, sym), e.xreplace(rename)) for sym, e in block]

    return (prog, ren(early), ren(guard), ren(pre), ren(post), ren(outputs),
            ren(next_state))


def _schedule(post, next_state, in_place: bool):
    """Where each next-state store goes among the `post` statements: right
    after its value is computed and, when the update runs in place, after
    the last statement that reads the field's old value (so the stores need
    no register to wait in). {position: [(field, value)]}, -1 before all;
    in place, an unchanged field needs no store."""
    state = {s.name: s for s in ep.STATE}
    index = {sym: i for i, (sym, _) in enumerate(post)}
    stores: dict[int, list] = {}
    for field, value in next_state:
        old = state[field]
        if in_place and value == old:
            continue
        pos = index.get(value, -1)
        if in_place:
            pos = max([pos, *(i for i, (_, e) in enumerate(post) if old in e.free_symbols)])
        stores.setdefault(pos, []).append((field, value))
    return stores


def program_context(name: str, real_c: str) -> dict:
    """One program as C: `guard`, `pre` (statement dicts), `post` (lines:
    statements with the stores into `dst` among them), the checks on the
    stored state, and the outputs. predict reads `s` and writes `next`; the
    updates run in place on `s`."""
    prog, early, guard, pre, post, outputs, next_state = _lowered(name)
    in_place = name != "predict"
    dst = "s" if in_place else "next"
    names = {s.name: f"in->{s.name}" for s in ep.INPUTS}
    names.update({s.name: f"s->{s.name}" for s in ep.STATE})
    names.update({s.name: f"c->{s.name}" for s in ep.PARAMS})
    names.update({s.name: f"out->{s.name}" for s in ep.NIS})
    names.update({s.name: f"out->{s.name}" for s in ep.FIX_INNOVATION})
    names[ep.FIX_VALID] = f"in->{ep.FIX_VALID}"
    pr = printer(real_c, names)
    stored = printer(real_c, {**names, **{s.name: f"{dst}->{s.name}" for s in ep.STATE}})
    zero = _exact_literal(real_c, 0.0)
    value = pr.doprint
    post_data = _statement_data(pr, post, "wmr_ekf_real")
    stores = _schedule(post, next_state, in_place)
    lines = [f"{dst}->{f} = {value(v)};" for f, v in stores.get(-1, ())]
    for i, st in enumerate(post_data):
        lines.append(f"const {st['type']} {st['name']} = {st['expr']};")
        lines += [f"{dst}->{f} = {value(v)};" for f, v in stores.get(i, ())]
    new_of = {v: sp.Symbol(f, real=True) for f, v in next_state}
    state = {s.name: s for s in ep.STATE}
    changed = [f for f, v in next_state if not in_place or v != state[f]]
    return {
        "name": prog.name,
        "early": _statement_data(pr, early, "wmr_ekf_real"),
        "guard": _statement_data(pr, guard, "wmr_ekf_real"),
        "guard_check": value(prog.guard_ok),
        "pre": _statement_data(pr, pre, "wmr_ekf_real"),
        "post": lines,
        "ops": total_ops(early + guard + pre + post),
        # (the fix's innovation is already in *out, where wmr_ekf_late_innovation wrote it)
        "outputs": [{"name": n, "value": value(v)} for n, v in outputs
                    if value(v) != f"out->{n}"],
        "flags": [value(v) for n, v in outputs if n == "switch"],
        "input_residue": finite_residue([names[s.name] for s in prog.reads], zero),
        "output_residue": finite_residue([value(v) for _, v in outputs], zero),
        "result_residue": finite_residue([f"{dst}->{f}" for f in changed], zero),
        "gate_check": value(prog.gate_ok),
        "input_check": value(prog.input_ok),
        "fix_residue": finite_residue([names[s.name] for s in prog.reads if s in ep.FIX_READS],
                                      zero),
        "positive": stored.doprint(prog.positive.xreplace(new_of)),
    }


def variant_context(real_c: str, gains: Gains) -> dict:
    """Everything wmr_ekf.h and wmr_ekf.c of one real type need."""
    pr = printer(real_c, {})
    zero = _exact_literal(real_c, 0.0)
    noise = ekf.Noise()
    detector = ekf.Detector()
    values = {**{s.name: float(gains.step_params()[s.name]) for s in ekf.GEOMETRY},
              **{n: float(getattr(noise, n)) for n in ("q_pose", "q_u", "q_b", "r_fix",
                                                       "r_gyro")},
              "gate_fix": ekf.FIX_GATE,
              **{f"switch_{n}": float(getattr(detector, n)) for n in (
                  "variance", "refractory", "gate_gyro", "gate_fix", "variance_position",
                  "variance_heading", "variance_bias", "bias_fix_window")}}
    ipr = printer(real_c, {a.name: a.name for a in ep.INIT_ARGS})
    variances = [a for a in ep.INIT_ARGS if a.name.startswith("var_")]
    progs = {p.name: program_context(p.name, real_c) for p in ep.programs()}
    used = " ".join(line for p in progs.values() for line in p["post"])
    # Python's min/max semantics, as context.step_context's helpers
    helpers = [h for h in ({"name": "wmr_min", "py": "min", "word": "smaller", "op": "<"},
                           {"name": "wmr_max", "py": "max", "word": "larger", "op": ">"})
               if f"{h['name']}(" in used]
    return {
        "helpers": helpers,
        "real": real_c,
        "real_max": REAL_MAX[real_c],
        "zero": zero,
        "ekf_hash": ekf_hash(),
        "params": [{"name": s.name, "unit": PARAM_UNITS[s.name],
                    "default": _exact_literal(real_c, values[s.name]),
                    "macro": f"WMR_EKF_PARAM_{s.name.upper()}",
                    "cond": _condition(pr, s, "p->")} for s in ep.PARAMS],
        "inputs": [{"name": s.name, "unit": INPUT_UNITS[s.name]} for s in ep.INPUTS],
        "fix_valid": ep.FIX_VALID,
        "state": [{"name": s.name, "unit": STATE_UNITS.get(s.name) or _covariance_unit(s.name)}
                  for s in ep.STATE],
        "outputs": [{"name": n, "unit": OUTPUT_UNITS[n]} for n in ep.output_names()],
        "status": [{"macro": f"WMR_EKF_{k}", "value": v} for k, v in ep.STATUS.items()],
        "step_input_residue": finite_residue(sorted({f"in->{s.name}" for p in ep.programs()
                                                     for s in p.reads if s not in ep.FIX_READS},
                                                    key=[f"in->{s.name}" for s in
                                                         ep.INPUTS].index), zero),
        "init_args": [a.name for a in ep.INIT_ARGS],
        "init_residue": finite_residue([a.name for a in ep.INIT_ARGS], zero),
        "init_checks": [{"cond": _condition(pr, sp.Symbol(a.name, positive=True), "")}
                        for a in variances],
        "init": [{"name": n, "value": ipr.doprint(v)} for n, v in ep.initial_state()],
        "predict": progs["predict"],
        "gyro": progs["gyro"],
        "late": progs["late"],
        "fix": progs["fix"],
        "detect": progs["detect"],
        "ops": sum(p["ops"] for p in progs.values()),
    }


def _covariance_unit(name: str) -> str:
    i, j = ep.P_INDEX[[s.name for s in ep.P_SYMBOLS].index(name)]
    return f"covariance of ({ekf.STATE[i].name}, {ekf.STATE[j].name})"


@cache
def ekf_hash() -> str:
    """Hash of the filter's programs (what wmr_ekf.c computes)."""
    return sha256_text("\n".join(sp.srepr((p.name, p.reads, p.assignments, p.guard_count,
                                           p.pre_count, p.guard_ok, p.outputs, p.next_state,
                                           p.gate_ok, p.positive)) for p in ep.programs()))


def ekf_variants(gains: Gains, reals=REALS) -> dict:
    """{"ekf_double": context, "ekf_float": context}: the render.FILES
    variants of wmr_ekf.h and wmr_ekf.c."""
    return {f"ekf_{real}": variant_context(real, gains) for real in reals}
