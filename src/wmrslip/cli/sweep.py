"""`wmrslip sweep SPEC.toml`: Monte Carlo runs of the closed loop drawn from
a sweep spec, on the batch engine, on all local cores (a Dask LocalCluster)
or an existing Dask cluster (`--scheduler tcp://HOST:PORT`). Reports, per
law and omega source, the share of runs that converge, stay bounded or
diverge, percentiles of the metrics, histograms and ECDFs, and writes the
worst runs as replayable scenario files. `--json` is byte-identical for a
spec and seed whatever the worker count."""

import argparse
from pathlib import Path

from wmrslip.config.base import dumps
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


def run(args) -> int:
    res = run_sweep(args.spec, args.runs, args.seed, args.workers, args.scheduler, args.out,
                    progress=not args.no_progress)
    doc, wall = res.doc, res.wall_s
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
