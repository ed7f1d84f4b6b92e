"""`wmrslip verify [--gains FILE] [--json]`: the exact stability report."""

import sys
from pathlib import Path

from wmrslip.config.base import dumps
from wmrslip.config.gains import load_gains
from wmrslip.paths import PAPER_GAINS
from wmrslip.verification import format_report, run_verification


def add_arguments(parser) -> None:
    parser.add_argument("--gains", type=Path, default=None,
                        help="gains TOML file (default: the paper's gains, gains_paper.toml)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    gains = load_gains(args.gains)
    source = (args.gains or PAPER_GAINS).name
    result = run_verification(gains, source)
    if args.json:
        print(dumps(result, indent=2))
    else:
        print(format_report(result))
    for claim in result["claims"]:
        if claim["origin"] == "design" and not claim["holds"] and claim["id"].startswith("gains."):
            print(f"wmrslip verify: {source}: {claim['residual']}", file=sys.stderr)
    return 0 if result["ok"] else 1
