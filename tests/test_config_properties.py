"""Property: whatever value a gains file gives any key, loading either
succeeds with that value or raises ConfigError naming that key; no other
exception, no silent change."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from wmrslip.config.gains import (
    GAINS_SECTIONS,
    ConfigError,
    read_toml,
    validate_gains,
)
from wmrslip.paths import PAPER_GAINS

KEYS = [(sec, key) for sec, keys in GAINS_SECTIONS.items() for key in keys]
VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                   st.text(max_size=8), st.booleans(), st.lists(st.integers(), max_size=2))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(KEYS), VALUES)
def test_any_value_loads_or_names_the_key(where, value):
    sec, key = where
    data = read_toml(PAPER_GAINS)
    data[sec][key] = value
    try:
        gains = validate_gains(data, "g.toml")
    except ConfigError as exc:
        assert key in str(exc)
        return
    got = getattr(gains, key)
    if isinstance(got, float):
        assert math.isfinite(got) and got == float(value)
    elif isinstance(got, tuple):  # [envelope] pairs
        assert list(got) == value
    else:
        assert got == value
