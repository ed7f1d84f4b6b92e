"""Metrics on synthetic signals with known answers."""

import numpy as np
import pytest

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
    the tracking settled, final ||e|| <= bound, AND the slip estimates
    re-entered their band in every slip segment; a run whose tracking
    settles while an estimate never re-enters is "tracking settled", not
    converged; an unsettled or lost run is neither."""
    from types import SimpleNamespace

    from wmrslip.harness import metrics, sweep

    cases = ((3.0, 0.01, 0, True, True), (3.0, 0.2, 0, False, False),
             (None, 0.01, 0, False, False), (3.0, 0.05, 0, True, True),
             (3.0, 0.01, 1, False, True), (3.0, 0.01, 4, False, True))
    for ts, final, failed, want, settled in cases:
        m = {"settling_time": ts, "error_norm_final": final,
             "segments_not_reentered": failed, "switches": [{}] * 5}
        assert metrics.converged(m, 0.05) is want
        assert metrics.tracking_settled(m, 0.05) is settled
        ok = SimpleNamespace(completed=True, stop_reason=0, metrics=m)
        assert (metrics.verdict(ok, m, 0.05) == "converged") is want
        if settled and not want:
            assert f"not re-entered in {failed} of 5" in metrics.verdict(ok, m, 0.05)
        assert sweep.classify(ok, 0.05) == ("converged" if want else "bounded")
    stopped = SimpleNamespace(stop_reason=1, metrics={"settling_time": 3.0,
                                                      "error_norm_final": 0.0,
                                                      "segments_not_reentered": 0})
    assert sweep.classify(stopped, 0.05) == "diverged"


def test_reentry_percentiles_count_a_never_as_infinitely_late():
    """The sweep's pooled re-entry time: every switch counts, a never
    re-entered one as +inf (nearest rank), so 10 % of failures make p95
    "never" (None) while p50 stays a time."""
    from wmrslip.harness.sweep import reentry_percentiles

    recs = [{"reentry_delays": [float(i) for i in range(1, 10)], "switches": 10}]
    p = reentry_percentiles(recs)
    assert p["count"] == 10 and p["p50"] == 5.0 and p["p95"] is None and p["max"] is None
    recs = [{"reentry_delays": [2.0, 1.0], "switches": 2}, {"reentry_delays": [], "switches": 0},
            {"reentry_delays": [3.0], "switches": 1}]
    assert reentry_percentiles(recs) == {"count": 3, "p50": 2.0, "p95": 3.0, "max": 3.0}
    assert reentry_percentiles([{"reentry_delays": [], "switches": 0}])["p50"] is None


def test_steady_windows_on_a_synthetic_trace():
    """The steady window of a segment is its last 10 s, none of it within 5 s
    of its start, from a multiple of 0.1 s: on a 40 s trace with a switch at
    t = 12.34 s the windows are [5.0, 12.34) and [30.0, 40.0); the figures
    are the known ones of the signals written into them."""
    from types import SimpleNamespace

    from wmrslip.harness.metrics import compute

    Ts = 0.01
    t = np.arange(4000) * Ts
    k_sw = 1234
    cols = {c: np.zeros_like(t) for c in ("X", "Y", "theta", "x_ref", "y_ref", "theta_ref",
                                          "sin_theta_hat", "status", "fix_outlier")}
    cols["fix_valid"] = np.ones_like(t)
    cols["cos_theta_hat"] = np.ones_like(t)
    a = np.where(t < 12.34 - 1e-9, 1.0, 1.5)
    cols["a_L"] = cols["a_R"] = a
    # the left estimate 1 % high everywhere, the right one exact
    cols["a_hat_L"], cols["a_hat_R"] = 1.01 * a, a.copy()
    # wheel speeds: +-0.3 alternating around 4 (std 0.3) on the left, 2 on the right
    cols["omega_L"] = 4 + 0.3 * (-1.0) ** np.arange(len(t))
    cols["omega_R"] = 2 + 0 * t
    cols["X"] = np.where(t < 1.0 - 1e-9, 1.0, 0.02)  # 1 m off for 1 s, then 2 cm
    sc = SimpleNamespace(gains=SimpleNamespace(Ts=Ts, wheel_limit=0.0, a_min=1.0, a_max=5.0),
                         sensors={"outage_period": 0.0})
    res = SimpleNamespace(scenario=sc, t=t, completed=True, col=lambda n: cols[n])
    m = compute(res)
    first, second = m["switches"]
    assert first["steady_samples"] == k_sw - 500  # from 5.0 s (10 s before 12.34 is < 5 s)
    assert second["steady_samples"] == 1000       # [30, 40): the last 10 s
    for seg in (first, second):
        # RMS over both wheels of (0.01, 0): 0.01 / sqrt(2)
        assert seg["steady_slip_rms"] == pytest.approx(0.01 / np.sqrt(2), rel=1e-12)
        assert seg["steady_wheel_std"] == pytest.approx(0.3, rel=1e-9)
        assert seg["steady_position_rms"] == pytest.approx(0.02, rel=1e-12)
    assert m["steady"]["samples"] == k_sw - 500 + 1000
    assert m["steady"]["slip_rms"] == pytest.approx(0.01 / np.sqrt(2), rel=1e-12)
    # settled at 1 s (||e|| from 1/sqrt(3) to 0.02/sqrt(3), inside 3 % of the first)
    assert m["settling_time"] == pytest.approx(1.0)
    assert m["rms_position_after_settling"] == pytest.approx(0.02, rel=1e-12)
