"""MISRA C:2012 with cppcheck's addon: no finding in any generated file
outside the advisory deviations the README lists (codegen.misra.DEVIATIONS),
and the check does fail on a violation."""

import shutil

import pytest

from wmrslip.checks import misra
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import Variant

pytestmark = pytest.mark.cppcheck


@pytest.mark.parametrize("unit", misra.units(), ids=lambda u: f"{u[0].parent.name}/{u[0].name}")
def test_no_finding_outside_deviations(unit):
    source, includes = unit
    findings = misra.check(source, includes)
    outside = [f for f in findings if f[2] not in misra.DEVIATIONS]
    assert not outside, outside


def test_addon_runs_and_catches_a_violation(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(source_dir(Variant("composite", "plain", "double")), src)
    # the header's unused API macros are found: the addon did run
    assert any(rule == "2.5" for _, _, rule in misra.check(src / "wmr.c", [src]))
    wmr_c = src / "wmr.c"
    text = wmr_c.read_text()
    old = "? (int32_t)1 : (int32_t)0"
    assert old in text
    wmr_c.write_text(text.replace(old, "? 1 : 0", 1))  # narrower essential type: 10.6
    assert any(rule == "10.6" for _, _, rule in misra.check(wmr_c, [src]))
