"""The batch engine's interface (csrc/batch.c), in one place: the columns
of the arrays it reads and writes, and the ctypes mirrors of its structs.
The loader (`clib`), the engine wrapper (`batch`) and the loop (`sim`) all
import it; `clib.load` checks every size, every field's name, offset and
size (batch.c's offsetof tables) and the trace columns against the C on load.
"""

import ctypes

from wmrslip.config.ekf import ESTIMATORS as _ESTIMATOR_NAMES

# Reference columns passed to C, in batch.c's R_* order.
REF_COLUMNS = ("x_ref", "y_ref", "cos_theta_ref", "sin_theta_ref", "v_ref", "omega_ref",
               "theta_ref")
SLIP_MODES = {"time": 0, "distance": 1, "patches": 2}
SEG_COLUMNS = ("time", "a_L", "a_R", "peak_error_norm", "estimate_reentry_delay",
               "steady_samples", "steady_slip_rms", "steady_wheel_std", "steady_position_rms")
# Segment rows kept per run of a sweep when the schedule does not bound them
# (periodic patches): the rest are counted, not stored.
PATCH_SEGMENTS = 4096


class Config(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int64), ("Ts", ctypes.c_double), ("settle_rel", ctypes.c_double),
                ("settle_floor", ctypes.c_double), ("estimate_band", ctypes.c_double),
                ("seg_capacity", ctypes.c_int64), ("heading_metrics", ctypes.c_int64),
                ("block", ctypes.c_int64), ("steady_len", ctypes.c_int64),
                ("steady_after", ctypes.c_int64)]


# The fix stream's fields of a run (scenario [sensors]), in RunStruct order.
SENSOR_FIELDS = ("fix_rate", "fix_latency", "fix_phase", "outage_period", "outage_length",
                 "outage_start", "outlier_share", "outlier_size")


# The estimators the engine can feed the control law with (RunStruct.estimator).
ESTIMATORS = {name: i for i, name in enumerate(_ESTIMATOR_NAMES)}
# The EKF's settings of a run, in RunStruct order (ekf_<name>): wmr_ekf_params
# without b, r (the step's), then wmr_ekf_init's initial variances.
EKF_FIELDS = ("q_pose", "q_u", "q_b", "r_fix", "r_gyro", "gate_fix", "switch_variance",
              "switch_refractory", "switch_gate_gyro", "switch_gate_fix",
              "switch_variance_position", "switch_variance_heading", "switch_variance_bias",
              "switch_bias_fix_window", "var_position", "var_theta", "var_u", "var_b")


class RunStruct(ctypes.Structure):
    _fields_ = ([(n, ctypes.c_double) for n in (
        "X0", "Y0", "theta0", "heading_guess", "a_hat_L0", "a_hat_R0", "divergence_bound",
        "xy_std", "gyro_std", "gyro_bias", "gyro_bias_walk")]
        + [("noise_seed", ctypes.c_uint64)]
        + [(n, ctypes.c_double) for n in SENSOR_FIELDS]
        + [("slip_mode", ctypes.c_int32),
           ("slip_count", ctypes.c_int32), ("slip_first", ctypes.c_int64)]
        + [(n, ctypes.c_double) for n in (
            "sand_spacing", "sand_length", "sand_offset", "sand_a_L", "sand_a_R")]
        + [("estimator", ctypes.c_int32)]
        + [(f"ekf_{n}", ctypes.c_double) for n in EKF_FIELDS])


class MetricsStruct(ctypes.Structure):
    _fields_ = ([("stop_reason", ctypes.c_int32), ("last_status", ctypes.c_int32),
                 ("samples", ctypes.c_int64)]
                + [(n, ctypes.c_double) for n in (
                    "error_norm_initial", "error_norm_final", "error_norm_max", "rms_over_run",
                    "rms_last_10pct", "settling_time", "settling_window_end", "e1_final",
                    "e2_final", "e3_final", "a_L_error_final", "a_R_error_final", "wheel_peak",
                    "time_at_limit", "heading_initial", "heading_max", "heading_final",
                    "heading_rms")]
                + [("segments", ctypes.c_int64), ("segments_not_reentered", ctypes.c_int64),
                   ("steady_samples", ctypes.c_int64)]
                + [(n, ctypes.c_double) for n in (
                    "steady_slip_rms", "steady_wheel_std", "steady_position_rms",
                    "rms_position_after_settling")]
                + [(n, ctypes.c_int64) for n in (
                    "fixes_delivered", "fixes_outliers", "outlier_bound_hits")]
                + [("outage_position_max", ctypes.c_double)])


class LayoutField(ctypes.Structure):
    """csrc/batch.c's wmr_batch_field: a struct member's name, offset, size."""
    _fields_ = [("name", ctypes.c_char_p), ("offset", ctypes.c_int32), ("size", ctypes.c_int32)]


# wmr_batch_layout(i) describes LAYOUT[i].
LAYOUT = (Config, RunStruct, MetricsStruct)


def layout_mismatch(c, which: int, cls: type[ctypes.Structure]) -> str | None:
    """Where C's table `which` and the ctypes mirror `cls` first disagree
    (name, offset or size of a field, or the field count), else None."""
    p, ours = c.wmr_batch_layout(which), [(n, getattr(cls, n).offset, getattr(cls, n).size)
                                            for n, _ in cls._fields_]
    theirs, i = [], 0
    while p[i].name is not None:
        theirs.append((p[i].name.decode(), p[i].offset, p[i].size))
        i += 1
    for k, (a, b) in enumerate(zip(theirs, ours, strict=False)):  # then the count
        if a != b:
            return f"{cls.__name__} field {k}: C has {a}, Python {b}"
    if len(theirs) != len(ours):
        return f"{cls.__name__}: C has {len(theirs)} fields, Python {len(ours)}"
    return None



# Columns the loop writes for each sample k (row k: the state at t_k, what the
# step computed from it, and the true slip/velocities over [t_k, t_k + Ts)).
# csrc/batch.c writes the same columns in the same order (checked by name on load).
TRACE_COLUMNS = (
    "X", "Y", "theta", "distance", "X_meas", "Y_meas", "fix_valid", "fix_age", "fix_outlier",
    "omega_gyro", "a_L", "a_R",
    "omega_L", "omega_R", "v_cmd", "omega_cmd", "e1_hat", "e2_hat", "sin_e3_hat", "cos_e3_hat",
    "cos_theta_hat", "sin_theta_hat", "a_hat_L", "a_hat_R", "prediction_error",
    "v_true", "omega_true", "status",
)
COL = {n: i for i, n in enumerate(TRACE_COLUMNS)}
