"""`wmrslip check WHAT`: the checks of the generated C beyond the unit tests.

- `size`: text, data and stack of every exported function on the Cortex-M4F
  (arm-none-eabi-gcc -Os, float and double);
- `misra`: MISRA C:2012 findings of cppcheck's addon outside the documented
  deviations (exit 1 if any);
- `fuzz`: every build under libFuzzer with ASan and UBSan and the step's
  contract checks (exit 1 on a crash);
- `pil`: processor in the loop: each law's float build on the emulated
  Cortex-M4F (qemu-system-arm) replaying a host closed-loop run, every output
  and state compared bit for bit (exit 1 on a mismatch).

A check whose tool is not installed says so and exits 0 (`make setup`
installs them with apt-get)."""

import argparse
from pathlib import Path

from wmrslip.checks import fuzz, misra, size
from wmrslip.harness import pil_replay
from wmrslip.program.step import LAWS, OBSERVERS, REALS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="check", metavar="WHAT", parser_class=type(parser))
    sub.required = True
    p = sub.add_parser("size", help="Cortex-M4F text, data and stack of each function")
    p.add_argument("--law", choices=tuple(LAWS), default="composite")
    sub.add_parser("misra", help="MISRA C:2012 findings outside the deviations")
    p = sub.add_parser("fuzz", help="libFuzzer with ASan and UBSan on every build")
    p.add_argument("--runs", type=int, default=1_000_000, help="executions per build")
    p.add_argument("--max-time", type=int, default=30, help="seconds per build")
    p.add_argument("--real", choices=REALS, action="append")
    p.add_argument("--law", choices=tuple(LAWS), action="append")
    p.add_argument("--observer", choices=tuple(OBSERVERS), action="append")
    p = sub.add_parser("pil", help="bit-exact replay on the emulated Cortex-M4F")
    p.add_argument("--duration", type=float, help="shorter runs (default: the scenario's)")
    p.add_argument("--save", type=Path, metavar="FILE",
                   help="write the result as JSON (for `wmrslip report --pil FILE`)")


def run(args) -> int:
    if args.check == "size":
        return size.report(args.law)
    if args.check == "misra":
        return misra.report()
    if args.check == "fuzz":
        return fuzz.report(args.runs, args.max_time, args.real, args.law, args.observer)
    return pil_replay.report(args.duration, args.save)
