"""Every path the toolkit reads or writes, in one place.

Data the tool needs at run time ships inside the package (package data,
found through `importlib.resources`), so an installed wheel works from any
folder: the shipped configuration, the Jinja2 templates, the C sources of
the batch engine and of the checks. Two places exist only in a source
checkout: the committed `generated/` folder and the repository's
`build/cache`; an installed toolkit caches its builds in the user's cache
folder instead (`$WMRSLIP_CACHE`, else `$XDG_CACHE_HOME/wmrslip`, else
`~/.cache/wmrslip`).
"""

import os
from importlib.resources import files
from pathlib import Path

PACKAGE = Path(str(files("wmrslip")))
SCENARIOS = PACKAGE / "scenarios"
PAPER_GAINS = SCENARIOS / "gains_paper.toml"
# The recorded logs shipped with the package (a Clearpath Husky's first 200 s,
# data/logs/README.md for its source and licence) and the replay's configuration.
LOGS = PACKAGE / "data" / "logs"
HUSKY_LOG = LOGS / "husky_gps_first200s.bag"
REPLAY_HUSKY = SCENARIOS / "replay_husky.toml"
TEMPLATES = PACKAGE / "codegen" / "templates"
BATCH_C = PACKAGE / "harness" / "csrc"
CHECKS_C = PACKAGE / "checks" / "csrc"
PIL_C = CHECKS_C / "pil"
BENCH_C = CHECKS_C / "bench"
FUZZ_TARGET = CHECKS_C / "fuzz_target.c"
FUZZ_EKF_TARGET = CHECKS_C / "fuzz_ekf_target.c"


def checkout() -> Path | None:
    """The source checkout this package runs from (src layout), or None
    when it runs from an installed wheel."""
    root = PACKAGE.parent.parent
    return root if (root / "pyproject.toml").is_file() and (root / "generated").is_dir() else None


def generated() -> Path:
    """The committed `generated/` folder of the checkout."""
    root = checkout()
    if root is None:
        raise FileNotFoundError("the committed generated/ folder exists only in a source "
                                "checkout; render a build with `wmrslip generate --out DIR`")
    return root / "generated"


def cache() -> Path:
    """Where compiled builds and rendered sources are cached (keyed by the
    hash of everything they are built from, so a stale build is never read)."""
    if os.environ.get("WMRSLIP_CACHE"):
        return Path(os.environ["WMRSLIP_CACHE"])
    root = checkout()
    if root is not None:
        return root / "build" / "cache"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "wmrslip"
