"""The committed corpus of malformed inputs (tests/corpus), one file per
class of failure and more, run through every command that reads that file
kind: each must exit 2 with one line on stderr naming the file and the key
(each corpus file says which in its `# key:` / `# file:` header), and no
traceback. Plus the inputs that cannot be committed: a FIFO, a device, a
file above the size limit, and output paths that cannot be written."""

import os
from pathlib import Path

import pytest

from wmrslip.cli import main as cli

HERE = Path(__file__).resolve().parent
CORPUS = HERE / "corpus"
SCEN = HERE.parent / "scenarios"


def _header(path: Path) -> dict:
    out = {}
    for line in path.read_bytes().decode("utf-8", "replace").splitlines():
        if not line.startswith("#"):
            break
        key, _, val = line[1:].strip().partition(": ")
        out[key] = val
    return out


def _scenario_using(tmp_path, gains: Path) -> Path:
    text = (SCEN / "paper_line.toml").read_text().replace(
        'file = "gains_paper.toml"', f'file = "{gains}"')
    p = tmp_path / "uses_gains.toml"
    p.write_text(text)
    return p


def _sweep_using(tmp_path, scenario: Path) -> Path:
    """A sweep spec that runs `scenario`."""
    sw = tmp_path / "uses_scenario_sweep.toml"
    sw.write_text(f'name = "s"\nscenarios = ["{scenario}"]\nruns = 1\n[slip]\nby = "scenario"\n')
    return sw


def _spec_using(tmp_path, scenario: Path) -> Path:
    """A tune spec whose sweep runs `scenario`."""
    sw = _sweep_using(tmp_path, scenario)
    p = tmp_path / "uses_scenario.toml"
    p.write_text(f'name = "t"\ngains = "{SCEN / "gains_paper.toml"}"\ntrials = 1\n'
                 f'[sweeps]\nnominal = "{sw}"\n[parameters]\ngamma = [0.2, 5.0]\n'
                 '[[objectives]]\nsweep = "nominal"\nmetric = "rms_over_run.max"\n'
                 'direction = "minimize"\n')
    return p


# file kind -> {command: argv builder (tmp_path, corpus file) -> argv}
COMMANDS = {
    "gains": {
        "verify": lambda t, f: ["verify", "--gains", str(f)],
        "generate": lambda t, f: ["generate", "--gains", str(f), "--out", str(t / "gen")],
        "simulate": lambda t, f: ["simulate", str(_scenario_using(t, f)), "--no-compare"],
        "tune": lambda t, f: ["tune", str(_spec_using(t, _scenario_using(t, f)))],
    },
    "scenario": {
        "simulate": lambda t, f: ["simulate", str(f), "--no-compare"],
        "crosscheck": lambda t, f: ["crosscheck", "--scenarios", str(f)],
        "tune": lambda t, f: ["tune", str(_spec_using(t, f))],
        "sweep": lambda t, f: ["sweep", str(_sweep_using(t, f)), "--no-progress"],
    },
    "tune": {
        "tune": lambda t, f: ["tune", str(f)],
    },
    "sweep": {
        "sweep": lambda t, f: ["sweep", str(f), "--no-progress"],
    },
}
CASES = [pytest.param(kind, cmd, f, id=f"{kind}/{f.stem}/{cmd}")
         for kind, cmds in COMMANDS.items() for f in sorted((CORPUS / kind).glob("*.toml"))
         for cmd in cmds]


def _one_config_error(argv, capsys) -> str:
    rc = cli.main(argv)  # an exception other than ConfigError would fail the test here
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert rc == 2, (rc, out.err)
    assert len(lines) == 1, out.err
    assert "Traceback" not in out.err and out.out == ""
    return lines[0]


def test_corpus_covers_every_kind():
    for kind in COMMANDS:
        assert len(list((CORPUS / kind).glob("*.toml"))) >= 20


@pytest.mark.parametrize("kind, command, path", CASES)
def test_malformed_input_is_one_line_naming_file_and_key(kind, command, path, tmp_path, capsys):
    head = _header(path)
    line = _one_config_error(COMMANDS[kind][command](tmp_path, path), capsys)
    assert line.startswith(f"wmrslip {command}: ")
    assert head.get("file", path.name) in line, line
    assert head["key"] in line, line


def test_fifo_does_not_block(tmp_path, capsys):
    fifo = tmp_path / "gains.toml"
    os.mkfifo(fifo)
    line = _one_config_error(["verify", "--gains", str(fifo)], capsys)
    assert "gains.toml: not a regular file" in line


def test_device_is_refused(capsys):
    line = _one_config_error(["verify", "--gains", "/dev/zero"], capsys)
    assert "/dev/zero: not a regular file" in line


def test_file_above_the_size_limit(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text((SCEN / "gains_paper.toml").read_text() + "#" * (2 << 20) + "\n")
    line = _one_config_error(["verify", "--gains", str(big)], capsys)
    assert "big.toml" in line and "limit" in line


@pytest.mark.parametrize("argv, option", [
    (["generate", "--out", "{file}"], "--out"),
    (["simulate", str(SCEN / "paper_line.toml"), "--no-compare", "--trace", "{dir}"], "--trace"),
    (["simulate", str(SCEN / "paper_line.toml"), "--no-compare", "--out", "{file}"], "--out"),
    (["simulate", str(SCEN / "paper_line.toml"), "--no-compare", "--trace",
      "{file}/t.csv"], "--trace"),
    (["crosscheck", "--save", "{dir}"], "--save"),
    (["report", "--out", "{file}"], "--out"),
    (["tune", str(SCEN / "tune_composite.toml"), "--gains-out", "{dir}"], "--gains-out"),
    (["tune", str(SCEN / "tune_composite.toml"), "--generate", "{file}"], "--generate"),
    (["tune", str(SCEN / "tune_composite.toml"), "--gains-out", "{ro}/g.toml"], "--gains-out"),
    (["sweep", str(SCEN / "sweep_nominal.toml"), "--out", "{file}"], "--out"),
    (["sweep", str(SCEN / "sweep_nominal.toml"), "--out", "{ro}/o"], "--out"),
])
def test_unwritable_output_refused_before_work(argv, option, tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_dir").mkdir()
    ro = tmp_path / "read_only"
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro, os.W_OK):  # root ignores permissions; a file as parent instead
        ro = tmp_path / "a_file"
    argv = [a.format(file=tmp_path / "a_file", dir=tmp_path / "a_dir", ro=ro) for a in argv]
    line = _one_config_error(argv, capsys)
    assert option in line


def test_cli_argument_errors_are_one_line(capsys):
    for argv in (["crosscheck", "--duration", "-1"], ["crosscheck", "--ct-duration", "nan"],
                 ["simulate"], ["schema", "nothing"], ["no-such-command"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert exc.value.code == 2 and len(err) == 1, (argv, err)
