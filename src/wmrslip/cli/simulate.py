"""`wmrslip simulate SCENARIO`: one closed-loop run with the C step in the
loop, its metrics, plots, trace, and the comparison table of laws x omega
sources (a diverging combination is a row saying so, not an exception)."""

import argparse
from pathlib import Path

from wmrslip.cli.options import seconds
from wmrslip.config.base import check_output, dumps
from wmrslip.config.ekf import ESTIMATORS
from wmrslip.harness.logs import check_bag_output
from wmrslip.harness.sim_bag import BAG_PERIOD, write_bag
from wmrslip.harness.simulate import comparison_markdown, simulate, write_trace
from wmrslip.harness.tables import fmt
from wmrslip.program.step import LAWS, OBSERVERS, OMEGA_SOURCES, REALS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write the PNG figures into this folder")
    p.add_argument("--trace", type=Path, help="write the time series to this CSV file")
    p.add_argument("--bag", type=Path, help="write the run as a ROS 2 bag (MCAP storage) into "
                   "this new folder: /truth, /estimate, /reference (nav_msgs/Odometry), "
                   "/slip_estimate, /slip_truth")
    p.add_argument("--bag-period", type=seconds, default=BAG_PERIOD,
                   help=f"seconds between the bag's messages (default {BAG_PERIOD:g}; every "
                   "sample when not above Ts)")
    p.add_argument("--law", choices=tuple(LAWS), help="override the scenario's law")
    p.add_argument("--omega-source", choices=tuple(OMEGA_SOURCES),
                   help="override the observer's omega source")
    p.add_argument("--observer", choices=tuple(OBSERVERS),
                   help="override the observer variant (the gains' [observer] variant)")
    p.add_argument("--estimator", choices=ESTIMATORS,
                   help="override what feeds the control law its estimates ([run] estimator: "
                   "the observer (23) and update law, or the EKF tuned by [ekf])")
    p.add_argument("--real", choices=REALS, default="double")
    p.add_argument("--no-compare", action="store_true", help="skip the comparison table")
    p.add_argument("--allow-unstable-ts", action="store_true",
                   help="run even if Ts is not below the observer's Euler contraction bound "
                   "(to study the instability; refused otherwise)")


def run(args) -> int:
    check_output(args.out, "--out", directory=True)
    check_output(args.trace, "--trace")
    check_bag_output(args.bag, "--bag")
    sim = simulate(args.scenario, args.law, args.omega_source, args.real, args.out,
                   not args.no_compare, args.allow_unstable_ts, args.observer, args.estimator)
    doc = sim.doc
    if args.trace:
        write_trace(sim.result, args.trace)
    if args.bag:
        doc["bag"] = str(write_bag(sim.result, args.bag, args.bag_period))
    if args.json:
        print(dumps(doc, indent=2))
        return 0
    m = doc["metrics"]
    fed = ("estimates from the EKF" if doc["estimator"] == "ekf"
           else f"observer omega {doc['omega_source']}")
    print(f"{doc['scenario']}: law {doc['law']}, {fed}, "
          f"{doc['verdict']} ({doc['run']['wall_time_s']:.3f} s wall)")
    print(f"  RMS ||e|| over run {fmt(m.get('rms_over_run'))}, t_s {fmt(m.get('settling_time'))}"
          f" s, final ||e|| {fmt(m.get('error_norm_final'))}")
    if "wheel" in m:
        print(f"  peak wheel speed {m['wheel']['peak']:.3f} rad/s, at limit "
              f"{m['wheel']['time_at_limit']:.3f} s; heading error final "
              f"{m['heading_error']['final']:.2e} rad")
    switches = m.get("switches", [])[1:]
    for s in switches[:8]:
        print(f"  switch t={s['time']:.3f} s: peak ||e|| {s['peak_error_norm']:.4f}, estimates "
              f"within 2 % after {fmt(s['estimate_reentry_delay'])} s")
    if len(switches) > 8:
        print(f"  ... {len(switches) - 8} more switches (see --json)")
    if doc["comparison"]:
        print(comparison_markdown(doc["comparison"]))
    for p in doc["plots"]:
        print(f"  figure: {p}")
    return 0
