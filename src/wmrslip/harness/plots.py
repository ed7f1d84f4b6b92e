"""Figures (matplotlib, Agg, PNG): the panels of the paper's Fig. 4 and 5."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wmrslip.harness import metrics, replay_metrics


def _save(fig, path: Path, title: str) -> Path:
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

def run_figure(res, path: Path, title: str = "") -> Path:
    """(a) path vs reference, (b) e1..e3, (c), (d) estimates vs true a_L, a_R,
    (e) wheel speeds, (f) heading-estimate error."""
    t = res.t
    e1, e2, e3 = metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                         res.col("X"), res.col("Y"), res.col("theta"))
    fig, ax = plt.subplots(3, 2, figsize=(11, 10))
    a = ax[0, 0]
    a.plot(res.ref["x_ref"], res.ref["y_ref"], "k--", lw=1, label="reference")
    a.plot(res.col("X"), res.col("Y"), "b", lw=1, label="robot")
    a.set(xlabel="X (m)", ylabel="Y (m)", title="(a) path", aspect="equal")
    a.legend(fontsize=8)
    a = ax[0, 1]
    for y, lab in ((e1, "e1 (m)"), (e2, "e2 (m)"), (e3, "e3 (rad)")):
        a.plot(t, y, lw=1, label=lab)
    a.set(xlabel="t (s)", title="(b) tracking errors (true pose)")
    a.legend(fontsize=8)
    for a, side in ((ax[1, 0], "L"), (ax[1, 1], "R")):
        a.plot(t, res.col(f"a_{side}"), "k--", lw=1, label=f"a_{side} true")
        a.plot(t, res.col(f"a_hat_{side}"), "r", lw=1, label=f"a_{side} estimate")
        a.set(xlabel="t (s)", title=f"({'c' if side == 'L' else 'd'}) slip parameter a_{side}")
        a.legend(fontsize=8)
    a = ax[2, 0]
    a.plot(t, res.col("omega_L"), lw=1, label="omega_L")
    a.plot(t, res.col("omega_R"), lw=1, label="omega_R")
    lim = res.scenario.gains.wheel_limit
    if lim > 0:
        a.axhline(lim, color="k", ls=":", lw=1)
        a.axhline(-lim, color="k", ls=":", lw=1)
    a.set(xlabel="t (s)", ylabel="rad/s", title="(e) wheel speeds")
    a.legend(fontsize=8)
    a = ax[2, 1]
    he = metrics.wrap(np.arctan2(res.col("sin_theta_hat"), res.col("cos_theta_hat"))
                      - res.col("theta"))
    a.plot(t, he, lw=1)
    a.set(xlabel="t (s)", ylabel="rad", title="(f) heading-estimate error")
    for a in ax.flat:
        a.grid(alpha=0.3)
    return _save(fig, path, title)


def compare_figure(runs: dict, path: Path, title: str = "") -> Path:
    """e2 and slip-estimate errors of several runs (label -> SimResult), log scale."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for label, res in runs.items():
        t = res.t
        _, e2, _ = metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"),
                                           res.col("theta_ref"), res.col("X"), res.col("Y"),
                                           res.col("theta"))
        est = np.maximum(np.abs(res.col("a_hat_L") - res.col("a_L")),
                         np.abs(res.col("a_hat_R") - res.col("a_R")))
        ax[0].semilogy(t, np.abs(e2) + 1e-12, lw=1, label=label)
        ax[1].semilogy(t, est + 1e-12, lw=1, label=label)
    ax[0].set(xlabel="t (s)", title="|e2| (m)")
    ax[1].set(xlabel="t (s)", title="max_k |ahat_k - a_k|")
    for a in ax:
        a.axhline(1e-3, color="k", ls=":", lw=1)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path, title)


SWEEP_PANELS = (("settling_time", "settling time t_s (s)", False),
                ("rms_over_run", "RMS ‖e‖ over the run", True),
                ("wheel_peak", "peak wheel speed (rad/s)", False),
                ("reentry_max", "slowest estimate re-entry after a switch (s)", False))


def _sweep_values(combo, key):
    x = np.array([r[key] for r in combo["_records"] if r[key] is not None], dtype=float)
    return x[np.isfinite(x)]


def _hist_bins(x: np.ndarray, log: bool, n: int = 40):
    """n bins over the data (log-spaced on a log axis); one narrow bin when
    the values agree to 1e-9 (e.g. every run's peak wheel speed at the
    limit): numpy cannot split a range that small into n bins."""
    lo, hi = float(x.min()), float(x.max())
    if hi - lo <= 1e-9 * max(abs(hi), 1e-300):
        half = max(abs(hi) * 1e-3, 1e-12)
        return [hi - half, hi + half] if not log else [hi / 1.001, hi * 1.001]
    return np.geomspace(lo, hi * 1.0001, n) if log else n


def sweep_figures(summary, out: Path, title: str) -> list[Path]:
    """Histograms and ECDFs of the per-run metrics, one line per law, omega
    source and observer (runs where a metric does not exist are left out)."""
    paths = []
    for kind in ("hist", "ecdf"):
        fig, axes = plt.subplots(2, 2, figsize=(11, 7))
        for ax, (key, label, log) in zip(axes.ravel(), SWEEP_PANELS, strict=True):
            for combo in summary:
                x = _sweep_values(combo, key)
                name = (f"{combo['law']}, {combo['omega_source']}, {combo['observer']} "
                        f"(n = {len(x)})")
                if len(x) == 0:
                    continue
                if log:
                    x = np.maximum(x, 1e-12)
                if kind == "hist":
                    bins = _hist_bins(x, log)
                    ax.hist(x, bins=bins, histtype="step", lw=1.2, label=name)
                else:
                    xs = np.sort(x)
                    ax.step(xs, np.arange(1, len(xs) + 1) / len(xs), where="post", lw=1.2,
                            label=name)
            if log:
                ax.set_xscale("log")
            ax.set(xlabel=label, ylabel="runs" if kind == "hist" else "share of runs")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        paths.append(_save(fig, Path(out) / f"sweep_{kind}.png", f"{title}: "
                           + ("histograms" if kind == "hist" else "empirical CDFs")))
    return paths


def _offset_free(theta, ref_t, ref_yaw, t):
    """theta_hat and the reference yaw at t, unwrapped, with the circular
    mean of their difference removed from the reference (what the heading
    metric compares)."""
    yaw = replay_metrics.interp_angle(t, ref_t, ref_yaw)
    c = np.arctan2(np.mean(np.sin(theta - yaw)), np.mean(np.cos(theta - yaw)))
    return np.unwrap(theta), np.unwrap(yaw + c)


REPLAY_POINTS = 4000  # samples drawn per line (every k-th; a figure, not the data)


def _thin(tr: dict) -> dict:
    every = max(1, len(tr["t"]) // REPLAY_POINTS)
    return {k: v[::every] for k, v in tr.items()}


def replay_figures(stream, traces: dict, windows: dict, out: Path) -> list[Path]:
    """The replay's figures: (1) the estimated tracks over the fixes, (2)
    each heading estimate against the IMU orientation's yaw (offset-free)
    and their difference, (3) the slip-factor and gyro-bias estimates."""
    out = Path(out)
    ref = stream.ref
    traces = {k: _thin(v) for k, v in traces.items()}
    paths = []
    fig, ax = plt.subplots(figsize=(7, 7))
    if "X_fix" in ref:
        ax.plot(ref["X_fix"], ref["Y_fix"], "k.", ms=3, label="fixes (ENU)")
    for kind, tr in traces.items():
        ax.plot(tr["X_hat"], tr["Y_hat"], lw=1, label=kind)
    ax.set(xlabel="east (m)", ylabel="north (m)", title="track")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "track.png", "estimated tracks over the position fixes"))

    fig, ax = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    yaw_drawn = False
    for kind, tr in traces.items():
        t = tr["t"]
        if ref["yaw_imu"] is None:  # no heading reference: the estimates alone
            ax[0].plot(t, np.degrees(np.unwrap(tr["theta_hat"])), lw=1, label=kind)
            continue
        th, yaw = _offset_free(tr["theta_hat"], ref["t_imu"], ref["yaw_imu"], t)
        if not yaw_drawn:
            ax[0].plot(t, np.degrees(yaw), "k", lw=1.5, label="IMU orientation yaw "
                       "(offset removed)")
            yaw_drawn = True
        ax[0].plot(t, np.degrees(th - 2 * np.pi * np.round((th[0] - yaw[0]) / (2 * np.pi))),
                   lw=1, label=kind)
        ax[1].plot(t, np.degrees(metrics.wrap(th - yaw)), lw=1, label=kind)
    for name, (lo, hi) in windows.items():
        ax[1].axvspan(lo, hi, alpha=0.06, color="C7")
        ax[1].text(lo, 0, f" {name}", fontsize=7, va="bottom")
    ax[0].set(ylabel="heading (deg)", title="heading estimate and the IMU's yaw")
    ax[1].set(xlabel="t (s)", ylabel="deg", title="difference (offset over the whole log "
              "removed)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    paths.append(_save(fig, out / "heading.png", ""))

    fig, ax = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for kind, tr in traces.items():
        ax[0].plot(tr["t"], tr["a_hat_L"], lw=1, label=f"{kind} a_hat_L")
        ax[0].plot(tr["t"], tr["a_hat_R"], lw=1, ls="--", label=f"{kind} a_hat_R")
        ax[1].plot(tr["t"], tr["b_hat"], lw=1, label=kind)
    ax[0].set(ylabel="slip factor (14)", title="slip-factor estimates")
    ax[1].set(xlabel="t (s)", ylabel="rad/s", title="gyro-bias estimate")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    paths.append(_save(fig, out / "estimates.png", ""))
    return paths
