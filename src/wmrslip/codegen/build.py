"""The compile cache: compile C sources into a shared library in a cache folder keyed by the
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

from wmrslip import paths
from wmrslip.codegen.flags import BASE_FLAGS

CACHE = paths.cache()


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
