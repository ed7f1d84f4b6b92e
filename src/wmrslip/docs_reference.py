"""The reference pages of the documentation site, generated from the code
itself when the site is built (`make docs`; docs/hooks.py calls these), so
they cannot drift from it: the CLI reference from the argparse parsers of
`wmrslip.cli`, the configuration reference from the JSON Schemas of the
file kinds (`wmrslip schema KIND`). Nothing generated is committed."""

import argparse
import functools
import importlib
import json
import re

from wmrslip.cli.main import SUBCOMMANDS, build_parser
from wmrslip.cli.schema import schema_text

WIDTH = 88  # help text width: fixed, so the page does not follow the terminal

CONFIG_KINDS = ("gains", "scenario", "sweep", "tune", "replay")
KIND_TITLES = {"gains": "Gains file", "scenario": "Scenario file",
               "sweep": "Sweep spec", "tune": "Tuning spec",
               "replay": "Replay configuration"}


# --- CLI ------------------------------------------------------------------

def subcommand_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every subcommand's parser with its arguments added, as `wmrslip`
    itself adds them when the subcommand runs."""
    _, parsers = build_parser()
    for name, (module_name, _) in SUBCOMMANDS.items():
        importlib.import_module(module_name).add_arguments(parsers[name])
    return parsers


def _help(parser: argparse.ArgumentParser) -> str:
    parser.formatter_class = functools.partial(argparse.HelpFormatter, width=WIDTH)
    return parser.format_help().rstrip()


def _nested(parser: argparse.ArgumentParser):
    """The sub-subcommands of a parser (e.g. `wmrslip check size`)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def _fence(text: str) -> list[str]:
    return ["```text", text, "```", ""]


def cli_reference() -> str:
    """The CLI reference page (Markdown): `wmrslip --help`, then each
    subcommand's `--help` (and its own subcommands')."""
    top, _ = build_parser()
    lines = ["# CLI reference", "",
             "Generated from the command's own argument parsers when the site is built: "
             "each section is what `wmrslip COMMAND --help` prints. Every configuration "
             "error prints one line naming the file and the key and exits 2.", "",
             "## wmrslip", ""] + _fence(_help(top))
    for name, parser in subcommand_parsers().items():
        lines += [f"## wmrslip {name}", ""] + _fence(_help(parser))
        for sub_name, sub in _nested(parser):
            lines += [f"### wmrslip {name} {sub_name}", ""] + _fence(_help(sub))
    return "\n".join(lines)


# --- configuration ----------------------------------------------------------

def schemas() -> dict[str, dict]:
    """The JSON Schema of each configuration file kind, as `wmrslip schema`
    prints it."""
    return {kind: json.loads(schema_text(kind)) for kind in CONFIG_KINDS}


def _cell(text) -> str:
    """Text safe inside a Markdown table cell."""
    text = " ".join(str(text).split())
    for raw, escaped in (("\\", "\\\\"), ("|", "\\|"), ("*", "\\*"), ("<", "&lt;"),
                         ("`", "\\`")):
        text = text.replace(raw, escaped)
    return text


def _num(x) -> str:
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        x = int(x)
    if isinstance(x, int) and abs(x) >= 100_000:
        return f"{x:.6g}"
    return repr(x) if isinstance(x, float) else str(x)


def _count(n: int, unit: str) -> str:
    return f"{_num(n)} {unit}" + ("" if n == 1 else "s")


def _value(x) -> str:
    return "`" + json.dumps(x) + "`"


def _ref_name(schema: dict) -> str | None:
    ref = schema.get("$ref")
    return ref.rsplit("/", 1)[-1] if ref else None


class _Renderer:
    """Renders one schema: a table per object, each object reached from the
    root (through `$ref`, arrays, unions and tables) a sub-section named by
    its TOML table path."""

    def __init__(self, kind: str, schema: dict):
        self.kind = kind
        self.schema = schema
        self.defs = schema.get("$defs", {})
        self.anchors: dict[str, str] = {}   # def name -> anchor of its section
        self.queue: list[tuple[str, str]] = []  # (def name, TOML path) to render

    def anchor(self, name: str, path: str) -> str:
        if name not in self.anchors:
            slug = re.sub(r"[^a-z0-9]+", "-", f"{self.kind} {path} {name}".lower()).strip("-")
            self.anchors[name] = slug
            self.queue.append((name, path))
        return self.anchors[name]

    def type_of(self, s: dict, path: str) -> str:
        name = _ref_name(s)
        if name:
            target = self.defs.get(name, {})
            if target.get("type") == "object" or "properties" in target:
                return f"[{name}](#{self.anchor(name, path)})"
            return self.type_of(target, path)
        for key in ("anyOf", "oneOf"):
            if key in s:
                return " or ".join(self.type_of(x, path) for x in s[key])
        if "const" in s:
            return _value(s["const"])
        if "enum" in s:
            return " \\| ".join(_value(v) for v in s["enum"])
        t = s.get("type")
        if t == "array":
            if "prefixItems" in s:
                inner = ", ".join(self.type_of(x, path) for x in s["prefixItems"])
                return f"[{inner}]"
            items = s.get("items", {})
            item_path = f"[[{path.strip('[]')}]]" if _ref_name(items) else path
            inner = self.type_of(items, item_path) if items else "any"
            bounds = self.bounds(items) if items and not _ref_name(items) else ""
            if bounds and items.get("type") == "array":
                return f"array of ({inner}, {bounds})"
            return f"array of {inner}" + (f" ({bounds})" if bounds else "")
        if t == "object":
            extra = s.get("additionalProperties")
            if isinstance(extra, dict):
                sub = f"{path.strip('[]')}.KEY"
                return f"table of {self.type_of(extra, f'[{sub}]')}"
            return "table"
        if isinstance(t, list):
            return " or ".join(t)
        return {"number": "number", "integer": "integer", "string": "string",
                "boolean": "boolean", "null": "null"}.get(t, t or "any")

    @staticmethod
    def bounds(s: dict) -> str:
        parts = []
        for key, op in (("minimum", ">="), ("exclusiveMinimum", ">"),
                        ("maximum", "&lt;="), ("exclusiveMaximum", "&lt;")):
            if key in s:
                parts.append(f"{op} {_num(s[key])}")
        for low, high, unit in (("minItems", "maxItems", "item"),
                                ("minLength", "maxLength", "character"),
                                ("minProperties", "maxProperties", "key")):
            lo, hi = s.get(low), s.get(high)
            if lo is not None and lo == hi:
                parts.append(f"exactly {_count(lo, unit)}")
                continue
            if lo:
                parts.append(f"at least {_count(lo, unit)}")
            if hi is not None:
                parts.append(f"at most {_count(hi, unit)}")
        if "pattern" in s:
            parts.append(f"matches `{s['pattern']}`")
        for key in ("anyOf", "oneOf"):
            for x in s.get(key, []):
                b = _Renderer.bounds(x)
                if b:
                    parts.append(b)
        return ", ".join(parts)

    def table(self, obj: dict, path: str) -> list[str]:
        props = obj.get("properties", {})
        if not props:
            return ["No keys.", ""]
        required = set(obj.get("required", []))
        rows = ["| key | type | required | default | bounds | description |",
                "|---|---|---|---|---|---|"]
        for key, s in props.items():
            sub_path = f"[{key}]" if path == "" else f"[{path.strip('[]')}.{key}]"
            default = _value(s["default"]) if "default" in s else ""
            rows.append(f"| `{key}` | {self.type_of(s, sub_path)} | "
                        f"{'yes' if key in required else 'no'} | {default} | "
                        f"{self.bounds(s)} | {_cell(s.get('description', ''))} |")
        extra = obj.get("additionalProperties")
        tail = ["", "Unknown keys are errors."] if extra is False else []
        return rows + tail + [""]

    def render(self) -> list[str]:
        s = self.schema
        lines = [f"## {KIND_TITLES[self.kind]} (`{self.kind}`) {{#{self.kind}}}", ""]
        if s.get("description"):
            lines += [_cell(s["description"]).replace("\\|", "|"), ""]
        lines += [f"Top level (`wmrslip schema {self.kind}`):", ""]
        lines += self.table(s, "")
        done = set()
        while self.queue:
            name, path = self.queue.pop(0)
            if name in done:
                continue
            done.add(name)
            obj = self.defs[name]
            kind = obj.get("properties", {}).get("kind", {})
            tag = f", `kind = {_value(kind['const'])[1:-1]}`" if "const" in kind else ""
            lines += [f"### `{path}`: {name}{tag} {{#{self.anchors[name]}}}", ""]
            if obj.get("description"):
                lines += [_cell(obj["description"]), ""]
            lines += self.table(obj, path)
        return lines


def config_reference() -> str:
    """The configuration reference page (Markdown): each file kind's keys
    with type, bounds and description, each nested table a sub-section."""
    lines = ["# Configuration reference", "",
             "Generated from the JSON Schemas of the configuration models when the site is "
             "built (`wmrslip schema KIND` prints each; the committed copies are under "
             "`schemas/`). Bounds are what the file is checked against on load; the "
             "cross-field rules and the conditions `wmrslip verify` derives come on top "
             "(see [Configuration files](../configuration.md)).", ""]
    for kind, schema in schemas().items():
        lines += _Renderer(kind, schema).render()
    return "\n".join(lines)
