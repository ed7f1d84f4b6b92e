"""`make pil`: processor in the loop. A host closed-loop run (the C loop
with the float step) of paper_s_curve, with the composite law and with the
derived law, gives the input sequence (measured position, reference, gyro:
exactly what the step saw); `codegen.pil` replays it through the same build
on the host and on an emulated Cortex-M4F and compares every output and
state field, bit for bit. The host replay must also reproduce the closed
loop's own outputs (so the sequence was captured exactly). Prints key=value
lines; exits 1 on a mismatch; skips, naming the Debian package, where a
tool is missing. `--save FILE` writes the result as JSON, which `wmrslip
report --pil FILE` reads (the report never re-runs the emulator)."""

import json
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
TRACE_OF_INPUT = {"X": "X_meas", "Y": "Y_meas", "omega_gyro": "omega_gyro"}


def closed_loop_inputs(law: str, duration: float | None = None):
    """(scenario, params, init args, inputs (n, 9) float32, host loop result)."""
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


def replay(law: str, duration: float | None = None, target_flags=()) -> dict:
    sc, params, init, inputs, res = closed_loop_inputs(law, duration)
    # the host float build's wmr_init, as the closed loop started
    lib = clib.load(law, "plain", "float")
    status, state0 = lib.init(lib.config_of(params), *init)
    assert status == 0
    r = pil.run(law, params, init, to_dict(state0), inputs, target_flags=target_flags)
    # the host replay reproduces the closed loop's own step outputs exactly
    loop_differs = sum(int(np.count_nonzero(r.host["out"][o].astype(np.float64)
                                            != res.col(c)[:r.steps]))
                       for c, o in STEP_TO_TRACE)
    return {"law": law, "steps": r.steps, "mismatches": r.mismatches, "fields": r.fields_differing,
            "status": (r.host_status, r.target_status), "completed": res.completed,
            "init_identical": r.init_identical, "loop_differs": loop_differs}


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
                                                 "init_identical", "loop_differs")}
                             | {"text": size["text"], "stack": size["stack"]})
        total += r["steps"]
        bad += r["mismatches"]
        print(f"pil_{law}_steps={r['steps']} pil_{law}_mismatches={r['mismatches']} "
              f"pil_{law}_init_identical={int(r['init_identical'])} "
              f"pil_{law}_host_replay_vs_loop_mismatches={r['loop_differs']}"
              + (f" (fields: {', '.join(r['fields'])})" if r["fields"] else ""))
        ok = ok and r["mismatches"] == 0 and r["loop_differs"] == 0 and (
            duration is not None or r["steps"] >= MIN_STEPS)
    size = pil.target_size("composite")
    print(f"pil_target=cortex-m4f(qemu-system-arm -M {pil.MACHINE}) pil_steps={total} "
          f"pil_mismatches={bad} m4f_step_text_bytes={size['text']} "
          f"m4f_step_stack_bytes={size['stack']}")
    _save(save, dict(saved, ok=ok))
    return 0 if ok else 1

