"""`wmrslip`: one CLI, one subcommand per job.

Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; modules are imported only when their subcommand runs, so
`wmrslip --help` is instant. Configuration errors print one line and exit 2.
"""

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "verify": ("wmrslip.harness.cmd_verify",
               "verify the stability derivation exactly, report errata"),
    "generate": ("wmrslip.codegen.cli", "regenerate the embedded C into generated/ (or check it)"),
    "simulate": ("wmrslip.harness.cmd_simulate", "simulate a scenario with the C step in the loop"),
    "crosscheck": ("wmrslip.harness.cmd_crosscheck", "cross-check the C step against the design"),
    "report": ("wmrslip.harness.cmd_report", "write the Markdown report with figures"),
    "sweep": ("wmrslip.harness.cmd_sweep", "Monte Carlo sweep of the closed loop"),
    "tune": ("wmrslip.harness.cmd_tune", "tune gains with Optuna over sweeps, regenerate"),
    "schema": ("wmrslip.harness.cmd_schema", "print the JSON Schema of a configuration file kind"),
}


class Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (exit 2) like every other
    configuration error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = Parser(prog="wmrslip", description=__doc__.splitlines()[0])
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
    from wmrslip.design.validation import ConfigError

    try:
        return int(module.run(args) or 0)
    except ConfigError as exc:
        print(f"wmrslip {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `wmrslip verify --json | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
