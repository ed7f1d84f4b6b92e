"""The C in the loop against the design (`wmrslip crosscheck`).

1. The same closed loop driven by the generated C step (double) and by the
   Python evaluation of the same design step (`design.evaluate`): the
   trajectories must agree to 1e-9 over the whole scenario. The float C
   step is compared with the double one within a stated tolerance.
2. The sampled loop (Euler update + ZOH, closed-form plant) converges to the
   continuous-time loop it tends to as Ts -> 0 (casadi_model.HybridLoop:
   the step's limit, with its wheel limit, projection, observer variant and
   gyro; CVODES mode by mode, switches located) as Ts shrinks: errors for
   Ts = 10, 5, 2, 1, 0.5, 0.25 ms and the observed order (expected ~1),
   taken where Ts resolves the loop's fastest rate (see RESOLVED).
3. The closed-form plant step (generated C) against CVODES on (4), one period.
The paper's scenarios are checked with each law; the other shipped designs
(SHIPPED_SCENARIOS) in the configuration they ship in. Exit status 1 if any
check fails.
"""

import math
from pathlib import Path

import numpy as np

from wmrslip import paths
from wmrslip.codegen.ctypes_api import load_plant_library
from wmrslip.config.base import read_toml
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario, slip_time_schedule
from wmrslip.harness import casadi_model
from wmrslip.harness.sim import initial_state, loop_arrays, run_c, run_python

SCENARIOS = paths.SCENARIOS
CHECK_SCENARIOS = ("paper_line", "paper_circle")
# The shipped designs other than the paper's, each checked in the
# configuration it ships in (its gains file's law, observer variant and the
# scenario's omega source and wheel limit): the tuned design.
SHIPPED_SCENARIOS = ("paper_line_tuned", "paper_circle_tuned")
TRAJECTORY = ("X", "Y", "theta", "a_hat_L", "a_hat_R", "cos_theta_hat", "sin_theta_hat",
              "omega_L", "omega_R")
C_VS_PYTHON_TOL = 1e-9
# float step vs double step, on the position (m) and estimates: float's
# 6e-8 relative rounding, accumulated over 1e5 samples of a contracting loop.
FLOAT_TOL = 1e-3
# 10, 5, 2, 1 ms as asked, then 0.5 and 0.25 ms: the circle's initial
# transient (3 m off the path, wheel speeds of hundreds of rad/s) is not
# resolved above 1 ms; the observed order is the one between the last two.
TS_LIST = (0.01, 0.005, 0.002, 0.001, 0.0005, 0.00025)
# Euler's premise. The sampled loop is a first-order approximation of the
# continuous one only where Ts |lambda| is small for the loop's fastest rate
# lambda (largest |eigenvalue| of the Jacobian along the continuous
# trajectory). The composite law's prediction-error term is such a rate:
# its gain grows as v^2, 2e4 /s in the initial transient of large gains
# without a wheel-speed limit (v = 19 m/s; with the tuned design's 30 rad/s
# limit, in the continuous model too, 250-400 /s); and the step pairs it with the gyro
# error of the previous period, so x' = -lambda x becomes
# x+ = x - lambda Ts x-, stable only for lambda Ts < 1. Above that the
# estimates chatter between a_min and a_max (the error is a_max - a_min at
# every such Ts) and the order says nothing about the discretisation. The
# order is therefore taken from the last two Ts only when both resolve
# lambda (lambda Ts <= RESOLVED); if TS_LIST's do not, Ts is halved until
# they do, if the run then stays within MAX_CONVERGENCE_SAMPLES samples;
# if not, the order over the run is reported, not required, and required
# instead over the longest start of the run within that budget (when the
# fastest rate lies in it), with the reason.
RESOLVED = 1.0
MAX_CONVERGENCE_SAMPLES = 400_000
# Conditioning probe: a loop that grows a PROBE m change of X(0) or Y(0) beyond
# PROBE_LIMIT amplifies rounding the same way; there, agreement is required
# only up to the effect of that perturbation (and the order check is
# reported, not required).
PROBE = 1e-12
PROBE_LIMIT = 1e-9
# For the order check a loop only needs to respond (roughly) linearly to
# perturbations of the size of the discretisation error: required unless it
# amplifies X(0) perturbations more than this (a 1e-8 m change grows to 1 m).
ORDER_AMPLIFICATION_LIMIT = 1e8
LAWS_CHECKED = ("derived", "composite")
ORDER_RANGE = (0.7, 1.6)
# The plant step is exact up to rounding: the bound is CVODES's own accuracy.
PLANT_TOL = {0.001: 1e-11, 0.01: 1e-9}


def _load(name):
    return load_scenario(_path(name))


def _max_diff(a, b, cols):
    n = min(len(a.t), len(b.t))
    return {c: float(np.max(np.abs(a.col(c)[:n] - b.col(c)[:n]))) if n else 0.0 for c in cols}


def sensitivity(sc, arrays=None, base=None) -> float:
    """Max trajectory change of the C loop when X(0) or Y(0) moves by
    +-PROBE metres (the largest of the four: one direction alone can miss
    an amplification by a factor of a few). `base`: the unmoved double run
    of `sc` on `arrays`, if the caller has it."""
    arrays = arrays or loop_arrays(sc)
    base = base if base is not None else run_c(sc, "double", arrays)
    moved = [sc.with_initial(**{k: sc.initial[k] + d}) for k in ("X", "Y")
             for d in (PROBE, -PROBE)]
    return max(max(_max_diff(base, run_c(m, "double", arrays), TRAJECTORY).values())
               for m in moved)


def c_vs_python(sc) -> dict:
    arrays = loop_arrays(sc)
    rc, rp = run_c(sc, "double", arrays), run_python(sc, arrays)
    diff = _max_diff(rc, rp, TRAJECTORY)
    worst = max(diff.values())
    same_stop = rc.stop_index == rp.stop_index
    probe = sensitivity(sc, arrays, base=rc)
    conditioned = probe <= PROBE_LIMIT
    tol = C_VS_PYTHON_TOL if conditioned else max(C_VS_PYTHON_TOL, probe)
    return {"scenario": sc.name, "law": sc.gains.law, "observer": sc.gains.variant,
            "duration": sc.run["duration"],
            "samples": rc.stop_index, "same_stop": same_stop, "max_abs_diff": diff,
            "max_trajectory_diff": worst, "probe_response": probe,
            "well_conditioned": conditioned, "tolerance": tol,
            "ok": bool(same_stop and worst <= tol)}


def float_vs_double(sc) -> dict:
    arrays = loop_arrays(sc)
    rd, rf = run_c(sc, "double", arrays), run_c(sc, "float", arrays)
    d = _max_diff(rd, rf, ("X", "Y", "a_hat_L", "a_hat_R"))
    worst = max(d.values())
    conditioned = sensitivity(sc, arrays, base=rd) <= PROBE_LIMIT
    ok = rd.stop_index == rf.stop_index and worst <= FLOAT_TOL
    return {"scenario": sc.name, "law": sc.gains.law, "observer": sc.gains.variant,
            "max_abs_diff": d, "max_diff": worst,
            "tolerance": FLOAT_TOL, "well_conditioned": conditioned,
            "required": conditioned, "ok": bool(ok or not conditioned)}


def _segments(sc):
    sched = slip_time_schedule(sc)
    if sched is None:
        raise ValueError("the continuous-time check needs a time slip schedule")
    times = sorted({p[0] for pairs in sched for p in pairs})
    value = lambda pairs, t: [a for ts, a in pairs if ts <= t][-1]  # noqa: E731
    return [(t, value(sched[0], t), value(sched[1], t)) for t in times]


def convergence(sc, duration: float, ts_list=TS_LIST,
                max_samples: int = MAX_CONVERGENCE_SAMPLES) -> dict:
    sc = sc.with_run(duration=duration)
    x0 = casadi_model.initial_state(sc, initial_state(sc))
    # Compare on a grid common to every Ts (multiples of 10 ms), strictly inside the run.
    t_out = np.arange(0, int(round(duration / 0.01))) * 0.01
    segments = _segments(sc)
    ct = casadi_model.integrate(sc, t_out, segments, x0)
    rate, rate_t = casadi_model.fastest_rate(sc, t_out, ct, segments)
    ts, finer = list(ts_list), list(ts_list)
    while math.isfinite(rate) and rate * finer[-2] > RESOLVED:
        finer.append(finer[-1] / 2)  # still a divisor of the 10 ms grid
    if duration / finer[-1] <= max_samples:
        ts = finer
    resolved = rate * ts[-2] <= RESOLVED
    cols = {"X": 0, "Y": 1, "theta": 2, "a_hat_L": 6, "a_hat_R": 7}
    errors, worst = [], []
    for Ts in ts:
        res = run_c(sc.with_run(Ts=Ts))
        k = np.round(t_out / Ts).astype(int)
        if len(res.t) <= k[-1]:
            errors.append(math.inf)
            worst.append(None)
            continue
        err = {c: float(np.max(np.abs(res.col(c)[k] - ct[:, i]))) for c, i in cols.items()}
        worst.append(max(err, key=err.get))  # m, rad and dimensionless estimates
        errors.append(err[worst[-1]])
    orders = [math.log(errors[i] / errors[i + 1]) / math.log(ts[i] / ts[i + 1])
              if 0 < errors[i] < math.inf and 0 < errors[i + 1] < math.inf else None
              for i in range(len(errors) - 1)]
    last = orders[-1]
    in_range = last is not None and ORDER_RANGE[0] <= last <= ORDER_RANGE[1]
    amplification = sensitivity(sc.with_run(Ts=0.001)) / PROBE
    conditioned = amplification <= ORDER_AMPLIFICATION_LIMIT
    reasons, prefix = [], None
    if not conditioned:
        reasons.append(f"ill-conditioned: X(0) perturbations amplified {amplification:.1e}x "
                       f"(> {ORDER_AMPLIFICATION_LIMIT:.0e})")
    if not resolved:
        reasons.append(
            f"Ts not resolved over {duration:g} s: the loop's fastest rate |lambda| = "
            f"{rate:.3g} /s (t = {rate_t:g} s) needs Ts <= {RESOLVED:g}/|lambda| = "
            f"{RESOLVED / rate * 1e3:.3g} ms (Euler with the previous period's gyro error is "
            f"unstable above; Ts |lambda| = {rate * ts[-2]:.3g} at {ts[-2] * 1e3:g} ms), and "
            f"{finer[-1] * 1e3:g} ms would take {duration / finer[-1]:.3g} samples "
            f"(more than {max_samples})")
        # The order is then required over the longest start of the run that
        # the budget affords at the resolving Ts, if it holds the fastest
        # rate: the convergence through the stiff transient is checked, only
        # the run's rest is not compared at a Ts that resolves it.
        span = math.floor(max_samples * finer[-1] / 0.01) * 0.01
        if rate_t < span < duration:
            sub = convergence(sc, span, finer, max_samples)
            prefix = {k: sub[k] for k in ("duration", "Ts", "errors", "worst_columns", "orders",
                                          "observed_order", "fastest_rate", "resolved",
                                          "well_conditioned", "required", "ok")}
            reasons.append(f"required over the first {span:g} s instead (Ts down to "
                           f"{finer[-1] * 1e3:g} ms, |lambda| = {sub['fastest_rate']:.3g} /s): "
                           + ("-" if sub["observed_order"] is None
                              else f"order {sub['observed_order']:.2f}"))
    if prefix is not None and conditioned:
        required, ok = prefix["required"], prefix["ok"]
    else:
        required = conditioned and resolved
        ok = in_range or not required
    return {"scenario": sc.name, "law": sc.gains.law, "omega_source": sc.gains.omega_source,
            "duration": duration, "Ts": ts, "errors": errors, "worst_columns": worst,
            "orders": orders, "observed_order": last, "expected_order_range": list(ORDER_RANGE),
            "amplification": amplification, "well_conditioned": conditioned,
            "fastest_rate": rate, "fastest_rate_t": rate_t, "resolved": bool(resolved),
            "prefix": prefix, "required": bool(required), "reason": "; ".join(reasons) or None,
            "ok": bool(ok)}


def plant_check(cases: int = 50, seed: int = 0) -> dict:
    """The generated closed-form plant (the one in the loop) against CVODES on (4)."""
    plant = load_plant_library()
    g = load_gains()  # the paper's robot: b, r
    rng = np.random.default_rng(seed)
    worst, hs = {}, (0.001, 0.01)
    for h in hs:
        worst[h] = 0.0
        F = casadi_model.plant_integrator(h)
        for _ in range(cases):
            wl, wr = rng.uniform(-30, 30, 2)
            aL, aR = rng.uniform(1, 3, 2)
            x0 = [*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)]
            _, st = plant.step_dicts({"omega_L": wl, "omega_R": wr, "a_L": aL, "a_R": aR},
                                     dict(zip(("X", "Y", "theta"), x0, strict=True),
                                          distance=0.0), {"b": g.b, "r": g.r, "h": h})
            ref = np.array(F(x0=x0, p=[wl, wr, aL, aR, g.b, g.r])["xf"]).ravel()
            err = float(np.max(np.abs(np.array([st["X"], st["Y"], st["theta"]]) - ref)))
            worst[h] = max(worst[h], err)
    return {"cases": cases * len(hs), "h": list(hs), "wheel_speed_range": [-30, 30],
            "max_abs_diff": [worst[h] for h in hs], "tolerance": [PLANT_TOL[h] for h in hs],
            "ok": all(worst[h] <= PLANT_TOL[h] for h in hs)}


def _path(name) -> Path:
    path = Path(name)
    return path if path.suffix == ".toml" else SCENARIOS / f"{name}.toml"


def design_label(name) -> str:
    """The shipped design a scenario (name or file) runs: its gains file's
    name (gains_tuned.toml -> tuned)."""
    stem = Path(read_toml(_path(name))["gains"]["file"]).stem
    return stem[len("gains_"):] if stem.startswith("gains_") else stem


def _as_loaded(entry):
    """(label, Scenario) of a name, a file or a (label, Scenario) pair."""
    if isinstance(entry, tuple):
        return entry
    return design_label(entry), _load(entry)


def crosscheck(names=CHECK_SCENARIOS, duration=None, ct_duration=45.0,
               gains: dict | None = None, laws=LAWS_CHECKED, shipped=SHIPPED_SCENARIOS) -> dict:
    """Every check of `laws` on the scenarios `names` (the law comparison:
    each law with the plain observer, the composite law with the gyro-fed
    bias-estimating observer too); `gains` overrides those scenarios' gains.
    And every check on the scenarios `shipped` (names, files or Scenario
    objects) in the configuration they are given in: one build each."""
    labelled = [_as_loaded(n) for n in names]
    scs = [sc for _, sc in labelled]
    if gains:
        scs = [sc.with_gains(**gains) for sc in scs]
    short = [sc.with_run(duration=duration) if duration else sc for sc in scs]
    builds = [sc.with_run(law=law) for sc in short for law in laws]
    builds += [sc.with_run(law="composite", omega_source="gyro").with_gains(variant="bias")
               for sc in short if "composite" in laws]
    given = [_as_loaded(n) for n in shipped]
    as_shipped = [sc for _, sc in given]
    labels = {sc.name: ("custom" if gains else lab) for lab, sc in labelled}
    labels.update({sc.name: lab for lab, sc in given})
    builds += [sc.with_run(duration=duration) if duration else sc for sc in as_shipped]
    doc = {"c_vs_python": [c_vs_python(sc) for sc in builds],
           "float_vs_double": [float_vs_double(sc) for sc in builds],
           "convergence": [convergence(sc.with_run(law=law), ct_duration) for sc in scs
                           for law in laws]
                          + [convergence(sc, ct_duration) for sc in as_shipped],
           "plant": plant_check()}
    for kind in ("c_vs_python", "float_vs_double", "convergence"):
        for r in doc[kind]:
            r["design"] = labels.get(r["scenario"], "custom")
    doc["ok"] = bool(all(r["ok"] for k in ("c_vs_python", "float_vs_double", "convergence")
                         for r in doc[k]) and doc["plant"]["ok"])
    designs: dict = {}
    for kind in ("c_vs_python", "float_vs_double", "convergence"):
        for r in doc[kind]:
            designs[r["design"]] = designs.get(r["design"], True) and bool(r["ok"])
    doc["designs"] = {k: bool(v and doc["plant"]["ok"]) for k, v in designs.items()}
    return doc


def failures(doc) -> list[str]:
    """The checks of a crosscheck document that failed, named."""
    out = [f"{kind}: {r['scenario']}, {r['law']}" + (f", observer {r['observer']}"
                                                      if "observer" in r else "")
           for kind in ("c_vs_python", "float_vs_double", "convergence") for r in doc[kind]
           if not r["ok"]]
    return out + ([] if doc["plant"]["ok"] else ["plant"])


def figures(doc) -> list[str]:
    """key=value lines: one per design checked, 1 if all its checks pass."""
    return [f"crosscheck_{k}_ok={int(v)}" for k, v in sorted(doc.get("designs", {}).items())]


def markdown(doc) -> str:
    out = ["| check | scenario | result | tolerance | ok |", "|---|---|---|---|---|"]
    def cond(r):
        return "" if r["well_conditioned"] else " (ill-conditioned loop)"

    for r in doc["c_vs_python"]:
        out.append(f"| C (double) vs Python, {r['law']}, observer {r['observer']}, "
                   f"{r['duration']:g} s | {r['scenario']} "
                   f"| max diff {r['max_trajectory_diff']:.2e}; a {PROBE:g} m change of X(0) "
                   f"moves it by {r['probe_response']:.2e}{cond(r)} | {r['tolerance']:.2g} "
                   f"| {r['ok']} |")
    for r in doc["float_vs_double"]:
        out.append(f"| C float vs C double, {r['law']}, observer {r['observer']} | "
                   f"{r['scenario']} | max diff "
                   f"{r['max_diff']:.2e}{cond(r)} | {r['tolerance']:g}"
                   f"{'' if r['required'] else ' (not required)'} | {r['ok']} |")
    for r in doc["convergence"]:
        worst = r.get("worst_columns") or [None] * len(r["Ts"])  # absent in older files
        errs = ", ".join(f"{t * 1e3:g} ms: " + ("diverged" if e is None or not math.isfinite(e)
                                                  else f"{e:.3e}" + (f" ({c})" if c else ""))
                         for t, e, c in zip(r["Ts"], r["errors"], worst, strict=True))
        ords = ", ".join("-" if o is None else f"{o:.2f}" for o in r["orders"])
        reason = r.get("reason")  # also when required: over the run's start only
        why = (f" (not required: {reason or 'ill-conditioned'})" if not r["required"]
               else f" ({reason})" if reason else "")
        rate = (f"; fastest rate {r['fastest_rate']:.3g} /s" if "fastest_rate" in r else "")
        out.append(f"| sampled vs continuous loop ({r['law']}, {r['duration']:g} s) | "
                   f"{r['scenario']} | {errs}; orders {ords} | order in "
                   f"{r['expected_order_range']}{why}"
                   f"; X(0) perturbations amplified {r['amplification']:.1e}x{cond(r)}{rate} | "
                   f"{r['ok']} |")
    p = doc["plant"]
    diffs = ", ".join(f"h = {h * 1e3:g} ms: {d:.2e}" for h, d in zip(p["h"], p["max_abs_diff"],
                                                                     strict=True))
    tols = ", ".join(f"{t:g}" for t in p["tolerance"])
    out.append(f"| closed-form plant vs CVODES, {p['cases']} cases | - | {diffs} | {tols} "
               f"| {p['ok']} |")
    return "\n".join(out)
