"""The C closed loop (csrc/sim_loop.c) compiled with the generated step and
plant into one shared library (through `codegen.build`, cached by the hash
of the sources and flags), and its ctypes binding."""

import ctypes
from functools import cache
from pathlib import Path

import numpy as np

from wmrslip.codegen.build import GENERATED, build_shared, variant_dir
from wmrslip.codegen.ctypes_api import CTYPES_REAL, structs

CSRC = Path(__file__).resolve().parent / "csrc"


class SimSetup(ctypes.Structure):
    """wmr_sim_setup in sim_loop.c."""
    _fields_ = [(n, ctypes.c_double) for n in (
        "X0", "Y0", "theta0", "a_hat_L0", "a_hat_R0", "alpha0", "beta0", "divergence_bound")]
    _fields_ += [("slip_by_position", ctypes.c_int32)]
    _fields_ += [(n, ctypes.c_double) for n in (
        "sand_spacing", "sand_length", "sand_offset", "sand_a_L", "sand_a_R")]


def params_struct(real: str):
    """wmr_params for `real`, from the step's ctypes binding."""
    return structs(real)["params"]


@cache
def load(real: str = "double"):
    """The loaded library for one real type (double or float)."""
    sources = [variant_dir(real) / "wmr.c", GENERATED / "wmr_plant.c", CSRC / "sim_loop.c"]
    path = build_shared(sources, include_dirs=[variant_dir(real), GENERATED],
                        name=f"wmrsim_{real}")
    lib = ctypes.CDLL(str(path))
    dptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    lib.wmr_sim_run.restype = ctypes.c_int32
    lib.wmr_sim_run.argtypes = [ctypes.POINTER(params_struct(real)), ctypes.POINTER(SimSetup),
                                ctypes.c_int64, dptr, dptr, dptr, dptr, dptr,
                                ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_int32)]
    lib.wmr_sim_columns.restype = ctypes.c_int32
    lib.wmr_sim_real_size.restype = ctypes.c_int32
    if lib.wmr_sim_real_size() != ctypes.sizeof(CTYPES_REAL[real]):
        raise RuntimeError(f"library real type does not match '{real}'")
    return lib
