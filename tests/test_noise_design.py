"""`wmrslip design-gains`: gains for a sensor suite from the predicted
spread (program.noise), and the shipped GNSS and fine-fix designs."""

import re

import pytest

from wmrslip import paths
from wmrslip.cli.main import main
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import noise_design, spread
from wmrslip.program import noise

GNSS = [paths.SCENARIOS / f"paper_{k}_gnss.toml" for k in ("line", "circle")]
FINE = [paths.SCENARIOS / f"paper_{k}_fine.toml" for k in ("line", "circle")]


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


def test_search_changes_only_the_named_gains(gnss):
    start = load_gains(paths.SCENARIOS / "gains_tuned.toml")
    d = noise_design.design(start, gnss, trials=4, tau_max=3.0, seed=1,
                            search=("fix_weight", "rho"))
    changed = {k for k, v in d.gains.as_dict().items() if v != start.as_dict()[k]}
    assert changed <= {"fix_weight", "fix_gate", "rho_L", "rho_R"}
    assert d.gains.rho_L == d.gains.rho_R
    assert d.cost <= d.start_cost


def test_cli_refuses_an_unknown_search_name(tmp_path, capsys):
    out = tmp_path / "g.toml"
    assert main(["design-gains", str(GNSS[0]), "--out", str(out), "--search", "k9"]) == 2
    assert "--search: k9" in capsys.readouterr().err
    assert not out.exists()


def test_fine_design_regenerates_byte_for_byte(tmp_path, capsys):
    """gains_fine.toml is the output of the command its header names."""
    shipped = paths.SCENARIOS / "gains_fine.toml"
    command = shipped.read_text().split("`")[1].split()
    assert command[:2] == ["wmrslip", "design-gains"] and "--search" in command
    args = [str(paths.SCENARIOS / a) if a.endswith(".toml") else a for a in command[2:]]
    out = tmp_path / "gains_fine.toml"
    assert main(["design-gains", *args, "--out", str(out)]) == 0
    assert out.read_bytes() == shipped.read_bytes()


def test_the_fix_weight_removes_the_errors_in_variables_bias():
    """On the fine fixes' circle at slip (1.5, 2.0) the derived noise
    prediction gives the tuned design (every fix read whole) a slip bias of
    several per cent, the errors-in-variables bias of the composite law;
    the fine design (the same gains, fixes weighted) takes it below 0.01 %
    of a and more than halves each wheel's speed std."""
    sc = load_scenario(FINE[1])
    spec = spread.sensor_spec(sc)
    v, w = sc.reference["v_r"], sc.reference["omega_r"]
    tuned = noise.spread(load_gains(paths.SCENARIOS / "gains_tuned.toml"), v, w, spec)
    fine = noise.spread(load_gains(paths.SCENARIOS / "gains_fine.toml"), v, w, spec)
    for k, a in (("a_hat_L", 1.5), ("a_hat_R", 2.0)):
        assert tuned.bias[k] / a < -0.02
        assert abs(fine.bias[k]) / a < 1e-4
    for k in ("omega_L", "omega_R"):
        assert fine.std[k] < tuned.std[k] / 2
