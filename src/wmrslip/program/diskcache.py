"""Results of exact checks kept on disk, keyed by the hash of everything they
are computed from: the source of the modules that compute them (the
design, the program, the verifier and the gains' conditions), the versions
of the libraries they run on, and the inputs (e.g. the gains file's
values). A change of any of them is a new key, so a stale result is never
read; `WMRSLIP_NO_CACHE=1` turns the cache off. Stored as JSON under
`paths.cache()/checks`."""

import hashlib
import json
import os
import platform
from functools import cache
from importlib import metadata
from pathlib import Path

from wmrslip import paths

SOURCES = ("design", "program", "verification.py", "config/conditions.py",
           "config/gains.py")
LIBRARIES = ("sympy", "mpmath", "numpy")


@cache
def source_hash() -> str:
    h = hashlib.sha256()
    for entry in SOURCES:
        root = paths.PACKAGE / entry
        files = sorted(root.rglob("*.py")) if root.is_dir() else [root]
        for f in files:
            h.update(str(f.relative_to(paths.PACKAGE)).encode())
            h.update(f.read_bytes())
    for lib in LIBRARIES:
        h.update(f"{lib}={metadata.version(lib)}".encode())
    h.update(platform.python_version().encode())
    return h.hexdigest()


def _path(kind: str, inputs) -> Path:
    key = hashlib.sha256(json.dumps([source_hash(), kind, inputs], sort_keys=True,
                                    default=str).encode()).hexdigest()[:32]
    return paths.cache() / "checks" / f"{kind}-{key}.json"


def enabled() -> bool:
    return os.environ.get("WMRSLIP_NO_CACHE", "") not in ("1", "true", "yes")


def load(kind: str, inputs):
    """The stored result for (kind, inputs), or None."""
    if not enabled():
        return None
    p = _path(kind, inputs)
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def store(kind: str, inputs, value) -> None:
    """Keep `value` (JSON-able) for (kind, inputs); a cache that cannot be
    written is skipped, never an error."""
    if not enabled():
        return
    p = _path(kind, inputs)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(value, allow_nan=True))
        tmp.replace(p)
    except OSError:
        pass


def cached(kind: str, inputs, compute):
    """load(kind, inputs), or compute() stored."""
    value = load(kind, inputs)
    if value is None:
        value = compute()
        store(kind, inputs, value)
    return value
