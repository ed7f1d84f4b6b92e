"""`wmrslip spread`: the predicted steady-state standard deviation of the
tracking errors, the estimates and the wheel speeds of a scenario's loop
under its sensors' white noise (the linearised sampled loop's periodic
Lyapunov equation, fixes at their own rate and late), the shift of their
means the noise causes (second order), their peak gains from bounded
noise (the ultimate bound under any noise of a given size), and with
--measure the same figures measured on runs of the C engine beside
them."""

import argparse
import json
import math
from pathlib import Path

from wmrslip.config.base import ConfigError
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import spread
from wmrslip.program import noise


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path,
                        help="scenario TOML: a line or circle reference, the slip of its "
                             "schedule's first entry, [noise] and [sensors]")
    parser.add_argument("--slip", type=float, nargs=2, metavar=("A_L", "A_R"),
                        help="the true slip factors held (default: the scenario's first "
                             "slip entry); strictly inside the gains' [a_min, a_max]")
    parser.add_argument("--measure", type=int, default=0, metavar="SEEDS",
                        help="also run the steady scenario with this many noise seeds and "
                             "print the measured std and measured / predicted")
    parser.add_argument("--settle", type=float, default=10.0,
                        help="seconds of each measured run left out (default 10)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    if args.measure < 0:
        raise ConfigError(f"--measure: expected 0 or a positive count, got {args.measure}")
    if not (math.isfinite(args.settle) and args.settle >= 0):
        raise ConfigError(f"--settle: expected a number of seconds >= 0, got {args.settle}")
    if args.slip is not None and not all(math.isfinite(a) and a > 0 for a in args.slip):
        raise ConfigError(f"--slip: expected two finite slip factors > 0, got {args.slip}")
    sc = load_scenario(args.scenario)
    if args.slip is not None:
        a_L, a_R = args.slip
        sc = sc.with_slip({"kind": "time", "a_L": [[0.0, a_L]], "a_R": [[0.0, a_R]]})
    if args.measure and not args.settle < sc.run["duration"]:
        raise ConfigError(f"--settle {args.settle:g} s: not below the run's "
                          f"{sc.run['duration']:g} s")
    try:
        lin = spread.linearised(sc)
        pred, peak = noise.spread_of(lin, spread.sensor_spec(sc)), noise.peak_gains(lin)
    except (ValueError, ArithmeticError) as exc:
        raise ConfigError(f"{args.scenario}: {exc}") from None
    meas = spread.measured(sc, args.measure, args.settle) if args.measure else None
    names = [k for k in noise.REPORTED if k in pred.std]
    if args.json:
        out = {"period_samples": pred.period, "period_radius": pred.radius,
               "predicted_std": pred.std, "predicted_mean": pred.mean,
               "predicted_bias": pred.bias, "peak_gain_position": peak.position,
               "peak_gain_gyro": peak.gyro}
        if meas:
            out.update(measured_std=meas.std, measured_mean=meas.mean, seeds=args.measure)
        print(json.dumps(out))
        return 0
    print(f"period_samples={pred.period} period_radius={pred.radius:.8f}")
    for k in names:
        line = (f"{k}_std={pred.std[k]:.4g} {k}_bias={pred.bias[k]:.4g} "
                f"{k}_peak_gain_position={peak.position[k]:.4g} "
                f"{k}_peak_gain_gyro={peak.gyro[k]:.4g}")
        if meas and k in meas.std:
            ratio = meas.std[k] / pred.std[k] if pred.std[k] > 0 else math.inf
            line += (f" measured_std={meas.std[k]:.4g} ratio={ratio:.3f} "
                     f"measured_bias={meas.mean[k] - pred.mean[k]:.4g}")
        print(line)
    return 0
