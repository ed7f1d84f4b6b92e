"""Metrics on synthetic signals with known answers."""

import numpy as np

from wmrslip.harness.metrics import (
    SettleSpec,
    error_norm,
    reentry_time,
    settling_time,
    switch_indices,
    tracking_errors,
    wrap,
)


def test_error_norm():
    assert error_norm(np.array(3.0), np.array(0.0), np.array(0.0)) == np.sqrt(3.0)


def test_tracking_errors_frame():
    # Robot at the origin heading +y; reference 1 m ahead: e1 = 1, e2 = 0 (8).
    e1, e2, e3 = tracking_errors(0.0, 1.0, np.pi / 2, 0.0, 0.0, np.pi / 2)
    assert np.isclose(e1, 1.0) and np.isclose(e2, 0.0) and np.isclose(e3, 0.0)
    e1, e2, _ = tracking_errors(-1.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2)  # reference to the left
    assert np.isclose(e1, 0.0) and np.isclose(e2, 1.0)
    assert np.isclose(wrap(3 * np.pi / 2), -np.pi / 2)


def test_settling_time_exponential():
    t = np.arange(0, 10, 0.001)
    y = np.exp(-t)  # below 3 % of y(0) from t = ln(1/0.03) = 3.5066 s
    ts = settling_time(t, y, SettleSpec(rel=0.03, floor=0.0))
    assert abs(ts - np.log(1 / 0.03)) < 2e-3
    # The floor dominates when it exceeds 3 % of the initial value.
    ts = settling_time(t, y, SettleSpec(rel=0.03, floor=0.1))
    assert abs(ts - np.log(10)) < 2e-3


def test_settling_time_never_and_window():
    t = np.arange(0, 10, 0.01)
    y = 1 + 0 * t
    assert settling_time(t, y) is None
    y = np.where(t < 5, np.exp(-3 * t), 1.0)  # a later jump outside the window
    assert settling_time(t, y, SettleSpec(0.03, 0.0), end=5.0) < 1.2
    assert settling_time(t, y, SettleSpec(0.03, 0.0)) is None


def test_reentry_and_switches():
    t = np.arange(0, 4, 0.01)
    true = np.vstack([np.full_like(t, 1.5), np.full_like(t, 2.0)])
    est = np.vstack([1.5 - 0.5 * np.exp(-t), 2.0 + 0 * t])  # within 2 % of 1.5 after ln(50/3)
    r = reentry_time(t, est, true, 0.02)
    assert abs(r - np.log(0.5 / 0.03)) < 0.011
    assert reentry_time(t, est + 1, true, 0.02) is None
    assert switch_indices([1, 1, 1.5, 1.5, 1], [1, 1, 1, 2, 2]) == [2, 3, 4]


def test_sweep_classes_follow_the_verdict_rule():
    """One rule (metrics.converged) for the verdict and the sweep classes:
    settled and final ||e|| <= bound; an unsettled or lost run is not."""
    from types import SimpleNamespace

    from wmrslip.harness import metrics, sweep

    for ts, final, want in ((3.0, 0.01, True), (3.0, 0.2, False), (None, 0.01, False),
                            (3.0, 0.05, True)):
        m = {"settling_time": ts, "error_norm_final": final}
        assert metrics.converged(m, 0.05) is want
        ok = SimpleNamespace(completed=True, stop_reason=0, metrics=m)
        assert (metrics.verdict(ok, m, 0.05) == "converged") is want
        assert sweep.classify(ok, 0.05) == ("converged" if want else "bounded")
    stopped = SimpleNamespace(stop_reason=1, metrics={"settling_time": 3.0,
                                                      "error_norm_final": 0.0})
    assert sweep.classify(stopped, 0.05) == "diverged"
