"""`wmrslip`: one CLI, one subcommand per job.

Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; modules are imported only when their subcommand runs, so
`wmrslip --help` is instant. Configuration errors print one line and exit 2.
"""

import argparse
import contextlib
import importlib
import sys

from wmrslip.config.base import ConfigError
from wmrslip.figures import recorder

SUBCOMMANDS = {
    "verify": ("wmrslip.cli.verify", "verify the stability derivation exactly, report errata"),
    "generate": ("wmrslip.cli.generate", "regenerate the embedded C into a folder (or check it)"),
    "simulate": ("wmrslip.cli.simulate", "simulate a scenario with the C step in the loop"),
    "crosscheck": ("wmrslip.cli.crosscheck", "cross-check the C step against the design"),
    "sweep": ("wmrslip.cli.sweep", "Monte Carlo sweep of the closed loop"),
    "tune": ("wmrslip.cli.tune", "tune gains with Optuna over sweeps, regenerate"),
    "report": ("wmrslip.cli.report", "write the Markdown report with figures"),
    "check": ("wmrslip.cli.check", "check the generated C: size, misra, fuzz, pil"),
    "bench": ("wmrslip.cli.bench", "benchmark the step and the batch engine (key=value)"),
    "replay": ("wmrslip.cli.replay", "run an estimator on a recorded log (ROS 1/2 bag, MCAP)"),
    "crlb": ("wmrslip.cli.crlb", "the Cramer-Rao bound on the slip factors from a fix stream"),
    "spread": ("wmrslip.cli.spread", "predicted steady-state std under a scenario's sensor noise"),
    "design-gains": ("wmrslip.cli.design_gains",
                     "gains for a sensor suite: least predicted spread under its noise"),
    "bias": ("wmrslip.cli.bias", "sweep each observer variant under each gyro-bias case"),
    "schema": ("wmrslip.cli.schema", "print the JSON Schema of a configuration file kind"),
}


class Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (exit 2) like every other
    configuration error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


ENVIRONMENT = (
    "environment: WMRSLIP_CACHE=DIR keeps the compiled builds and verified claims in DIR "
    "(default: the checkout's build/cache, else the user's cache folder); "
    "WMRSLIP_NO_CACHE=1 proves every claim again instead of reading it back; "
    "WMRSLIP_FIGURES=FILE appends every key=value figure line printed to FILE "
    "(what the docs' figures are read from)")


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = Parser(prog="wmrslip", description=__doc__.splitlines()[0], epilog=ENVIRONMENT)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    parsers = {}
    for name, (_, help_) in SUBCOMMANDS.items():
        parsers[name] = sub.add_parser(name, help=help_, description=help_)
    return parser, parsers


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser, parsers = build_parser()
    # Import only the chosen subcommand's module (to add its arguments).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    if chosen in SUBCOMMANDS:
        module = importlib.import_module(SUBCOMMANDS[chosen][0])
        module.add_arguments(parsers[chosen])
    args = parser.parse_args(argv)
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    try:
        # With WMRSLIP_FIGURES set, the key=value lines printed go to that file too.
        with contextlib.redirect_stdout(recorder(sys.stdout)):
            return int(module.run(args) or 0)
    except ConfigError as exc:
        print(f"wmrslip {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `wmrslip verify --json | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
