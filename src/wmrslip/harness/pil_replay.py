"""`make pil`: processor in the loop. A host closed-loop run (the C loop
with the float step) of each case (CASES: paper_s_curve with the composite
law and with the derived law, a fix every sample; paper_s_curve_gnss as it
ships, its fixes at 10 Hz with outages and outliers) gives the input
sequence (measured position, reference, gyro, fix flag and age: exactly
what the step saw); `checks.pil_target` replays it through the same build
on the host and on an emulated Cortex-M4F and compares every output and
state field, bit for bit. The host replay must also reproduce the closed
loop's own outputs (so the sequence was captured exactly). Then probes run
every exported function on the target over its domain (headings and
reference headings over (-pi, pi], positions, shifts, heading guesses): the
target's results against their meaning in the design ((23), (30), (8)),
and, where no libm call is involved, bit for bit against the host's; the
display angles of every replayed step against atan2 of that step's own
outputs. Then the float EKF (`replay_ekf`). Prints key=value lines; exits
1 on a mismatch; skips, naming the Debian package, where a tool is missing.
`--save FILE` writes the result as JSON, which `wmrslip report --pil FILE`
reads (the report never re-runs the emulator)."""

import json
import math
from pathlib import Path

import numpy as np

from wmrslip import paths
from wmrslip.checks import pil_target as pil
from wmrslip.checks.size import measure_ekf
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.ctypes_api import to_dict
from wmrslip.codegen.render import source_dir
from wmrslip.config.base import ConfigError, check_output, dumps, read_text
from wmrslip.config.ekf import engine_settings
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import batch, clib
from wmrslip.harness.sim import STEP_TO_TRACE, build_of, init_args, run_c
from wmrslip.program import ekf_program
from wmrslip.program.step import INPUTS, Variant

SCENARIO = paths.SCENARIOS / "paper_s_curve.toml"
GNSS_SCENARIO = paths.SCENARIOS / "paper_s_curve_gnss.toml"
# The replayed closed loops, by name: (scenario, law, changes to its
# [sensors]); the observer variant is the scenario's gains'. The last is the
# GNSS design as it ships (composite law, bias observer, gyro, 30 rad/s
# limit) with its fixes arriving irregularly: 10 Hz, 50 ms late, a 5 s
# outage every 20 s and 1 % outliers of 1 m.
CASES = {
    "composite": (SCENARIO, "composite", {}),
    "derived": (SCENARIO, "derived", {}),
    "composite_gnss": (GNSS_SCENARIO, "composite",
                       {"outage_period": 20.0, "outage_length": 5.0, "outage_start": 7.0,
                        "outlier_share": 0.01, "outlier_size": 1.0}),
}
MIN_STEPS = 100_000
# Trace column of each input field.
TRACE_OF_INPUT = {"X": "X_meas", "Y": "Y_meas", "omega_gyro": "omega_gyro",
                  "fix_valid": "fix_valid", "fix_age": "fix_age"}


def case_scenario(case: str):
    """The scenario of a PIL case (CASES)."""
    scenario, law, sensors = CASES[case]
    sc = load_scenario(scenario).with_run(law=law)
    return sc.with_sensors(**sensors) if sensors else sc


def closed_loop_inputs(case: str, duration: float | None = None):
    """(scenario, params, init args, inputs (n, len(INPUTS)) float32, host loop result)."""
    sc = case_scenario(case)
    if duration is not None:
        sc = sc.with_run(duration=duration)
    res = run_c(sc, "float")  # the reference only: no noise arrays, no double build
    n = res.stop_index
    cols = []
    for s in INPUTS:
        if s.name in TRACE_OF_INPUT:
            cols.append(res.col(TRACE_OF_INPUT[s.name])[:n])
        else:
            cols.append(res.ref[s.name][:n])
    inputs = np.column_stack(cols).astype(np.float32)
    return sc, sc.gains.step_params(), init_args(sc), inputs, res


U_FLOAT = 2.0**-24
# Probes: estimated headings over (-pi, pi] (both ends, the axes, -2.5 rad),
# reference headings, positions, |z_hat|.
PROBE_HEADINGS = (*np.linspace(-math.pi, math.pi, 21)[1:].tolist(), -2.5, -math.pi + 1e-3)
PROBE_REFERENCES = (-2.0, 0.0, 1.0, math.pi)
PROBE_POSITIONS = ((0.0, 0.0, 1.0), (-3.5, 2.25, 0.5), (20.0, -12.0, 2.0))


def _wrap(angle: float) -> float:
    return math.remainder(angle, 2 * math.pi)


def make_probes(lib, config, params: dict):
    """(probes, the design's values for each): the state with z_hat of (23)
    at rho (cos, sin) of theta_hat at (X, Y), reference heading theta_r,
    heading guess theta_hat for wmr_init at (X, Y), a shift of the origin.
    The step reads (X, Y) three ways in turn: an on-time fix; no fix, its
    prediction (the held position inputs elsewhere); a late fix carried
    over its age (exact in float: 1/16 s at 0.5 m/s is 1/32 m). The
    prediction is (X, Y) too, so that the position read is (X, Y) at any
    fix_weight."""
    rows, meaning = [], []
    for X, Y, rho in PROBE_POSITIONS:
        for th in PROBE_HEADINGS:
            for th_r in PROBE_REFERENCES:
                _, s = lib.init(config, X, Y, 0.0, 1.5, 2.0)
                s.alpha = rho * math.cos(th) - params["L"] * X
                s.beta = rho * math.sin(th) - params["L"] * Y
                # the prediction X_prev + Ts v_prev (1, 0): (X, Y)
                s.X_prev, s.Y_prev = X - params["Ts"] * 0.4, Y
                s.v_prev, s.omega_prev = 0.4, 0.1
                s.cos_theta_hat_prev, s.sin_theta_hat_prev = 1.0, 0.0
                inp = {"X": X, "Y": Y, "x_ref": X + 0.3, "y_ref": Y - 0.2,
                       "cos_theta_ref": math.cos(th_r), "sin_theta_ref": math.sin(th_r),
                       "v_ref": 0.5, "omega_ref": 0.1, "omega_gyro": 0.05,
                       "fix_valid": 1.0, "fix_age": 0.0}
                mode = len(rows) % 3
                if mode == 1:  # no fix: the step reads its prediction, X_prev (v_prev = 0)
                    s.X_prev, s.Y_prev, s.v_prev = X, Y, 0.0
                    inp.update(X=X + 0.5, Y=Y - 0.25, fix_valid=0.0)
                elif mode == 2:  # a fix 1/16 s late at 0.5 m/s along x: carried to (X, Y)
                    s.X_prev, s.v_prev = X - params["Ts"] * 0.5, 0.5
                    inp.update(X=X - 0.03125, fix_age=0.0625)
                shift = (0.5 * X + 1.25, -0.25 * Y - 2.0)
                rows.append((tuple(to_dict(s).values()), tuple(inp[n.name] for n in INPUTS),
                             shift, (X, Y, th)))
                meaning.append({"X": X, "Y": Y, "theta_hat": th, "theta_r": th_r,
                                "shift": shift, "state": to_dict(s)})
    probes = pil.probe_array(lib.variant, len(rows))
    for k, (state, inp, shift, init) in enumerate(rows):
        probes[k] = (state, inp, shift, init)
    return probes, meaning


def probe_errors(params: dict, probes, results, meaning) -> list[str]:
    """What differs from the design in the probes' results: the heading
    (30) and e3 (8) of wmr_step, z_hat of (23) after wmr_init (the guess)
    and after wmr_shift_origin (unchanged), to the float error bounds."""
    L = float(np.float32(params["L"]))
    u = U_FLOAT
    errors = []
    for k, (r, m) in enumerate(zip(results, meaning, strict=True)):
        s, X, Y = probes[k]["state"], float(np.float32(m["X"])), float(np.float32(m["Y"]))
        a, b = float(s["alpha"]), float(s["beta"])
        z3, z4 = a + L * X, b + L * Y
        spread = abs(a) + abs(L * X) + abs(b) + abs(L * Y)
        tol = 16 * u * (1 + spread / math.hypot(z3, z4))
        status = tuple(int(x) for x in r["status"])
        if status[2] < 0 or status[0] != 0 or status[1] != 0:
            errors.append(f"probe {k}: statuses {status}")
            continue
        head, e3 = (float(x) for x in r["angles"])
        if abs(_wrap(head - m["theta_hat"])) > tol:
            errors.append(f"probe {k}: wmr_heading {head} for theta_hat {m['theta_hat']}")
        if abs(_wrap(e3 - (m["theta_r"] - m["theta_hat"]))) > tol + 4 * u:
            errors.append(f"probe {k}: wmr_e3 {e3} for e3 {m['theta_r'] - m['theta_hat']}")
        ini = r["init"]
        tol0 = 4 * u * (1 + abs(L * X) + abs(L * Y))
        if (abs(float(ini["alpha"]) + L * X - math.cos(m["theta_hat"])) > tol0
                or abs(float(ini["beta"]) + L * Y - math.sin(m["theta_hat"])) > tol0):
            errors.append(f"probe {k}: wmr_init's z_hat is not the heading guess")
        dX, dY = (float(np.float32(x)) for x in m["shift"])
        sh = r["shifted"]
        for before, after, x, d in ((a, float(sh["alpha"]), X, dX),
                                    (b, float(sh["beta"]), Y, dY)):
            if abs(after + L * (x - d) - (before + L * x)) > 4 * u * (
                    abs(before) + abs(L * x) + abs(L * d)):
                errors.append(f"probe {k}: wmr_shift_origin moved z_hat")
    return errors


def angle_error(records) -> float:
    """Largest difference (rad) of the display angles of the replayed steps
    from atan2 of their own outputs, in float64."""
    o = records["out"]
    want_h = np.arctan2(o["sin_theta_hat"].astype(np.float64), o["cos_theta_hat"])
    want_e3 = np.arctan2(o["sin_e3"].astype(np.float64), o["cos_e3"])
    got = records["angles"].astype(np.float64)
    return float(max(np.max(np.abs(got[:, 0] - want_h), initial=0.0),
                     np.max(np.abs(got[:, 1] - want_e3), initial=0.0)))


# atan2f of float outputs: a few ulps of pi
ANGLE_TOLERANCE = 8 * U_FLOAT * math.pi


def replay(case: str, duration: float | None = None, target_flags=()) -> dict:
    """One case of CASES: its closed loop's inputs replayed on the host and
    the target, the probes, and what differs."""
    sc, params, init, inputs, res = closed_loop_inputs(case, duration)
    variant = build_of(sc, "float")
    law, observer = variant.law, variant.observer
    # the host float build's wmr_init, as the closed loop started
    lib = clib.load(variant)
    config = lib.config_of(params)
    status, state0 = lib.init(config, *init)
    assert status == 0
    probes, meaning = make_probes(lib, config, params)
    r = pil.run(variant, params, init, to_dict(state0), inputs, target_flags=target_flags,
                probes=probes)
    fixes = inputs[:, [s.name for s in INPUTS].index("fix_valid")]
    # the host replay reproduces the closed loop's own step outputs exactly
    loop_differs = sum(int(np.count_nonzero(r.host["out"][o].astype(np.float64)
                                            != res.col(c)[:r.steps]))
                       for c, o in STEP_TO_TRACE)
    return {"case": case, "law": law, "observer": observer, "steps": r.steps,
            "fixes": int(np.count_nonzero(fixes)), "mismatches": r.mismatches,
            "fields": r.fields_differing,
            "status": (r.host_status, r.target_status), "completed": res.completed,
            "init_identical": r.init_identical, "loop_differs": loop_differs,
            "defaults_identical": r.defaults_identical, "probes": len(probes),
            "probe_mismatches": r.probe_mismatches,
            "probe_errors": probe_errors(params, probes, r.target_probes, meaning),
            "host_probe_errors": probe_errors(params, probes, r.host_probes, meaning),
            "angle_error": angle_error(r.target),
            "angle_host_target": float(np.max(np.abs(r.target["angles"].astype(np.float64)
                                                     - r.host["angles"]), initial=0.0))}


# The replay's tail after the closed loop's own inputs: its fixes moved by
# this much (m, on X: each one gated), two samples without a fix with a NaN
# gyro and a negative period, and the last fix with a negative age
# (WMR_EKF_ERR_INPUT each).
EKF_TAIL = 500
EKF_TAIL_OUTLIER = 3.0


def ekf_closed_loop_inputs(duration: float | None = None):
    """(params, start state, inputs, host loop result) of the float EKF
    feeding the composite law on paper_s_curve_gnss (10 Hz fixes, 50 ms
    late, 2 cm; the gyro): wmr_ekf_inputs at sample k as the batch engine
    forms them (the wheel speeds commanded at k - 1, h = Ts after the first
    sample, the gyro, the fix and its age), then the tail (EKF_TAIL)."""
    sc = load_scenario(GNSS_SCENARIO).with_run(estimator="ekf")
    if duration is not None:
        sc = sc.with_run(duration=duration)
    res = run_c(sc, "float")
    n = res.stop_index
    d = pil.ekf_dtypes()
    inputs = np.zeros(n + EKF_TAIL, d["inputs"])
    for name, col in (("omega_L", "omega_L"), ("omega_R", "omega_R")):
        inputs[name][1:n] = res.col(col)[:n - 1]
    inputs["h"][1:] = sc.gains.Ts
    for name, col in (("omega_gyro", "omega_gyro"), ("X_fix", "X_meas"), ("Y_fix", "Y_meas"),
                      ("fix_age", "fix_age"), ("fix_valid", "fix_valid")):
        inputs[name][:n] = res.col(col)[:n]
    tail = inputs[n:]
    tail[:] = inputs[n - EKF_TAIL:n]
    tail["X_fix"] += np.where(tail["fix_valid"] != 0, EKF_TAIL_OUTLIER, 0.0)
    no_fix, fixes = np.flatnonzero(tail["fix_valid"] == 0), np.flatnonzero(tail["fix_valid"])
    tail["omega_gyro"][no_fix[len(no_fix) // 3]] = np.nan
    tail["h"][no_fix[2 * len(no_fix) // 3]] = -1e-3
    tail["fix_age"][fixes[-1]] = -1.0
    run = batch.run_of(sc)
    settings = engine_settings(run.ekf, run.xy_std, run.gyro_std)
    step = sc.gains.step_params()
    params = {s.name: (step[s.name] if s.name in ("b", "r") else settings[s.name])
              for s in ekf_program.PARAMS}
    lib = ekf_lib.load("float")
    status, state = lib.init(run.X0, run.Y0, run.heading_guess,
                             *(settings[k] for k in ("var_position", "var_theta", "var_u",
                                                      "var_b")))
    assert status == 0
    state.u_L, state.u_R = 1.0 / run.a_hat_L0, 1.0 / run.a_hat_R0
    return params, to_dict(state), inputs, res


def replay_ekf(duration: float | None = None, target_flags=()) -> dict:
    """The float EKF's PIL replay (checks.pil_target.run_ekf) on
    ekf_closed_loop_inputs: what differs, the statuses it met, its libm calls."""
    params, state0, inputs, res = ekf_closed_loop_inputs(duration)
    r = pil.run_ekf(params, state0, inputs, target_flags=target_flags)
    n = res.stop_index
    # the host replay is the closed loop's own filter: the loop's slip
    # estimates are 1/u clamped to [a_min, a_max] (batch.c), at every sample
    step = res.scenario.gains.step_params()
    lo, hi = float(np.float32(step["a_min"])), float(np.float32(step["a_max"]))
    loop_differs = sum(int(np.count_nonzero(
        np.clip(1.0 / r.host["state"][u][:n].astype(np.float64), lo, hi).astype(np.float32)
        != res.col(col)[:n])) for u, col in (("u_L", "a_hat_L"), ("u_R", "a_hat_R")))
    # with each platform's own sinf/cosf: how far the estimates drift apart
    own = r.own_libm
    apart = {name: float(np.max(np.abs(own["state"][name].astype(np.float64)
                                       - r.host["state"][name]), initial=0.0))
             for name in ("X", "Y", "theta", "u_L", "u_R", "b_g")}
    own_differ = np.flatnonzero(pil.differences(r.host, own, ("out", "state"))[0])
    status = r.host["out"]["status"]
    flags = {name: int(np.count_nonzero((status >= 0) & (status & ekf_program.STATUS[name] != 0)))
             for name in ("FLAG_FIX_USED", "FLAG_FIX_GATED", "FLAG_SWITCH")}
    return {"steps": r.steps, "loop_steps": res.stop_index, "completed": res.completed,
            "mismatches": r.mismatches, "fields": r.fields_differing,
            "configure_status": r.configure_status, "defaults_identical": r.defaults_identical,
            "flags": flags, "refused": int(np.count_nonzero(status < 0)),
            "libm_calls": r.libm_calls, "libm_arguments_differing": r.libm_arguments_differing,
            "libm_results_differing": r.libm_results_differing, "libm_ulp_max": r.libm_ulp_max,
            "loop_differs": loop_differs, "own_libm_steps_differing": int(len(own_differ)),
            "own_libm_first_differing_step": int(own_differ[0]) if len(own_differ) else None,
            "own_libm_max_difference": apart}


def sources() -> dict[str, str]:
    """What a PIL result was measured on: the content-keyed folder of each
    case's float build and of the float EKF (a changed step is a new folder)."""
    return {case: source_dir(build_of(case_scenario(case), "float")).name
            for case in CASES} | {"ekf": ekf_lib.source_dir("float").name}


def report_section(saved: Path | None = None) -> list[str]:
    """The report's processor-in-the-loop lines, from the result `make pil`
    saved (`saved`), or why there are none."""
    lines = ["## Processor in the loop (`make pil`)", ""]
    how = ("`wmrslip check pil --save FILE` (as `make` does), then "
           "`wmrslip report --pil FILE`")
    if saved is None:
        return lines + [f"Not measured for this report: {how}.", ""]
    try:
        doc = json.loads(read_text(saved, 1 << 20))
        runs, skipped, measured = doc["runs"], doc["skipped"], doc["sources"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{saved}: cannot read PIL results: {exc}") from None
    if skipped:
        return lines + [f"Skipped: missing Debian package(s) {' '.join(skipped)}.", ""]
    if measured != sources():
        return lines + [f"Not shown: {saved} was measured on other sources than this "
                        f"build's; run {how} again.", ""]
    lines += ["| target | case (law, observer) | steps replayed | fixes | mismatches (bits, "
              "every output and state field) | text / stack on the target |",
              "|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| Cortex-M4F, qemu-system-arm -M {pil.MACHINE} | {r['case']} "
                     f"({r['law']}, {r['observer']}) | {r['steps']} | {r['fixes']} | "
                     f"{r['mismatches']} | {r['text']} B / {r['stack']} B (float, -Os) |")
    e = doc.get("ekf")
    if e is not None:
        lines.append(f"| Cortex-M4F, qemu-system-arm -M {pil.MACHINE} | the EKF "
                     f"(wmr_ekf_step) | {e['steps']} | {e['flags']['FLAG_FIX_USED']} used | "
                     f"{e['mismatches']} | {e['text']} B / {e['stack']} B (float, -Os) |")
    lines += ["", "The host float build and the target build of the same step, fed the "
              "input sequence of a host closed-loop run: paper_s_curve with a fix every "
              "sample (composite, derived), and paper_s_curve_gnss as it ships "
              "(composite_gnss: the bias observer, fixes at 10 Hz, 50 ms late, a 5 s outage "
              "every 20 s, 1 % outliers of 1 m: fixes arriving irregularly)."]
    if e is not None:
        d = e["own_libm_max_difference"]
        lines += ["", f"The EKF: fed the input sequence of a host closed-loop run of "
                  f"paper_s_curve_gnss with the EKF feeding the law ({e['loop_steps']} "
                  f"samples), then {e['steps'] - e['loop_steps']} samples of fixes moved 3 m "
                  f"and {e['refused']} refused inputs: in all "
                  f"{e['flags']['FLAG_FIX_USED']} fixes used, "
                  f"{e['flags']['FLAG_FIX_GATED']} gated, {e['flags']['FLAG_SWITCH']} switch "
                  f"alarms. Its {e['libm_calls'][0]} calls of sinf and "
                  "cosf are given the host's results on the target, so that the step's own "
                  "arithmetic is compared bit for bit; newlib's own results differ from "
                  f"glibc's in {e['libm_results_differing']} of them, by at most "
                  f"{e['libm_ulp_max']} ulp. Run with newlib's own, the target's estimates "
                  f"stay within {max(d['u_L'], d['u_R']):.2g} of the host's in u_L, u_R and "
                  f"{d['theta']:.2g} rad in heading."]
    return lines + [""]


def _save(path: Path | None, doc: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dumps(doc, indent=1) + "\n")


# What `--save` keeps of the EKF's replay (replay_ekf).
EKF_SAVED = ("steps", "loop_steps", "mismatches", "fields", "loop_differs", "flags", "refused",
             "libm_calls", "libm_arguments_differing", "libm_results_differing",
             "libm_ulp_max", "own_libm_steps_differing", "own_libm_max_difference")


def report(duration: float | None = None, save: Path | None = None) -> int:
    """Replay every case and the EKF on the emulated target; key=value
    lines, the JSON to `save`."""
    check_output(save, "--save")
    gone = pil.missing()
    saved = {"sources": sources(), "skipped": gone, "duration": duration, "runs": []}
    if gone:
        print(f"pil: skipped, missing Debian package(s): {' '.join(gone)} "
              "(make setup installs them as root)")
        _save(save, saved)
        return 0
    total, bad, ok = 0, 0, True
    for case in CASES:
        r = replay(case, duration)
        size = pil.target_size(Variant(r["law"], r["observer"]))
        saved["runs"].append({k: r[k] for k in ("case", "law", "observer", "steps", "fixes",
                                                 "mismatches", "fields", "init_identical",
                                                 "loop_differs", "probes", "probe_mismatches",
                                                 "probe_errors", "angle_error")}
                             | {"text": size["text"], "stack": size["stack"]})
        total += r["steps"]
        bad += r["mismatches"]
        print(f"pil_{case}_steps={r['steps']} pil_{case}_fixes={r['fixes']} "
              f"pil_{case}_mismatches={r['mismatches']} "
              f"pil_{case}_init_identical={int(r['init_identical'])} "
              f"pil_{case}_host_replay_vs_loop_mismatches={r['loop_differs']} "
              f"pil_{case}_probes={r['probes']} pil_{case}_probe_mismatches="
              f"{r['probe_mismatches']} pil_{case}_probe_errors={len(r['probe_errors'])} "
              f"pil_{case}_angle_error={r['angle_error']:.3g}"
              + (f" (fields: {', '.join(r['fields'])})" if r["fields"] else "")
              + (f" ({r['probe_errors'][0]})" if r["probe_errors"] else ""))
        ok = ok and r["mismatches"] == 0 and r["loop_differs"] == 0 and (
            duration is not None or r["steps"] >= MIN_STEPS) and r["probe_mismatches"] == 0 \
            and not r["probe_errors"] and r["defaults_identical"] \
            and r["angle_error"] <= ANGLE_TOLERANCE
    e = replay_ekf(duration)
    ekf_size = measure_ekf("float")
    saved["ekf"] = {k: e[k] for k in EKF_SAVED} | {"text": ekf_size["step_text"],
                                                    "stack": ekf_size["step_stack"]}
    print(f"pil_ekf_steps={e['steps']} pil_ekf_mismatches={e['mismatches']} "
          f"pil_ekf_host_replay_vs_loop_mismatches={e['loop_differs']} "
          f"pil_ekf_fixes_used={e['flags']['FLAG_FIX_USED']} "
          f"pil_ekf_fixes_gated={e['flags']['FLAG_FIX_GATED']} "
          f"pil_ekf_switch_alarms={e['flags']['FLAG_SWITCH']} pil_ekf_refused={e['refused']} "
          f"pil_ekf_libm_calls={e['libm_calls'][0]} "
          f"pil_ekf_libm_argument_mismatches={e['libm_arguments_differing']} "
          f"pil_ekf_libm_results_differing={e['libm_results_differing']} "
          f"pil_ekf_libm_ulp_max={e['libm_ulp_max']} "
          f"pil_ekf_own_libm_max_u_difference="
          f"{max(e['own_libm_max_difference'][u] for u in ('u_L', 'u_R')):.3g} "
          f"pil_ekf_own_libm_max_theta_difference={e['own_libm_max_difference']['theta']:.3g}"
          + (f" (fields: {', '.join(e['fields'])})" if e["fields"] else ""))
    ok = ok and e["mismatches"] == 0 and e["loop_differs"] == 0 \
        and e["libm_arguments_differing"] == 0 and e["configure_status"] == (0, 0) \
        and e["defaults_identical"] and e["libm_calls"][0] == e["libm_calls"][1] \
        and (duration is not None or e["loop_steps"] >= MIN_STEPS)
    size = pil.target_size(Variant())
    print(f"pil_target=cortex-m4f(qemu-system-arm -M {pil.MACHINE}) "
          f"pil_steps={total + e['steps']} pil_mismatches={bad + e['mismatches']} "
          f"m4f_step_text_bytes={size['text']} m4f_step_stack_bytes={size['stack']} "
          f"m4f_ekf_step_text_bytes={ekf_size['step_text']} "
          f"m4f_ekf_step_stack_bytes={ekf_size['step_stack']}")
    _save(save, dict(saved, ok=ok))
    return 0 if ok else 1

