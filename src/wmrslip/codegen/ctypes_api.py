"""ctypes binding of one build of the generated step, its structs made from
the same ordered lists as the C structs (the design's inputs, state,
parameters and outputs, and the configuration fields of `design.split`), so
a new field can never silently shift a layout."""

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from wmrslip.codegen.build import build_shared
from wmrslip.codegen.render import plant_dir, source_dir
from wmrslip.program.hoist import configured
from wmrslip.program.plant import PLANT_INPUTS, PLANT_OUTPUT_NAMES, PLANT_PARAMS, PLANT_STATE
from wmrslip.program.step import DEFAULT, Variant, build_step

CTYPES_REAL = {"double": ctypes.c_double, "float": ctypes.c_float}


def _make(name, fields):
    return type(name, (ctypes.Structure,), {"_fields_": fields})


@cache
def structs(variant: Variant = DEFAULT) -> dict[str, type[ctypes.Structure]]:
    """Structure classes {"params", "config", "inputs", "state", "outputs"}."""
    c_real = CTYPES_REAL[variant.real]
    step = build_step(variant)
    flags = set(step.flags)
    return {
        "params": _make("wmr_params", [(s.name, ctypes.c_int32 if s.is_integer else c_real)
                                       for s in step.params]),
        "config": _make("wmr_config", [(f.symbol.name, ctypes.c_int32 if f.is_int else c_real)
                                       for f in configured(variant).config]),
        "inputs": _make("wmr_inputs", [(s.name, c_real) for s in step.inputs]),
        "state": _make("wmr_state", [(s.name, c_real) for s in step.state]),
        "outputs": _make("wmr_outputs", [(n, c_real) for n, _ in step.outputs if n not in flags]
                         + [("status", ctypes.c_int32)]),
    }


@cache
def plant_structs() -> dict[str, type[ctypes.Structure]]:
    def make(name, names):
        return _make(name, [(n, ctypes.c_double) for n in names])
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
    variant: Variant
    Params: type
    Config: type
    Inputs: type
    State: type
    Outputs: type
    path: Path

    @property
    def law(self) -> str:
        return self.variant.law

    @property
    def observer(self) -> str:
        return self.variant.observer

    @property
    def real(self) -> str:
        return self.variant.real

    @property
    def real_outputs(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.Outputs._fields_ if n != "status")

    def params_default(self) -> ctypes.Structure:
        p = self.Params()
        self.lib.wmr_params_default(ctypes.byref(p))
        return p

    def configure(self, p, config=None):
        """(status, config): status 0 or the WMR_PARAM_<NAME> index."""
        config = self.Config() if config is None else config
        return int(self.lib.wmr_configure(ctypes.byref(p), ctypes.byref(config))), config

    def init(self, config, X0: float, Y0: float, heading_guess: float, a_hat_L0: float = 1.0,
             a_hat_R0: float = 1.0, state=None):
        """(status, state)."""
        state = self.State() if state is None else state
        status = self.lib.wmr_init(ctypes.byref(config), X0, Y0, heading_guess, a_hat_L0,
                                   a_hat_R0, ctypes.byref(state))
        return int(status), state

    def shift_origin(self, config, dX: float, dY: float, state) -> int:
        """Move the local origin to (dX, dY); `state` changed in place."""
        return int(self.lib.wmr_shift_origin(ctypes.byref(config), dX, dY, ctypes.byref(state)))

    def step(self, config, inp, state, out=None) -> int:
        """Advance `state` in place, fill `out` (or a fresh one: `self.last`)."""
        out = self.Outputs() if out is None else out
        self.last = out
        return int(self.lib.wmr_step(ctypes.byref(config), ctypes.byref(inp),
                                     ctypes.byref(state), ctypes.byref(out)))

    def config_of(self, params: dict):
        status, config = self.configure(to_struct(self.Params, params))
        if status:
            name = self.Params._fields_[status - 1][0]
            raise ValueError(f"wmr_configure: invalid parameter {name}")
        return config

    def step_dicts(self, inputs: dict, state: dict, config):
        """(status, outputs, next_state) as dicts, like design.evaluate;
        `config` a Config struct or a dict of parameters."""
        config = self.config_of(config) if isinstance(config, dict) else config
        s = to_struct(self.State, state)
        o = self.Outputs()
        status = self.step(config, to_struct(self.Inputs, inputs), s, o)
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
    lib.wmr_configure.argtypes = [P(S["params"]), P(S["config"])]
    lib.wmr_configure.restype = ctypes.c_int32
    lib.wmr_init.argtypes = [P(S["config"]), *[c_real] * 5, P(S["state"])]
    lib.wmr_init.restype = ctypes.c_int32
    lib.wmr_shift_origin.argtypes = [P(S["config"]), c_real, c_real, P(S["state"])]
    lib.wmr_shift_origin.restype = ctypes.c_int32
    lib.wmr_step.argtypes = [P(S["config"]), P(S["inputs"]), P(S["state"]), P(S["outputs"])]
    lib.wmr_step.restype = ctypes.c_int32
    for f in ("wmr_heading", "wmr_e3"):
        getattr(lib, f).argtypes = [P(S["outputs"])]
        getattr(lib, f).restype = c_real


def load_step_library(variant: Variant = DEFAULT, extra_sources: Sequence[Path] = (),
                      extra_include_dirs: Sequence[Path] = (), cc: str = "gcc",
                      src: Path | None = None, with_plant: bool = False,
                      name: str = "wmr") -> StepLibrary:
    """Build (cached) and load one build of the step, plus any extra C
    sources (they can #include "wmr.h"; call their symbols through `.lib`).
    `src`: a folder holding wmr.h/wmr.c to use instead of the rendered build."""
    vdir = src if src is not None else source_dir(variant)
    sources = [vdir / "wmr.c", *map(Path, extra_sources)]
    includes = [vdir, *map(Path, extra_include_dirs)]
    if with_plant:
        sources.append(plant_dir() / "wmr_plant.c")
        includes.append(plant_dir())
    path = build_shared(sources, includes, name=f"{name}_{variant.name}", cc=cc)
    lib = ctypes.CDLL(str(path))
    S = structs(variant)
    _declare(lib, variant.real, S)
    return StepLibrary(lib, variant, S["params"], S["config"], S["inputs"],
                       S["state"], S["outputs"], path)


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


def declare_plant(lib) -> None:
    S = plant_structs()
    P = ctypes.POINTER
    lib.wmr_plant_step.argtypes = [P(S["params"]), P(S["inputs"]), P(S["state"]),
                                   P(S["outputs"])]
    lib.wmr_plant_step.restype = None


def load_plant_library(cc: str = "gcc", generated: Path | None = None) -> PlantLibrary:
    """The exact one-period plant (`generated`: a folder holding
    wmr_plant.c/.h; default: the rendered one)."""
    generated = generated if generated is not None else plant_dir()
    path = build_shared([generated / "wmr_plant.c"], [generated], name="wmr_plant", cc=cc)
    lib = ctypes.CDLL(str(path))
    declare_plant(lib)
    return PlantLibrary(lib, path)
