"""`wmrslip simulate SCENARIO`: one closed-loop run with the C step in the
loop, its metrics, plots, trace, and the comparison table of laws x omega
sources (a diverging combination is a row saying so, not an exception)."""

import argparse
import csv
import time
from pathlib import Path

from wmrslip.design.step import LAWS, OBSERVERS, OMEGA_SOURCES
from wmrslip.design.validation import check_output, dumps

from . import metrics
from .scenario import load_scenario
from .sim import STOP_REASONS, run_c
from .tables import fmt as _fmt
from .tables import markdown_table

# Comparison rows: (label, law); each with both omega sources.
COMPARISON_LAWS = (("derived adaptive law", "derived"),
                   ("paper's (20) as printed", "paper_printed"),
                   ("non-adaptive (10), estimates fixed", "fixed"),
                   ("composite (issue 5)", "composite"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write the PNG figures into this folder")
    p.add_argument("--trace", type=Path, help="write the time series to this CSV file")
    p.add_argument("--law", choices=tuple(LAWS), help="override the scenario's law")
    p.add_argument("--omega-source", choices=tuple(OMEGA_SOURCES),
                   help="override the observer's omega source")
    p.add_argument("--observer", choices=tuple(OBSERVERS),
                   help="override the observer variant (the gains' [observer] variant)")
    p.add_argument("--real", choices=("double", "float"), default="double")
    p.add_argument("--no-compare", action="store_true", help="skip the comparison table")
    p.add_argument("--allow-unstable-ts", action="store_true",
                   help="run even if Ts is not below the observer's Euler contraction bound "
                   "(to study the instability; refused otherwise)")


def run_summary(res) -> dict:
    sc = res.scenario
    return {"completed": res.completed, "stop_reason": STOP_REASONS[res.stop_reason],
            "stop_time": None if res.completed else res.stop_index * sc.gains.Ts,
            "last_status": res.last_status, "wall_time_s": res.wall_time}


def timed_run(sc, real="double", trace=True):
    """One run through the batch engine; its metrics were computed in C."""
    t0 = time.perf_counter()
    res = run_c(sc, real, trace=trace)
    res.wall_time = time.perf_counter() - t0
    return res


def comparison(sc, real="double") -> list[dict]:
    """Each law with each omega source (plain observer), and each law with the
    gyro-fed bias-estimating observer (issue 11)."""
    rows = []
    cases = [(label, law, src, "plain") for label, law in COMPARISON_LAWS for src in OMEGA_SOURCES]
    cases += [(label, law, "gyro", "bias") for label, law in COMPARISON_LAWS]
    for label, law, src, variant in cases:
        res = timed_run(sc.with_run(law=law, omega_source=src).with_gains(variant=variant), real,
                        trace=False)
        m = res.metrics
        fe = m.get("final_errors", {})
        fa = m.get("final_estimate_errors", {})
        rows.append({"label": label, "law": law, "omega_source": src, "observer": variant,
                     "verdict": metrics.verdict(res, m), "completed": res.completed,
                     "rms_over_run": m.get("rms_over_run"),
                     "settling_time": m.get("settling_time"),
                     "error_norm_final": m.get("error_norm_final"),
                     "final_e2": fe.get("e2"), "final_estimate_error_L": fa.get("a_L"),
                     "final_estimate_error_R": fa.get("a_R")})
    return rows


def comparison_markdown(rows) -> str:
    header = ["law", "observer omega", "observer", "result", "RMS ‖e‖", "t_s (s)", "final ‖e‖",
              "final e2 (m)", "final ahat_L - a_L", "final ahat_R - a_R"]
    return "\n".join(markdown_table(header, [
        [r["label"], r["omega_source"], r["observer"], r["verdict"]]
        + [_fmt(r[k]) for k in ("rms_over_run", "settling_time", "error_norm_final", "final_e2",
                                "final_estimate_error_L", "final_estimate_error_R")]
        for r in rows]))


TRACE_CSV_COLUMNS = ("t", "X", "Y", "theta", "x_ref", "y_ref", "theta_ref", "cos_theta_hat",
                     "sin_theta_hat", "a_hat_L", "a_hat_R", "a_L", "a_R", "omega_L", "omega_R",
                     "e1", "e2", "e3", "e1_hat", "e2_hat", "sin_e3_hat", "status")


def write_trace(res, path: Path) -> None:
    """The time series with a header row; e1..e3 are (8) with the true pose."""
    e = metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                res.col("X"), res.col("Y"), res.col("theta"))
    cols = {"t": res.t, "e1": e[0], "e2": e[1], "e3": e[2]}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_CSV_COLUMNS)
        data = [cols[c] if c in cols else res.col(c) for c in TRACE_CSV_COLUMNS]
        for row in zip(*data, strict=True):
            w.writerow([f"{x:.10g}" for x in row])


def simulate(path, law=None, omega_source=None, real="double", out=None, compare=True,
             allow_unstable_ts=False, observer=None) -> dict:
    sc = load_scenario(path, allow_unstable_ts)
    changes = {k: v for k, v in (("law", law), ("omega_source", omega_source)) if v}
    if changes:
        sc = sc.with_run(**changes)
    if observer:
        sc = sc.with_gains(variant=observer)
    res = timed_run(sc, real)
    m = res.metrics
    doc = {"scenario": sc.name, "source": sc.source, "law": sc.gains.law,
           "omega_source": sc.gains.omega_source, "observer": sc.gains.variant, "real": real,
           "Ts": sc.gains.Ts,
           "duration": sc.run["duration"], "wheel_limit": sc.gains.wheel_limit,
           "heading_guess": sc.heading_guess, "run": run_summary(res),
           "verdict": metrics.verdict(res, m), "metrics": m,
           "comparison": comparison(sc, real) if compare else [], "plots": []}
    if out is not None:
        from .plots import run_figure
        p = run_figure(res, Path(out) / f"{sc.name}.png",
                       f"{sc.name}: law {sc.gains.law}, observer omega {sc.gains.omega_source}")
        doc["plots"].append(str(p))
    return doc | {"_result": res}


def run(args) -> int:
    check_output(args.out, "--out", directory=True)
    check_output(args.trace, "--trace")
    doc = simulate(args.scenario, args.law, args.omega_source, args.real, args.out,
                   not args.no_compare, args.allow_unstable_ts, args.observer)
    res = doc.pop("_result")
    if args.trace:
        write_trace(res, args.trace)
    if args.json:
        print(dumps(doc, indent=2))
        return 0
    m = doc["metrics"]
    print(f"{doc['scenario']}: law {doc['law']}, observer omega {doc['omega_source']}, "
          f"{doc['verdict']} ({doc['run']['wall_time_s']:.3f} s wall)")
    print(f"  RMS ||e|| over run {_fmt(m.get('rms_over_run'))}, t_s {_fmt(m.get('settling_time'))}"
          f" s, final ||e|| {_fmt(m.get('error_norm_final'))}")
    if "wheel" in m:
        print(f"  peak wheel speed {m['wheel']['peak']:.3f} rad/s, at limit "
              f"{m['wheel']['time_at_limit']:.3f} s; heading error final "
              f"{m['heading_error']['final']:.2e} rad")
    switches = m.get("switches", [])[1:]
    for s in switches[:8]:
        print(f"  switch t={s['time']:.3f} s: peak ||e|| {s['peak_error_norm']:.4f}, estimates "
              f"within 2 % after {_fmt(s['estimate_reentry_delay'])} s")
    if len(switches) > 8:
        print(f"  ... {len(switches) - 8} more switches (see --json)")
    if doc["comparison"]:
        print(comparison_markdown(doc["comparison"]))
    for p in doc["plots"]:
        print(f"  figure: {p}")
    return 0
