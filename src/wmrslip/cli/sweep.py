"""`wmrslip sweep SPEC.toml`: Monte Carlo runs of the closed loop drawn from
a sweep spec, on the batch engine, on all local cores (a Dask LocalCluster)
or an existing Dask cluster (`--scheduler tcp://HOST:PORT`). Reports, per
law and omega source, the share of runs that converge, stay bounded or
diverge, percentiles of the metrics, histograms and ECDFs, and writes the
worst runs as replayable scenario files. `--json` is byte-identical for a
spec and seed whatever the worker count."""

import argparse
import math
from pathlib import Path

from wmrslip.config.base import dumps
from wmrslip.harness.sweep import first_by_estimator
from wmrslip.harness.sweep_run import markdown, run_sweep


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec TOML file")
    p.add_argument("--runs", type=int, help="runs per law and omega source (default: the spec's)")
    p.add_argument("--seed", type=int, help="seed (default: the spec's)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all local cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--out", type=Path, help="write the summary, figures and worst runs here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--label", help="print the headline figures of the first law as LABEL_KEY=value "
                   "lines instead of the tables (make bench)")
    p.add_argument("--ekf-label", help="with --label: the prefix of the first EKF-fed "
                   "combination's figures and of EKF_LABEL_vs_observer_reentry_ratio (observer "
                   "re-entry p50 / EKF re-entry p50; default: LABEL_ekf)")


def key_figures(combo: dict, wall_s: float) -> dict:
    """The figures a sensor sweep is judged on: the share of slip switches
    whose estimates re-entered their 2 % band, the re-entry time p50 / p95
    (inf: more than 5 % / 50 % never re-entered), the RMS position error
    after settling p95, and the steady relative slip-estimate RMS and
    wheel-speed standard deviation pooled over the runs' steady windows
    (and their p50 / p95 over the runs);
    the p95 over runs of the largest distance to the reference during an
    outage after t_s (nan: no run has one) and the outlier episodes that
    drove an estimate to a bound (summed over runs)."""
    pct = combo["percentiles"]

    def figure(x):
        return float("inf") if x is None else x

    return {"share_reentered": combo["share_reentered"],
            "reentry_p50_s": figure(pct["reentry"]["p50"]),
            "reentry_p95_s": figure(pct["reentry"]["p95"]),
            "rms_position_p95_m": figure(pct["rms_position_after_settling"]["p95"]),
            "steady_slip_rms": combo["steady"]["slip_rms"],
            "steady_slip_rms_p50": figure(pct["steady_slip_rms"]["p50"]),
            "steady_slip_rms_p95": figure(pct["steady_slip_rms"]["p95"]),
            "wheel_std_rad_s": combo["steady"]["wheel_std"],
            "wheel_std_p50_rad_s": figure(pct["steady_wheel_std"]["p50"]),
            "outage_position_p95_m": (float("nan") if pct["outage_position_max"]["p95"] is None
                                      else pct["outage_position_max"]["p95"]),
            "outlier_bound_hits": combo["outlier_bound_hits"],
            "share_diverged": combo["share_diverged"],
            "share_tracking_settled": combo["share_tracking_settled"], "wall_s": wall_s}


def label_lines(combos: list[dict], wall_s: float, label: str, ekf_label: str) -> list[str]:
    """key=value lines: the first combination's figures under `label`;
    with an EKF-fed combination beside an observer-fed one, the first EKF
    one's under `ekf_label`, and the ratio of their re-entry medians."""
    lines = [f"{label}_{k}={v:.6g}" for k, v in key_figures(combos[0], wall_s).items()]
    rows = first_by_estimator(combos)
    if set(rows) == {"observer", "ekf"}:
        figures = key_figures(rows["ekf"], wall_s)
        figures.pop("wall_s")
        lines += [f"{ekf_label}_{k}={v:.6g}" for k, v in figures.items()]
        o = key_figures(rows["observer"], wall_s)["reentry_p50_s"]
        e = figures["reentry_p50_s"]
        ratio = o / e if e > 0 and math.isfinite(e) else float("nan")
        lines.append(f"{ekf_label}_vs_observer_reentry_ratio={ratio:.6g}")
    return lines


def run(args) -> int:
    res = run_sweep(args.spec, args.runs, args.seed, args.workers, args.scheduler, args.out,
                    progress=not args.no_progress)
    doc, wall = res.doc, res.wall_s
    if args.label:
        for line in label_lines(doc["combinations"], wall, args.label,
                                args.ekf_label or f"{args.label}_ekf"):
            print(line)
        return 0
    if args.json:
        print(dumps(doc, indent=2))
        return 0
    total = doc["runs"] * len(doc["combinations"])
    print(f"sweep {doc['name']}: {total} runs in {wall:.1f} s wall "
          f"({total / wall * 60:.0f} runs/min)")
    print(markdown(doc).split("\n## ")[0])
    if args.out is not None:
        print(f"  summary: {args.out / 'summary.md'}")
    return 0
