"""`wmrslip bias [SPEC]`: a sweep run once per observer variant and gyro-bias
case (none, calibrated, uncalibrated); each case's share of converged runs
and settling-time median as key=value lines."""

import argparse
from pathlib import Path

from wmrslip import paths
from wmrslip.harness import bias


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", nargs="?", type=Path, default=paths.SCENARIOS / "sweep_paper.toml",
                        help="sweep spec (default: the paper's sweep)")
    parser.add_argument("--runs", type=int, default=None, help="runs per case")
    parser.add_argument("--workers", type=int, default=1, help="local worker processes")


def run(args) -> int:
    return bias.report(args.spec, args.runs, args.workers)
