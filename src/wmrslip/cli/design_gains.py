"""`wmrslip design-gains`: gains for a sensor suite, the composite law with
the bias observer whose predicted steady-state spread under the
scenarios' white sensor noise is least against the goal's figures, with
the loop's slowest mode at most --tau-max at every scenario."""

import argparse
import math
from pathlib import Path

from wmrslip.config.base import ConfigError, check_output
from wmrslip.config.gains import dump_gains, load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import noise_design


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenarios", type=Path, nargs="+",
                        help="scenario TOML files: a line or circle reference each, their "
                             "[noise] and [sensors] (white noise only); the first one's gains "
                             "are the start")
    parser.add_argument("--out", type=Path, required=True, help="gains TOML file to write")
    parser.add_argument("--start", type=Path, default=None,
                        help="gains TOML file to start from (default: the first scenario's "
                             "gains)")
    parser.add_argument("--trials", type=int, default=200, help="Optuna trials (default 200)")
    parser.add_argument("--tau-max", type=float, default=2.0,
                        help="slowest time constant allowed, s (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    parser.add_argument("--search", nargs="+", default=None, metavar="GAIN",
                        help="the gains searched, the others kept at the start's (default: "
                             f"all of {', '.join(noise_design.SEARCH)}; rho is rho_L = "
                             "rho_R)")


def run(args) -> int:
    if args.trials < 1:
        raise ConfigError(f"--trials: expected a positive count, got {args.trials}")
    if not (math.isfinite(args.tau_max) and args.tau_max > 0):
        raise ConfigError(f"--tau-max: expected a positive number of seconds, got {args.tau_max}")
    check_output(args.out, "--out")
    scenarios = [load_scenario(p) for p in args.scenarios]
    start = load_gains(args.start) if args.start else scenarios[0].gains
    search = tuple(args.search) if args.search is not None else None
    d = noise_design.design(start, scenarios, args.trials, args.tau_max, args.seed, search)
    names = " ".join(p.name for p in args.scenarios)
    start_opt = f" --start {args.start.name}" if args.start else ""
    search_opt = f" --search {' '.join(search)}" if search else ""
    lines = [f"Designed by `wmrslip design-gains {names}{start_opt} --trials {args.trials} "
             f"--tau-max {args.tau_max:g} --seed {args.seed}{search_opt}`: cost {d.cost:.4g} "
             f"(start {d.start_cost:.4g})."]
    for f in d.figures:
        lines.append(f"{f['scenario']}: tau {f['tau_s']:.3g} s, wheel std {f['wheel_std']:.3g} "
                     f"rad/s, slip std {100 * f['slip_rel_std']:.3g} %, position std "
                     f"{100 * f['position_std']:.3g} cm, heading estimate std "
                     f"{f['heading_estimate_std']:.3g} rad (predicted)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dump_gains(d.gains, "\n".join(lines)))
    print("\n".join(lines))
    return 0
