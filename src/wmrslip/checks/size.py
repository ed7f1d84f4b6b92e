"""`make size`: one build of the step (composite law by default) for a
Cortex-M4F at -Os, float and double, with and without -fno-math-errno:
text per function (-ffunction-sections, arm-none-eabi-size -A), the whole
library's text/data/bss, and each function's stack (-fstack-usage). Prints
key=value lines; the headline (float, -fno-math-errno as docs/checks.md
recommends) as m4f_step_text_bytes= and m4f_step_stack_bytes=. Skipped,
with exit status 0, when the toolchain is absent."""

import shutil
import subprocess
import tempfile
from pathlib import Path

from wmrslip.codegen.flags import STRICT_WARNINGS
from wmrslip.codegen.render import source_dir

CC = "arm-none-eabi-gcc"
M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
# The Cortex-M4F build of the step (the PIL's target build too).
TARGET_FLAGS = ("-std=c99", *M4F, "-Os", "-ffunction-sections", "-fdata-sections",
                *STRICT_WARNINGS)
FLAGS = (*TARGET_FLAGS, "-fstack-usage")
NO_ERRNO = "-fno-math-errno"
FUNCTIONS = ("wmr_step", "wmr_configure", "wmr_init", "wmr_error", "wmr_params_default",
             "wmr_heading", "wmr_e3")


def measure(real: str = "float", law: str = "composite", errno: bool = False,
            src: Path | None = None, observer: str = "plain") -> dict:
    """{"text", "data", "bss", "functions": {name: {"text", "stack"}}} of one build."""
    src = src if src is not None else source_dir(law, observer, real)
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


def report(law: str = "composite") -> int:
    """Print the M4F size and stack figures as key=value lines."""
    if shutil.which(CC) is None:
        print(f"size: skipped, {CC} is not installed (apt-get install gcc-arm-none-eabi)")
        return 0
    for real in ("float", "double"):
        for errno in (False, True):
            m = measure(real, law, errno)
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
                bias = measure(real, law, errno, observer="bias")["functions"]["wmr_step"]
                print(f"m4f_bias_step_text_bytes={bias['text']}")
                print(f"m4f_bias_step_stack_bytes={bias['stack']}")
    print(f"(law {law}; -Os {' '.join(M4F)}; '_errno' lines: without {NO_ERRNO}, where "
          "sqrtf keeps its errno call; double uses software doubles on this FPU: use float)")
    return 0

