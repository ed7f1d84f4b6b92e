"""The checks every generated step passes, as functions: the strict compile
(gcc and clang, no diagnostic at all), the object's symbols (nm: only libm
undefined, no writable data, only wmr_ names exported) and MISRA C:2012
findings outside the deviations. The tests run them on every build;
`wmrslip tune --generate` runs them on the folder it writes, so a tuned
build is held to what the committed one is."""

import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from functools import cache
from pathlib import Path

from wmrslip.checks import misra
from wmrslip.codegen.flags import STRICT_WARNINGS
from wmrslip.program.step import REALS

FLAGS = ("-std=c99", "-O2", *STRICT_WARNINGS)
WRITABLE = set("DdBbCGgSsVv")  # nm's letters for initialised, zeroed and common data


def compilers() -> list[str]:
    """The C compilers of the checks found on this machine."""
    return [cc for cc in ("gcc", "clang") if shutil.which(cc)]


def compile_strict(cc: str, source: Path, includes: Sequence[Path], obj: Path) -> str:
    """Compile one unit with the strict flags; '' when clean, else the
    compiler's diagnostics (any warning counts)."""
    proc = subprocess.run([cc, *FLAGS, *(f"-I{d}" for d in includes), "-c", str(source),
                           "-o", str(obj)], capture_output=True, text=True)
    if proc.returncode != 0 and not proc.stderr:
        return f"{cc} exited with status {proc.returncode}"
    return proc.stderr


@cache
def libm_symbols() -> frozenset:
    """The names the host's libm defines."""
    path = subprocess.run(["gcc", "-print-file-name=libm.so.6"], capture_output=True,
                          text=True).stdout.strip()
    out = subprocess.run(["nm", "-D", "--defined-only", path], capture_output=True,
                         text=True, check=True).stdout
    return frozenset(line.split()[-1].split("@")[0] for line in out.splitlines() if line)


def symbol_findings(obj: Path) -> list[str]:
    """What the object breaks of the firmware rules: a dependency beyond
    libm, writable data (state lives in the caller's structs), an exported
    name outside the wmr_ prefix."""
    rows = [line.split() for line in subprocess.run(
        ["nm", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()]
    undefined = {r[1] for r in rows if len(r) == 2 and r[0] == "U"}
    found = [f"undefined symbol {s} (not libm)" for s in sorted(undefined - libm_symbols())]
    found += [f"writable data {r[2]} ({r[1]})" for r in rows if len(r) == 3 and r[1] in WRITABLE]
    found += [f"exported {r[2]} without the wmr_ prefix" for r in rows
              if len(r) == 3 and r[1] == "T" and not r[2].startswith("wmr_")]
    return found


def misra_findings(source: Path, includes: Sequence[Path]) -> list[str]:
    """MISRA C:2012 findings outside codegen.misra.DEVIATIONS ([] without cppcheck)."""
    if shutil.which("cppcheck") is None:
        return []
    return [f"{name}:{line}: MISRA C:2012 rule {rule}"
            for name, line, rule in misra.check(source, includes) if rule not in misra.DEVIATIONS]


def step_findings(tree: Path) -> list[str]:
    """Every check on the step of a generated folder (double/ and float/):
    each compiler's strict build and its symbols, then MISRA. [] when all pass."""
    found = []
    with tempfile.TemporaryDirectory() as tmp:
        for real in REALS:
            src = tree / real
            for cc in compilers():
                obj = Path(tmp) / f"{real}_{cc}.o"
                diagnostics = compile_strict(cc, src / "wmr.c", [src], obj)
                if diagnostics:
                    found.append(f"{real}/wmr.c, {cc}: {diagnostics.strip().splitlines()[0]}")
                    continue
                found += [f"{real}/wmr.c, {cc}: {f}" for f in symbol_findings(obj)]
            found += [f"{real}/{f}" for f in misra_findings(src / "wmr.c", [src])]
    return found
