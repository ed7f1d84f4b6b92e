"""Processor in the loop: the float step on an emulated Cortex-M4F
(qemu-system-arm -M mps2-an386) is bit-identical to the host build on the
input sequence of a host closed-loop run, 10^5 steps per law, and so is
the float EKF given the host's sinf/cosf results; every
exported function runs on the target over its domain (the probes) and
agrees with its meaning in the design; and the comparison does see a
difference where there is one."""

import math

import pytest

from wmrslip.harness.pil_replay import (
    ANGLE_TOLERANCE,
    CASES,
    EKF_TAIL,
    MIN_STEPS,
    PROBE_HEADINGS,
    PROBE_REFERENCES,
    replay,
    replay_ekf,
)

pytestmark = pytest.mark.emulator


@pytest.mark.parametrize("case", CASES)
def test_target_is_bit_identical_to_host(case):
    r = replay(case)
    assert r["status"] == ((0, 0), (0, 0))
    assert r["steps"] >= MIN_STEPS and r["completed"]
    assert r["loop_differs"] == 0  # the replay is the closed loop's own sequence
    assert r["mismatches"] == 0, r["fields"]
    # wmr_params_default, and the probes' wmr_init / wmr_shift_origin /
    # wmr_step / wmr_heading / wmr_e3 on the target against the design
    assert r["defaults_identical"]
    assert r["probes"] >= 200 and r["probe_mismatches"] == 0
    assert r["probe_errors"] == [] and r["host_probe_errors"] == []
    # the display angles of every replayed step: atan2 of its own outputs
    assert r["angle_error"] <= ANGLE_TOLERANCE and r["angle_host_target"] <= ANGLE_TOLERANCE


def test_the_gnss_case_is_the_shipped_design_with_irregular_fixes():
    """composite_gnss replays the bias observer with fixes at 10 Hz broken
    by 5 s outages every 20 s: about 10 Hz x 75 % of 100 s, the gaps
    between arrivals 0.1 s and 5 s and more."""
    r = replay("composite_gnss")
    assert (r["law"], r["observer"]) == ("composite", "bias")
    assert 600 <= r["fixes"] <= 800 and r["mismatches"] == 0


def test_probes_span_the_angles():
    """The probes' estimated headings cover (-pi, pi] (both ends, -2.5 rad)
    and the reference headings make e3 reach beyond +-pi before wrapping."""
    assert max(PROBE_HEADINGS) == pytest.approx(math.pi) and min(PROBE_HEADINGS) < -math.pi + 0.01
    assert -2.5 in PROBE_HEADINGS and len(PROBE_HEADINGS) >= 20
    spans = [r - h for r in PROBE_REFERENCES for h in PROBE_HEADINGS]
    assert max(spans) > math.pi and min(spans) < -math.pi


def test_fused_multiply_add_breaks_bit_identity():
    # -ffp-contract=fast lets the target fuse a*b + c (one rounding): the
    # comparison must notice (the README says -std=c99 keeps it off).
    r = replay("composite", duration=2.0, target_flags=("-ffp-contract=fast",))
    assert r["mismatches"] > 0


def test_ekf_target_is_bit_identical_to_host():
    r = replay_ekf()
    assert r["configure_status"] == (0, 0) and r["defaults_identical"] and r["completed"]
    assert r["loop_steps"] >= MIN_STEPS and r["steps"] == r["loop_steps"] + EKF_TAIL
    assert r["loop_differs"] == 0  # the replay is the closed loop's own filter
    assert r["mismatches"] == 0, r["fields"]
    # the sequence reaches every path of the step: fixes used and gated,
    # switch alarms, and the three refused inputs of the tail
    assert r["flags"]["FLAG_FIX_USED"] >= 900 and r["flags"]["FLAG_FIX_GATED"] >= 2
    assert r["flags"]["FLAG_SWITCH"] > 0 and r["refused"] == 3
    # every sinf/cosf call met the host's argument; newlib's own results are
    # within an ulp or two of glibc's, and the estimates they give stay close
    calls = r["libm_calls"]
    assert calls[0] == calls[1] >= 3 * MIN_STEPS and r["libm_arguments_differing"] == 0
    assert r["libm_ulp_max"] <= 2
    d = r["own_libm_max_difference"]
    assert max(d["u_L"], d["u_R"]) < 1e-3 and d["theta"] < 1e-3 and max(d["X"], d["Y"]) < 1e-3


def test_fused_multiply_add_breaks_the_ekf_bit_identity():
    r = replay_ekf(duration=2.0, target_flags=("-ffp-contract=fast",))
    assert r["mismatches"] > 0
    # the states part, so the target's sinf/cosf arguments are not the host's
    # any more: the replay of libm notices, and falls back to newlib's own
    assert r["libm_arguments_differing"] > 0
