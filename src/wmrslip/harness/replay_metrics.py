"""The metrics of a replay on a recorded log, each exactly as docs/replay.md
defines it (numpy only; every function takes plain arrays, so each is
tested on synthetic data with a known answer).

- `heading_rms`: RMS in degrees of the heading estimate against the IMU
  orientation's yaw, offset-free (circular mean removed), on the 0.1 s grid
  of a window where the odometry speed is >= 0.2 m/s.
- `dead_reckoning`: from start fixes one second apart, the estimator's state
  (pose and slip factors) integrated forward H s through (4) with the
  odometry's rim speeds divided by the estimated factors, against the fix
  nearest t + H; median and p90, beside the same prediction with factors 1.
- `slip_spread`: the slip estimates' spread (max - min) over the last 60 s
  of a window, relative to their mean.
- `measured_lag`: the delay of the odometry's omega behind the gyro that
  best lines the two up (a diagnostic for the configured delays).
"""

import numpy as np

HEADING_GRID = 0.1          # s
MIN_SPEED = 0.2             # m/s
HORIZONS = (10.0, 30.0)     # s
START_SPACING = 1.0         # s between start fixes
TARGET_TOLERANCE = 1.0      # s: the fix nearest t + H must lie this close to it
SPREAD_LAST = 60.0          # s


def wrap(x):
    """Angles into [-pi, pi)."""
    return (np.asarray(x, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def circular_mean(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.arctan2(np.mean(np.sin(x)), np.mean(np.cos(x))))


def interp_angle(t, tp, angle) -> np.ndarray:
    """`angle` (rad, sampled at tp) at t, interpolated as a unit vector."""
    c = np.interp(t, tp, np.cos(angle))
    s = np.interp(t, tp, np.sin(angle))
    return np.arctan2(s, c)


def clip_window(window, *ranges) -> tuple[float, float] | None:
    """`window` intersected with every (start, end) of `ranges`; None when empty."""
    lo, hi = float(window[0]), float(window[1])
    for a, b in ranges:
        lo, hi = max(lo, float(a)), min(hi, float(b))
    return (lo, hi) if hi > lo else None


def heading_rms(t_hat, theta_hat, t_yaw, yaw, t_speed, speed, window,
                grid=HEADING_GRID, min_speed=MIN_SPEED) -> dict:
    """On t_k = grid * k inside `window` (and inside the three series'
    spans), the points where |speed| (linearly interpolated) >= min_speed;
    theta_hat and yaw interpolated as unit vectors; c = circular mean of
    wrap(theta_hat - yaw); value = RMS of wrap(theta_hat - yaw - c), degrees."""
    win = clip_window(window, (t_hat[0], t_hat[-1]), (t_yaw[0], t_yaw[-1]),
                      (t_speed[0], t_speed[-1]))
    if win is None:
        return {"value_deg": None, "offset_deg": None, "points": 0, "window": None}
    k0, k1 = int(np.ceil(win[0] / grid - 1e-9)), int(np.floor(win[1] / grid + 1e-9))
    t = np.arange(k0, k1 + 1) * grid
    keep = np.abs(np.interp(t, t_speed, speed)) >= min_speed
    t = t[keep]
    if t.size == 0:
        return {"value_deg": None, "offset_deg": None, "points": 0, "window": list(win)}
    d = wrap(interp_angle(t, t_hat, theta_hat) - interp_angle(t, t_yaw, yaw))
    c = circular_mean(d)
    e = wrap(d - c)
    return {"value_deg": float(np.degrees(np.sqrt(np.mean(e ** 2)))),
            "offset_deg": float(np.degrees(c)), "points": int(t.size), "window": list(win)}


def predict(x, y, theta, a_L, a_R, u_L, u_R, Ts, b):
    """(4) with rim speeds u over each period divided by the factors a
    (ground speed = u / a, (14)), midpoint heading per period: the pose
    after each period (arrays of len(u_L))."""
    vl, vr = np.asarray(u_L) / a_L, np.asarray(u_R) / a_R
    v, w = (vl + vr) / 2, (vr - vl) / b
    th = theta + np.cumsum(w * Ts)
    mid = th - w * Ts / 2
    return (x + np.cumsum(v * Ts * np.cos(mid)), y + np.cumsum(v * Ts * np.sin(mid)), th)


def start_fixes(t_fix, window, horizon, spacing=START_SPACING) -> list[int]:
    """Indices of fixes in `window`, each at least `spacing` s after the
    previous one chosen, whose t + horizon is still inside the window."""
    out, last = [], -np.inf
    for i, t in enumerate(t_fix):
        if window[0] <= t and t + horizon <= window[1] and t - last >= spacing - 1e-9:
            out.append(i)
            last = t
    return out


def _stats(err: list[float]) -> dict:
    if not err:
        return {"median_m": None, "p90_m": None, "n": 0}
    e = np.asarray(err)
    return {"median_m": float(np.median(e)), "p90_m": float(np.percentile(e, 90)),
            "n": int(e.size)}


def dead_reckoning(trace: dict, t_grid, u_L, u_R, Ts, b, t_fix, X_fix, Y_fix, window,
                   horizons=HORIZONS, spacing=START_SPACING, b_raw=None) -> dict:
    """For start fixes one second apart in `window` (t + H inside it): start
    at the trace's (X_hat, Y_hat, theta_hat, a_hat_L, a_hat_R) of the last
    row at or before the fix; integrate the zero-order-held rim speeds u of
    the following periods (`predict`) up to the time of the fix nearest
    t + H (within TARGET_TOLERANCE), and take the distance to that fix.
    `estimated` uses the trace's factors and (4)'s track width b, `raw`
    factors 1 and the odometry's own width `b_raw` (default b): the raw
    odometry, from the same start."""
    t_grid = np.asarray(t_grid)
    b_raw = b if b_raw is None else b_raw
    out = {}
    for H in horizons:
        errs = {"estimated": [], "raw": []}
        for i in start_fixes(t_fix, window, H, spacing):
            j = int(np.searchsorted(t_grid, t_fix[i], side="right")) - 1
            if j < 0:
                continue
            target = int(np.argmin(np.abs(t_fix - (t_fix[i] + H))))
            if abs(t_fix[target] - (t_fix[i] + H)) > TARGET_TOLERANCE:
                continue
            n = int(round((t_fix[target] - t_grid[j]) / Ts))
            if n < 1 or j + n >= len(t_grid):
                continue
            seg = slice(j + 1, j + n + 1)
            start = (trace["X_hat"][j], trace["Y_hat"][j], trace["theta_hat"][j])
            for name, aL, aR, width in (
                    ("estimated", trace["a_hat_L"][j], trace["a_hat_R"][j], b),
                    ("raw", 1.0, 1.0, b_raw)):
                x, y, _ = predict(*start, aL, aR, u_L[seg], u_R[seg], Ts, width)
                errs[name].append(float(np.hypot(x[-1] - X_fix[target],
                                                 y[-1] - Y_fix[target])))
        out[f"{H:g}"] = {"horizon_s": H, "estimated": _stats(errs["estimated"]),
                         "raw": _stats(errs["raw"])}
    return out


def slip_spread(t, a_L, a_R, window, last=SPREAD_LAST) -> dict:
    """Over the last `last` s of `window` (clipped to t): each factor's
    mean and its spread (max - min) relative to the mean."""
    win = clip_window(window, (t[0], t[-1]))
    out = {"window": None}
    if win is None:
        return out | {"a_L": None, "a_R": None}
    sel = (t >= max(win[0], win[1] - last)) & (t <= win[1])
    out["window"] = [float(max(win[0], win[1] - last)), float(win[1])]
    for name, a in (("a_L", a_L), ("a_R", a_R)):
        x = np.asarray(a)[sel]
        if x.size == 0:
            out[name] = None
            continue
        m = float(np.mean(x))
        out[name] = {"mean": m, "spread_rel": float((x.max() - x.min()) / m)}
    return out


def effective_track(b: float, a_L: float, a_R: float) -> float:
    """The track width a slipping robot turns with in place: (4) with u_R =
    -u_L = u gives omega = u (1/a_L + 1/a_R)/b = 2u/b_eff."""
    return 2 * b / (1 / a_L + 1 / a_R)


def measured_lag(t_gyro, gyro, t_odo, omega, window, max_lag=1.0, step=0.01) -> float | None:
    """The lag d (s, within +-max_lag) minimising the RMS difference between
    the gyro at t and the odometry's omega at t + d, on the gyro's samples
    inside `window`: how much later the odometry's omega shows a turn."""
    sel = (t_gyro >= window[0]) & (t_gyro <= window[1])
    if sel.sum() < 10:
        return None
    tg, g = t_gyro[sel], gyro[sel]
    lags = np.arange(-max_lag, max_lag + step / 2, step)
    cost = [np.mean((np.interp(tg + d, t_odo, omega) - g) ** 2) for d in lags]
    return float(np.round(lags[int(np.argmin(cost))], 6))


def measured_yaw_scale(t_gyro, gyro, t_odo, omega, window) -> float | None:
    """The least-squares s of gyro = s omega + c (c a constant bias) on the
    gyro's samples inside `window`, the odometry's omega interpolated to
    them: how much faster the robot turns than its odometry says. With the
    rim speeds u_R - u_L = b_o omega, (4) turns as the gyro with the track
    width b = b_o / s (a diagnostic, like `measured_lag`)."""
    sel = (t_gyro >= window[0]) & (t_gyro <= window[1])
    if sel.sum() < 10:
        return None
    w = np.interp(t_gyro[sel], t_odo, omega)
    if np.ptp(w) == 0:
        return None
    (s, _), *_ = np.linalg.lstsq(np.c_[w, np.ones_like(w)], gyro[sel], rcond=None)
    return float(s)
