"""Input and output hygiene shared by every file kind (gains, scenario, tune
spec, sweep spec): the strict base model, constrained number types, the
bounded TOML reader, the one-line error formatter, output-path checks and
strict JSON.

Every configuration file is a pydantic v2 model derived from `StrictModel`
(strict types, unknown keys forbidden, no inf/nan), loaded with
`load_model(Model, read_toml(path), source)`; any problem becomes one
`ConfigError` whose message is one line naming the file and the key, which
the CLI prints and exits 2 on. Limits are checked before any work starts.
"""

import json
import math
import os
import re
import stat
import tempfile
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

# -- limits (docs/configuration.md, "Limits") ---------------------------------------------------
MAX_CONFIG_BYTES = 1 << 20       # a configuration file is at most 1 MiB
MAX_MESSAGE_VALUE = 60           # characters of an offending value quoted in an error
MAX_MESSAGE = 300                # characters of what is wrong


class ConfigError(ValueError):
    """A configuration file or argument is bad; the message is one line
    naming the file and the key (the CLI prints it and exits 2)."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


# -- the strict base model and constrained numbers ---------------------------------

class StrictModel(BaseModel):
    """Strict types (no "1" for 1, no 1.0 for an integer, no bool for a
    number), unknown keys are errors, inf/nan rejected, immutable."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True,
                              validate_default=True)


def Number(description: str, **bounds) -> Any:  # noqa: N802 (a type factory)
    """A finite float with optional bounds (gt, ge, lt, le) and a description
    that the JSON Schema and the error messages show."""
    return Annotated[float, Field(description=description, **bounds)]


def Count(description: str, **bounds) -> Any:  # noqa: N802
    """A strict integer (TOML 3, not 3.0) with bounds."""
    return Annotated[int, Field(description=description, **bounds)]


def Text(description: str, max_length: int = 4096) -> Any:  # noqa: N802
    return Annotated[str, Field(description=description, max_length=max_length)]


def Pair(description: str) -> Any:  # noqa: N802
    """[low, high] of finite floats (TOML arrays are lists; strict mode
    would refuse a list for a tuple)."""
    return Annotated[list[float], Field(description=description, min_length=2, max_length=2)]


def Interval(description: str, strict: bool = False, **bounds) -> Any:  # noqa: N802
    """[low, high] of finite floats, each within `bounds` (gt, ge, lt, le),
    low <= high (low < high when `strict`): the one interval type of the
    configuration files."""
    def ordered(v: list[float]) -> list[float]:
        lo, hi = v
        if lo > hi or (strict and lo == hi):
            raise ValueError(f"need low {'<' if strict else '<='} high, got {v}")
        return v

    item = Annotated[float, Field(**bounds)]
    return Annotated[list[item], Field(description=description, min_length=2, max_length=2),
                     AfterValidator(ordered)]


def ordered(low: str, high: str) -> Any:
    """A model validator: field `low` is not above field `high` (an interval
    written as two keys, like a_min and a_max)."""
    def check(self):
        lo, hi = getattr(self, low), getattr(self, high)
        if lo > hi:
            raise ValueError(f"{low} {lo} exceeds {high} {hi}")
        return self

    return model_validator(mode="after")(check)


# -- reading -----------------------------------------------------------------------

def read_text(path: str | Path, max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The UTF-8 text of a file, refusing before reading anything that is not
    a regular file (a FIFO or device would block or never end) or is larger
    than `max_bytes`; every failure is a one-line ConfigError."""
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{path}: not a regular file")
        if st.st_size > max_bytes:
            raise ConfigError(f"{path}: {st.st_size} bytes, above the {max_bytes}-byte limit "
                              "for a configuration file")
        chunks, size = [], 0
        while size <= max_bytes:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > max_bytes:
            raise ConfigError(f"{path}: grew above the {max_bytes}-byte limit while read")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    raw = b"".join(chunks)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None


def read_toml(path: str | Path, max_bytes: int = MAX_CONFIG_BYTES) -> dict[str, Any]:
    """Parse a TOML file read by `read_text` (bounded, regular files only)."""
    text = read_text(path, max_bytes)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: malformed TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None


# -- the one formatter ------------------------------------------------------------

def short(value: Any) -> str:
    """A value quoted in an error: bounded length, never a failure itself."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 1e300:
        return f"an integer of {value.bit_length()} bits"
    try:
        text = repr(value)
    except ValueError:
        return f"a {type(value).__name__}"
    return text if len(text) <= MAX_MESSAGE_VALUE else text[:MAX_MESSAGE_VALUE] + "..."


def where(source: str, loc: tuple, table: bool = False) -> str:
    """`file: [section].key[0]` for a location in a file (the top-level
    table in brackets; `table`: loc is itself a table)."""
    if not loc:
        return source
    head, rest = loc[0], loc[1:]
    text = f"[{head}]" if rest or table else str(head)
    for part in rest:
        text += f"[{part}]" if isinstance(part, int) else f".{part}"
    return f"{source}: {text}" if source else text


def _description(model: type[BaseModel] | None, loc: tuple) -> str:
    """The description of the field at `loc` (for the error message)."""
    parent = _walk(model, loc[:-1])
    if parent is None or not loc or loc[-1] not in parent.model_fields:
        return ""
    return parent.model_fields[loc[-1]].description or ""


# Location parts pydantic adds for union members and wrapped validators.
_PYDANTIC_LOC = re.compile(r"^(literal\[|function-|constrained-|list\[|dict\[|tuple\[|union\[|"
                           r"(float|int|str|bool|none)$)")


def format_error(exc: ValidationError, source: str, model: type[BaseModel] | None = None,
                 tags: tuple[str, ...] = ()) -> ConfigError:
    """The first error of a pydantic ValidationError as one line: file, key,
    what is wrong (and the value). `tags` are discriminated-union tags that
    pydantic puts into locations (dropped: the file has no such key)."""
    errors = exc.errors(include_url=False)
    err = errors[0]
    loc = tuple(p for p in err["loc"] if p not in tags and not _PYDANTIC_LOC.match(str(p)))
    kind, value = err["type"], err.get("input")
    if kind == "missing":
        parent, key = loc[:-1], loc[-1]
        what = "missing section" if _is_table(model, loc) else "missing key"
        text = f"{where(source, parent, True)}: {what} " + (f"[{key}]" if what.endswith("section")
                                                      else f"'{key}'")
    elif kind == "extra_forbidden":
        parent, key = loc[:-1], loc[-1]
        what = "unknown section" if not parent and isinstance(value, dict) else "unknown key"
        allowed = _allowed(model, parent)
        text = (f"{where(source, parent, True)}: {what} "
                + (f"[{key}]" if what.endswith("section") else f"'{key}'")
                + (f" (allowed: {', '.join(allowed)})" if allowed else ""))
    else:
        msg = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
        if kind == "float_type" and isinstance(value, int) and not isinstance(value, bool):
            msg = "an integer beyond the range of a float"
        elif kind in ("union_tag_invalid", "union_tag_not_found"):
            ctx = err.get("ctx", {})
            tag = value.get(ctx.get("discriminator", "").strip("'")) if isinstance(value, dict) \
                else None
            name = ctx.get("discriminator", "kind").strip("'")
            msg = (f"{name}: expected one of "
                   f"{ctx.get('expected_tags', '')}, got {short(tag)}")
            value = None
        if len(msg) > MAX_MESSAGE:  # pydantic quotes inputs in some messages
            msg = msg[:MAX_MESSAGE] + "..."
        desc = _description(model, loc)
        text = f"{where(source, loc, _is_table(model, loc))}: {msg}"
        if desc and desc not in msg:
            text += f" ({desc})"
        if not kind.startswith(("value_error", "assertion_error", "union_tag")):
            text += f", got {short(value)}"
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more)"
    return ConfigError(text)


def _submodel(annotation):
    """The model class of a field (the first of a union of models), or None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    models = [a for a in typing.get_args(annotation) if _submodel(a) is not None]
    return _submodel(models[0]) if models else None


def _walk(model, loc):
    for part in loc:
        if model is None or part not in getattr(model, "model_fields", {}):
            return None
        model = _submodel(model.model_fields[part].annotation)
    return model


def _is_table(model, loc) -> bool:
    return _walk(model, loc) is not None


def _allowed(model, loc) -> list[str]:
    sub = _walk(model, loc)
    return list(sub.model_fields) if sub is not None else []


def load_model(model: type[BaseModel], data: Any, source: str, tags: tuple[str, ...] = ()):
    """`model` validated from `data`, or the one-line ConfigError."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise format_error(exc, source, model, tags) from None
    except RecursionError:  # a document nested beyond what validation recurses into
        raise ConfigError(f"{source}: nested too deeply") from None


# -- outputs ----------------------------------------------------------------------

def check_output(path: Path | None, option: str, directory: bool = False) -> None:
    """Refuse, before any work, an output path that cannot be written: a
    directory where a file is asked for (or the reverse), an unwritable file,
    or a parent that is not a writable directory."""
    if path is None:
        return
    path = Path(path)
    if path.exists():
        if directory and not path.is_dir():
            raise ConfigError(f"{option} {path}: exists and is not a directory")
        if not directory and path.is_dir():
            raise ConfigError(f"{option} {path}: is a directory, expected a file")
        if not directory and not path.is_file():
            raise ConfigError(f"{option} {path}: not a regular file")
        if not os.access(path, os.W_OK | (os.X_OK if directory else 0)):
            raise ConfigError(f"{option} {path}: not writable")
        return
    parent = path.parent
    while not parent.exists():  # the nearest existing ancestor is created into
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{option} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: {parent} is not writable")
    try:  # permission bits are not the whole story (/proc, a read-only mount)
        os.rmdir(tempfile.mkdtemp(dir=parent, prefix=".wmrslip-probe-"))
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create anything in {parent}: "
                          f"{exc.strerror or exc}") from None


def strict_json(doc: Any) -> Any:
    """`doc` with every non-finite float replaced by null (RFC 8259 has no
    Infinity/NaN); the containing object gets `<key>_nonfinite` saying which
    value it was ("inf", "-inf", "nan"; for a list, {index: value})."""
    def why(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")

    def bad(x):
        return isinstance(x, float) and not math.isfinite(x)

    if isinstance(doc, dict):
        out = {}
        for k, v in doc.items():
            if bad(v):
                out[k] = None
                out[f"{k}_nonfinite"] = why(v)
            elif isinstance(v, list | tuple) and any(bad(x) for x in v):
                out[k] = [None if bad(x) else strict_json(x) for x in v]
                out[f"{k}_nonfinite"] = {str(i): why(x) for i, x in enumerate(v) if bad(x)}
            else:
                out[k] = strict_json(v)
        return out
    if isinstance(doc, list | tuple):
        return [None if bad(x) else strict_json(x) for x in doc]
    if hasattr(doc, "item") and not isinstance(doc, str | bytes):  # numpy scalars
        return strict_json(doc.item())
    return doc


def dumps(doc: Any, **kwargs) -> str:
    """Strict JSON text (raises if anything non-finite were left)."""
    return json.dumps(strict_json(doc), allow_nan=False, **kwargs)


# -- names used as file names ------------------------------------------------------

# A name that becomes part of a file name (a study, a sweep's worst-run files):
# letters, digits, _ . - only, so it can never hold a path separator or "..".
NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"


def Name(description: str) -> Any:  # noqa: N802 (a type factory)
    return Annotated[str, Field(pattern=NAME_PATTERN,
                                description=f"{description} (letters, digits, _ . -)")]
