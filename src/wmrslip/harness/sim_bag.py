"""A simulated run as a ROS 2 bag in MCAP storage (`wmrslip simulate
--bag`), so Foxglove, PlotJuggler and rviz open it without conversion."""

from pathlib import Path

import numpy as np

from wmrslip.harness.bias import bias_estimate, bias_series
from wmrslip.harness.logs import BagSeries, write_run_bag

BAG_PERIOD = 0.01  # s: the default spacing of the bag's messages (100 Hz)


def write_bag(res, path: Path, period: float = BAG_PERIOD) -> Path:
    """One message per `period` (every sample when it is not above Ts) on:
    /truth (nav_msgs/Odometry: the true pose, the true v, omega), /estimate
    (the measured position with the heading estimate of (23); v, omega of
    the applied wheel speeds through (11) with the estimated factors),
    /reference ((5)), /slip_estimate and /slip_truth
    (geometry_msgs/Vector3Stamped: a_L, a_R and the gyro bias)."""
    sc = res.scenario
    g = sc.gains
    t = res.t
    k = np.arange(0, len(t), max(1, int(round(period / g.Ts))))

    def col(name):
        return res.col(name)[k]

    vl, vr = g.r * col("omega_L") / col("a_hat_L"), g.r * col("omega_R") / col("a_hat_R")
    th_hat = np.arctan2(col("sin_theta_hat"), col("cos_theta_hat"))
    biased = g.variant == "bias"
    b_hat = bias_estimate(res)[k] if biased else np.zeros(k.size)
    b_true = bias_series(sc)[: len(t)][k] if (biased or sc.noise["gyro_bias"]
                                              or sc.noise["gyro_bias_walk"]) \
        else np.zeros(k.size)
    series = [BagSeries("/truth", t[k], (col("X"), col("Y"), col("theta"), col("v_true"),
                                         col("omega_true"))),
              BagSeries("/estimate", t[k], (col("X_meas"), col("Y_meas"), th_hat,
                                            (vl + vr) / 2, (vr - vl) / g.b)),
              BagSeries("/reference", t[k], (col("x_ref"), col("y_ref"), col("theta_ref"),
                                             col("v_ref"), col("omega_ref"))),
              BagSeries("/slip_estimate", t[k], (col("a_hat_L"), col("a_hat_R"), b_hat),
                        vector=True),
              BagSeries("/slip_truth", t[k], (col("a_L"), col("a_R"), b_true), vector=True)]
    return write_run_bag(path, series)
