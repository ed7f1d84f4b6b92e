"""Compile C sources into a shared library in a cache folder keyed by the
sources' contents, the headers they can see, the compiler and the flags
(build/cache/<sha256>/), so a stale library is never loaded under a name a
newer build also uses. No chdir; the build writes to a temporary name and
renames, so concurrent builds of the same key are safe."""

import hashlib
import os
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


def variant_dir(real: str) -> Path:
    return GENERATED / real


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


def build_shared(sources: Sequence[Path], include_dirs: Sequence[Path] = (), name: str = "lib",
                 cc: str = "gcc", flags: Sequence[str] = BASE_FLAGS,
                 ldflags: Sequence[str] = ("-lm",), cache: Path = CACHE) -> Path:
    """Path of the shared library built from `sources` (cached)."""
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(d).resolve() for d in include_dirs]
    key = cache_key(sources, include_dirs, cc, [*flags, *ldflags])
    folder = cache / key
    lib = folder / f"lib{name}.so"
    if lib.is_file():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
    os.close(fd)
    cmd = [cc, *flags, "-shared", *(f"-I{d}" for d in include_dirs), "-o", tmp,
           *map(str, sources), *ldflags]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise RuntimeError(f"{cc} failed ({proc.returncode}):\n{proc.stderr}")
    os.replace(tmp, lib)
    return lib
