"""`wmrslip replay LOG`: run an estimator on a recorded robot log (ROS 1
bag, ROS 2 bag or MCAP) as the firmware would receive it, score it against
the log's IMU yaw and position fixes beside the raw wheel odometry, and
write its trace, summary, report and bag."""

import argparse
from pathlib import Path

from wmrslip.config.base import dumps
from wmrslip.config.replay import ESTIMATOR_KINDS
from wmrslip.harness.replay import replay
from wmrslip.harness.tables import fmt


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="the log: a ROS 1 bag (.bag), a ROS 2 bag folder "
                   "or an MCAP file (.mcap)")
    p.add_argument("--config", type=Path, help="replay configuration TOML (default: the "
                   "shipped Husky configuration, scenarios/replay_husky.toml)")
    p.add_argument("--out", type=Path, help="write summary.json, report.md and the PNG "
                   "figures into this folder")
    p.add_argument("--trace", type=Path, help="write the estimator's samples to this CSV file")
    p.add_argument("--bag", type=Path, help="write the run as a ROS 2 bag (MCAP storage) into "
                   "this new folder")
    p.add_argument("--estimator", choices=ESTIMATOR_KINDS,
                   help="override the configuration's [estimator].kind")
    p.add_argument("--json", action="store_true", help="print the JSON summary")


def run(args) -> int:
    res = replay(args.log, args.config, args.out, args.trace, args.bag, args.estimator)
    doc = res.doc
    if args.json:
        print(dumps(doc, indent=2))
        return 0
    c, t = doc["config"], doc["timing_s"]
    print(f"{args.log.name}: {doc['log']['kind']}, {doc['log']['duration_s']:.1f} s, "
          f"{doc['stream']['samples']} samples of {c['Ts_s']:g} s, "
          f"{doc['stream']['fixes_arrived']} fixes; estimator {c['estimator']}, "
          f"b = {c['b_m']:g} m of (4), odometry_b = {c['odometry_b_m']:g} m (replay "
          f"{t['replay']:.2f} s, {t['read_log']:.2f} s of it reading the log; "
          f"{t['total']:.2f} s with the outputs)")
    for note in doc["notes"]:
        print(f"  note: {note}")
    for kind, wins in doc["estimators"].items():
        for name, m in wins.items():
            line = f"  {kind:14s} {name:10s} heading RMS {fmt(m['heading']['value_deg'])} deg"
            dr = m["dead_reckoning"]
            if dr is not None:
                for H, d in dr.items():
                    e, r = d["estimated"], d["raw"]
                    line += (f"; DR {H} s median/p90 {fmt(e['median_m'])}/{fmt(e['p90_m'])} m "
                             f"(raw {fmt(r['median_m'])}/{fmt(r['p90_m'])}, n {e['n']})")
            print(line)
    for p in doc["plots"]:
        print(f"  figure: {p}")
    return 0
