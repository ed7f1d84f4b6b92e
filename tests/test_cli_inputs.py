"""Bad command-line inputs end in one line and exit 2, before any work."""

from wmrslip.cli import main as cli
from wmrslip.harness import report


def test_generate_into_an_uncreatable_folder_is_one_line(capsys):
    assert cli.main(["generate", "--out", "/proc/some_dir"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("wmrslip generate: --out /proc/some_dir: cannot create")


def test_report_with_a_crosscheck_file_that_is_not_json_fails_first(tmp_path, capsys,
                                                                      monkeypatch):
    def no_work():
        raise AssertionError("the report ran a scenario before reading its inputs")

    monkeypatch.setattr(report, "summary_section", no_work)
    bad = tmp_path / "cc.json"
    bad.write_text("this is not JSON\n")
    assert cli.main(["report", "--out", str(tmp_path / "r"), "--crosscheck", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot read crosscheck results" in err
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_report_with_a_json_file_that_is_not_crosscheck_results(tmp_path, capsys):
    bad = tmp_path / "cc.json"
    bad.write_text('{"runs": []}\n')
    assert cli.main(["report", "--out", str(tmp_path / "r"), "--crosscheck", str(bad)]) == 2
    assert "no boolean 'ok'" in capsys.readouterr().err
