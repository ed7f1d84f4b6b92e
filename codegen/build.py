"""Compile C sources into a shared library in a cache folder keyed by the
sources' contents, the headers they can see, the compiler and the flags
(build/cache/<sha256>/), so a stale library is never loaded under a name a
newer build also uses. No chdir; the build writes to a temporary name and
renames, so concurrent builds of the same key are safe."""

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
GENERATED = REPO / "generated"
CACHE = REPO / "build" / "cache"

STRICT_WARNINGS = ("-pedantic", "-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wshadow",
                   "-Wdouble-promotion")
BASE_FLAGS = ("-std=c99", "-O2", "-fPIC", *STRICT_WARNINGS)


@functools.cache
def source_dir(law: str, observer: str = "plain", real: str = "double",
               cache: Path = CACHE) -> Path:
    """Folder holding wmr.h and wmr.c of one build (update law, observer
    variant, real type), rendered from the design with the paper's gains as
    defaults into build/cache/src-<hash of the text>/ (written once)."""
    from .render import render_variant

    files = render_variant(law, observer, real)
    h = hashlib.sha256()
    for name, text in sorted(files.items()):
        h.update(name.encode() + b"\0" + text.encode() + b"\0")
    folder = cache / f"src-{h.hexdigest()[:32]}"
    if not all((folder / n).is_file() for n in files):
        folder.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            fd, tmp = tempfile.mkstemp(dir=folder)
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, folder / name)
    return folder


@functools.cache  # one `cc --version` per process, not one per cache lookup
def _compiler_id(cc: str) -> str:
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True)
    return out.stdout.splitlines()[0] if out.stdout else cc


def cache_key(sources: Sequence[Path], include_dirs: Sequence[Path], cc: str,
              flags: Sequence[str]) -> str:
    h = hashlib.sha256()
    for part in (cc, _compiler_id(cc), *flags):
        h.update(part.encode() + b"\0")
    files = [Path(s) for s in sources]
    for d in include_dirs:
        files += sorted(Path(d).glob("*.h"))
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def build_executable(sources: Sequence[Path], include_dirs: Sequence[Path] = (),
                     name: str = "a.out", cc: str = "gcc", flags: Sequence[str] = BASE_FLAGS,
                     ldflags: Sequence[str] = ("-lm",), cache: Path = CACHE,
                     depends: Sequence[Path] = ()) -> Path:
    """Path of the program `name` built from `sources` (a shared library
    when `flags` has -shared), cached under the key of everything it is
    built from (`depends`: other files it reads, e.g. a linker script).
    Written in a fresh temporary folder and renamed into place, so
    concurrent builds of the same key are safe."""
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(d).resolve() for d in include_dirs]
    key = cache_key([*sources, *depends], include_dirs, cc, [*flags, *ldflags])
    folder = cache / key
    out = folder / name
    if out.is_file():
        return out
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder))
    try:
        cmd = [cc, *flags, *(f"-I{d}" for d in include_dirs), "-o", str(tmp / name),
               *map(str, sources), *ldflags]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"{cc} failed ({proc.returncode}):\n{proc.stderr}")
        os.replace(tmp / name, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def build_shared(sources: Sequence[Path], include_dirs: Sequence[Path] = (), name: str = "lib",
                 cc: str = "gcc", flags: Sequence[str] = BASE_FLAGS,
                 ldflags: Sequence[str] = ("-lm",), cache: Path = CACHE) -> Path:
    """Path of the shared library built from `sources` (cached)."""
    return build_executable(sources, include_dirs, f"lib{name}.so", cc, (*flags, "-shared"),
                            ldflags, cache)
