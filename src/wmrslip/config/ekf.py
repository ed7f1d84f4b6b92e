"""The [ekf] table of a scenario: the tuning of the generated extended
Kalman filter (wmr_ekf.c) when `[run] estimator = "ekf"` feeds the control
law with its estimates instead of the heading observer (23) and the update
law (certainty equivalence; harness/csrc/batch.c, `controller_step`).

The defaults are `program.ekf.Noise` and `program.ekf.Detector`: the
random-walk slip density that, with the switch detector, follows a switch
within about 2 s at 2 cm / 10 Hz. The measurement variances default to the
scenario's own sensors ("sensor": [noise] xy_std^2 per axis and gyro_std^2,
each at least its floor: a filter told that a sensor is perfect divides by
zero, and the engine's noise-free runs still round)."""

from typing import Annotated, Literal

from pydantic import Field

from wmrslip.config.base import Number, StrictModel
from wmrslip.program.ekf import FIX_GATE, Detector, Noise

# What feeds the control law its heading and slip estimates ([run] estimator):
# the step's own observer (23) and update law, or the generated EKF.
ESTIMATORS = ("observer", "ekf")
# The smallest variances "sensor" gives: (1 mm)^2 per fix axis, (1 mrad/s)^2 per gyro reading.
R_FIX_FLOOR = 1e-6
R_GYRO_FLOOR = 1e-6

_NOISE, _DETECTOR = Noise(), Detector()
SensorOr = lambda desc, hi: (  # noqa: E731
    Literal["sensor"] | Annotated[float, Field(gt=0, le=hi, description=desc)])
# The bias's widening on an alarm (`program.ekf.Detector`), in [ekf] here and in a replay's.
SwitchVarianceBias = Number("(rad/s)^2: added to the variance of b_g when the switch "
                            "detector alarms within switch_bias_fix_window of a fix (the "
                            "gyro's jump is shared between the slip and the bias)", ge=0, le=1)
SwitchBiasFixWindow = Number("s: the bias is widened only within it of the last fix, gated "
                             "or not (only fixes pull a widened bias back; 0: never)", ge=0,
                             le=1e3)


class EkfTuning(StrictModel):
    """Process densities, measurement variances, the fix gate, the switch
    detector and the initial covariance of the EKF (state X, Y, theta, u_L,
    u_R, b_g; u_k = 1/a_k of (14))."""
    q_pose: Number("m^2/s and rad^2/s: density of unmodelled motion on X, Y, theta", ge=0,
                   le=100) = _NOISE.q_pose
    q_u: Number("1/s: density of the random walk of u_L, u_R (how fast slip may change)",
                ge=0, le=10) = _NOISE.q_u
    q_b: Number("(rad/s)^2/s: density of the gyro bias walk", ge=0, le=1) = _NOISE.q_b
    r_fix: SensorOr("m^2: variance of a fix per axis", 1e4) = Field(
        "sensor", description="m^2: variance of a fix per axis, or \"sensor\": [noise] xy_std^2 "
        f"(at least {R_FIX_FLOOR:g})")
    r_gyro: SensorOr("(rad/s)^2: variance of a gyro reading", 10) = Field(
        "sensor", description="(rad/s)^2: variance of a gyro reading, or \"sensor\": [noise] "
        f"gyro_std^2 (at least {R_GYRO_FLOOR:g})")
    gate_fix: Number("a fix whose normalised innovation squared exceeds it is not used "
                     "(chi^2, 2 dof; the default is its 0.999-quantile)", gt=0,
                     le=1e6) = FIX_GATE
    switch_variance: Number("added to the variances of u_L, u_R when the switch detector "
                            "alarms (0: no detector)", ge=0, le=10) = _DETECTOR.variance
    switch_refractory: Number("s: no second detection within it", ge=0,
                              le=1e3) = _DETECTOR.refractory
    switch_gate_gyro: Number("gyro NIS that alarms the detector (chi^2, 1 dof)", gt=0,
                             le=1e6) = _DETECTOR.gate_gyro
    switch_gate_fix: Number("fix NIS that, twice in a row, alarms the detector (chi^2, 2 dof)",
                            gt=0, le=1e6) = _DETECTOR.gate_fix
    switch_variance_position: Number("m^2: added to the variances of X, Y when the fixes "
                                     "alarm the detector (the fix gate's lock-out)", ge=0,
                                     le=1e4) = _DETECTOR.variance_position
    switch_variance_heading: Number("rad^2: added to the variance of theta when the fixes "
                                    "alarm the detector", ge=0,
                                    le=100) = _DETECTOR.variance_heading
    switch_variance_bias: SwitchVarianceBias = _DETECTOR.variance_bias
    switch_bias_fix_window: SwitchBiasFixWindow = _DETECTOR.bias_fix_window
    var_position: Number("m^2: initial variance of X, Y (they start at the initial pose)",
                         gt=0, le=1e8) = 4e-4
    var_theta: Number("rad^2: initial variance of theta (it starts at the heading guess)",
                      gt=0, le=100) = 0.1
    var_u: Number("initial variance of u_L, u_R (they start at 1 / [initial] a_hat)", gt=0,
                  le=10) = 0.1
    var_b: Number("(rad/s)^2: initial variance of b_g (it starts at 0)", gt=0,
                  le=1) = 2.5e-3


def engine_settings(tuning: dict, xy_std: float, gyro_std: float) -> dict[str, float]:
    """The engine's EKF settings (engine_abi.EKF_FIELDS) of a run whose
    sensors have these noise levels: "sensor" resolved against them."""
    out = dict(tuning)
    if out["r_fix"] == "sensor":
        out["r_fix"] = max(xy_std ** 2, R_FIX_FLOOR)
    if out["r_gyro"] == "sensor":
        out["r_gyro"] = max(gyro_std ** 2, R_GYRO_FLOOR)
    return {k: float(v) for k, v in out.items()}
