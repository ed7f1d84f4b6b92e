"""`make size`: the float step built for a Cortex-M4F at -Os; prints
text/data/bss (arm-none-eabi-size) and the worst stack usage
(-fstack-usage). Skipped, with exit status 0, when the toolchain is absent."""

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .build import GENERATED, STRICT_WARNINGS

CC = "arm-none-eabi-gcc"
FLAGS = ("-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16",
         "-Os", "-ffunction-sections", "-fdata-sections", "-fstack-usage", *STRICT_WARNINGS)


def measure(real: str = "float") -> dict:
    """{"text", "data", "bss", "stack_bytes", "stack_function"} of generated/<real>/wmr.c."""
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "wmr.o"
        subprocess.run([CC, *FLAGS, f"-I{GENERATED / real}", "-c", str(GENERATED / real / "wmr.c"),
                        "-o", str(obj)], check=True)
        size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True,
                              check=True).stdout.splitlines()[1].split()
        worst = ("", 0)
        for line in obj.with_suffix(".su").read_text().splitlines():
            where, nbytes, _kind = line.split("\t")
            if int(nbytes) > worst[1]:
                worst = (where.rsplit(":", 1)[-1], int(nbytes))
    return {"text": int(size[0]), "data": int(size[1]), "bss": int(size[2]),
            "stack_function": worst[0], "stack_bytes": worst[1]}


def main() -> int:
    if shutil.which(CC) is None:
        print(f"size: skipped, {CC} is not installed (apt-get install gcc-arm-none-eabi)")
        return 0
    for real in ("float", "double"):
        m = measure(real)
        print(f"size {real} step, Cortex-M4F -Os: text={m['text']} data={m['data']} "
              f"bss={m['bss']} worst_stack={m['stack_bytes']} bytes ({m['stack_function']})")
    print("(the double variant uses software double arithmetic on this FPU; use float)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
