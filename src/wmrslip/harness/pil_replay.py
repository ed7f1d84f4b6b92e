"""`make pil`: processor in the loop. A host closed-loop run (the C loop
with the float step) of paper_s_curve, with the composite law and with the
derived law, gives the input sequence (measured position, reference, gyro:
exactly what the step saw); `codegen.pil` replays it through the same build
on the host and on an emulated Cortex-M4F and compares every output and
state field, bit for bit. The host replay must also reproduce the closed
loop's own outputs (so the sequence was captured exactly). Then probes run
every exported function on the target over its domain (headings and
reference headings over (-pi, pi], positions, shifts, heading guesses): the
target's results against their meaning in the design ((23), (30), (8)),
and, where no libm call is involved, bit for bit against the host's; the
display angles of every replayed step against atan2 of that step's own
outputs. Prints key=value lines; exits 1 on a mismatch; skips, naming the
Debian package, where a tool is missing. `--save FILE` writes the result as
JSON, which `wmrslip report --pil FILE` reads (the report never re-runs the
emulator)."""

import json
import math
from pathlib import Path

import numpy as np

from wmrslip import paths
from wmrslip.checks import pil_target as pil
from wmrslip.codegen.ctypes_api import to_dict
from wmrslip.codegen.render import source_dir
from wmrslip.config.base import ConfigError, check_output, dumps, read_text
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import clib
from wmrslip.harness.sim import STEP_TO_TRACE, init_args, run_c
from wmrslip.program.step import INPUTS

SCENARIO = paths.SCENARIOS / "paper_s_curve.toml"
LAWS = ("composite", "derived")
MIN_STEPS = 100_000
# Trace column of each input field.
TRACE_OF_INPUT = {"X": "X_meas", "Y": "Y_meas", "omega_gyro": "omega_gyro",
                  "fix_valid": "fix_valid", "fix_age": "fix_age"}


def closed_loop_inputs(law: str, duration: float | None = None):
    """(scenario, params, init args, inputs (n, len(INPUTS)) float32, host loop result)."""
    sc = load_scenario(SCENARIO).with_run(law=law)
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


def make_probes(law: str, lib, config, params: dict):
    """(probes, the design's values for each): the state with z_hat of (23)
    at rho (cos, sin) of theta_hat at (X, Y), reference heading theta_r,
    heading guess theta_hat for wmr_init at (X, Y), a shift of the origin.
    The step reads (X, Y) three ways in turn: an on-time fix; no fix, its
    prediction (the held position inputs elsewhere); a late fix carried
    over its age (exact in float: 1/16 s at 0.5 m/s is 1/32 m)."""
    rows, meaning = [], []
    for X, Y, rho in PROBE_POSITIONS:
        for th in PROBE_HEADINGS:
            for th_r in PROBE_REFERENCES:
                _, s = lib.init(config, X, Y, 0.0, 1.5, 2.0)
                s.alpha = rho * math.cos(th) - params["L"] * X
                s.beta = rho * math.sin(th) - params["L"] * Y
                s.X_prev, s.Y_prev, s.v_prev, s.omega_prev = X - 0.01, Y + 0.02, 0.4, 0.1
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
                    s.v_prev = 0.5
                    inp.update(X=X - 0.03125, fix_age=0.0625)
                shift = (0.5 * X + 1.25, -0.25 * Y - 2.0)
                rows.append((tuple(to_dict(s).values()), tuple(inp[n.name] for n in INPUTS),
                             shift, (X, Y, th)))
                meaning.append({"X": X, "Y": Y, "theta_hat": th, "theta_r": th_r,
                                "shift": shift, "state": to_dict(s)})
    probes = pil.probe_array(law, len(rows))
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


def replay(law: str, duration: float | None = None, target_flags=()) -> dict:
    sc, params, init, inputs, res = closed_loop_inputs(law, duration)
    # the host float build's wmr_init, as the closed loop started
    lib = clib.load(law, "plain", "float")
    config = lib.config_of(params)
    status, state0 = lib.init(config, *init)
    assert status == 0
    probes, meaning = make_probes(law, lib, config, params)
    r = pil.run(law, params, init, to_dict(state0), inputs, target_flags=target_flags,
                probes=probes)
    # the host replay reproduces the closed loop's own step outputs exactly
    loop_differs = sum(int(np.count_nonzero(r.host["out"][o].astype(np.float64)
                                            != res.col(c)[:r.steps]))
                       for c, o in STEP_TO_TRACE)
    return {"law": law, "steps": r.steps, "mismatches": r.mismatches, "fields": r.fields_differing,
            "status": (r.host_status, r.target_status), "completed": res.completed,
            "init_identical": r.init_identical, "loop_differs": loop_differs,
            "defaults_identical": r.defaults_identical, "probes": len(probes),
            "probe_mismatches": r.probe_mismatches,
            "probe_errors": probe_errors(params, probes, r.target_probes, meaning),
            "host_probe_errors": probe_errors(params, probes, r.host_probes, meaning),
            "angle_error": angle_error(r.target),
            "angle_host_target": float(np.max(np.abs(r.target["angles"].astype(np.float64)
                                                     - r.host["angles"]), initial=0.0))}


def sources() -> dict[str, str]:
    """What a PIL result was measured on: the content-keyed folder of each
    law's float build (a changed step is a new folder)."""
    return {law: source_dir(law, "plain", "float").name for law in LAWS}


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
    lines += ["| target | law | steps replayed | mismatches (bits, every output and state "
              "field) | wmr_step text / stack on the target |", "|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| Cortex-M4F, qemu-system-arm -M {pil.MACHINE} | {r['law']} | "
                     f"{r['steps']} | {r['mismatches']} | {r['text']} B / {r['stack']} B "
                     "(float, -Os) |")
    return lines + ["", "The host float build and the target build of the same step, fed the "
                    "input sequence of a host closed-loop run of paper_s_curve.", ""]


def _save(path: Path | None, doc: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dumps(doc, indent=1) + "\n")


def report(duration: float | None = None, save: Path | None = None) -> int:
    """Replay every law on the emulated target; key=value lines, the JSON to `save`."""
    check_output(save, "--save")
    gone = pil.missing()
    saved = {"sources": sources(), "skipped": gone, "duration": duration, "runs": []}
    if gone:
        print(f"pil: skipped, missing Debian package(s): {' '.join(gone)} "
              "(make setup installs them as root)")
        _save(save, saved)
        return 0
    total, bad, ok = 0, 0, True
    for law in LAWS:
        r = replay(law, duration)
        size = pil.target_size(law)
        saved["runs"].append({k: r[k] for k in ("law", "steps", "mismatches", "fields",
                                                 "init_identical", "loop_differs", "probes",
                                                 "probe_mismatches", "probe_errors",
                                                 "angle_error")}
                             | {"text": size["text"], "stack": size["stack"]})
        total += r["steps"]
        bad += r["mismatches"]
        print(f"pil_{law}_steps={r['steps']} pil_{law}_mismatches={r['mismatches']} "
              f"pil_{law}_init_identical={int(r['init_identical'])} "
              f"pil_{law}_host_replay_vs_loop_mismatches={r['loop_differs']} "
              f"pil_{law}_probes={r['probes']} pil_{law}_probe_mismatches="
              f"{r['probe_mismatches']} pil_{law}_probe_errors={len(r['probe_errors'])} "
              f"pil_{law}_angle_error={r['angle_error']:.3g}"
              + (f" (fields: {', '.join(r['fields'])})" if r["fields"] else "")
              + (f" ({r['probe_errors'][0]})" if r["probe_errors"] else ""))
        ok = ok and r["mismatches"] == 0 and r["loop_differs"] == 0 and (
            duration is not None or r["steps"] >= MIN_STEPS) and r["probe_mismatches"] == 0 \
            and not r["probe_errors"] and r["defaults_identical"] \
            and r["angle_error"] <= ANGLE_TOLERANCE
    size = pil.target_size("composite")
    print(f"pil_target=cortex-m4f(qemu-system-arm -M {pil.MACHINE}) pil_steps={total} "
          f"pil_mismatches={bad} m4f_step_text_bytes={size['text']} "
          f"m4f_step_stack_bytes={size['stack']}")
    _save(save, dict(saved, ok=ok))
    return 0 if ok else 1

