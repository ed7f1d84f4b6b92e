"""`wmrslip design-gains`: gains for a sensor suite from the predicted
spread (program.noise), and the shipped GNSS design."""

import re

import pytest

from wmrslip import paths
from wmrslip.cli.main import main
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import noise_design, spread

GNSS = [paths.SCENARIOS / f"paper_{k}_gnss.toml" for k in ("line", "circle")]


@pytest.fixture(scope="module")
def gnss():
    return [load_scenario(p) for p in GNSS]


def test_design_is_never_worse_than_its_start_and_keeps_tau(gnss):
    start = load_gains(paths.SCENARIOS / "gains_tuned.toml")
    d = noise_design.design(start, gnss, trials=6, tau_max=3.0, seed=1)
    assert d.cost <= d.start_cost
    assert all(f["tau_s"] <= 3.0 for f in d.figures)
    # the figures reported are those of the gains returned
    again = noise_design.figures(d.gains, gnss)
    for f, g in zip(d.figures, again, strict=True):
        for k in noise_design.TARGETS:
            assert f[k] == pytest.approx(g[k], rel=1e-9)


def test_shipped_gnss_gains_are_what_their_header_says(gnss):
    """gains_gnss.toml's header figures are recomputed from its gains, and
    the design passes far less of the fixes' noise to the wheels than the
    noise-free tuned design does under the same sensors."""
    path = paths.SCENARIOS / "gains_gnss.toml"
    header = path.read_text().split("\n[", 1)[0]
    designed = noise_design.figures(load_gains(path), gnss)
    tuned = noise_design.figures(load_gains(paths.SCENARIOS / "gains_tuned.toml"), gnss)
    for f in designed:
        m = re.search(rf"{f['scenario']}: tau ([0-9.]+) s, wheel std ([0-9.]+) rad/s, "
                      rf"slip std ([0-9.]+) %, position std ([0-9.]+) cm", header)
        assert m, f["scenario"]
        tau, wheel, slip, pos = map(float, m.groups())
        assert tau == pytest.approx(f["tau_s"], rel=5e-3)  # printed to 3 digits
        assert wheel == pytest.approx(f["wheel_std"], rel=5e-3)  # printed to 3 digits
        assert slip == pytest.approx(100 * f["slip_rel_std"], rel=5e-3)  # printed to 3 digits
        assert pos == pytest.approx(100 * f["position_std"], rel=5e-3)  # printed to 3 digits
    for d, t in zip(designed, tuned, strict=True):
        assert d["wheel_std"] < t["wheel_std"] / 4
        assert d["slip_rel_std"] < t["slip_rel_std"] / 2


def test_gnss_design_spread_matches_the_monte_carlo(gnss):
    """At 2 cm, 10 Hz, 50 ms the designed loop is linear enough about its
    motion for the prediction to hold within 20 % (the fixes' noise and
    the gyro's, slip (1.5, 2.0) held)."""
    sc = gnss[0].with_slip({"kind": "time", "a_L": [[0.0, 1.5]], "a_R": [[0.0, 2.0]]}) \
                .with_run(duration=100.0)
    pred, meas = spread.predicted(sc), spread.measured(sc, 4, 20.0)
    for k, m in meas.std.items():
        assert 0.8 <= m / pred.std[k] <= 1.2, (k, m, pred.std[k])


@pytest.mark.parametrize("extra, says", [
    (["--trials", "0"], "--trials"),
    (["--tau-max", "-1"], "--tau-max"),
    (["--tau-max", "nan"], "--tau-max"),
])
def test_cli_refuses_bad_options(tmp_path, capsys, extra, says):
    out = tmp_path / "g.toml"
    assert main(["design-gains", str(GNSS[0]), "--out", str(out), *extra]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()


def test_cli_refuses_what_the_prediction_leaves_out(tmp_path, capsys):
    bad = tmp_path / "outliers.toml"
    text = GNSS[0].read_text().replace('file = "gains_gnss.toml"',
                                       f'file = "{paths.SCENARIOS / "gains_gnss.toml"}"')
    bad.write_text(text + "outlier_share = 0.01\noutlier_size = 1.0\n")
    out = tmp_path / "g.toml"
    assert main(["design-gains", str(bad), "--out", str(out)]) == 2
    assert "outliers" in capsys.readouterr().err
    assert not out.exists()
