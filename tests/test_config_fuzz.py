"""Property: an arbitrary TOML document of each file kind (mutations of a
valid file: any key set to any TOML value, including huge integers, deep
nesting, dates, nan/inf, tables and lists where scalars belong; keys
deleted or added; whole sections replaced; or arbitrary bytes) is either
accepted or refused with the one-line ConfigError; never another
exception, never a hang (a generous per-example deadline, not a timing
assertion)."""

import datetime as dt
import json
import re
import tempfile
from datetime import timedelta
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wmrslip.config.base import ConfigError, read_toml
from wmrslip.config.gains import load_gains
from wmrslip.config.replay import load_replay
from wmrslip.config.scenario import load_scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness.sweep import check_spec
from wmrslip.harness.tune import load_spec
from wmrslip.paths import PAPER_GAINS, REPLAY_HUSKY, SCENARIOS

SCEN = SCENARIOS
WORK = Path(tempfile.mkdtemp(prefix="wmrslip-fuzz-"))


class Huge(int):
    """An integer literal of n digits (str() of a Python int that long fails)."""


class Deep(int):
    """An array nested n deep."""


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, Huge):
        return "1" + "0" * int(v)
    if isinstance(v, Deep):
        return "[" * int(v) + "]" * int(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps_toml(doc: dict) -> str:
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for sec, table in doc.items():
        if isinstance(table, dict):
            lines.append(f"[{_key(sec)}]")
            lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


SCALARS = st.one_of(
    st.integers(), st.integers(-2**64, 2**64).map(float),
    st.floats(), st.text(max_size=20), st.booleans(), st.dates(), st.times(),
    st.integers(300, 400).map(Huge), st.integers(4000, 5000).map(Huge),
    st.integers(1, 3000).map(Deep),
    st.sampled_from([0, -0.0, 1e-40, 1e-310, 1e308, -1e308, 5e-324, 2**63, -2**63]),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=12)


def _paths(doc):
    out = []
    for k, v in doc.items():
        out.append((k,))
        if isinstance(v, dict):
            out += [(k, kk) for kk in v]
    return out


@st.composite
def mutated(draw, base: dict):
    doc = json.loads(json.dumps(base, default=str))  # deep copy
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        op = draw(st.sampled_from(["set", "delete", "add"]))
        if op == "add" or not paths:
            sec = draw(st.sampled_from([None, *[k for k, v in doc.items()
                                                if isinstance(v, dict)]]))
            target = doc if sec is None else doc[sec]
            target[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
            continue
        path = draw(st.sampled_from(paths))
        parent = doc if len(path) == 1 else doc[path[0]]
        if op == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(VALUES)
    return doc


def _base_scenario():
    doc = read_toml(SCEN / "paper_line.toml")
    doc["gains"]["file"] = str(SCEN / "gains_paper.toml")
    return doc


def _base_replay():
    doc = read_toml(REPLAY_HUSKY)
    doc["estimator"]["gains"] = str(SCEN / "gains_husky.toml")
    return doc


def _base_tune():
    doc = read_toml(SCEN / "tune_composite.toml")
    doc["gains"] = str(SCEN / "gains_paper.toml")
    doc["sweeps"] = {"nominal": str(SCEN / "sweep_nominal.toml")}
    return doc


def _base_sweep():
    doc = read_toml(SCEN / "sweep_paper.toml")
    doc["scenarios"] = [str(SCEN / f) for f in doc["scenarios"]]
    return doc


def _load_sweep(path: Path) -> None:
    """What `wmrslip sweep` checks before any run: the spec, then its base
    scenarios and its ranges against them."""
    spec, base = load_sweep_spec(path)
    check_spec(spec, base, path.name)


KINDS = {"gains": (read_toml(PAPER_GAINS), load_gains),
         "scenario": (_base_scenario(), load_scenario),
         "tune": (_base_tune(), load_spec),
         "sweep": (_base_sweep(), _load_sweep),
         "replay": (_base_replay(), load_replay)}
# Warm the caches (the derivation) so the deadline measures only loading.
for _, (_doc, _load) in KINDS.items():
    path = WORK / "warm.toml"
    path.write_text(dumps_toml(_doc))
    _load(path)


def _check(kind: str, data: bytes) -> None:
    path = WORK / f"{kind}.toml"
    path.write_bytes(data)
    try:
        KINDS[kind][1](path)
    except ConfigError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and len(msg) < 1000, msg
        assert "Traceback" not in msg


FUZZ = settings(max_examples=150, deadline=timedelta(seconds=10),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ
@given(st.data())
def test_gains_documents(data):
    _check("gains", dumps_toml(data.draw(mutated(KINDS["gains"][0]))).encode())


@FUZZ
@given(st.data())
def test_scenario_documents(data):
    _check("scenario", dumps_toml(data.draw(mutated(KINDS["scenario"][0]))).encode())


@FUZZ
@given(st.data())
def test_tune_documents(data):
    _check("tune", dumps_toml(data.draw(mutated(KINDS["tune"][0]))).encode())


@FUZZ
@given(st.data())
def test_sweep_documents(data):
    _check("sweep", dumps_toml(data.draw(mutated(KINDS["sweep"][0]))).encode())


@FUZZ
@given(st.data())
def test_replay_documents(data):
    _check("replay", dumps_toml(data.draw(mutated(KINDS["replay"][0]))).encode())


@FUZZ
@given(st.sampled_from(sorted(KINDS)), st.binary(max_size=300))
def test_arbitrary_bytes(kind, raw):
    _check(kind, raw)


def test_serializer_round_trips_the_paper_files():
    # the test's TOML writer writes what tomllib reads back
    for _, (doc, _) in KINDS.items():
        path = WORK / "rt.toml"
        path.write_text(dumps_toml(doc))
        assert read_toml(path) == doc
