"""Processor in the loop: the float step on an emulated Cortex-M4F
(qemu-system-arm -M mps2-an386) is bit-identical to the host build on the
input sequence of a host closed-loop run, 10^5 steps per law; and the
comparison does see a difference where there is one."""

import pytest

from wmrslip.harness.pil_replay import LAWS, MIN_STEPS, replay

pytestmark = pytest.mark.emulator


@pytest.mark.parametrize("law", LAWS)
def test_target_is_bit_identical_to_host(law):
    r = replay(law)
    assert r["status"] == ((0, 0), (0, 0))
    assert r["steps"] >= MIN_STEPS and r["completed"]
    assert r["loop_differs"] == 0  # the replay is the closed loop's own sequence
    assert r["mismatches"] == 0, r["fields"]


def test_fused_multiply_add_breaks_bit_identity():
    # -ffp-contract=fast lets the target fuse a*b + c (one rounding): the
    # comparison must notice (the README says -std=c99 keeps it off).
    r = replay("composite", duration=2.0, target_flags=("-ffp-contract=fast",))
    assert r["mismatches"] > 0
