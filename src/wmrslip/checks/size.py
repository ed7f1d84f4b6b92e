"""`make size`: one build of the step (composite law by default) for a
Cortex-M4F at -Os, float and double, with and without -fno-math-errno:
text per function (-ffunction-sections, arm-none-eabi-size -A), the whole
library's text/data/bss, and each function's stack (-fstack-usage). Prints
key=value lines; the headline (float, -fno-math-errno as docs/checks.md
recommends) as m4f_step_text_bytes= and m4f_step_stack_bytes=, and the
EKF peer's (wmr_ekf.c) as m4f_ekf_step_text_bytes= and
m4f_ekf_step_stack_bytes=. Skipped, with exit status 0, when the
toolchain is absent."""

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from wmrslip.codegen import ekf_lib
from wmrslip.codegen.flags import STRICT_WARNINGS
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import Variant

FLOAT = Variant(real="float")  # the headline build: the composite law in float

CC = "arm-none-eabi-gcc"
M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
# The Cortex-M4F build of the step (the PIL's target build too).
TARGET_FLAGS = ("-std=c99", *M4F, "-Os", "-ffunction-sections", "-fdata-sections",
                *STRICT_WARNINGS)
FLAGS = (*TARGET_FLAGS, "-fstack-usage")
NO_ERRNO = "-fno-math-errno"
FUNCTIONS = ("wmr_step", "wmr_configure", "wmr_init", "wmr_error", "wmr_params_default",
             "wmr_heading", "wmr_e3")


def measure(variant: Variant = FLOAT, errno: bool = False, src: Path | None = None) -> dict:
    """{"text", "data", "bss", "functions": {name: {"text", "stack"}}} of one build."""
    src = src if src is not None else source_dir(variant)
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "wmr.o"
        flags = [*FLAGS] + ([] if errno else [NO_ERRNO])
        subprocess.run([CC, *flags, f"-I{src}", "-c", str(src / "wmr.c"), "-o", str(obj)],
                       check=True)
        size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True,
                              check=True).stdout.splitlines()[1].split()
        sections = subprocess.run(["arm-none-eabi-size", "-A", str(obj)], capture_output=True,
                                  text=True, check=True).stdout.splitlines()
        funcs: dict[str, dict] = {}
        for line in sections:
            parts = line.split()
            if len(parts) >= 2 and parts[0].startswith(".text.") and parts[1].isdigit():
                funcs.setdefault(parts[0].removeprefix(".text."), {})["text"] = int(parts[1])
        for line in obj.with_suffix(".su").read_text().splitlines():
            where, nbytes, _kind = line.split("\t")
            funcs.setdefault(where.rsplit(":", 1)[-1], {})["stack"] = int(nbytes)
    return {"text": int(size[0]), "data": int(size[1]), "bss": int(size[2]), "functions": funcs}


def _call_graph(ci: str) -> tuple[dict[str, int], dict[str, set[str]]]:
    """({function: own stack bytes}, {caller: callees}) from gcc's
    -fcallgraph-info=su output (functions of other objects, e.g. libm's,
    have no stack figure)."""
    name = lambda title: title.rsplit(":", 1)[-1]  # noqa: E731
    stack = {name(m[1]): int(m[2]) for m in re.finditer(
        r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', ci)}
    calls: dict[str, set[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci):
        calls.setdefault(name(m[1]), set()).add(name(m[2]))
    return stack, calls


def measure_ekf(real: str = "float", errno: bool = False, src: Path | None = None) -> dict:
    """The EKF (wmr_ekf.c) on the M4F: {"text", "data", "bss", "functions":
    {name: {"text", "stack"}}, "step_text" (wmr_ekf_step and every function
    of the object it calls), "step_stack" (the deepest call path from
    wmr_ekf_step, by gcc's call graph; libm's sinf/cosf not counted),
    "libm_calls" (the library functions on those paths)}."""
    src = src if src is not None else ekf_lib.source_dir(real)
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "wmr_ekf.o"
        flags = [*FLAGS, "-fcallgraph-info=su"] + ([] if errno else [NO_ERRNO])
        subprocess.run([CC, *flags, f"-I{src}", "-c", str(src / "wmr_ekf.c"), "-o", str(obj)],
                       check=True)
        size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True,
                              check=True).stdout.splitlines()[1].split()
        sections = subprocess.run(["arm-none-eabi-size", "-A", str(obj)], capture_output=True,
                                  text=True, check=True).stdout.splitlines()
        stack, calls = _call_graph(obj.with_suffix(".ci").read_text())
    text = {p[0].removeprefix(".text."): int(p[1]) for p in map(str.split, sections)
            if len(p) >= 2 and p[0].startswith(".text.") and p[1].isdigit()}

    def reach(fn, seen):
        if fn not in seen:
            seen.add(fn)
            for g in calls.get(fn, ()):
                reach(g, seen)
        return seen

    def depth(fn):
        return stack.get(fn, 0) + max((depth(g) for g in calls.get(fn, ())), default=0)

    reached = reach("wmr_ekf_step", set())
    return {"text": int(size[0]), "data": int(size[1]), "bss": int(size[2]),
            "functions": {f: {"text": text.get(f, 0), "stack": stack.get(f, 0)}
                          for f in sorted(set(text) | set(stack))},
            "step_text": sum(text.get(f, 0) for f in reached),
            "step_stack": depth("wmr_ekf_step"),
            "libm_calls": sorted(f for f in reached if f not in stack)}


def report(law: str = "composite") -> int:
    """Print the M4F size and stack figures as key=value lines."""
    if shutil.which(CC) is None:
        print(f"size: skipped, {CC} is not installed (apt-get install gcc-arm-none-eabi)")
        return 0
    for real in ("float", "double"):
        for errno in (False, True):
            m = measure(Variant(law, "plain", real), errno)
            tag = f"m4f_{real}{'_errno' if errno else ''}"
            print(f"{tag}_library_text_bytes={m['text']} {tag}_library_data_bytes={m['data']} "
                  f"{tag}_library_bss_bytes={m['bss']}")
            for fn in FUNCTIONS:
                f = m["functions"].get(fn)
                if f:
                    print(f"{tag}_{fn}_text_bytes={f.get('text', 0)} "
                          f"{tag}_{fn}_stack_bytes={f.get('stack', 0)}")
            if (real, errno) == ("float", False):
                step = m["functions"]["wmr_step"]
                print(f"m4f_step_text_bytes={step['text']}")
                print(f"m4f_step_stack_bytes={step['stack']}")
                # the bias-estimating observer variant of the same law
                bias = measure(Variant(law, "bias", real), errno)["functions"]["wmr_step"]
                print(f"m4f_bias_step_text_bytes={bias['text']}")
                print(f"m4f_bias_step_stack_bytes={bias['stack']}")
    for real in ("float", "double"):
        for errno in (False, True):
            m = measure_ekf(real, errno)
            tag = f"m4f_ekf_{real}{'_errno' if errno else ''}"
            print(f"{tag}_library_text_bytes={m['text']} {tag}_library_data_bytes={m['data']} "
                  f"{tag}_library_bss_bytes={m['bss']} {tag}_step_text_bytes={m['step_text']} "
                  f"{tag}_step_stack_bytes={m['step_stack']}")
            for fn, f in m["functions"].items():
                print(f"{tag}_{fn}_text_bytes={f['text']} {tag}_{fn}_stack_bytes={f['stack']}")
            if (real, errno) == ("float", False):
                print(f"m4f_ekf_step_text_bytes={m['step_text']}")
                print(f"m4f_ekf_step_stack_bytes={m['step_stack']}")
                libm = " ".join(m["libm_calls"])
    print(f"(law {law}; -Os {' '.join(M4F)}; '_errno' lines: without {NO_ERRNO}, where "
          "sqrtf keeps its errno call; double uses software doubles on this FPU: use float)")
    print("(EKF: wmr_ekf_step's text is its own and that of every function it calls in "
          f"wmr_ekf.c; its stack the deepest call path, gcc -fcallgraph-info, without libm's "
          f"{libm}; targets 6144 B and 256 B)")
    return 0

