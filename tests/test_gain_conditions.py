"""The derived sign conditions guard every entry point, not only `verify`:
generating C from, or simulating with, gains that violate them is a
configuration error naming the key (one line, exit 2)."""


import pytest

from wmrslip.cli.main import main
from wmrslip.paths import PAPER_GAINS, SCENARIOS

SCENARIO = SCENARIOS / "paper_line.toml"


@pytest.mark.parametrize("edit, key", [(("k3 = 3.0", "k3 = -3.0"), "[control] k3"),
                                       (("rho_L = 20.0", "rho_L = 0.0"), "[adaptation] rho_L")])
def test_generate_refuses_gains_violating_conditions(tmp_path, capsys, edit, key):
    gains = tmp_path / "g.toml"
    gains.write_text(PAPER_GAINS.read_text().replace(*edit))
    assert main(["generate", "--gains", str(gains), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not (tmp_path / "gen").exists()


def test_simulate_refuses_override_violating_conditions(tmp_path, capsys):
    text = SCENARIO.read_text().replace(
        'file = "gains_paper.toml"',
        f'file = "{PAPER_GAINS}"\n\n[gains.overrides]\nk1 = -1.0')
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    assert main(["simulate", str(scenario), "--no-compare", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[control] k1" in err[0]
