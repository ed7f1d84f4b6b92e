"""`wmrslip bench`: the step's time against CasADi's generated code (one
process, medians, instruction counts by callgrind), the batch engine's
throughput and how long `wmrslip verify` takes, cold and warm; key=value
lines. `--only step`, `--only batch` or `--only verify` runs one."""

import argparse

from wmrslip.checks import bench_step, bench_verify
from wmrslip.harness import bench_batch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--only", choices=("step", "batch", "verify"), help="run one of the three")
    parser.add_argument("--repeats", type=int, default=21, help="step timing repeats")
    parser.add_argument("--steps", type=int, default=200_000, help="steps per step timing")
    parser.add_argument("--laws", nargs="+", default=list(bench_step.BENCH_LAWS),
                        choices=bench_step.BENCH_LAWS, help="laws of the step timing")


def run(args) -> int:
    status = 0
    if args.only in (None, "step"):
        status |= bench_step.report(args.repeats, args.steps, args.laws)
    if args.only in (None, "batch"):
        status |= bench_batch.report()
    if args.only in (None, "verify"):
        status |= bench_verify.report()
    return status
