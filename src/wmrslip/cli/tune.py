"""`wmrslip tune SPEC.toml`: tune gains with Optuna over sweep
distributions (TPE / CMA-ES, NSGA-II for several objectives), the study in
a SQLite file by default (Ctrl-C keeps every finished trial; running the
command again resumes), or any database Optuna supports (`--storage URL`,
several processes or machines on one study). Writes the tuned gains file;
`--generate DIR` regenerates the C with them, compiles it, re-runs verify,
the crosscheck and the paper's scenarios and prints a before/after table."""

import argparse
from pathlib import Path

from wmrslip.config.base import dumps
from wmrslip.harness.tables import fmt, markdown_table
from wmrslip.harness.tune import run_tuning


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="tuning spec TOML")
    p.add_argument("--trials", type=int, help="finished trials to reach (default: the spec's)")
    p.add_argument("--storage", help="Optuna storage URL (default: sqlite:///OUT/study.db)")
    p.add_argument("--out", type=Path, help="folder of the study, gains and figures "
                   "(default: out/tune/NAME)")
    p.add_argument("--gains-out", type=Path, help="write the tuned gains here "
                   "(default: OUT/gains.toml)")
    p.add_argument("--generate", type=Path, metavar="DIR",
                   help="regenerate the C with the tuned gains into DIR, compile and check it")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes for each trial's sweeps (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the sweeps on a Dask cluster")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def table(rows) -> str:
    header = ["scenario", "gains", "completed", "t_s (s)", "RMS ‖e‖", "slowest re-entry (s)",
              "switches never re-entered", "peak wheel (rad/s)"]
    return "\n".join(markdown_table(header, [
        [r["scenario"], r["gains"], r["completed"], fmt(r["settling_time"]),
         fmt(r["rms_over_run"]), fmt(r["reentry_max"]), r["reentry_never"], fmt(r["wheel_peak"])]
        for r in rows]))


def run(args) -> int:
    try:
        doc = run_tuning(args.spec, args.trials, args.storage, args.out, args.gains_out,
                         args.generate, args.workers, args.scheduler, not args.no_progress)
    except KeyboardInterrupt:
        print("wmrslip tune: interrupted; the finished trials are kept in the study's "
              "storage; run the same command to resume")
        return 130
    if doc["best"] is None:
        print(f"wmrslip tune: {doc['source']}: no trial completed (all pruned: "
              f"{doc['trials']['pruned']})")
        return 1
    storage = doc["storage"]
    if args.json:
        print(dumps(doc, indent=2))
        return 0 if args.generate is None else generate_status(doc["generate"])
    tr = doc["trials"]
    print(f"tune {doc['name']}: {tr['complete']} trials complete, {tr['pruned']} pruned "
          f"(rejected candidates), {tr['fail']} failed; study {storage}")
    best = doc["best"]
    print(f"  best: trial {best['number']}: {doc['best_objectives']}")
    print("  gains: " + ", ".join(f"{k} = {v:.6g}" for k, v in best["params"].items()))
    if doc["front_size"] > 1:
        print(f"  Pareto front: {doc['front_size']} trials; figure {doc['pareto_figure']}")
    print(f"  tuned gains: {doc['gains_file']}")
    if args.generate is not None:
        g = doc["generate"]
        if g.get("refused"):
            print("  REFUSED: " + "; ".join(g["refused"]))
        if g["generated"] is None:
            return generate_status(g)
        print(f"  regenerated and compiled: {g['generated']}; codegen checks "
              f"{'ok' if not g['codegen_failed'] else 'FAILED: ' + '; '.join(g['codegen_failed'])}"
              f"; verify {'ok' if g['verify_ok'] else 'FAILED'}; crosscheck "
              f"{'ok' if g['crosscheck_ok'] else 'FAILED: ' + '; '.join(g['crosscheck_failed'])}")
        print(table(g["scenarios"]))
    return 0 if args.generate is None else generate_status(doc["generate"])


def generate_status(g: dict) -> int:
    """1 when the regenerated C is not firmware-ready: the sampled claim, a
    codegen check, the example's build, verify or the crosscheck failed."""
    return int(bool(g.get("refused")) or g.get("sampled_ok") is False
               or bool(g["codegen_failed"]) or g["example_built"] is False
               or not g["verify_ok"] or not g["crosscheck_ok"])
