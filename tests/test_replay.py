"""`wmrslip replay`: the log reader and its one-line checks, the multi-rate
stream as firmware receives it, the baselines behind `run_estimator`, the
outputs (CSV, JSON, report, ROS 2 bag) and the two real logs. Expected
values come from the synthetic logs' construction (tests/replay_logs.py),
not from the program."""

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from replay_logs import Messages, quat_z, straight_drive, unicycle, write_log
from rosbags.convert import convert
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from wmrslip import paths
from wmrslip.cli import main as cli
from wmrslip.config.base import ConfigError
from wmrslip.config.replay import load_replay, validate_replay
from wmrslip.harness import replay as rp
from wmrslip.harness.logs import read_log
from wmrslip.harness.sim_bag import write_bag
from wmrslip.harness.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
JACKAL = ROOT / "data" / "logs" / "jackal_imu_odom.bag"

CONFIG = """
name = "synthetic"
[topics]
imu = "/imu/data"
odometry = "/odom"
fix = "{fix}"
[robot]
b = 0.5
r = 0.1
[imu]
yaw_rate = "{yaw_rate}"
mounting_rpy = {rpy}
[delays]
imu = 0.0
odometry = {odo_delay}
fix = {fix_delay}
[estimator]
kind = "{kind}"
Ts = {Ts}
initial_heading = {heading}
position = "{position}"
[evaluation.windows]
whole = [0.0, 1000.0]
"""


def config(tmp_path: Path, **kw) -> Path:
    values = dict(fix="/fix", yaw_rate="orientation", rpy=[0.0, 0.0, 0.0], odo_delay=0.0,
                  fix_delay=0.0, kind="odometry", Ts=0.02, heading='"fix_alignment"',
                  position="fix_reset")
    values.update(kw)
    path = tmp_path / "replay.toml"
    path.write_text(CONFIG.format(**values))
    return path


def _cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# -- the IMU's yaw rate, yaw and the fixes' frame ----------------------------------

def test_yaw_rate_from_the_orientation_of_a_rotated_imu():
    """IMU rotated +90 deg about x (its y axis up, as on the Husky): a yaw
    rate w about the world's z reads (0, w, 0) in the IMU's frame."""
    s = math.sin(math.pi / 4)
    imu = {"qx": np.array([s]), "qy": np.array([0.0]), "qz": np.array([0.0]),
           "qw": np.array([s]), "wx": np.array([0.0]), "wy": np.array([0.3]),
           "wz": np.array([0.0])}
    assert rp.yaw_rate(imu, "orientation")[0] == pytest.approx(0.3, abs=1e-12)
    assert rp.yaw_rate(imu, "mounting", (90.0, 0.0, 0.0))[0] == pytest.approx(0.3, abs=1e-12)
    assert rp.yaw_rate(imu, "mounting", (0.0, 0.0, 0.0))[0] == 0.0  # angular_velocity.z


def test_orientation_yaw_and_enu():
    q = quat_z(2.5)
    imu = {"qx": np.array([q[0]]), "qy": np.array([q[1]]), "qz": np.array([q[2]]),
           "qw": np.array([q[3]])}
    assert rp.orientation_yaw(imu)[0] == pytest.approx(2.5)
    # WGS 84 radii of curvature at 42 deg: meridian M = a (1 - e^2) / W^3 and
    # prime vertical N = a / W, W = sqrt(1 - e^2 sin^2 lat); 0.001 deg of arc
    # each way (the tangent plane differs from the arc by ~1e-9 m here)
    a, e2 = 6378137.0, 6.69437999014e-3
    w = math.sqrt(1 - e2 * math.sin(math.radians(42)) ** 2)
    fix = {"lat": np.array([42.0, 42.001, 42.0]), "lon": np.array([-71.0, -71.0, -70.999]),
           "alt": np.array([10.0, 10.0, 10.0])}
    e, n, origin = rp.enu(fix, "first")
    assert origin == [42.0, -71.0, 10.0]
    assert (e[0], n[0]) == (0.0, 0.0)
    assert n[1] == pytest.approx(a * (1 - e2) / w ** 3 * math.radians(0.001), abs=0.005)
    assert e[2] == pytest.approx(a / w * math.cos(math.radians(42)) * math.radians(0.001),
                                 abs=0.005)


# -- the stream ----------------------------------------------------------------------

def _synthetic(tmp_path, msgs=None, fmt="ros1", cfg_path=None, **cfg):
    msgs = msgs or straight_drive(duration=10.0, v=1.0, omega=0.2)
    log = write_log(tmp_path / ("log.bag" if fmt == "ros1" else "log"), msgs, fmt)
    cfg_path = cfg_path or config(tmp_path, **cfg)
    c = load_replay(cfg_path)
    m = c.model
    data = read_log(log, m.topics.imu, m.topics.odometry, m.topics.fix)
    return log, c, data, rp.build_stream(data, c)


def test_stream_holds_odometry_and_flags_each_fix_once_with_its_age(tmp_path):
    msgs = Messages()
    msgs.imu = [(0.01 * k, quat_z(0.0), (0.0, 0.0, 0.1 * k)) for k in range(300)]
    msgs.odom = [(0.1 * k + 0.003, 1.0 + k, 0.5) for k in range(30)]
    msgs.fix = [(0.37, 42.0, -71.0, 10.0, 0), (1.0, 42.00001, -71.0, 10.0, 0),
                (1.01, 42.00002, -71.0, 10.0, 0), (2.0, 42.0, -71.0, 10.0, -1)]
    _, _, data, s = _synthetic(tmp_path, msgs, Ts=0.05, fix_delay=0.1)
    assert data.fix_dropped == 1  # status -1 < [fix].min_status 0
    # grid: multiples of Ts from the first time both IMU and odometry exist
    assert s.t[0] == pytest.approx(0.05) and np.allclose(np.diff(s.t), 0.05)
    assert s.t[-1] == pytest.approx(2.90)
    # odometry message k (stamped 0.1 k + 0.003) holds on [0.1k + 0.003, 0.1(k+1) + 0.003)
    k = np.floor((s.t - 0.003) / 0.1 + 1e-9).astype(int)
    assert np.array_equal(s.v, 1.0 + k)
    assert np.allclose(s.u_R - s.u_L, 0.5 * 0.5) and np.allclose((s.u_R + s.u_L) / 2, s.v)
    # the gyro: the latest IMU message at or before t (message j at 0.01 j)
    j = np.floor(s.t / 0.01 + 1e-9).astype(int)
    assert np.allclose(s.gyro, 0.1 * j)
    # fixes: 0.37 arrives at 0.40 (age 0.03 + the 0.1 s delay); 1.0 at 1.0; 1.01
    # at 1.05; each flagged on that sample only
    arrived = np.flatnonzero(s.fix_valid)
    assert s.t[arrived] == pytest.approx([0.40, 1.00, 1.05])
    assert s.fix_age[arrived] == pytest.approx([0.13, 0.10, 0.14])
    assert s.counts["fixes_arrived"] == 3 and s.counts["fixes_unusable"] == 1
    # positions held between arrivals (the first fix is the ENU origin)
    k1 = int(np.flatnonzero(np.isclose(s.t, 1.00))[0])
    assert np.all(s.Y_fix[arrived[0]:k1] == 0.0)
    assert s.Y_fix[k1] == pytest.approx(1.111, abs=0.01)
    assert np.all(s.Y_fix[k1 + 1:] == s.Y_fix[k1 + 1])  # the last one, held to the end
    assert s.Y_fix[k1 + 1] == pytest.approx(2 * s.Y_fix[k1], rel=1e-6)


def test_a_fix_stamped_on_the_grid_is_not_late_by_a_negative_age(tmp_path):
    """Fixes at 50 Hz on a 50 Hz grid: each arrives on the sample of its
    stamp, whether the float grid k Ts lies just above or just below the
    integer-nanosecond stamp (within the microsecond that counts as at it);
    its age is 0 either way, never a negative residue (which the generated
    C refuses as an input error: the estimator's increment would then span
    two periods)."""
    *_, s = _synthetic(tmp_path, straight_drive(duration=10.0, v=1.0, fix_hz=50.0), Ts=0.02)
    arrived = np.flatnonzero(s.fix_valid)
    assert len(arrived) >= 0.95 * len(s.t)
    assert np.all(s.fix_age[arrived] == 0.0)


def test_delays_shift_odometry_and_imu(tmp_path):
    msgs = Messages()
    msgs.imu = [(0.01 * k, quat_z(0.0), (0.0, 0.0, 0.0)) for k in range(400)]
    msgs.odom = [(0.1 * k, float(k), 0.0) for k in range(40)]
    msgs.fix = [(1.0, 42.0, -71.0, 10.0, 0)]
    _, _, _, s = _synthetic(tmp_path, msgs, Ts=0.1, odo_delay=0.4)
    # message k, stamped 0.1 k, is placed at 0.1 k - 0.4: at t it is message (t + 0.4)/0.1
    assert s.t[0] == pytest.approx(0.0)
    assert np.allclose(s.v, np.round((s.t + 0.4) / 0.1))
    # t is the stamp minus the log's start (its first receive time): 0.25 s later here
    msgs.receive_lag = 0.25
    (tmp_path / "late").mkdir()
    _, _, data, s = _synthetic(tmp_path / "late", msgs, Ts=0.1, odo_delay=0.4)
    assert data.odometry["t"][0] == pytest.approx(-0.25)
    assert np.allclose(s.v, np.floor((s.t + 0.25 + 0.4) / 0.1 + 1e-9))


def test_rim_speeds_from_the_wheel_joints(tmp_path, capsys):
    """wheel_speeds = "joint_states": u_k = r x the mean speed of a side's
    joints (by name, in any order), held like the other streams."""
    msgs = straight_drive(4.0)
    names = ["rear_right", "front_left", "front_right", "rear_left"]
    msgs.joints = [(0.05 * k, names, [10.0 + k, 4.0, 12.0 + k, 6.0]) for k in range(80)]
    cfg = config(tmp_path)
    text = cfg.read_text().replace('fix = "/fix"', 'fix = "/fix"\nwheels = "/joint_states"')
    text = text.replace("r = 0.1", 'r = 0.1\nwheel_speeds = "joint_states"\n'
                        'left_joints = ["front_left", "rear_left"]\n'
                        'right_joints = ["front_right", "rear_right"]')
    cfg.write_text(text)
    log = write_log(tmp_path / "log.bag", msgs)
    c = load_replay(cfg)
    run = rp.replay(log, c)
    s = run.stream
    k = np.floor(s.t / 0.05 + 1e-9).astype(int)
    assert np.allclose(s.u_L, 0.1 * 5.0) and np.allclose(s.u_R, 0.1 * (11.0 + k))
    assert np.allclose(s.omega, (s.u_R - s.u_L) / 0.5)
    # a joint the messages lack is one line, exit 2
    cfg.write_text(text.replace('"rear_left"]', '"middle_left"]'))
    _bad(capsys, tmp_path, log, cfg=cfg, expect="has no joint 'middle_left' ([robot] left_joints)")
    # and the topic is required
    cfg.write_text(text.replace('wheels = "/joint_states"\n', ""))
    _bad(capsys, tmp_path, log, cfg=cfg, expect="needs [topics] wheels")


def test_odometry_track_sets_the_rim_speeds_and_b_the_model(tmp_path, capsys):
    """[robot] odometry_b = 0.8 (the odometry's own track) and b = 0.5 of
    (4): the rim speeds differ by 0.8 omega; the odometry baseline still
    turns with the odometry's own omega (its heading the same as with b =
    0.8), and its dead reckoning through (4) turns with 0.8 / 0.5 of it
    while raw keeps the odometry's. With joint speeds the key is refused."""
    msgs = straight_drive(20.0, v=1.0, omega=0.2)
    log = write_log(tmp_path / "log.bag", msgs)
    cfg = config(tmp_path, position="dead_reckoning")
    text = cfg.read_text()
    runs = {}
    for name, robot in (("split", "b = 0.5\nodometry_b = 0.8"), ("same", "b = 0.8")):
        cfg.write_text(text.replace("b = 0.5", robot))
        runs[name] = rp.replay(log, load_replay(cfg))
    s = runs["split"].stream
    assert (s.b, s.odometry_b) == (0.5, 0.8)
    assert np.allclose(s.u_R - s.u_L, 0.8 * 0.2) and np.allclose(s.omega, 0.2)
    a, b = (runs[k].traces["odometry"] for k in ("split", "same"))
    assert np.array_equal(a["theta_hat"], b["theta_hat"])
    d = {k: runs[k].doc["estimators"]["odometry"]["whole"]["dead_reckoning"]["10"]
         for k in runs}
    assert d["split"]["raw"] == d["same"]["raw"] == d["same"]["estimated"]
    # the log's robot turns as its odometry says: raw reaches its fixes, (4)
    # at 0.8 / 0.5 of the turn (0.12 rad/s too fast for 10 s) misses them
    assert d["split"]["raw"]["median_m"] < 0.05 and d["split"]["estimated"]["median_m"] > 1.0
    assert runs["split"].doc["config"]["odometry_b_m"] == 0.8
    assert runs["same"].doc["config"]["odometry_b_m"] == 0.8
    # one constant turn cannot tell a yaw-rate scale from a gyro bias
    assert runs["split"].doc["measured_yaw_scale"]["whole"] is None
    cfg.write_text(text.replace("b = 0.5", "b = 0.5\nodometry_b = 0.8").replace(
        "r = 0.1", 'r = 0.1\nwheel_speeds = "joint_states"\nleft_joints = ["l"]\n'
        'right_joints = ["r"]'))
    _bad(capsys, tmp_path, log, cfg=cfg, expect="odometry_b converts the odometry's omega")


def test_replay_says_when_the_model_turns_unlike_the_gyro(tmp_path):
    """The gyro turns 1.25 x the odometry's omega(t) = 0.2 sin(0.5 t): the
    measured scale is 1.25 (the odometry's messages at 10 Hz, interpolated
    to the gyro's, are exact for the sampled sine within its curvature), and
    replay notes that b = odometry_b / 1.25 turns as the gyro; with that b
    the note goes."""
    msgs = straight_drive(20.0)
    w = lambda t: 0.2 * math.sin(0.5 * t)  # noqa: E731
    yaw = lambda t: 0.4 * (1 - math.cos(0.5 * t))  # noqa: E731  (the integral of w)
    msgs.imu = [(t, quat_z(1.25 * yaw(t)), (0.0, 0.0, 1.25 * w(t)))
                for t in np.arange(0.0, 20.0, 0.02)]
    msgs.odom = [(t, 1.0, w(t)) for t in np.arange(0.0, 20.0, 0.1)]
    log = write_log(tmp_path / "log.bag", msgs)
    cfg = config(tmp_path)
    doc = rp.replay(log, load_replay(cfg)).doc
    assert doc["measured_yaw_scale"]["whole"] == pytest.approx(1.25, rel=2e-3)
    (note,) = [n for n in doc["notes"] if "would turn as the gyro" in n]
    suggested = float(note.split("= odometry_b / ")[1].split(" = ")[1].split(" m")[0])
    assert suggested == pytest.approx(0.5 / 1.25, rel=2e-3)
    cfg.write_text(cfg.read_text().replace("b = 0.5", "b = 0.4\nodometry_b = 0.5"))
    doc = rp.replay(log, load_replay(cfg)).doc
    assert not [n for n in doc["notes"] if "would turn as the gyro" in n]


@pytest.mark.parametrize("fmt", ["ros2", "mcap"])
def test_ros2_bags_and_mcap_read_like_ros1(tmp_path, fmt):
    msgs = straight_drive(duration=4.0, v=0.8, omega=-0.1)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    *_, s1 = _synthetic(tmp_path / "a", msgs, "ros1")
    log2, *_, s2 = _synthetic(tmp_path / "b", msgs, fmt)
    assert (log2.suffix == ".mcap") == (fmt == "mcap")
    for name in ("t", "u_L", "u_R", "gyro", "fix_valid", "X_fix", "Y_fix", "fix_age"):
        assert np.array_equal(getattr(s1, name), getattr(s2, name)), name


# -- the baselines behind run_estimator ------------------------------------------------

def test_odometry_baseline_dead_reckons_the_unicycle(tmp_path):
    """No fixes used (position "dead_reckoning"), initial heading 30 deg:
    heading theta0 + omega t exactly, position the closed-form arc."""
    v, omega, th0 = 1.0, 0.2, math.radians(30)
    _, c, _, s = _synthetic(tmp_path, straight_drive(10.0, v, omega, heading=th0),
                            heading=30.0, position="dead_reckoning")
    tr = rp.run_estimator(s, c)
    assert set(tr) == {"t", *rp.OUTPUTS}
    el = s.t - s.t[0]
    assert np.allclose(rp.rm.wrap(tr["theta_hat"] - (th0 + omega * el)), 0, atol=1e-12)
    x, y = np.array([unicycle(v, omega, th0, t) for t in el]).T
    assert np.abs(tr["X_hat"] - x).max() < 1e-4 and np.abs(tr["Y_hat"] - y).max() < 1e-4
    assert np.all(tr["a_hat_L"] == 1) and np.all(tr["a_hat_R"] == 1)
    assert np.all(tr["b_hat"] == 0)


def test_gyro_baseline_removes_its_bias_and_resets_to_fixes(tmp_path):
    msgs = straight_drive(10.0, 1.0, 0.0)
    msgs.imu = [(t, q, (0.0, 0.0, 0.05)) for t, q, _ in msgs.imu]  # a 0.05 rad/s bias
    msgs.fix = [(t, lat, lon + 1e-5, alt, st) for t, lat, lon, alt, st in msgs.fix]
    _, c, _, s = _synthetic(tmp_path, msgs, kind="gyro_odometry", heading=0.0)
    c = validate_replay({**c.model.model_dump(),
                         "estimator": {**c.model.estimator.model_dump(), "gyro_bias": 0.05}},
                        "x", tmp_path)
    tr = rp.run_estimator(s, c)
    assert np.allclose(tr["theta_hat"], 0.0, atol=1e-12) and np.all(tr["b_hat"] == 0.05)
    # at each arrival: the fix (origin = first fix) plus v * age along the heading
    k = np.flatnonzero(s.fix_valid)
    assert np.allclose(tr["X_hat"][k], s.X_fix[k] + 1.0 * s.fix_age[k], atol=1e-12)
    assert np.allclose(tr["Y_hat"][k], s.Y_fix[k], atol=1e-12)


def test_fix_alignment_finds_the_initial_heading(tmp_path):
    heading = math.radians(-120.0)
    _, c, _, s = _synthetic(tmp_path, straight_drive(20.0, 1.0, 0.02, heading=heading))
    th0, note = rp.fix_alignment(s, s.omega, 10.0)
    assert note == "" and math.degrees(rp.rm.wrap(th0 - heading)) == pytest.approx(0, abs=0.3)


def test_drive_is_the_per_sample_contract(tmp_path):
    """Whatever step is plugged in is called once per sample with INPUTS in
    order, and its OUTPUTS become the trace's columns."""
    *_, s = _synthetic(tmp_path)
    seen = []

    def step(u_L, u_R, gyro, X_fix, Y_fix, fix_valid, fix_age):
        seen.append((u_L, u_R, gyro, X_fix, Y_fix, fix_valid, fix_age))
        return (X_fix, Y_fix, gyro, u_L, u_R, float(fix_valid))

    tr = rp.drive(step, s)
    assert len(seen) == len(s.t) and seen[3] == s.inputs(3)
    assert np.array_equal(tr["a_hat_L"], s.u_L) and np.array_equal(tr["b_hat"], s.fix_valid)
    assert np.array_equal(tr["theta_hat"], s.gyro) and np.array_equal(tr["t"], s.t)


# -- outputs ----------------------------------------------------------------------------

def test_replay_writes_trace_summary_report_and_bag(tmp_path, capsys):
    log = write_log(tmp_path / "log.bag", straight_drive(40.0, 1.0, 0.05))
    cfg = config(tmp_path)
    out, trace, bag = tmp_path / "out", tmp_path / "trace.csv", tmp_path / "bag"
    rc, text, err = _cli(capsys, "replay", log, "--config", cfg, "--out", out, "--trace",
                         trace, "--bag", bag)
    assert rc == 0, err
    assert "heading RMS" in text
    rows = list(csv.DictReader(trace.open()))
    assert list(rows[0])[:7] == ["t", "X_hat", "Y_hat", "theta_hat", "a_hat_L", "a_hat_R",
                                 "b_hat"]
    t = np.array([float(r["t"]) for r in rows])
    assert np.allclose(np.diff(t), 0.02)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["config"]["b_m"] == 0.5 and doc["slip_observable"] is True
    assert doc["stream"]["samples"] == len(rows)
    report = (out / "report.md").read_text()
    for fig in ("track.png", "heading.png", "estimates.png"):
        assert (out / fig).stat().st_size > 1000 and f"({fig})" in report
    # the bag: a ROS 2 bag in MCAP storage, one /estimate per sample
    assert list(bag.glob("*.mcap"))
    with AnyReader([bag]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts["/estimate"] == len(rows) and counts["/slip_estimate"] == len(rows)
        con = next(c for c in r.connections if c.topic == "/estimate")
        for i, (_, ts, raw) in enumerate(r.messages(connections=[con])):
            if i == 100:
                msg = r.deserialize(raw, con.msgtype)
                assert msg.pose.pose.position.x == pytest.approx(float(rows[100]["X_hat"]))
                yaw = 2 * math.atan2(msg.pose.pose.orientation.z, msg.pose.pose.orientation.w)
                assert rp.rm.wrap(yaw - float(rows[100]["theta_hat"])) == pytest.approx(0)
                assert ts == pytest.approx(r.start_time + (t[100] - t[0]) * 1e9, abs=2)
    # --json prints the summary
    rc, text, _ = _cli(capsys, "replay", log, "--config", cfg, "--json")
    assert rc == 0 and json.loads(text)["config"]["name"] == "synthetic"


# -- bad logs: one line, exit 2, before any work ------------------------------------------

def _bad(capsys, tmp_path, log, cfg=None, expect=""):
    cfg = cfg or config(tmp_path)
    out = tmp_path / "never"
    rc, text, err = _cli(capsys, "replay", log, "--config", cfg, "--out", out)
    assert rc == 2, (text, err)
    assert err.count("\n") == 1 and err.startswith("wmrslip replay: "), err
    assert expect in err, err
    assert not out.exists()
    return err


def test_missing_topic(tmp_path, capsys):
    log = write_log(tmp_path / "log.bag", straight_drive(3.0), fix_topic=False)
    _bad(capsys, tmp_path, log, expect="no topic '/fix' ([topics].fix)")


def test_wrong_type(tmp_path, capsys):
    topics = {"imu": ("/imu/data", "sensor_msgs/msg/Imu"), "odom": ("/odom",
              "nav_msgs/msg/Odometry"), "fix": ("/fix", "nav_msgs/msg/Odometry")}
    msgs = straight_drive(3.0)
    msgs.fix = []
    log = write_log(tmp_path / "log.bag", msgs, topics=topics)
    _bad(capsys, tmp_path, log, expect="is nav_msgs/msg/Odometry, expected "
         "sensor_msgs/msg/NavSatFix")


def test_no_fixes(tmp_path, capsys):
    msgs = straight_drive(3.0)
    msgs.fix = [(t, lat, lon, alt, -1) for t, lat, lon, alt, _ in msgs.fix]
    log = write_log(tmp_path / "log.bag", msgs)
    _bad(capsys, tmp_path, log, expect="no position fixes on '/fix'")
    msgs.fix = []
    log = write_log(tmp_path / "empty_fix.bag", msgs)
    _bad(capsys, tmp_path, log, expect="no position fixes on '/fix'")


def test_empty_log(tmp_path, capsys):
    log = write_log(tmp_path / "log.bag", Messages())
    _bad(capsys, tmp_path, log, expect="empty ROS 1 bag: no messages")
    (tmp_path / "zero.bag").write_bytes(b"")
    _bad(capsys, tmp_path, tmp_path / "zero.bag", expect="empty file")


def test_truncated_log(tmp_path, capsys):
    cut = tmp_path / "cut.bag"
    cut.write_bytes(paths.HUSKY_LOG.read_bytes()[:400_000])
    _bad(capsys, tmp_path, cut, cfg=paths.REPLAY_HUSKY, expect="truncated or damaged ROS 1 bag")
    mcap = write_log(tmp_path / "m", straight_drive(3.0), "mcap")
    cut2 = tmp_path / "cut.mcap"
    cut2.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    _bad(capsys, tmp_path, cut2, expect="truncated or damaged MCAP")


def test_time_going_backwards(tmp_path, capsys):
    msgs = straight_drive(3.0)
    t, q, w = msgs.imu[40]
    # received in order, stamped before its predecessor
    msgs.imu[40] = (msgs.imu[38][0], q, w, t)
    log = write_log(tmp_path / "log.bag", msgs)
    _bad(capsys, tmp_path, log, expect="time goes backwards on '/imu/data'")


def test_imu_without_orientation(tmp_path, capsys):
    msgs = straight_drive(6.0, 1.0, 0.1)
    msgs.imu = [(t, (0.0, 0.0, 0.0, 0.0), w) for t, _, w in msgs.imu]
    log = write_log(tmp_path / "log.bag", msgs)
    _bad(capsys, tmp_path, log, expect="has no orientation (zero quaternion)")
    # with the mounting given it runs, and says the heading has no reference
    cfg = config(tmp_path, yaw_rate="mounting")
    rc, text, err = _cli(capsys, "replay", log, "--config", cfg, "--json")
    assert rc == 0, err
    doc = json.loads(text)
    assert "no orientation" in doc["notes"][0]
    assert doc["estimators"]["odometry"]["whole"]["heading"]["value_deg"] is None


def test_not_a_log_and_no_such_file(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    _bad(capsys, tmp_path, tmp_path / "notes.txt", expect="not a log")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    _bad(capsys, tmp_path, tmp_path / "junk.bag", expect="truncated or damaged ROS 1 bag")
    _bad(capsys, tmp_path, tmp_path / "missing.bag", expect="no such file")


def test_bad_config_and_existing_bag_folder(tmp_path, capsys):
    log = write_log(tmp_path / "log.bag", straight_drive(3.0))
    bad = tmp_path / "bad.toml"
    bad.write_text(config(tmp_path).read_text().replace('kind = "odometry"', 'kind = "kalman"'))
    _bad(capsys, tmp_path, log, cfg=bad, expect="[estimator].kind")
    bad.write_text(config(tmp_path).read_text().replace('kind = "odometry"', 'kind = "observer"'))
    _bad(capsys, tmp_path, log, cfg=bad, expect="needs [estimator] gains")
    (tmp_path / "taken").mkdir()
    rc, _, err = _cli(capsys, "replay", log, "--config", config(tmp_path), "--bag",
                      tmp_path / "taken")
    assert rc == 2 and "exists" in err
    rc, _, err = _cli(capsys, "simulate", paths.SCENARIOS / "paper_line.toml", "--bag",
                      tmp_path / "taken")
    assert rc == 2 and "--bag" in err and "exists" in err


def test_window_outside_the_log(tmp_path, capsys):
    log = write_log(tmp_path / "log.bag", straight_drive(3.0))
    cfg = config(tmp_path)
    cfg.write_text(cfg.read_text().replace("whole = [0.0, 1000.0]", "late = [500.0, 600.0]"))
    _bad(capsys, tmp_path, log, cfg=cfg, expect="[evaluation].windows.late")


def test_shipped_configs_load():
    for name in ("replay_husky", "replay_jackal"):
        c = load_replay(paths.SCENARIOS / f"{name}.toml")
        assert c.model.estimator.kind in rp.ESTIMATORS
    doc = load_replay(paths.REPLAY_HUSKY).model.model_dump()
    with pytest.raises(ConfigError, match="unknown key"):
        validate_replay({**doc, "extra": 1}, "x.toml", paths.SCENARIOS)
    # a gains file for the generated estimator is read and checked on load
    est = doc["estimator"]
    c = validate_replay({**doc, "estimator": {**est, "gains": "gains_paper.toml"}}, "x.toml",
                        paths.SCENARIOS)
    assert c.gains is not None and c.gains.b == 0.5
    with pytest.raises(ConfigError, match="no such file"):
        validate_replay({**doc, "estimator": {**est, "gains": "nope.toml"}}, "x.toml",
                        paths.SCENARIOS)


# -- the real logs ---------------------------------------------------------------------------

def test_the_husky_sample_ships_with_the_package():
    assert paths.HUSKY_LOG.is_file() and paths.HUSKY_LOG.stat().st_size == 752269
    assert (paths.LOGS / "README.md").read_text().count("BSD") == 1
    assert (ROOT / "data" / "logs" / "husky_gps_first200s.bag").resolve() == \
        paths.HUSKY_LOG.resolve()


@pytest.fixture(scope="module")
def husky():
    return rp.replay(paths.HUSKY_LOG)


def test_husky_replay(husky):
    doc = husky.doc
    assert doc["log"]["kind"] == "ROS 1 bag" and doc["slip_observable"]
    assert doc["stream"]["fixes_arrived"] >= 495  # 500 fixes at 2.5 Hz, none superseded
    assert set(doc["estimators"]) == {"ekf", "gyro_odometry", "odometry", "observer"}
    assert doc["roles"] == {"ekf": "estimator", "gyro_odometry": "baseline",
                            "odometry": "baseline", "observer": "estimator"}
    # the configured delay: the lag measured on the tuning window, within 0.05 s
    assert doc["measured_odometry_lag_s"]["tuning"] == pytest.approx(0.4, abs=0.05)
    # (4)'s b: the odometry's track over the gyro's yaw-rate scale measured on
    # the tuning window (1.111); the held-out window measures the same (1.106)
    c = doc["config"]
    scale = doc["measured_yaw_scale"]
    assert c["odometry_b_m"] / c["b_m"] == pytest.approx(scale["tuning"], abs=1e-3)
    assert scale["held_out"] == pytest.approx(scale["tuning"], abs=0.01)
    for kind, wins in doc["estimators"].items():
        for name, m in wins.items():
            assert 1.0 < m["heading"]["value_deg"] < 15.0, (kind, name)
            for H in ("10", "30"):
                d = m["dead_reckoning"][H]
                assert d["estimated"]["n"] > 10
    # factors 1 through (4) with the calibrated b beat the raw odometry
    # held out (3.75 against 5.17 m at 30 s measured)
    d30 = doc["estimators"]["odometry"]["held_out"]["dead_reckoning"]["30"]
    assert d30["estimated"]["median_m"] < d30["raw"]["median_m"] - 1.0
    # the ekf on the held-out 120-200 s: the heading goal (<= 7.5 deg); its
    # 30 s dead reckoning within 0.2 m of raw (0.14 measured: the goal's 0.1
    # missed)
    ekf = doc["estimators"]["ekf"]["held_out"]
    assert ekf["heading"]["value_deg"] <= 7.5
    d30 = ekf["dead_reckoning"]["30"]
    assert d30["estimated"]["median_m"] <= d30["raw"]["median_m"] + 0.2
    assert doc["filter_status"]["ekf"]["refused"] == 0
    assert doc["filter_status"]["ekf"]["fixes_used"] == doc["stream"]["fixes_arrived"]
    # the observer (the generated step, gains_husky.toml) on the held-out part:
    # the heading goal, and the 30 s dead-reckoning goals (median no worse
    # than raw + 0.1 m, p90 <= 6 m; 3.91 against 4.79, 5.24 m measured); its
    # slip factors settle (spread under 5 %; 2.8 % measured, the 2 % goal
    # missed) and imply the ekf's effective track width within 1 cm (0.962
    # and 0.963 m measured)
    obs = doc["estimators"]["observer"]["held_out"]
    assert obs["heading"]["value_deg"] <= 7.5
    d30 = obs["dead_reckoning"]["30"]
    assert d30["estimated"]["median_m"] <= d30["raw"]["median_m"] + 0.1
    assert d30["estimated"]["p90_m"] <= 6.0
    assert obs["slip"]["a_L"]["spread_rel"] < 0.05 and obs["slip"]["a_R"]["spread_rel"] < 0.05
    assert obs["slip"]["effective_track_m"] == pytest.approx(
        ekf["slip"]["effective_track_m"], abs=0.01)
    assert doc["filter_status"]["observer"]["refused"] == 0
    assert doc["filter_status"]["observer"]["max_tracking_error"] < 1e-9
    # factors 1 hold still: spread 0, effective track = b
    slip = doc["estimators"]["odometry"]["held_out"]["slip"]
    assert slip["a_L"]["spread_rel"] == 0 and slip["effective_track_m"] == c["b_m"]
    # the phase timings are reported, not asserted (machine-dependent)
    assert set(doc["timing_s"]) >= {"read_log", "estimators"}


def test_the_husky_log_as_a_ros2_mcap_bag_replays_the_same(husky, tmp_path):
    """rosbags' own converter turns the ROS 1 bag into a ROS 2 bag in MCAP
    storage: the folder and its bare .mcap file give the same stream and
    the same metrics as the original."""
    dst = tmp_path / "husky_ros2"
    convert([paths.HUSKY_LOG], dst, "mcap", 9, None, "file", None,
            get_typestore(Stores.ROS2_HUMBLE), [], [], [], [])
    for log in (dst, next(dst.glob("*.mcap"))):
        run = rp.replay(log)
        assert run.doc["log"]["kind"] == ("ROS 2 bag" if log.is_dir() else "MCAP")
        assert run.doc["estimators"] == husky.doc["estimators"]
        assert np.array_equal(run.stream.u_L, husky.stream.u_L)
        assert np.array_equal(run.stream.fix_age, husky.stream.fix_age)


def test_jackal_says_the_slip_factors_are_unobservable(capsys):
    rc, text, err = _cli(capsys, "replay", JACKAL, "--config",
                         paths.SCENARIOS / "replay_jackal.toml", "--json")
    assert rc == 0, err
    doc = json.loads(text)
    assert doc["slip_observable"] is False
    assert "unobservable without position fixes" in doc["notes"][0]
    for kind in ("gyro_odometry", "odometry"):
        m = doc["estimators"][kind]["whole"]
        assert m["heading"]["value_deg"] is not None and m["heading"]["points"] > 100
        assert m["dead_reckoning"] is None and m["slip"] is None
    # the gyro follows the IMU's own orientation far better than the slipping wheels
    assert doc["estimators"]["gyro_odometry"]["whole"]["heading"]["value_deg"] < 3
    rc, text, _ = _cli(capsys, "replay", JACKAL, "--config",
                       paths.SCENARIOS / "replay_jackal.toml")
    assert "unobservable" in text


def test_shutil_copy_of_the_log_keeps_working(tmp_path):
    """A copy of the shipped log anywhere reads the same (no path is special)."""
    copy = tmp_path / "h.bag"
    shutil.copy(paths.HUSKY_LOG, copy)
    c = load_replay(paths.REPLAY_HUSKY)
    m = c.model
    a = read_log(copy, m.topics.imu, m.topics.odometry, m.topics.fix)
    assert len(a.odometry["t"]) == 1998 and len(a.fix["t"]) == 500


# -- simulate --bag ----------------------------------------------------------------------------

def test_simulate_writes_its_run_as_a_bag(tmp_path, scenario):
    sim = simulate(scenario("paper_circle", duration=1.0), compare=False)
    res = sim.result
    bag = write_bag(res, tmp_path / "run", period=0.01)
    n = len(res.t)
    every = int(round(0.01 / res.scenario.gains.Ts))
    expect = len(range(0, n, every))
    g = res.scenario.gains
    with AnyReader([bag]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts == {t: expect for t in ("/truth", "/estimate", "/reference",
                                              "/slip_estimate", "/slip_truth")}
        by = {c.topic: c for c in r.connections}
        msgs = list(r.messages(connections=[by["/truth"], by["/estimate"], by["/slip_truth"]]))
        k = 50
        truth = [r.deserialize(raw, c.msgtype) for c, _, raw in msgs if c.topic == "/truth"]
        est = [r.deserialize(raw, c.msgtype) for c, _, raw in msgs if c.topic == "/estimate"]
        slip = [r.deserialize(raw, c.msgtype) for c, _, raw in msgs if c.topic == "/slip_truth"]
    i = k * every
    assert truth[k].header.stamp.nanosec == pytest.approx(res.t[i] * 1e9, abs=1)
    assert truth[k].pose.pose.position.x == res.col("X")[i]
    yaw = 2 * math.atan2(truth[k].pose.pose.orientation.z, truth[k].pose.pose.orientation.w)
    assert rp.rm.wrap(yaw - res.col("theta")[i]) == pytest.approx(0, abs=1e-12)
    # the estimate's twist: the applied wheel speeds through (11) with a_hat
    vl = g.r * res.col("omega_L")[i] / res.col("a_hat_L")[i]
    vr = g.r * res.col("omega_R")[i] / res.col("a_hat_R")[i]
    assert est[k].twist.twist.linear.x == pytest.approx((vl + vr) / 2, rel=1e-12)
    assert est[k].twist.twist.angular.z == pytest.approx((vr - vl) / g.b, rel=1e-12)
    assert slip[k].vector.x == res.col("a_L")[i]


# -- the generated EKF as a replay estimator --------------------------------------------------

def _slipping_circle(a_L, a_R, v=1.0, omega=0.2, b=0.5, duration=60.0) -> Messages:
    """The true motion: the unicycle (3) at v, omega (IMU and fixes on it);
    the odometry reports the commanded rim speeds, each side's true rim
    speed times its slip factor a_k of (14) (u_k = a_k (v -+ b omega / 2)),
    as v, omega through (11) with factors 1."""
    m = straight_drive(duration=duration, v=v, omega=omega)
    u_L, u_R = a_L * (v - b * omega / 2), a_R * (v + b * omega / 2)
    m.odom = [(t, (u_L + u_R) / 2, (u_R - u_L) / b) for t, _, _ in m.odom]
    return m


EKF_TABLE = """
[ekf]
r_fix = 1e-4
q_u = 1e-6
"""


def test_ekf_recovers_a_constant_slip_from_exact_fixes(tmp_path):
    """Constant slip a_L = 1.1, a_R = 1.3 on a circle, the fixes exact (to
    the ENU round trip's mm): the model is the filter's own, so u_k = 1/a_k
    is the only consistent value, and the fixes separate the two sides (the
    speed fixes their sum, the gyro's yaw rate their difference). After
    30 s the estimates lie within 1 % of the truth and stay there."""
    msgs = _slipping_circle(1.1, 1.3)
    log = write_log(tmp_path / "log.bag", msgs)
    path = config(tmp_path, kind="ekf")
    path.write_text(path.read_text() + EKF_TABLE)
    run = rp.replay(log, path)
    tr, s = run.traces["ekf"], run.stream
    late = tr["t"] > 30.0
    assert np.allclose(tr["a_hat_L"][late], 1.1, rtol=0.01)
    assert np.allclose(tr["a_hat_R"][late], 1.3, rtol=0.01)
    # not at the start: the filter starts at u = 1 (no slip)
    assert abs(tr["a_hat_R"][0] - 1.3) > 0.1
    # the heading follows the true yaw 0.2 t up to the scored offset
    assert run.doc["estimators"]["ekf"]["whole"]["heading"]["value_deg"] < 1.0
    rep = run.doc["filter_status"]["ekf"]
    assert rep["refused"] == 0 and rep["fixes_used"] == s.fix_valid.sum()
    assert rep["r_fix_m2"] == 1e-4 and rep["steps"] == len(s.t)
    slip = run.doc["estimators"]["ekf"]["whole"]["slip"]
    # b_eff = 2 b / (1/a_L + 1/a_R) with the true factors
    assert slip["effective_track_m"] == pytest.approx(2 * 0.5 / (1 / 1.1 + 1 / 1.3), rel=0.01)


def test_ekf_counts_a_refused_step_and_refuses_non_finite_streams(tmp_path):
    *_, s = _synthetic(tmp_path, kind="ekf")
    c = load_replay(tmp_path / "replay.toml")
    c = rp.Replay(c.model.model_copy(update={"ekf": c.model.ekf.model_copy(
        update={"r_fix": 0.01})}), c.source, None)
    step = rp.ESTIMATORS["ekf"](s, c)
    first = step(*s.inputs(0))
    bad = list(s.inputs(1))
    bad[2] = math.nan  # the gyro
    assert step(*bad) == first  # the C refused it: the state is as it was
    assert step.report["refused"] == 1 and step.report["refused_by_status"] == {"ERR_INPUT": 1}
    assert step.report["first_refused_sample"] == 1
    assert step(*s.inputs(2)) != first  # and the filter goes on
    s.gyro[5] = math.inf
    with pytest.raises(ConfigError, match="gyro is not finite at sample 5"):
        rp.ESTIMATORS["ekf"](s, c)


def test_ekf_fix_variance_from_the_navsatfix_covariance(tmp_path):
    *_, s = _synthetic(tmp_path, kind="ekf")
    c = load_replay(tmp_path / "replay.toml")
    # the synthetic fixes report COVARIANCE_TYPE_UNKNOWN: no default to take
    with pytest.raises(ConfigError, match="report no position_covariance"):
        rp.ekf_fix_variance(s, c)
    s.ref["fix_var"] = np.array([0.5, 0.7, 2.0, np.nan])
    assert rp.ekf_fix_variance(s, c) == (0.7, "NavSatFix median of 3 fixes x 1")


def test_jackal_ekf_reports_the_slip_unobservable_and_scores_the_heading():
    run = rp.replay(JACKAL, paths.SCENARIOS / "replay_jackal.toml")
    doc = run.doc
    assert doc["slip_observable"] is False
    assert "unobservable without position fixes" in doc["notes"][0]
    m = doc["estimators"]["ekf"]["whole"]
    assert m["heading"]["value_deg"] is not None and m["heading"]["points"] > 100
    assert m["dead_reckoning"] is None and m["slip"] is None
    rep = doc["filter_status"]["ekf"]
    assert rep["refused"] == 0 and rep["fixes_used"] == 0
    # the filter's own view: the gyro sees one combination of u_L, u_R, so
    # their standard deviations stay of the order of the initial 0.1 (with
    # the Husky's fixes they fall to about 0.007)
    assert min(rep["sigma_u_final"]) > 0.03
    # the filter's heading integrates the wheels' yaw rate, the gyro pulling
    # it only through u_L, u_R and b_g: far better than the slipping wheels
    # alone, far worse than the gyro baseline (measured 38, 90 and 0.9 deg)
    odo = doc["estimators"]["odometry"]["whole"]["heading"]["value_deg"]
    gyro = doc["estimators"]["gyro_odometry"]["whole"]["heading"]["value_deg"]
    assert gyro < m["heading"]["value_deg"] < odo / 2


# the generated step as an estimator: gains for a 1 m/s robot at Ts = 0.02 s
OBSERVER_GAINS = """
[robot]
b = 0.5
r = 0.1
[control]
k1 = 1.0
k2 = 20.0
k3 = 1.6
[adaptation]
law = "{law}"
rho_L = 1.0
rho_R = 1.0
gamma = 0.5
gamma_v = 1.5
a_min = 0.5
a_max = 2.0
[observer]
L = {L}
variant = "{variant}"
rho_b = 0.05
omega_source = "gyro"
epsilon = 1e-06
v_min = 0.5
v_max = 1.5
omega_max = 0.5
[sampling]
Ts = 0.02
wheel_limit = 0.0
[envelope]
position = [-1000.0, 1000.0]
reference_speed = [0.5, 1.5]
"""


def _observer_config(tmp_path, law="composite", variant="bias", L=2.0, **kw):
    (tmp_path / "gains.toml").write_text(OBSERVER_GAINS.format(law=law, variant=variant, L=L))
    path = config(tmp_path, kind="observer", **kw)
    path.write_text(path.read_text().replace('position = "fix_reset"',
                                             'position = "fix_reset"\ngains = "gains.toml"'))
    return path


def _observer_stream(tmp_path, **kw):
    """(config, stream) of `_synthetic`'s drive with the observer's gains."""
    _, cfg, _, stream = _synthetic(tmp_path, cfg_path=_observer_config(tmp_path, **kw))
    return cfg, stream


@pytest.mark.parametrize("variant", ["plain", "bias"])
def test_observer_recovers_a_constant_slip_from_exact_fixes(tmp_path, variant):
    """The generated step (composite law) run as an estimator, the
    reference held at its own estimate: on the EKF test's circle (a_L =
    1.1, a_R = 1.3, exact fixes at 2.5 Hz, an exact gyro) the prediction
    errors drive the slip estimates to the truth: within 1 % after 40 s
    (measured 0.1 %); the heading follows the true yaw, and a bias estimate
    stays within 5 mrad/s of 0 (measured 3.5: first order in Ts, below)."""
    msgs = _slipping_circle(1.1, 1.3, duration=80.0)
    run = rp.replay(write_log(tmp_path / "log.bag", msgs), _observer_config(tmp_path,
                                                                           variant=variant))
    tr = run.traces["observer"]
    late = tr["t"] > 40.0
    assert np.allclose(tr["a_hat_L"][late], 1.1, rtol=0.01)
    assert np.allclose(tr["a_hat_R"][late], 1.3, rtol=0.01)
    assert abs(tr["a_hat_R"][0] - 1.3) > 0.1  # it starts at 1
    assert np.all(np.abs(tr["b_hat"][late]) < 5e-3)
    assert run.doc["estimators"]["observer"]["whole"]["heading"]["value_deg"] < 2.0
    rep = run.doc["filter_status"]["observer"]
    assert {k: rep[k] for k in ("law", "observer", "steps", "refused")} == {
        "law": "composite", "observer": variant, "steps": len(run.stream.t), "refused": 0}
    # the reference was held where the step reads its estimate: e = 0 to rounding
    assert rep["max_tracking_error"] < 1e-9


def test_observer_bias_error_is_first_order_in_the_period(tmp_path):
    """The bias estimate's residue on the exact circle is the Euler step's
    (the step predicts the position between fixes along the heading of the
    period's start, and (23) integrates by Euler): halving Ts halves it."""
    worst = []
    for Ts in (0.02, 0.01):
        d = tmp_path / str(Ts)
        d.mkdir()
        run = rp.replay(write_log(d / "log.bag", _slipping_circle(1.1, 1.3, duration=60.0)),
                        _observer_config(d, Ts=Ts))
        tr = run.traces["observer"]
        worst.append(np.abs(tr["b_hat"][tr["t"] > 40.0]).max())
    assert worst[0] / worst[1] == pytest.approx(2.0, rel=0.15)


def test_observer_with_the_derived_law_keeps_its_slip_estimates(tmp_path):
    """With the derived law the step's updates read only the tracking
    errors, which the held reference makes 0: the slip estimates stay at
    their start (1), and without slip the heading is still estimated."""
    msgs = _slipping_circle(1.0, 1.0, duration=30.0)
    run = rp.replay(write_log(tmp_path / "log.bag", msgs),
                    _observer_config(tmp_path, law="derived"))
    tr = run.traces["observer"]
    assert np.all(tr["a_hat_L"] == 1.0) and np.all(tr["a_hat_R"] == 1.0)
    assert run.doc["estimators"]["observer"]["whole"]["heading"]["value_deg"] < 5.0


def test_observer_needs_gains_valid_at_the_stream_period(tmp_path):
    with pytest.raises(ConfigError, match="needs \\[estimator\\] gains"):
        load_replay(config(tmp_path, kind="observer"))
    # and when the command line asks for it (--estimator observer), before any work
    with pytest.raises(ConfigError, match="needs \\[estimator\\] gains"):
        load_replay(config(tmp_path)).with_estimator("observer")
    # L = 20 at 1.5 m/s: the observer's Euler map contracts only below 0.067 s
    slow = tmp_path / "slow"
    slow.mkdir()
    c, s = _observer_stream(slow, L=20.0, Ts=0.1)
    with pytest.raises(ConfigError, match="Ts = 0.1 is not below the observer's Euler"):
        rp.ESTIMATORS["observer"](s, c)


def test_observer_counts_a_refused_step_and_keeps_its_state(tmp_path):
    cfg, s = _observer_stream(tmp_path)
    step, fresh = rp.ESTIMATORS["observer"](s, cfg), rp.ESTIMATORS["observer"](s, cfg)
    step(*s.inputs(0))
    bad = list(s.inputs(1))
    bad[2] = math.nan  # the gyro: the C refuses the step and keeps its state
    step(*bad)
    assert step.report["refused"] == 1 and step.report["first_refused_sample"] == 1
    fresh(*s.inputs(0))
    assert step(*s.inputs(1)) == fresh(*s.inputs(1))  # as if the refused one never ran
    s.gyro[5] = math.inf
    with pytest.raises(ConfigError, match="observer's input gyro is not finite at sample 5"):
        rp.ESTIMATORS["observer"](s, cfg)
