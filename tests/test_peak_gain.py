"""The peak-to-peak noise gains (program.noise.peak_gains): the ultimate
bound on each error under bounded measurement noise, checked against the
impulse response summed by brute force, against the worst noise sequence
(which reaches it), and against the nonlinear sampled loop."""

import json
import math

import numpy as np
import pytest

from wmrslip import paths
from wmrslip.cli.main import main
from wmrslip.config.gains import load_gains
from wmrslip.program import noise, sampled


def _synthetic(seed: int, n: int = 4, period: int = 3) -> noise.Linearised:
    """A random stable periodic linear system in the form `linearise`
    returns (x_{k+1} = J_k x_k + B_k n_k, two readout rows)."""
    rng = np.random.default_rng(seed)
    Js = [rng.normal(size=(n, n)) for _ in range(period)]
    M = np.linalg.multi_dot(Js[::-1]) if period > 1 else Js[0]
    scale = (0.97 / np.max(np.abs(np.linalg.eigvals(M)))) ** (1 / period)
    Js = [J * scale for J in Js]
    Bs = [rng.normal(size=(n, 3)) for _ in range(period)]
    rows = {"first": rng.normal(size=n), "second": rng.normal(size=n)}
    return noise.Linearised([f"x{i}" for i in range(n)], None, Js, Bs, [1.0] * period, rows,
                            None)


def _brute_force(lin: noise.Linearised, phase: int, row: str, samples: int):
    """The impulse response to the output `row` at sample `phase` of a
    period, from each of the `samples` samples before it, by propagating
    the row backwards one sample at a time: (position responses (k x 2),
    gyro responses (k,)), most recent first."""
    N = len(lin.J)
    r = lin.rows[row].copy()
    pos, gyro = [], []
    for s in range(samples):
        k = (phase - 1 - s) % N          # the sample whose noise this is
        h = r @ lin.B[k]
        pos.append(h[:2])
        gyro.append(h[2])
        r = r @ lin.J[k]
    return np.array(pos), np.array(gyro)


@pytest.mark.parametrize("seed, period", [(1, 1), (2, 3), (5, 4)])
def test_peak_gain_is_the_l1_norm_of_the_impulse_response(seed, period):
    """The series' sum and tail bound against the impulse response summed
    sample by sample over a horizon long enough for the rest to vanish: an
    upper bound, met to the series' tolerance, at the worst phase."""
    lin = _synthetic(seed, period=period)
    got = noise.peak_gains(lin)
    assert got.converged
    for row in lin.rows:
        brute_p, brute_g = [], []
        for phase in range(period):
            pos, gyro = _brute_force(lin, phase, row, 6000)
            brute_p.append(np.hypot(pos[:, 0], pos[:, 1]).sum())
            brute_g.append(np.abs(gyro).sum())
        for figure, brute in ((got.position[row], max(brute_p)), (got.gyro[row], max(brute_g))):
            assert brute <= figure * (1 + 1e-12)
            assert figure <= brute * (1 + 2 * noise.PEAK_TOL)


def test_the_worst_noise_sequence_reaches_the_bound():
    """Noise of size delta pointed along each sample's response drives the
    linear system's output to the peak gain times delta (the bound is the
    least one: it is reached)."""
    lin = _synthetic(7, period=3)
    gains = noise.peak_gains(lin)
    worst = max(range(3), key=lambda f: np.hypot(*_brute_force(lin, f, "first", 6000)[0].T).sum())
    pos, gyro = _brute_force(lin, worst, "first", 6000)
    d_p, d_g = 0.3, 0.02
    seq = np.zeros((6000, 3))       # seq[s]: the noise s + 1 samples before the output
    seq[:, :2] = d_p * pos / np.hypot(pos[:, :1], pos[:, 1:])
    seq[:, 2] = d_g * np.sign(gyro)
    x = np.zeros(len(lin.names))
    N = len(lin.J)
    for s in reversed(range(6000)):
        k = (worst - 1 - s) % N
        x = lin.J[k] @ x + lin.B[k] @ seq[s]
    reached = lin.rows["first"] @ x
    bound = gains.position["first"] * d_p + gains.gyro["first"] * d_g
    assert reached <= bound * (1 + 1e-9)
    assert reached >= bound * (1 - 2 * noise.PEAK_TOL)


def test_an_unstable_loop_has_no_bound():
    """The paper's gains: their sampled loop is unstable at the line (verify's
    sampled claim fails for them), so no noise bound exists and none is
    given: the gains are refused, naming the radius."""
    g = load_gains(paths.SCENARIOS / "gains_paper.toml")
    lin = noise.linearise(g, 0.5, 0.0, noise.SensorSpec(0.0))
    with pytest.raises(sampled.NoEquilibrium, match=r"radius 1\.000"):
        noise.peak_gains(lin)


def _nonlinear_error(lin: noise.Linearised, row: str, seq: np.ndarray) -> np.ndarray:
    """Run the nonlinear multi-rate map (the step and the exact one-period
    plant, a fix every sample) from the converged motion with noise
    seq[k] = (fix X, fix Y, gyro) at sample k; the row's error at each
    sample after the first."""
    prog, p = lin.period.prog, lin.period.params[0]
    at = [lin.names.index(k) for k in sampled.NOISE]
    x0 = lin.xs[0]
    c = lin.rows[row]
    x, out = x0.copy(), []
    for n_k in seq:
        x[at] = n_k
        x = np.array(prog.values(x, p)[1], float)
        out.append(c @ (x - x0))
    return np.array(out)


@pytest.fixture(scope="module")
def gnss_line():
    """The GNSS design on the line at 1 m/s, a fix every sample, slip
    (1.5, 2.0) held: the linearisation and its gains."""
    g = load_gains(paths.SCENARIOS / "gains_gnss.toml")
    lin = noise.linearise(g, 1.0, 0.0, noise.SensorSpec(0.0), (1.5, 2.0))
    return lin, noise.peak_gains(lin)


@pytest.mark.parametrize("row", ["a_hat_L", "cross_track"])
def test_the_nonlinear_loop_under_the_worst_noise_meets_the_bound(gnss_line, row):
    """The worst sequence of the linearisation (1 mm fixes, 1e-4 rad/s on
    the gyro), run through the nonlinear loop, takes the error to the
    predicted bound within 2 % (the O(delta^2) the linearisation leaves
    out), and not past it by more."""
    lin, gains = gnss_line
    horizon = 12000               # ten times the slowest mode's time constant
    pos, gyro = _brute_force(lin, 0, row, horizon)
    d_p, d_g = 1e-3, 1e-4
    seq = np.zeros((horizon, 3))
    seq[:, :2] = d_p * pos / np.hypot(pos[:, :1], pos[:, 1:])
    seq[:, 2] = d_g * np.sign(gyro)
    err = _nonlinear_error(lin, row, seq[::-1])   # oldest first
    bound = gains.position[row] * d_p + gains.gyro[row] * d_g
    assert abs(err[-1]) == pytest.approx(bound, rel=0.02)
    assert np.max(np.abs(err)) <= bound * 1.02


def test_random_bounded_noise_stays_inside_the_bound(gnss_line):
    """Noise drawn uniformly inside the bounds (a disc of 1 mm for the fix,
    +-1e-4 rad/s for the gyro) keeps every error of the nonlinear loop
    within the bound, and well inside it (the bound is the worst case)."""
    lin, gains = gnss_line
    rng = np.random.default_rng(11)
    d_p, d_g = 1e-3, 1e-4
    samples = 12000
    radius = d_p * np.sqrt(rng.uniform(size=samples))
    angle = rng.uniform(0, 2 * math.pi, size=samples)
    seq = np.column_stack([radius * np.cos(angle), radius * np.sin(angle),
                           rng.uniform(-d_g, d_g, size=samples)])
    for row in ("a_hat_L", "a_hat_R", "cross_track", "heading_estimate"):
        err = _nonlinear_error(lin, row, seq)
        bound = gains.position[row] * d_p + gains.gyro[row] * d_g
        assert np.max(np.abs(err)) <= bound
        assert np.max(np.abs(err)) >= 0.02 * bound       # the noise does reach the error


def test_a_very_slow_mode_is_summed_in_closed_form():
    """A real mode slower than PEAK_SLOW (here 1 - 1e-7 per sample: a
    horizon of 1e8 samples) beside a fast block: the slow mode's part of
    the l1 norm is |c v| |w b| / (1 - lambda) and the fast block's is its
    impulse response's sum; the figure is their sum (the triangle
    inequality between the parts), exact for a row reading one part."""
    rng = np.random.default_rng(4)
    fast = rng.normal(size=(2, 2))
    fast *= 0.9 / np.max(np.abs(np.linalg.eigvals(fast)))
    lam_s = 1 - 1e-7
    J = np.zeros((3, 3))
    J[0, 0], J[1:, 1:] = lam_s, fast
    B = rng.normal(size=(3, 3))
    rows = {"slow": np.array([1.0, 0, 0]), "fast": np.array([0, 1.0, 0]),
            "both": np.array([1.0, 1.0, 0])}
    lin = noise.Linearised(["s", "f1", "f2"], None, [J], [B], [1.0], rows, None)
    got = noise.peak_gains(lin)
    slow_p, slow_g = math.hypot(B[0, 0], B[0, 1]) / (1 - lam_s), abs(B[0, 2]) / (1 - lam_s)
    r, fast_p, fast_g = np.array([1.0, 0]), 0.0, 0.0
    for _ in range(2000):
        h = r @ B[1:]
        fast_p, fast_g = fast_p + math.hypot(h[0], h[1]), fast_g + abs(h[2])
        r = r @ fast
    assert got.position["slow"] == pytest.approx(slow_p, rel=1e-9)
    assert got.gyro["slow"] == pytest.approx(slow_g, rel=1e-9)
    assert got.position["fast"] == pytest.approx(fast_p, rel=2 * noise.PEAK_TOL)
    assert got.position["both"] == pytest.approx(slow_p + fast_p, rel=1e-6)
    assert got.gyro["both"] == pytest.approx(slow_g + fast_g, rel=1e-6)


def test_verify_states_the_noise_bound_with_the_envelopes_worst_gains(capsys):
    """`verify` on the tuned gains: the claim holds, and its figures are
    the worst peak gains over the references its sampled claim analyses
    (the slip estimates' over both wheels)."""
    tuned = paths.SCENARIOS / "gains_tuned.toml"
    assert main(["verify", "--gains", str(tuned)]) == 0
    out = capsys.readouterr().out
    assert "holds    -          design sampled.noise_bound" in out
    figures = dict(x.split("=", 1) for x in out.splitlines() if x.startswith("noise_gain_"))
    g = load_gains(tuned)
    worst_p = worst_g = worst_cross = 0.0
    for _kind, v, w in sampled.envelope_points(g):
        if not sampled.converged_wheel_speed(g, v, w) < g.wheel_limit:
            continue
        got = noise.peak_gains(noise.linearise(g, v, w, noise.SensorSpec(0.0)))
        worst_p = max(worst_p, got.position["a_hat_L"], got.position["a_hat_R"])
        worst_g = max(worst_g, got.gyro["a_hat_L"], got.gyro["a_hat_R"])
        worst_cross = max(worst_cross, got.position["cross_track"])
    assert float(figures["noise_gain_tuned_a_hat_position"]) == pytest.approx(worst_p, rel=1e-7)
    assert float(figures["noise_gain_tuned_a_hat_gyro"]) == pytest.approx(worst_g, rel=1e-7)
    assert float(figures["noise_gain_tuned_cross_track_position"]) == pytest.approx(
        worst_cross, rel=1e-7)


def test_the_papers_loop_has_no_noise_bound(capsys):
    """The paper's gains: their sampled loop is unstable at every reference,
    so the claim fails (an erratum of Theorem 2, not of the design), naming
    the radius."""
    assert main(["verify", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (c,) = [c for c in doc["claims"] if c["id"] == "sampled.noise_bound"]
    assert c["origin"] == "paper" and c["paper_eq"] == "Theorem 2" and not c["holds"]
    assert "not stable at this reference (period map radius 1.0" in c["residual"]
