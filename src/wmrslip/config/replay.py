"""Replay configuration files (TOML): which topics of a recorded log hold
which sensor, the robot's track width, how the IMU is mounted, each
sensor's delay, how fixes become local metric positions, the estimator and
its sample period, and the windows the metrics score.

The model is `ReplayFile` (strict, like every file kind: unknown keys,
missing keys, wrong types and out-of-range values are one-line
`ConfigError`s naming the file and the key). `load_replay(path)` returns the
checked `Replay`; a gains file it names is read and checked on load too.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from wmrslip.config.base import (
    Interval,
    Number,
    StrictModel,
    Text,
    load_model,
    read_toml,
)
from wmrslip.config.conditions import require_valid_gains
from wmrslip.config.ekf import SwitchBiasFixWindow, SwitchVarianceBias
from wmrslip.config.gains import Gains, load_gains
from wmrslip.program.ekf import FIX_GATE, Detector

# The estimators `run_estimator` can run (wmrslip.harness.replay.ESTIMATORS
# holds their functions). "odometry" and "gyro_odometry" are baselines, not
# the paper's observer; "ekf" is the generated extended Kalman filter
# (wmr_ekf.c, tuned by [ekf]); "observer" the generated step (wmr.c: the
# paper's observer (23), the gains file's update law and observer variant)
# run as an estimator (see docs/replay.md).
ESTIMATOR_KINDS = ("odometry", "gyro_odometry", "ekf", "observer")
MAX_DELAY = 5.0            # s, per sensor
MAX_WINDOWS = 16
_DETECTOR = Detector()
TOPIC = r"^/[A-Za-z0-9_/~]{0,255}$"


def Topic(description: str):  # noqa: N802 (a type factory)
    return Annotated[str, Field(description=description, pattern=TOPIC)]


class Topics(StrictModel):
    imu: Topic("sensor_msgs/Imu topic: yaw rate (and the orientation's yaw, the heading "
               "reference)")
    odometry: Topic("nav_msgs/Odometry topic of the wheel odometry: its twist's v and omega "
                    "are taken as the commanded rim speeds")
    fix: Topic("sensor_msgs/NavSatFix topic of the position fixes") | Literal[""] = Field(
        "", description="sensor_msgs/NavSatFix topic of the position fixes; \"\" when the log "
        "has none (the slip factors are then unobservable)")
    wheels: Topic("sensor_msgs/JointState topic") | Literal[""] = Field(
        "", description="sensor_msgs/JointState topic of the wheel joints' speeds (rad/s), "
        "read when [robot] wheel_speeds = \"joint_states\"")


JointNames = Annotated[list[Annotated[str, Field(min_length=1, max_length=256)]],
                      Field(max_length=16)]


class Robot(StrictModel):
    wheel_speeds: Literal["odometry", "joint_states"] = Field(
        "odometry", description="where the commanded rim speeds come from: \"odometry\": the "
        "odometry's own v and omega, u_R, u_L = v +- odometry_b omega / 2 (through (11) with "
        "factors 1); \"joint_states\": u_k = r omega_k, omega_k the mean speed of a side's wheel "
        "joints on [topics] wheels")
    b: Number("track width in m of (4): the width the estimators' kinematics turn with "
              "(a skid-steer robot's effective track, wider than its geometric one)",
              gt=0, le=10)
    odometry_b: Number("track width in m the odometry's omega was computed with (its "
                       "controller's wheel separation times any multiplier): u_R - u_L = "
                       "odometry_b omega; absent: b", gt=0, le=10) | None = None
    r: Number("wheel radius in m: rim speed = r x the wheel joints' speed", gt=0, le=5)
    left_joints: JointNames = Field(default_factory=list, description="names of the left "
                                    "wheels' joints (joint_states)")
    right_joints: JointNames = Field(default_factory=list, description="names of the right "
                                     "wheels' joints (joint_states)")

    @model_validator(mode="after")
    def _joints(self):
        if self.wheel_speeds == "joint_states" and not (self.left_joints and self.right_joints):
            raise ValueError("wheel_speeds = \"joint_states\" needs left_joints and "
                             "right_joints")
        if self.wheel_speeds == "joint_states" and self.odometry_b is not None:
            raise ValueError("odometry_b converts the odometry's omega; wheel_speeds = "
                             "\"joint_states\" reads the rim speeds from the joints")
        return self

    @property
    def rim_b(self) -> float:
        """The width converting the odometry's omega into u_R - u_L."""
        return self.b if self.odometry_b is None else self.odometry_b


class Imu(StrictModel):
    yaw_rate: Literal["orientation", "mounting"] = Field(
        "orientation", description="\"orientation\": the world-z component of the angular "
        "velocity rotated by the message's orientation quaternion; \"mounting\": the base-z "
        "component of the angular velocity rotated by mounting_rpy")
    mounting_rpy: list[Annotated[float, Field(ge=-360, le=360)]] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3,
        description="roll, pitch, yaw in degrees of the IMU frame in the robot frame "
        "(used when yaw_rate = \"mounting\")")


class Delays(StrictModel):
    """How late each sensor's header stamp is against the instant it
    measured (s): odometry and gyro are placed at stamp - delay, a fix's
    delay adds to its age."""
    imu: Number("delay of the IMU's stamps in s", ge=-MAX_DELAY, le=MAX_DELAY) = 0.0
    odometry: Number("delay of the odometry's stamps in s", ge=-MAX_DELAY, le=MAX_DELAY) = 0.0
    fix: Number("delay of the fixes' stamps in s (adds to their age)", ge=0,
                le=MAX_DELAY) = 0.0
    wheels: Number("delay of the wheel joints' stamps in s", ge=-MAX_DELAY,
                   le=MAX_DELAY) = 0.0


class Fix(StrictModel):
    origin: Literal["first"] | list[float] = Field(
        "first", description="origin of the local ENU frame (pymap3d.geodetic2enu): "
        "\"first\" (the first valid fix) or [latitude deg, longitude deg, altitude m]")
    min_status: int = Field(0, ge=-1, le=2, description="NavSatStatus.status a fix needs to "
                            "count (-1 no fix, 0 fix, 1 SBAS, 2 GBAS)")

    @model_validator(mode="after")
    def _origin(self):
        o = self.origin
        if isinstance(o, list):
            if len(o) != 3:
                raise ValueError(f"origin: expected [latitude, longitude, altitude], got {o}")
            if not (-90 <= o[0] <= 90 and -180 <= o[1] <= 180 and -1e4 <= o[2] <= 1e5):
                raise ValueError(f"origin: latitude, longitude or altitude out of range: {o}")
        return self


class Estimator(StrictModel):
    kind: Literal[ESTIMATOR_KINDS] = Field(  # type: ignore[valid-type]
        description="the estimator whose trace is written: \"odometry\" (baseline: the "
        "wheel odometry dead-reckoned), \"gyro_odometry\" (baseline: heading from the "
        "bias-removed gyro, speed from the odometry), \"ekf\" (the generated extended "
        "Kalman filter, tuned by [ekf]), \"observer\" (the generated step of the gains "
        "file: the observer (23), its update law and observer variant, run with the "
        "reference held at its own estimate)")
    Ts: Number("the estimator's sample period in s (the stream's grid)", gt=0, le=1)
    gains: Text("gains file of the generated estimator, relative to this file (\"\": "
                "none; the baselines have no gains)") = ""
    gyro_bias: Number("gyro bias in rad/s removed by gyro_odometry (b_hat of its trace); "
                      "the ekf's initial b_g", ge=-1, le=1) = 0.0
    initial_heading: Literal["fix_alignment"] | Annotated[float, Field(ge=-360, le=360)] = \
        Field("fix_alignment", description="the baselines' initial heading: degrees "
              "(ENU, from east, counter-clockwise), or \"fix_alignment\": the rotation "
              "that best aligns the dead-reckoned track with the fixes over the first "
              "align_distance metres (the ekf's initial theta, from the gyro's track)")
    position: Literal["fix_reset", "dead_reckoning"] = Field(
        "fix_reset", description="the baselines' position: \"fix_reset\": each fix, "
        "propagated by its age, replaces it, dead-reckoned in between; "
        "\"dead_reckoning\": from the first fix on, never corrected")
    align_distance: Number("distance in m over which fix_alignment aligns", gt=0,
                           le=1000) = 10.0


class Ekf(StrictModel):
    """The tuning of the generated extended Kalman filter (wmr_ekf.c): its
    process densities, measurement variances, fix gate and initial
    covariance. The state is (X, Y, theta, u_L, u_R, b_g), u_k = 1/a_k of
    (14)."""
    real: Literal["double", "float"] = Field(
        "double", description="the generated C's real type the replay runs")
    q_pose: Number("m^2/s and rad^2/s: density of unmodelled motion on X, Y, theta", ge=0,
                   le=100) = 1e-4
    q_u: Number("1/s: density of the random walk of u_L, u_R (how fast slip may change)",
                ge=0, le=10) = 1e-3
    q_b: Number("(rad/s)^2/s: density of the gyro bias walk", ge=0, le=1) = 1e-8
    r_fix: Literal["navsatfix"] | Annotated[float, Field(gt=0, le=1e4)] = Field(
        "navsatfix", description="m^2: variance of a fix per axis, or \"navsatfix\": the "
        "median over the log's fixes of the mean of the east and north diagonal of their "
        "NavSatFix position_covariance (times r_fix_scale; the log must report one)")
    r_fix_scale: Number("factor on the NavSatFix variances when r_fix = \"navsatfix\"",
                        gt=0, le=1e4) = 1.0
    r_gyro: Number("(rad/s)^2: variance of a gyro reading (one per sample; the held reading "
                   "of a slower IMU repeats, so larger than the sensor's own)", gt=0,
                   le=10) = 2.5e-5
    gate: Number("a fix whose normalised innovation squared exceeds it is not used (chi^2, "
                 "2 dof; the default is its 0.999-quantile)", gt=0, le=1e6) = FIX_GATE
    switch_variance_bias: SwitchVarianceBias = _DETECTOR.variance_bias
    switch_bias_fix_window: SwitchBiasFixWindow = _DETECTOR.bias_fix_window
    var0_position: Number("m^2: initial variance of X, Y (the state starts at the first fix)",
                          gt=0, le=1e8) = 4.0
    var0_theta: Number("rad^2: initial variance of theta (it starts at [estimator] "
                       "initial_heading)", gt=0, le=100) = 0.05
    var0_u: Number("initial variance of u_L, u_R (they start at 1: no slip)", gt=0,
                   le=10) = 0.01
    var0_b: Number("(rad/s)^2: initial variance of b_g (it starts at [estimator] gyro_bias)",
                   gt=0, le=1) = 1e-4


class Evaluation(StrictModel):
    windows: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,32}$")],
                  Interval("[start, end] in s after the log's start", strict=True, ge=0,
                           le=1e7)] = Field(
        default_factory=lambda: {"whole": [0.0, 1e7]}, min_length=1, max_length=MAX_WINDOWS,
        description="named windows [start, end] (s) the metrics score, each clipped to the "
        "log")
    baselines: list[Literal[ESTIMATOR_KINDS]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: ["odometry"], max_length=len(ESTIMATOR_KINDS),
        description="estimators run beside [estimator].kind and scored the same way")


class ReplayFile(StrictModel):
    """A replay: topics, robot, IMU mounting, delays, fixes, estimator, the
    ekf's tuning, windows."""

    name: Text("configuration name", max_length=200)
    description: Text("one line about the log", max_length=2000) = ""
    topics: Topics
    robot: Robot
    imu: Imu = Imu()
    delays: Delays = Delays()
    fix: Fix = Fix()
    estimator: Estimator
    ekf: Ekf = Ekf()
    evaluation: Evaluation = Evaluation()

    @model_validator(mode="after")
    def _observer_gains(self):
        if "observer" in (self.estimator.kind, *self.evaluation.baselines) and \
                not self.estimator.gains:
            raise ValueError("the estimator \"observer\" (the generated step) needs "
                             "[estimator] gains")
        return self

    @model_validator(mode="after")
    def _wheels_topic(self):
        if self.robot.wheel_speeds == "joint_states" and not self.topics.wheels:
            raise ValueError("[robot] wheel_speeds = \"joint_states\" needs [topics] wheels")
        return self


@dataclass(frozen=True)
class Replay:
    """A checked replay configuration (`model` holds every value)."""
    model: ReplayFile
    source: str
    gains: Gains | None

    def with_estimator(self, kind: str) -> "Replay":
        """The same configuration with another [estimator].kind, checked as
        a file is (its kind one of ESTIMATOR_KINDS; "observer" with gains)."""
        data = self.model.model_dump()
        data["estimator"]["kind"] = kind
        return Replay(load_model(ReplayFile, data, self.source), self.source, self.gains)


def validate_replay(data, source: str, base_dir: Path) -> Replay:
    model = load_model(ReplayFile, data, source)
    gains = None
    if model.estimator.gains:
        path = base_dir / model.estimator.gains
        gains = load_gains(path)
        require_valid_gains(gains, str(path), sample_period=False)
    return Replay(model, source, gains)


def load_replay(path: str | Path) -> Replay:
    path = Path(path)
    return validate_replay(read_toml(path), path.name, path.parent)
