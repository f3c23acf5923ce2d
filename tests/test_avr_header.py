"""The AVR firmware's generated parameter header stays in sync with TableParams."""

from __future__ import annotations

from dataclasses import replace

import pytest

from scancell.hardware.avr_header import HEADER_PATH, avr_constants, c_header
from scancell.hardware.table_params import TableParams


def test_committed_header_is_generated_from_table_params():
    assert HEADER_PATH.read_text() == c_header(), (
        f"{HEADER_PATH} differs from TableParams: run `python -m scancell.hardware.avr_header` and rebuild")


def test_header_numbers_follow_the_params():
    d = TableParams()
    k = avr_constants(d)
    assert k["COUNTS_PER_TABLE_TURN"] == 512 * 4 * 480
    assert k["CPM_NUM"] * 360_000 == k["COUNTS_PER_TABLE_TURN"] * k["CPM_DEN"]  # exact ratio
    assert k["MAX_SPEED_MDEG"] == round(d.controller.max_speed_deg_s * 1000)
    faster = replace(d, controller=replace(d.controller, max_speed_deg_s=45.0, position_gain=30.0))
    k2 = avr_constants(faster)
    assert k2["MAX_SPEED_MDEG"] == 45_000 and k2["KPOS_Q24"] == pytest.approx(2 * k["KPOS_Q24"], abs=1)
    geared = replace(d, mechanics=replace(d.mechanics, gear_ratio=240.0))
    assert avr_constants(geared)["COUNTS_PER_TABLE_TURN"] == 512 * 4 * 240


@pytest.mark.parametrize("change,message", [
    (dict(controller=dict(loop_hz=700.0)), "loop_hz"),
    (dict(controller=dict(max_position_deg=3e6)), "max_position_deg"),
    (dict(mechanics=dict(gear_ratio=480.3)), "counts per table turn"),
])
def test_generator_refuses_numbers_the_firmware_cannot_hold(change, message):
    d = TableParams()
    parts = {name: replace(getattr(d, name), **fields) for name, fields in change.items()}
    with pytest.raises(ValueError, match=message):
        avr_constants(replace(d, **parts))


def test_avr_tests_skip_without_the_toolchain_but_fail_under_ci(monkeypatch):
    import _pytest.outcomes

    from _avr_support import require_avr
    from scancell.hardware import avr_table

    monkeypatch.setattr(avr_table, "toolchain_problem", lambda: "AVR firmware tests need avr-gcc: install gcc-avr")
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(_pytest.outcomes.Skipped, match="gcc-avr"):
        require_avr()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(_pytest.outcomes.Failed, match="CI=true.*gcc-avr"):
        require_avr()


def test_the_package_imports_without_the_toolchain():
    import subprocess
    import sys

    # No avr-gcc, no make on PATH: the modules still import (the build is lazy).
    code = ("import scancell.hardware.avr_table as a, scancell.diagrams.avr_table_firmware, "
            "scancell.hardware.avr_compare; print(a.toolchain_problem())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={"PATH": "/nonexistent"},
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "gcc-avr avr-libc simavr libsimavr-dev" in r.stdout
