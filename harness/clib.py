"""The harness's one loader of the generated C: `load(law, observer, real)`
builds one build of the step (rendered into the hash-keyed cache by
`codegen.build.source_dir`), the generated plant and the C closed loop
(csrc/sim_loop.c) into one shared library and binds it.

Every struct shared with C is made from one ordered list: the step's from
the design (`codegen.ctypes_api.structs`), the plant's from `design.plant`,
and the loop's set-up struct and trace/reference/noise columns from the
lists below, which are also printed into the header `wmr_sim_types.h` that
sim_loop.c includes (so the C and the ctypes side cannot disagree)."""

import ctypes
import hashlib
from functools import cache
from pathlib import Path

import numpy as np

from wmrslip.codegen.build import CACHE, GENERATED, build_shared, source_dir
from wmrslip.codegen.ctypes_api import (
    CTYPES_REAL,
    StepLibrary,
    declare_plant,
    load_step_library,
    plant_structs,
)

CSRC = Path(__file__).resolve().parent / "csrc"

# wmr_sim_setup: (name, "double" | "int32_t"), in order.
SIM_SETUP_FIELDS = (
    ("X0", "double"), ("Y0", "double"), ("theta0", "double"),  # initial pose
    ("heading_guess", "double"), ("a_hat_L0", "double"), ("a_hat_R0", "double"),  # wmr_init
    ("divergence_bound", "double"),  # m from the reference: stop beyond it
    ("slip_by_position", "int32_t"),  # 0: slip_L/slip_R arrays; 1: sand patches
    ("sand_spacing", "double"), ("sand_length", "double"), ("sand_offset", "double"),
    ("sand_a_L", "double"), ("sand_a_R", "double"),
)
# Columns of the reference and noise arrays passed to the loop.
REF_COLUMNS = ("x_ref", "y_ref", "cos_theta_ref", "sin_theta_ref", "v_ref", "omega_ref")
NOISE_COLUMNS = ("X", "Y", "gyro")
_CTYPES = {"double": ctypes.c_double, "int32_t": ctypes.c_int32}

SimSetup = type("wmr_sim_setup", (ctypes.Structure,),
                {"_fields_": [(n, _CTYPES[t]) for n, t in SIM_SETUP_FIELDS]})


def _enum(prefix, names, count):
    items = ", ".join(f"{prefix}{n.upper()}" for n in names)
    return f"enum {{ {items}, {count} }};\n"


def sim_types_header(trace_columns) -> str:
    """wmr_sim_types.h: the loop's struct and column indices, from the lists."""
    fields = "".join(f"    {t} {n};\n" for n, t in SIM_SETUP_FIELDS)
    return ("/* Written by harness/clib.py from its ordered lists; do not edit. */\n"
            "#ifndef WMR_SIM_TYPES_H\n#define WMR_SIM_TYPES_H\n#include <stdint.h>\n"
            f"typedef struct {{\n{fields}}} wmr_sim_setup;\n"
            + _enum("C_", trace_columns, "N_COLUMNS") + _enum("R_", REF_COLUMNS, "N_REF")
            + _enum("N_", NOISE_COLUMNS, "N_NOISE") + "#endif\n")


def _types_dir(trace_columns) -> Path:
    text = sim_types_header(trace_columns)
    folder = CACHE / f"simtypes-{hashlib.sha256(text.encode()).hexdigest()[:32]}"
    header = folder / "wmr_sim_types.h"
    if not header.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".tmp-{id(text)}"
        tmp.write_text(text)
        tmp.replace(header)
    return folder


@cache
def load(law: str = "composite", observer: str = "plain", real: str = "double") -> StepLibrary:
    """The step of (law, observer, real) with the plant and the C loop."""
    from .sim import TRACE_COLUMNS

    types = _types_dir(TRACE_COLUMNS)
    lib = load_step_library(law, observer, real, extra_sources=[CSRC / "sim_loop.c"],
                            extra_include_dirs=[types], with_plant=True, name="wmrsim")
    c = lib.lib
    declare_plant(c)
    dptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    c.wmr_sim_run.restype = ctypes.c_int32
    c.wmr_sim_run.argtypes = [ctypes.POINTER(lib.Config),
                              ctypes.POINTER(plant_structs()["params"]),
                              ctypes.POINTER(SimSetup), ctypes.c_int64, dptr, dptr, dptr, dptr,
                              dptr, ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_int32)]
    c.wmr_sim_real_size.restype = ctypes.c_int32
    c.wmr_sim_setup_size.restype = ctypes.c_int32
    if c.wmr_sim_real_size() != ctypes.sizeof(CTYPES_REAL[real]):
        raise RuntimeError(f"library real type does not match '{real}'")
    if c.wmr_sim_setup_size() != ctypes.sizeof(SimSetup):
        raise RuntimeError("wmr_sim_setup layout differs between C and ctypes")
    return lib


__all__ = ["GENERATED", "NOISE_COLUMNS", "REF_COLUMNS", "SIM_SETUP_FIELDS", "SimSetup",
           "build_shared", "load", "sim_types_header", "source_dir"]
