"""The measured figures the docs quote, from the files `make` writes.

Every figure a docs page quotes is a token naming where it comes from, never
a number copied by hand: `{{ bench.gnss_share_reentered:.1% }}` is the line
`gnss_share_reentered=...` that `make bench` printed,
`{{ replay_husky.estimators.ekf.held_out.heading.value_deg:.2f }}` a value
of the summary `make replay` wrote. The site's build (docs/hooks.py) puts
the values in; a source that has not been written yet leaves the token as
the key and the command that prints it, so a site built on a fresh clone
says where each figure comes from.

Key=value figures reach their files through `WMRSLIP_FIGURES`: with it set,
the CLI appends every line of the form `key=value` it prints on stdout to
that file (the Makefile sets it per target), and nothing else changes.
"""

import io
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

# A figure line, as `make bench`, `make size`, `make pil` and `wmrslip
# verify` print them: one or more key=value pairs, separated by spaces.
PAIR = re.compile(r"([a-z][a-z0-9_]*)=(\S+)")
FIGURE_LINE = re.compile(rf"^{PAIR.pattern}(?:\s+{PAIR.pattern})*$")
ENV = "WMRSLIP_FIGURES"


@dataclass(frozen=True)
class Source:
    path: str      # relative to the output folder (out/)
    target: str    # the make target that writes it

    @property
    def is_json(self) -> bool:
        return self.path.endswith(".json")


SOURCES = {
    "verify": Source("figures/verify.txt", "make verify"),
    "size": Source("figures/size.txt", "make size"),
    "pil": Source("figures/pil.txt", "make pil"),
    "bench": Source("figures/bench.txt", "make bench"),
    "replay_husky": Source("replay_husky/summary.json", "make replay"),
    "replay_jackal": Source("replay_jackal/summary.json", "make replay"),
}

# {{ SOURCE.KEY[*FACTOR][:FORMAT] }}: KEY dotted into a JSON summary; FACTOR
# scales (units: *100 for m -> cm); FORMAT is Python's format spec, and
# ".2g%" a percentage to 2 significant digits.
TOKEN = re.compile(r"\{\{\s*([a-z_]+)\.([A-Za-z0-9_./-]+?)(?:\*([0-9.e+-]+))?"
                   r"(?::([^}\s]+))?\s*\}\}")


class Recorder(io.TextIOBase):
    """stdout, with every complete `key=value` line also appended to `path`."""

    def __init__(self, stream, path: Path):
        self.stream, self.path, self.pending = stream, Path(path), ""

    def write(self, text: str) -> int:
        self.stream.write(text)
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        figures = [line for line in lines if FIGURE_LINE.match(line)]
        if figures:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a", encoding="utf-8") as f:
                f.write("\n".join(figures) + "\n")
        return len(text)

    def flush(self):
        self.stream.flush()


def recorder(stream):
    """`stream` wrapped in a Recorder when WMRSLIP_FIGURES is set, else itself."""
    path = os.environ.get(ENV)
    return Recorder(stream, Path(path)) if path else stream


def read_figures(path: Path) -> dict[str, str]:
    """The key=value pairs of a figures file's figure lines; the last value
    of a key wins."""
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if FIGURE_LINE.match(line.strip()):
            out.update(PAIR.findall(line))
    return out


def _lookup(doc, key: str):
    """`key`'s value in a JSON document: dotted names, an integer for a
    list's element (`sigma_u_final.0`)."""
    for part in key.split("."):
        if isinstance(doc, list) and part.isdigit() and int(part) < len(doc):
            doc = doc[int(part)]
        elif isinstance(doc, dict) and part in doc:
            doc = doc[part]
        else:
            raise KeyError(key)
    return doc


def _format(value, factor: str | None, spec: str | None) -> str:
    if factor is None and spec is None:
        return str(value)
    x = float(value) * (float(factor) if factor else 1.0)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if math.isnan(x):
        return "nan"
    spec = spec or "g"
    if spec.endswith("%") and spec[-2:-1] == "g":  # significant digits of a percentage
        return format(100 * x, spec[:-1]) + " %"
    text = format(x, spec)
    return text[:-1] + " %" if text.endswith("%") else text  # the docs' "12.5 %"


def render(markdown: str, out: Path, loaded: dict | None = None) -> tuple[str, list[str]]:
    """`markdown` with every figure token replaced from the files under
    `out`, and the problems found (unknown source, a key missing from a
    written source). A source not written yet renders its token as the key
    and the command that prints it. `loaded` caches the sources read."""
    loaded = {} if loaded is None else loaded
    problems = []

    def replace(m: re.Match) -> str:
        name, key, factor, spec = m.groups()
        source = SOURCES.get(name)
        if source is None:
            problems.append(f"unknown figure source {name!r} in {m.group(0)} "
                            f"(known: {', '.join(SOURCES)})")
            return m.group(0)
        if name not in loaded:
            path = out / source.path
            loaded[name] = None
            if path.is_file():
                loaded[name] = (json.loads(path.read_text(encoding="utf-8")) if source.is_json
                                else read_figures(path))
        doc = loaded[name]
        if doc is None:
            shown = key if source.is_json else f"{key}="
            return f"`{shown}` (`{source.target}`)"
        try:
            value = _lookup(doc, key) if source.is_json else doc[key]
            return _format(value, factor, spec)
        except KeyError:
            problems.append(f"{m.group(0)}: {out / source.path} has no {key!r} "
                            f"(run `{source.target}` again)")
        except (TypeError, ValueError) as exc:
            problems.append(f"{m.group(0)}: {exc}")
        return m.group(0)

    return TOKEN.sub(replace, markdown), problems
