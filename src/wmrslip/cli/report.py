"""`wmrslip report [--out DIR]`: one Markdown report with its figures (the
verifier's results and errata, the paper's scenarios beside Tables 1 and 2,
the comparison tables, the sweeps, the gyro bias, the cross-check, PIL)."""

import argparse
from pathlib import Path

from wmrslip.cli.options import seconds
from wmrslip.harness.report import write_report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("out/report"), help="output folder")
    p.add_argument("--crosscheck-duration", type=seconds, default=None,
                   help="shorten the crosscheck's C-vs-Python runs (default: whole scenarios)")
    p.add_argument("--crosscheck", type=Path, default=None, metavar="FILE",
                   help="use the results `wmrslip crosscheck --save FILE` wrote instead of "
                        "running the crosscheck again")
    p.add_argument("--pil", type=Path, default=None, metavar="FILE",
                   help="the PIL result `wmrslip check pil --save FILE` wrote "
                        "(`make pil`); without it the report has no PIL table")


def run(args) -> int:
    path = write_report(args.out, args.crosscheck, args.pil, args.crosscheck_duration)
    print(f"report: {path}")
    return 0
