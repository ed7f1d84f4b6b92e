"""ctypes binding of the generated step, built from the design's ordered
lists (so a new field can never silently shift the struct layout)."""

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from wmrslip.design.plant import PLANT_INPUTS, PLANT_OUTPUT_NAMES, PLANT_PARAMS, PLANT_STATE
from wmrslip.design.step import FLAG_OUTPUTS, INPUTS, OUTPUT_NAMES, PARAMS, STATE

from .build import GENERATED, build_shared, variant_dir

CTYPES_REAL = {"double": ctypes.c_double, "float": ctypes.c_float}
REAL_OUTPUTS = tuple(n for n in OUTPUT_NAMES if n not in FLAG_OUTPUTS)


@cache
def structs(real: str = "double") -> dict[str, type[ctypes.Structure]]:
    """Structure classes {"params", "inputs", "state", "outputs"} for `real`."""
    c_real = CTYPES_REAL[real]

    def make(name, fields):
        return type(name, (ctypes.Structure,), {"_fields_": fields})

    return {
        "params": make("wmr_params", [(s.name, ctypes.c_int32 if s.is_integer else c_real)
                                      for s in PARAMS]),
        "inputs": make("wmr_inputs", [(s.name, c_real) for s in INPUTS]),
        "state": make("wmr_state", [(s.name, c_real) for s in STATE]),
        "outputs": make("wmr_outputs", [(n, c_real) for n in REAL_OUTPUTS]
                        + [("status", ctypes.c_int32)]),
    }


@cache
def plant_structs() -> dict[str, type[ctypes.Structure]]:
    def make(name, names):
        return type(name, (ctypes.Structure,), {"_fields_": [(n, ctypes.c_double)
                                                             for n in names]})
    return {"params": make("wmr_plant_params", [s.name for s in PLANT_PARAMS]),
            "inputs": make("wmr_plant_inputs", [s.name for s in PLANT_INPUTS]),
            "state": make("wmr_plant_state", [s.name for s in PLANT_STATE]),
            "outputs": make("wmr_plant_outputs", PLANT_OUTPUT_NAMES)}


def to_struct(cls: type[ctypes.Structure], values: dict) -> ctypes.Structure:
    """A `cls` filled from a dict holding exactly its field names."""
    names = [n for n, _ in cls._fields_]
    if set(values) != set(names):
        raise KeyError(f"{cls.__name__}: expected {names}, got {sorted(values)}")
    return cls(**{n: values[n] for n in names})


def to_dict(struct: ctypes.Structure) -> dict:
    return {n: getattr(struct, n) for n, _ in struct._fields_}


@dataclass
class StepLibrary:
    lib: ctypes.CDLL
    real: str
    Params: type
    Inputs: type
    State: type
    Outputs: type
    path: Path

    def params_default(self) -> ctypes.Structure:
        p = self.Params()
        self.lib.wmr_params_default(ctypes.byref(p))
        return p

    def params_check(self, p) -> int:
        return int(self.lib.wmr_params_check(ctypes.byref(p)))

    def init(self, p, X0: float, Y0: float, heading_guess: float, state=None):
        """(status, state)."""
        state = self.State() if state is None else state
        status = self.lib.wmr_init(ctypes.byref(p), X0, Y0, heading_guess, ctypes.byref(state))
        return int(status), state

    def step(self, p, inp, state, out=None) -> int:
        """Advance `state` in place, fill `out` (or a fresh one: `self.last`)."""
        out = self.Outputs() if out is None else out
        self.last = out
        return int(self.lib.wmr_step(ctypes.byref(p), ctypes.byref(inp), ctypes.byref(state),
                                     ctypes.byref(out)))

    def step_dicts(self, inputs: dict, state: dict, params: dict):
        """(status, outputs, next_state) as dicts, like design.evaluate."""
        p = to_struct(self.Params, params)
        s = to_struct(self.State, state)
        o = self.Outputs()
        status = self.step(p, to_struct(self.Inputs, inputs), s, o)
        return status, to_dict(o), to_dict(s)

    def heading(self, out) -> float:
        return float(self.lib.wmr_heading(ctypes.byref(out)))

    def e3(self, out) -> float:
        return float(self.lib.wmr_e3(ctypes.byref(out)))


def _declare(lib, real: str, S: dict) -> None:
    c_real = CTYPES_REAL[real]
    P = ctypes.POINTER
    lib.wmr_params_default.argtypes = [P(S["params"])]
    lib.wmr_params_default.restype = None
    lib.wmr_params_check.argtypes = [P(S["params"])]
    lib.wmr_params_check.restype = ctypes.c_int32
    lib.wmr_init.argtypes = [P(S["params"]), c_real, c_real, c_real, P(S["state"])]
    lib.wmr_init.restype = ctypes.c_int32
    lib.wmr_step.argtypes = [P(S["params"]), P(S["inputs"]), P(S["state"]), P(S["outputs"])]
    lib.wmr_step.restype = ctypes.c_int32
    for f in ("wmr_heading", "wmr_e3"):
        getattr(lib, f).argtypes = [P(S["outputs"])]
        getattr(lib, f).restype = c_real


def load_step_library(real: str = "double", extra_sources: Sequence[Path] = (),
                      extra_include_dirs: Sequence[Path] = (), cc: str = "gcc",
                      generated: Path = GENERATED, with_plant: bool = False) -> StepLibrary:
    """Build (cached) and load the generated step of `real`, plus any extra C
    sources (they can #include "wmr.h"; call their symbols through `.lib`)."""
    vdir = generated / real if generated != GENERATED else variant_dir(real)
    sources = [vdir / "wmr.c", *map(Path, extra_sources)]
    includes = [vdir, *map(Path, extra_include_dirs)]
    if with_plant:
        sources.append(generated / "wmr_plant.c")
        includes.append(generated)
    path = build_shared(sources, includes, name=f"wmr_{real}", cc=cc)
    lib = ctypes.CDLL(str(path))
    S = structs(real)
    _declare(lib, real, S)
    return StepLibrary(lib, real, S["params"], S["inputs"], S["state"], S["outputs"], path)


@dataclass
class PlantLibrary:
    lib: ctypes.CDLL
    path: Path

    def step_dicts(self, inputs: dict, state: dict, params: dict):
        S = plant_structs()
        x = to_struct(S["state"], state)
        y = S["outputs"]()
        self.lib.wmr_plant_step(ctypes.byref(to_struct(S["params"], params)),
                                ctypes.byref(to_struct(S["inputs"], inputs)),
                                ctypes.byref(x), ctypes.byref(y))
        return to_dict(y), to_dict(x)


def load_plant_library(cc: str = "gcc", generated: Path = GENERATED) -> PlantLibrary:
    path = build_shared([generated / "wmr_plant.c"], [generated], name="wmr_plant", cc=cc)
    lib = ctypes.CDLL(str(path))
    S = plant_structs()
    P = ctypes.POINTER
    lib.wmr_plant_step.argtypes = [P(S["params"]), P(S["inputs"]), P(S["state"]),
                                   P(S["outputs"])]
    lib.wmr_plant_step.restype = None
    return PlantLibrary(lib, path)
