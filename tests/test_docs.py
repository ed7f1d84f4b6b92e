"""The README and the documentation site: the README stays short and its
links resolve, no page names an internal ticket, and the reference pages
generated at build time (docs/hooks.py, wmrslip.docs_reference) cover every
subcommand and every configuration key. `make docs` builds the site itself
(strict)."""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from wmrslip import docs_reference
from wmrslip.cli.main import SUBCOMMANDS

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
TICKET = re.compile(r"(?i)issue\s*#?\d")
# [text](target) and ![alt](target); a target ends at whitespace or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


def _strip_code(text: str) -> str:
    """The text outside fenced code blocks and inline code spans."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


@pytest.fixture(scope="module")
def cli_text() -> str:
    return docs_reference.cli_reference()


@pytest.fixture(scope="module")
def config_text() -> str:
    return docs_reference.config_reference()


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 160, f"README.md has {len(lines)} lines (at most 160)"


def test_readme_names_the_test_command():
    assert "make test" in README.read_text(encoding="utf-8")


def test_docs_pages_exist():
    names = {p.relative_to(DOCS).as_posix() for p in _pages()}
    for page in ("index.md", "getting-started.md", "embedding.md", "checks.md",
                 "internals.md", "results.md", "design/errata.md"):
        assert page in names


@pytest.mark.parametrize("path", [README, *_pages()], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_ticket_numbers(path):
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        assert not TICKET.search(line), f"{path.relative_to(ROOT)}:{n}: {line.strip()}"


def test_generated_references_name_no_ticket(cli_text, config_text):
    for name, text in (("CLI reference", cli_text), ("configuration reference", config_text)):
        hits = [line for line in text.splitlines() if TICKET.search(line)]
        assert not hits, f"{name}: {hits[:3]}"


def _relative_links(path: Path) -> list[str]:
    targets = LINK.findall(_strip_code(path.read_text(encoding="utf-8")))
    return [t for t in targets
            if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_readme_links_resolve():
    links = _relative_links(README)
    assert links, "README.md links no docs page"
    for target in links:
        file = (README.parent / target.split("#", 1)[0]).resolve()
        assert file.is_file(), f"README.md links {target}, which does not exist"
        assert ROOT in file.parents, f"README.md links {target}, outside the repository"


def test_readme_links_every_docs_page():
    linked = {(README.parent / t.split("#", 1)[0]).resolve() for t in _relative_links(README)}
    missing = [p.relative_to(ROOT).as_posix() for p in _pages() if p.resolve() not in linked]
    assert not missing, f"README.md does not link {missing}"


def test_docs_point_nowhere_outside_the_repository():
    for path in [README, *_pages()]:
        text = path.read_text(encoding="utf-8")
        assert "../shared" not in text and "../support" not in text, path.name


def test_cli_reference_names_the_environment_variables(cli_text):
    for var in ("WMRSLIP_CACHE", "WMRSLIP_NO_CACHE", "WMRSLIP_FIGURES"):  # what src/ reads
        assert f"{var}=" in cli_text, var


def test_cli_reference_covers_every_subcommand(cli_text):
    for name in SUBCOMMANDS:
        assert f"## wmrslip {name}" in cli_text, name
        assert f"usage: wmrslip {name}" in cli_text, name
    for check in ("size", "misra", "fuzz", "pil"):
        assert f"usage: wmrslip check {check}" in cli_text, check


def test_config_reference_covers_every_top_level_key(config_text):
    for kind, schema in docs_reference.schemas().items():
        section = config_text.split(f"{{#{kind}}}", 1)
        assert len(section) == 2, f"no section for {kind}"
        body = re.split(r"^## ", section[1], maxsplit=1, flags=re.M)[0]
        for key in schema["properties"]:
            assert f"| `{key}` |" in body, f"{kind}: {key}"


def test_config_reference_covers_nested_tables(config_text):
    """Every key of every object the schemas define is a row somewhere."""
    for kind, schema in docs_reference.schemas().items():
        for name, obj in schema.get("$defs", {}).items():
            for key in obj.get("properties", {}):
                assert f"| `{key}` |" in config_text, f"{kind}: {name}.{key}"


def _hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_results_page_has_the_report_markers():
    hooks = _hooks()
    text = (DOCS / hooks.RESULTS_PAGE).read_text(encoding="utf-8")
    assert text.index(hooks.START) < text.index(hooks.END)
    assert "make" in text.split(hooks.START, 1)[1]


def test_report_inclusion_rewrites_links(tmp_path):
    hooks = _hooks()
    report_dir = tmp_path / "out" / "report"
    report_dir.mkdir(parents=True)
    (report_dir / "line.png").write_bytes(b"png")
    (tmp_path / "out" / "sweep").mkdir()
    (tmp_path / "out" / "sweep" / "hist.png").write_bytes(b"png")
    report = report_dir / "report.md"
    report.write_text("# wmrslip report\n\n## Runs\n\n![line](line.png)\n"
                      "![hist](../sweep/hist.png)\n![pareto](../tune/pareto.png)\n"
                      "[web](https://example.org) [summary](../sweep/summary.md)\n"
                      "```\n![code](x.png)\n```\n", encoding="utf-8")
    text, files = hooks.include_report(report)
    assert "# wmrslip report" not in text
    assert "![line](results/report/line.png)" in text
    assert "![hist](results/sweep/hist.png)" in text
    assert "pareto.png" in text and "![pareto]" not in text
    assert "[web](https://example.org)" in text and "[summary]" not in text
    assert "![code](x.png)" in text
    assert files == {"results/report/line.png": report_dir / "line.png",
                     "results/sweep/hist.png": tmp_path / "out" / "sweep" / "hist.png"}


def test_mkdocs_nav_lists_every_page():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    for page in _pages():
        assert page.relative_to(DOCS).as_posix() in nav, page.name
    for generated in ("reference/cli.md", "reference/configuration.md"):
        assert generated in nav


def _build_site(tmp_path, out):
    env = {**os.environ, "WMRSLIP_OUT": str(out), "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True)


def test_site_takes_its_figures_from_the_out_folder_and_fails_on_a_missing_one(tmp_path):
    """`make docs` as it runs (strict): a figures file that lacks a key a page
    quotes fails the build naming it; with the key there the page shows the
    value (and a site built without any out folder names the command)."""
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "size.txt").write_text("m4f_step_stack_bytes=104\n")
    res = _build_site(tmp_path, out)
    assert res.returncode != 0
    assert "has no 'm4f_step_text_bytes'" in res.stderr and "make size" in res.stderr
    (out / "figures" / "size.txt").write_text(
        "m4f_step_text_bytes=98765\nm4f_step_stack_bytes=104\n"
        "m4f_ekf_step_text_bytes=5822\nm4f_ekf_step_stack_bytes=256\n")
    res = _build_site(tmp_path, out)
    assert res.returncode == 0, res.stderr
    page = (tmp_path / "site" / "embedding" / "index.html").read_text(encoding="utf-8")
    assert "98765 B of text" in page
    assert "`bench.instructions_per_step`" not in page and "instructions_per_step=" in page
