"""Render the templates into the files of `generated/` (in memory), write
them, or compare them with a committed copy."""

import difflib
import functools
import hashlib
import json
import os
import tempfile
from pathlib import Path

import jinja2

from wmrslip import paths
from wmrslip.codegen.context import canonical_json, render_context, sha256_text
from wmrslip.codegen.ekf_context import ekf_variants
from wmrslip.codegen.flags import STRICT_WARNINGS
from wmrslip.config.base import ConfigError
from wmrslip.config.gains import Gains, load_gains
from wmrslip.program.step import DEFAULT, Variant

TEMPLATES = paths.TEMPLATES

# (template, output path, variant of the step or None)
FILES = (
    ("wmr.h.j2", "double/wmr.h", "double"),
    ("wmr.c.j2", "double/wmr.c", "double"),
    ("wmr.h.j2", "float/wmr.h", "float"),
    ("wmr.c.j2", "float/wmr.c", "float"),
    ("wmr_ekf.h.j2", "double/wmr_ekf.h", "ekf_double"),
    ("wmr_ekf.c.j2", "double/wmr_ekf.c", "ekf_double"),
    ("wmr_ekf.h.j2", "float/wmr_ekf.h", "ekf_float"),
    ("wmr_ekf.c.j2", "float/wmr_ekf.c", "ekf_float"),
    ("wmr_plant.h.j2", "wmr_plant.h", None),
    ("wmr_plant.c.j2", "wmr_plant.c", None),
    ("main.c.j2", "main.c", None),
    ("Makefile.j2", "Makefile", None),
    ("CMakeLists.txt.j2", "CMakeLists.txt", None),
    ("gitignore.j2", ".gitignore", None),
)

# Build products of the generated Makefile and CMake build (a folder: "/"),
# which the generated .gitignore names: neither stale nor extra.
BUILD_PRODUCTS = ("example_double", "example_float", "ekf_double.o", "ekf_float.o", "build/")
IGNORED = tuple(p.rstrip("/") for p in BUILD_PRODUCTS)

# The paper's straight-line case (Section VI) for the example main.c.
EXAMPLE = {"v_r": "0.5", "omega_r": "0.0", "X0": "-2.0", "Y0": "-2.0", "heading_guess": "0.0",
           "a_L": "1.5", "a_R": "2.0", "duration": "20.0", "print_every": "100"}


def environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True,
                              autoescape=False)


def render_variant(variant: Variant, gains: Gains | None = None) -> dict:
    """{"wmr.h": text, "wmr.c": text} of one build (the build cache's input)."""
    gains = gains if gains is not None else load_gains()
    real = variant.real
    ctx = render_context(gains, variant, reals=(real,), whole=False)
    env = environment()
    out = {}
    for template, path, file_real in FILES:
        if file_real == real:
            data = dict(ctx, template=template, **ctx["variants"][real])
            out[path.split("/")[-1]] = env.get_template(template).render(data)
    return out


def render_all(gains: Gains, variant: Variant | None = None) -> dict[str, str]:
    """{relative path: text} of every generated file, manifest.json included,
    of `variant`'s law and observer (default: the gains file's), both reals."""
    ctx = render_context(gains, variant or Variant.of(gains))
    ctx["variants"].update(ekf_variants(gains))
    ctx["example"] = EXAMPLE
    ctx["warning_flags"] = " ".join(STRICT_WARNINGS)
    ctx["build_products"] = list(BUILD_PRODUCTS)
    env = environment()
    files = {}
    for template, path, file_real in FILES:
        data = dict(ctx, template=template)
        if file_real is not None:
            data.update(ctx["variants"][file_real])
        files[path] = env.get_template(template).render(data)
    manifest = {
        "context": ctx,
        "context_hash": sha256_text(canonical_json(ctx)),
        "design_hash": ctx["design_hash"],
        "gains_hash": ctx["gains_hash"],
        "files": {p: sha256_text(t) for p, t in sorted(files.items())},
        "templates": {t.name: sha256_text(t.read_text()) for t in sorted(TEMPLATES.glob("*.j2"))},
    }
    files["manifest.json"] = canonical_json(manifest)
    return files


@functools.cache
def source_dir(variant: Variant = DEFAULT, cache: Path | None = None) -> Path:
    """Folder holding wmr.h and wmr.c of one build (update law, observer
    variant, real type), rendered from the design with the paper's gains as
    defaults into the cache, in a folder
    named by the hash of the text (written once)."""
    return _cached_folder(render_variant(variant), cache)


@functools.cache
def plant_dir(cache: Path | None = None) -> Path:
    """Folder holding wmr_plant.h and wmr_plant.c (the exact one-period
    plant the harness simulates), rendered like `source_dir`."""
    files = render_all(load_gains())
    return _cached_folder({Path(p).name: files[p] for p in PLANT_FILES}, cache)


def _cached_folder(files: dict[str, str], cache: Path | None) -> Path:
    """Write `files` once into a cache folder named by the hash of their text."""
    h = hashlib.sha256()
    for name, text in sorted(files.items()):
        h.update(name.encode() + b"\0" + text.encode() + b"\0")
    folder = (cache or paths.cache()) / f"src-{h.hexdigest()[:32]}"
    if not all((folder / n).is_file() for n in files):
        folder.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            fd, tmp = tempfile.mkstemp(dir=folder)
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, folder / name)
    return folder


PLANT_FILES = ("wmr_plant.h", "wmr_plant.c")




def _present(out: Path) -> set[str]:
    """Relative paths of the files under `out`, build products left out."""
    if not out.is_dir():
        return set()
    return {p.relative_to(out).as_posix() for p in out.rglob("*")
            if p.is_file() and p.relative_to(out).parts[0] not in IGNORED}


def previous_files(out: Path) -> set[str]:
    """The paths DIR's manifest.json says an earlier `generate` wrote (the
    only files `write` may remove); an empty or missing DIR has none. A
    non-empty DIR without a readable manifest is refused: its files are
    someone else's."""
    if not out.is_dir() or not any(out.iterdir()):
        return set()
    manifest = out / "manifest.json"
    try:
        listed = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ConfigError(f"{out}: not empty and has no generated manifest.json; "
                          "refusing to write into it (use an empty or new folder)") from None
    # only plain relative paths inside DIR, whatever the manifest says
    return {rel for rel in listed if isinstance(rel, str) and not Path(rel).is_absolute()
            and ".." not in Path(rel).parts} | {"manifest.json"}


def write(files: dict[str, str], out: Path) -> list[str]:
    """Write `files` under `out` and remove the files an earlier `generate`
    wrote there (its manifest.json) that it no longer holds; returns the
    removed paths. Files the manifest does not list are never touched."""
    earlier = previous_files(out)
    for rel, text in sorted(files.items()):
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    stale = sorted(rel for rel in earlier - set(files) if (out / rel).is_file())
    for rel in stale:
        (out / rel).unlink()
        for d in (out / rel).parents:  # folders the removal emptied, up to DIR
            if d == out or any(d.iterdir()):
                break
            d.rmdir()
    return stale


def differences(files: dict[str, str], out: Path) -> list[str]:
    """One line per generated file that is missing, differs or is extra under `out`."""
    problems = [f"extra: {rel} (not generated; stale?)"
                for rel in sorted(_present(out) - set(files))]
    for rel, text in sorted(files.items()):
        path = out / rel
        if not path.is_file():
            problems.append(f"missing: {rel}")
            continue
        old = path.read_text()
        if old != text:
            diff = list(difflib.unified_diff(old.splitlines(), text.splitlines(), lineterm="",
                                             n=0))
            changed = sum(1 for d in diff if d[:1] in "+-" and d[:3] not in ("+++", "---"))
            first = next((d for d in diff if d.startswith(("-", "+"))
                          and not d.startswith(("---", "+++"))), "")
            problems.append(f"differs: {rel} ({changed} lines changed; first: {first[:80]})")
    return problems
