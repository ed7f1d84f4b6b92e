"""`make misra`: cppcheck's MISRA C:2012 addon (Debian's cppcheck) on every
generated C file: generated/ (the default build, the example, the plant,
the EKF) and the step of each update law and the EKF, double and float. Prints one line per finding
and a summary; exits 1 on a finding outside DEVIATIONS. Skipped, with exit
status 0, where cppcheck is missing."""

import re
import shutil
import subprocess
from pathlib import Path

from wmrslip import paths
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import LAWS, OBSERVERS, REALS, Variant

# Advisory rules kept, each with its reason (also in docs/checks.md).
DEVIATIONS = {
    "2.5": "advisory: wmr.h and wmr_ekf.h define macros (status codes, WMR_PARAM_<NAME>, "
           "sizes, version) for the caller that wmr.c / wmr_ekf.c do not use all of",
}
FINDING = re.compile(
    r"^(?P<file>[^:\n]+):(?P<line>\d+):\d+: \w+: .*\[misra-c2012-(?P<rule>[\d.]+)\]", re.M)


def units() -> list[tuple[Path, list[Path]]]:
    """(source, include dirs) of every generated translation unit checked:
    the committed generated/ of a checkout, and every build rendered."""
    GENERATED = paths.generated() if paths.checkout() is not None else None
    out = [] if GENERATED is None else [(GENERATED / "double" / "wmr.c", [GENERATED / "double"]),
           (GENERATED / "float" / "wmr.c", [GENERATED / "float"]),
           (GENERATED / "wmr_plant.c", [GENERATED]),
           (GENERATED / "main.c", [GENERATED / "float", GENERATED]),
           (GENERATED / "double" / "wmr_ekf.c", [GENERATED / "double"]),
           (GENERATED / "float" / "wmr_ekf.c", [GENERATED / "float"])]
    for observer in OBSERVERS:
        for law in LAWS:
            for real in REALS:
                src = source_dir(Variant(law, observer, real))
                out.append((src / "wmr.c", [src]))
    for real in REALS:  # the EKF peer (its rendered build)
        src = ekf_lib.source_dir(real)
        out.append((src / "wmr_ekf.c", [src]))
    # a build identical to one already listed (generated/ is the gains
    # file's law) is checked once
    seen, unique = set(), []
    for source, includes in out:
        key = (source.read_bytes(), *(h.read_bytes() for d in includes
                                      for h in sorted(d.glob("*.h"))))
        if key not in seen:
            seen.add(key)
            unique.append((source, includes))
    return unique


def check(source: Path, includes) -> list[tuple[str, int, str]]:
    """[(file name, line, rule)] of the addon's findings on one unit."""
    proc = subprocess.run(["cppcheck", "--addon=misra", "--std=c99", "--inline-suppr", "-q",
                           "--error-exitcode=0", *(f"-I{d}" for d in includes), str(source)],
                          capture_output=True, text=True)
    return [(Path(m["file"]).name, int(m["line"]), m["rule"])
            for m in FINDING.finditer(proc.stderr)]


def report() -> int:
    """Print the MISRA C:2012 findings outside the deviations; 1 if any."""
    if shutil.which("cppcheck") is None:
        print("misra: skipped, cppcheck is not installed (apt-get install cppcheck)")
        return 0
    bad = 0
    counts: dict[str, int] = {}
    for source, includes in units():
        for name, line, rule in check(source, includes):
            counts[rule] = counts.get(rule, 0) + 1
            if rule not in DEVIATIONS:
                bad += 1
                print(f"{source.parent.name}/{name}:{line}: MISRA C:2012 rule {rule}")
    summary = " ".join(f"rule_{r}={n}" for r, n in sorted(counts.items()))
    print(f"misra_units={len(units())} misra_findings_outside_deviations={bad} {summary}")
    for rule, why in DEVIATIONS.items():
        print(f"(deviation {rule}: {why})")
    return 1 if bad else 0

