"""`wmrslip crosscheck`: the C in the loop against the design (C against
its Python evaluation, float against double, the sampled loop against the
continuous one as Ts shrinks, the closed-form plant against CVODES), on the
paper's scenarios with each law and on every other shipped design in the
configuration it ships in. Exit status 1 if any check fails."""

import argparse
from pathlib import Path

from wmrslip.cli.options import seconds
from wmrslip.config.base import check_output, dumps
from wmrslip.harness.crosscheck import (
    CHECK_SCENARIOS,
    SHIPPED_SCENARIOS,
    crosscheck,
    figures,
    markdown,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--save", type=Path, default=None, metavar="FILE",
                   help="also write the JSON object to FILE (for `wmrslip report --crosscheck`)")
    p.add_argument("--duration", type=seconds,
                   help="shorten check 1 to this many seconds (default: the whole scenario)")
    p.add_argument("--ct-duration", type=seconds, default=45.0,
                   help="seconds of the continuous-time comparison (default 45: through "
                   "the paper's slip switches at 30 and 40 s)")
    p.add_argument("--scenarios", nargs="+", default=list(CHECK_SCENARIOS),
                   help="scenario names or files checked with each law (default: paper_line "
                   "paper_circle)")
    p.add_argument("--shipped", nargs="*", default=list(SHIPPED_SCENARIOS),
                   help="scenario names or files checked as they are configured: their gains "
                   "file's law and observer variant, their omega source and wheel limit "
                   "(default: paper_line_tuned paper_circle_tuned; none if given alone)")


def run(args) -> int:
    check_output(args.save, "--save")
    doc = crosscheck(args.scenarios, args.duration, args.ct_duration, shipped=args.shipped)
    if args.save is not None:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        args.save.write_text(dumps(doc, indent=2) + "\n")
    print(dumps(doc, indent=2) if args.json else markdown(doc))
    if not args.json:
        for line in figures(doc):
            print(line)
        print("crosscheck:", "PASS" if doc["ok"] else "FAIL")
    return 0 if doc["ok"] else 1
