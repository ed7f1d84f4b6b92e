"""`wmrslip generate`: write the embedded C into a folder, or check a folder
is exactly what the design and gains generate."""

import sys
from pathlib import Path

from wmrslip.codegen.render import differences, previous_files, render_all, write
from wmrslip.config.base import ConfigError, check_output
from wmrslip.config.conditions import (
    require_sampled_stability,
    require_valid_gains,
    sampled_failure,
)
from wmrslip.config.gains import load_gains
from wmrslip.paths import PAPER_GAINS
from wmrslip.program.step import LAWS, OBSERVERS, Variant


def add_arguments(parser) -> None:
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", type=Path, help="write the generated files into this folder")
    group.add_argument("--check", type=Path, metavar="DIR",
                       help="exit 1 if DIR differs from what would be generated")
    parser.add_argument("--gains", type=Path, default=None,
                        help="gains TOML for wmr_params_default (default: the paper's)")
    parser.add_argument("--law", choices=tuple(LAWS), default=None,
                        help="the update law compiled in (default: the gains file's; "
                        "paper_printed only when asked for by name)")
    parser.add_argument("--observer", choices=tuple(OBSERVERS), default=None,
                        help="observer variant (default: the gains file's [observer] variant)")


def run(args) -> int:
    check_output(args.out, "--out", directory=True)
    if args.out is not None:
        previous_files(args.out)  # a folder of someone else's files: refused before any work
    gains = load_gains(args.gains)
    # sign conditions and the observer's sample-period bound: generate refuses
    require_valid_gains(gains, str(args.gains or PAPER_GAINS))
    law = args.law or gains.law
    if law == "paper_printed" and args.law is None:
        print(f"{args.gains or PAPER_GAINS}: law 'paper_printed' (the paper's (20) as printed) "
              "is for comparison only; pass --law paper_printed to generate it",
              file=sys.stderr)
        return 2
    observer = args.observer or gains.variant
    # the build generated: its sampled loop at its converged motions (a period
    # above the critical one is refused; a loop unstable at every period is said)
    build = gains.replace(law=law, variant=observer)
    require_sampled_stability(build, str(args.gains or PAPER_GAINS))
    unstable = sampled_failure(build, paper_exempt=False)
    if unstable is not None:
        print(f"{args.gains or PAPER_GAINS}: warning: {unstable}; not a matter of the period: "
              "wmrslip verify reports it (sampled.schur_stable)", file=sys.stderr)
    files = render_all(gains, Variant(law, observer))
    if args.check is not None:
        problems = differences(files, args.check)
        for line in problems:
            print(line, file=sys.stderr)
        if problems:
            print(f"{args.check}: {len(problems)} generated file(s) out of date; "
                  "run `make generate`", file=sys.stderr)
            return 1
        print(f"{args.check}: {len(files)} files up to date")
        return 0
    try:
        removed = write(files, args.out)
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"wrote {len(files)} files ({law} law, {observer} observer) to {args.out}"
          + (f"; removed {len(removed)} stale: {', '.join(removed)}" if removed else ""))
    return 0
