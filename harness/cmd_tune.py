"""`wmrslip tune SPEC.toml`: tune gains with Optuna over sweep
distributions (TPE / CMA-ES, NSGA-II for several objectives), the study in
a SQLite file by default (Ctrl-C keeps every finished trial; running the
command again resumes), or any database Optuna supports (`--storage URL`,
several processes or machines on one study). Writes the tuned gains file;
`--generate DIR` regenerates the C with them, compiles it, re-runs verify,
the crosscheck and the paper's scenarios and prints a before/after table."""

import argparse
from pathlib import Path

from wmrslip.design.validation import ConfigError, check_output, dumps

from .tables import fmt, markdown_table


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
    from wmrslip.design.config import dump_gains

    from . import sweep, tune

    t = tune.load_spec(args.spec)
    if args.trials is not None and not 1 <= args.trials <= tune.MAX_TRIALS:
        raise ConfigError(f"--trials: expected 1 to {tune.MAX_TRIALS}, got {args.trials}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {args.workers}")
    out = args.out or Path("out") / "tune" / t.spec.name
    check_output(out, "--out", directory=True)
    gains_out = args.gains_out or out / "gains.toml"
    check_output(gains_out, "--gains-out")
    check_output(args.generate, "--generate", directory=True)
    out.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{(out / 'study.db').resolve()}"
    workers = args.workers or sweep.default_workers()
    with sweep.engine(workers, args.scheduler) as where:
        try:
            study = tune.tune(t, storage, where, progress=not args.no_progress,
                              trials=args.trials)
        except KeyboardInterrupt:
            print(f"wmrslip tune: interrupted; finished trials are kept in {storage}; run "
                  "the same command to resume")
            return 130
    doc = tune.document(t, study)
    doc["storage"] = storage
    front = tune.best_trials(t, study)
    if not front:
        print(f"wmrslip tune: {t.source}: no trial completed (all pruned: "
              f"{doc['trials']['pruned']})")
        return 1
    best = tune.chosen(t, front)
    gains = tune.tuned_gains(t, best)
    vals = ", ".join(f"{o.sweep} {o.metric} = {v:.6g}" for o, v in zip(
        t.spec.objectives, best.values, strict=True))
    gains_out.parent.mkdir(parents=True, exist_ok=True)
    gains_out.write_text(dump_gains(gains, f"Tuned by `wmrslip tune {t.source}` (Optuna study "
                                           f"{t.spec.name}, trial {best.number}: {vals})."))
    doc["gains_file"] = str(gains_out)
    fig = tune.pareto_figure(t, study, out / "pareto.png")
    doc["pareto_figure"] = None if fig is None else str(fig)
    if args.generate is not None:
        doc["generate"] = tune.generate_and_check(t, gains, args.generate, t.gains)
    if args.json:
        print(dumps(doc, indent=2))
        return 0 if args.generate is None else generate_status(doc["generate"])
    tr = doc["trials"]
    print(f"tune {t.spec.name}: {tr['complete']} trials complete, {tr['pruned']} pruned "
          f"(rejected candidates), {tr['fail']} failed; study {storage}")
    print(f"  best: trial {best.number}: {vals}")
    print("  gains: " + ", ".join(f"{k} = {v:.6g}" for k, v in best.params.items()))
    if len(front) > 1:
        print(f"  Pareto front: {len(front)} trials; figure {fig}")
    print(f"  tuned gains: {gains_out}")
    if args.generate is not None:
        g = doc["generate"]
        print(f"  regenerated and compiled: {g['generated']}; codegen checks "
              f"{'ok' if not g['codegen_failed'] else 'FAILED: ' + '; '.join(g['codegen_failed'])}"
              f"; verify {'ok' if g['verify_ok'] else 'FAILED'}; crosscheck "
              f"{'ok' if g['crosscheck_ok'] else 'FAILED: ' + '; '.join(g['crosscheck_failed'])}")
        print(table(g["scenarios"]))
    return 0 if args.generate is None else generate_status(doc["generate"])


def generate_status(g: dict) -> int:
    """1 when the regenerated C is not firmware-ready: a codegen check, the
    example's build, verify or the crosscheck failed."""
    return int(bool(g["codegen_failed"]) or g["example_built"] is False or not g["verify_ok"]
               or not g["crosscheck_ok"])
