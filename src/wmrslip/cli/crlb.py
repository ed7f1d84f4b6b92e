"""`wmrslip crlb`: the Cramér–Rao bound on the slip factors from a fix
stream (and the gyro) over a window of steady motion (the converged motion
of a line or circle), and the shortest window in which it allows a 3-sigma
estimate inside the 2 % band; key=value lines or --json."""

import argparse
import json
import math
from pathlib import Path

from wmrslip.config.base import ConfigError
from wmrslip.config.gains import load_gains
from wmrslip.paths import PAPER_GAINS
from wmrslip.program import crlb

KNOWN = {"none": (), "pose": ("X0", "Y0", "theta0"), "bias": ("b_g",),
         "pose+bias": ("X0", "Y0", "theta0", "b_g")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gains", type=Path, default=None,
                        help="gains file whose [robot] b, r are used (default: the paper's)")
    parser.add_argument("--sigma-p", type=float, default=0.02, help="fix noise per axis, m")
    parser.add_argument("--fix-rate", type=float, default=10.0, help="fixes per second")
    parser.add_argument("--gyro-std", type=float, default=0.005,
                        help="gyro white noise per sample of --ts, rad/s (0: no gyro)")
    parser.add_argument("--ts", type=float, default=0.001, help="the gyro's period, s")
    parser.add_argument("--v", type=float, default=0.5, help="reference speed v_r, m/s")
    parser.add_argument("--omega", type=float, default=0.0, help="reference turn rate, rad/s")
    parser.add_argument("--slip", type=float, nargs=2, default=(1.5, 2.0),
                        metavar=("A_L", "A_R"), help="true slip factors (default: the paper's)")
    parser.add_argument("--window", type=float, default=10.0, help="longest window, s")
    parser.add_argument("--known", choices=tuple(KNOWN), default="pose",
                        help="what the estimator is given at the window's start "
                             "(pose: the pose before a switch)")
    parser.add_argument("--label", default="crlb", help="prefix of the key=value lines")
    parser.add_argument("--json", action="store_true", help="print the bound as JSON")


def _check(args) -> None:
    positive = {"--sigma-p": args.sigma_p, "--fix-rate": args.fix_rate, "--ts": args.ts,
                "--window": args.window, "--v": args.v}
    for name, value in positive.items():
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name}: expected a positive number, got {value}")
    if not (math.isfinite(args.gyro_std) and args.gyro_std >= 0):
        raise ConfigError(f"--gyro-std: expected 0 or a positive number, got {args.gyro_std}")
    if not math.isfinite(args.omega):
        raise ConfigError(f"--omega: expected a finite number, got {args.omega}")
    if not all(math.isfinite(a) and a > 0 for a in args.slip):
        raise ConfigError(f"--slip: expected two positive numbers, got {list(args.slip)}")
    if not args.label.replace("_", "").isalnum():
        raise ConfigError(f"--label: letters, digits and _ only, got {args.label!r}")


def run(args) -> int:
    _check(args)
    gains = load_gains(args.gains or PAPER_GAINS)
    sensors = crlb.Sensors(args.sigma_p, args.fix_rate, args.gyro_std or None, args.ts)
    bound = crlb.bound((gains.b, gains.r), args.v, args.omega, tuple(args.slip), sensors,
                       args.window, KNOWN[args.known])
    time_to_band = bound.time_to_band()
    windows = [w for w in (1.0, 2.0, 5.0, 10.0) if w <= args.window]
    if args.json:
        print(json.dumps({"known": args.known, "time_to_band_s": time_to_band,
                          "band": crlb.BAND, "sigmas": crlb.SIGMAS,
                          "t": bound.t.tolist(), "rel_std": bound.rel_std.tolist()}))
        return 0
    print(f"{args.label}_time_s={time_to_band:.3g}")
    for w in windows:
        rel = bound.at(w)
        print(f"{args.label}_rel_std_{w:g}s={max(rel):.4g}")
    return 0
