"""The figures the docs quote come from the files `make` writes
(`wmrslip.figures`): the recorder that writes them, the tokens that read them."""

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

from wmrslip import figures

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_recorder_keeps_the_figure_lines_and_passes_everything_through(tmp_path):
    stream, path = io.StringIO(), tmp_path / "sub" / "bench.txt"
    rec = figures.Recorder(stream, path)
    text = "header line\nstep_ns=12.5\nnot a figure = 3\nbatch_runs_per_min=51"
    for chunk in (text[:15], text[15:40], text[40:], "00\nratio=inf\ntrailing"):
        rec.write(chunk)
    assert stream.getvalue() == text + "00\nratio=inf\ntrailing"
    # only complete key=value lines, in order; the unfinished last line waits
    assert path.read_text() == "step_ns=12.5\nbatch_runs_per_min=5100\nratio=inf\n"


def test_read_figures_last_value_wins(tmp_path):
    path = tmp_path / "f.txt"
    path.write_text("a=1\nb=2\nprose with a=3 inside\na=4\nc=5 d=6e-08\n")
    assert figures.read_figures(path) == {"a": "4", "b": "2", "c": "5", "d": "6e-08"}


def _out(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "bench.txt").write_text(
        "gnss_share_reentered=0.995373\ngnss_reentry_p95_s=inf\n"
        "gnss_rms_position_p95_m=0.0123\nm4f_step=1116\n")
    (tmp_path / "replay_husky").mkdir()
    (tmp_path / "replay_husky" / "summary.json").write_text(json.dumps(
        {"estimators": {"ekf": {"held_out": {"dead_reckoning": {"30": {"p90_m": 9.5521}}}}},
         "sigma_u_final": [0.0069, 0.0070]}))
    return tmp_path


def test_tokens_take_their_values_and_formats(tmp_path):
    out = _out(tmp_path)
    md = ("re-entered {{ bench.gnss_share_reentered:.1% }}, "
          "p95 {{ bench.gnss_reentry_p95_s:.2g }} s, "
          "{{bench.gnss_rms_position_p95_m*100:.2g}} cm, {{ bench.m4f_step }} B, DR "
          "{{ replay_husky.estimators.ekf.held_out.dead_reckoning.30.p90_m:.3g }} m, "
          "sigma {{ replay_husky.sigma_u_final.1:.2g }}, {{ bench.gnss_rms_position_p95_m:.2g% }}")
    text, problems = figures.render(md, out)
    assert problems == []
    assert text == "re-entered 99.5 %, p95 inf s, 1.2 cm, 1116 B, DR 9.55 m, sigma 0.007, 1.2 %"


def test_a_source_not_written_names_its_key_and_command(tmp_path):
    text, problems = figures.render("size {{ size.m4f_step_text_bytes }} B; "
                                    "{{ replay_jackal.stream.samples:d }}", tmp_path)
    assert problems == []
    assert text == ("size `m4f_step_text_bytes=` (`make size`) B; "
                    "`stream.samples` (`make replay`)")


def test_unknown_source_or_key_is_a_problem(tmp_path):
    out = _out(tmp_path)
    md = ("{{ benhc.gnss_share_reentered }} {{ bench.gnss_share_reenterd:.1% }} "
          "{{ replay_husky.sigma_u_final.2 }}")
    text, problems = figures.render(md, out)
    assert text == md  # left as written, and the build warns (strict: fails)
    assert len(problems) == 3
    assert "unknown figure source 'benhc'" in problems[0]
    assert "no 'gnss_share_reenterd'" in problems[1] and "make bench" in problems[1]


def test_every_token_in_the_docs_names_a_known_source():
    pages = sorted(DOCS.rglob("*.md"))
    tokens = [m for p in pages for m in figures.TOKEN.finditer(p.read_text(encoding="utf-8"))]
    assert tokens, "the docs quote no measured figure through a token"
    assert {m.group(1) for m in tokens} <= set(figures.SOURCES)
    # and nothing that looks like a token escaped the pattern (a typo'd brace)
    for p in pages:
        for line in p.read_text(encoding="utf-8").splitlines():
            rest = figures.TOKEN.sub("", line)
            assert not re.search(r"\{\{\s*[a-z_]+\.", rest), (p.name, line)


def test_the_cli_records_what_it_prints(tmp_path):
    """`wmrslip verify` under WMRSLIP_FIGURES: the file holds exactly the
    key=value lines of its stdout."""
    path = tmp_path / "verify.txt"
    env = {**os.environ, figures.ENV: str(path)}
    res = subprocess.run([sys.executable, "-m", "wmrslip.cli", "verify"], env=env,
                         capture_output=True, text=True, check=True)
    printed = [ln for ln in res.stdout.splitlines() if figures.FIGURE_LINE.match(ln)]
    assert any(ln.startswith("sampled_radius_paper_line=") for ln in printed)
    assert path.read_text().splitlines() == printed
