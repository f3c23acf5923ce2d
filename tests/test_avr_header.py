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
