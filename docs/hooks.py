"""MkDocs hooks (mkdocs.yml `hooks:`): the pages made when the site is built.

- reference/cli.md and reference/configuration.md, generated from the
  argparse parsers and the JSON Schemas (`wmrslip.docs_reference`);
- results.md: the report `make` writes (out/report/report.md), with its
  figures copied into the site, in place of the page's placeholder; without
  a report the placeholder stays and says how to get one;
- on every page, each figure token (`{{ bench.gnss_share_reentered:.1% }}`)
  becomes the value `make` wrote under out/ (`wmrslip.figures`); a figure
  not measured yet shows its key and the command that prints it, and a
  token naming an unknown source or key fails the strict build.

Nothing generated is written into docs/ or committed.
"""

import logging
import os
import re
from pathlib import Path

from mkdocs.structure.files import File

from wmrslip.docs_reference import cli_reference, config_reference
from wmrslip.figures import render

ROOT = Path(__file__).resolve().parent.parent
# The folder `make` writes (its OUT; `make docs` passes it as WMRSLIP_OUT).
OUT = Path(os.environ.get("WMRSLIP_OUT") or ROOT / "out")
REPORT = OUT / "report" / "report.md"
RESULTS_PAGE = "results.md"
START, END = "<!-- report:start -->", "<!-- report:end -->"
FIGURES = "results"  # the report's files go under this folder of the site

_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
_report: str | None = None
_figures: dict = {}  # the figure sources read in this build
log = logging.getLogger("mkdocs.plugins.wmrslip")


def include_report(report: Path, prefix: str = FIGURES) -> tuple[str, dict[str, Path]]:
    """The report's Markdown as a part of the results page, and the files it
    links to (site path -> file). Its title goes (the page has one), every
    relative link is rewritten to the copy in the site, and a link to a file
    that does not exist (or to another Markdown file) becomes plain text."""
    base = report.parent
    files: dict[str, Path] = {}

    def link(match: re.Match) -> str:
        bang, text, target = match.groups()
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            return match.group(0)
        path = (base / target).resolve()
        if path.is_file() and path.suffix != ".md":
            try:
                rel = path.relative_to(base.parent.resolve())
            except ValueError:  # outside the output folder: not copied
                return f"{text} (`{target}`)"
            uri = f"{prefix}/{rel.as_posix()}"
            files[uri] = path
            return f"{bang}[{text}]({uri})"
        if bang:
            return f"*(figure `{target}` not written by this run)*"
        return f"{text} (`{target}`)"

    lines, fenced = [], False
    for i, line in enumerate(report.read_text(encoding="utf-8").splitlines()):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        if i == 0 and line.startswith("# "):
            continue
        lines.append(line if fenced else _LINK.sub(link, line))
    return "\n".join(lines).strip() + "\n", files


def on_files(files, config):
    global _report
    _figures.clear()
    files.append(File.generated(config, "reference/cli.md", content=cli_reference()))
    files.append(File.generated(config, "reference/configuration.md",
                                content=config_reference()))
    _report = None
    if REPORT.is_file():
        _report, figures = include_report(REPORT)
        for uri, path in figures.items():
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def on_page_markdown(markdown, page, config, files):
    markdown, problems = render(markdown, OUT, _figures)
    for problem in problems:  # a warning: the strict build fails on it
        log.warning("%s: %s", page.file.src_uri, problem)
    if page.file.src_uri != RESULTS_PAGE or _report is None:
        return markdown
    head, _, rest = markdown.partition(START)
    _, _, tail = rest.partition(END)
    return f"{head}{_report}\n{tail}"
