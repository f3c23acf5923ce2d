"""The C firmware (hardware/avr/) on a simulated ATmega2560: protocol under a long
fuzz stream, faults, the counter range, and agreement with the Python core.

The protocol expectations come from docs/protocol.md through the shared model
``scancell.hardware.conformance.DocModel`` (lines from bench/fuzz.py's generator, as
for the Python emulator); the device is driven at its UART (simavr's
baud-rate model) with the physics of hardware/plant.py.  The over-the-pty
conformance suite runs on this firmware too (``table_device`` backend "avr").
"""

from __future__ import annotations

import numpy as np
import pytest

from _avr_support import exchange as _exchange, fuzz_lines, require_avr, run_fuzz

from scancell.hardware.conformance import PositionExpected

from scancell.units import deg_to_rad, rad_to_deg


@pytest.fixture(scope="module", autouse=True)
def _toolchain():
    require_avr()


def _sim():
    from scancell.hardware.avr_table import AvrTableSim

    return AvrTableSim()


def test_ten_thousand_fuzzed_lines_each_answered_as_documented():
    sim = _sim()
    assert _exchange(sim, [b"P0#1\r"], 1) == [b"PK#1"]
    ticks0 = sim.read("g_ticks")
    model = run_fuzz(sim, fuzz_lines(10_000, seed=20261215))
    # No reset (the tick counter only grew), nothing dropped, no overlong tick.
    assert sim.read("g_ticks") > ticks0 + 5_000
    assert sim.read("g_rx_dropped") == 0 and sim.read("g_tx_dropped") == 0
    assert sim.read("g_isr_overruns") == 0
    assert sim.read("g_target_mdeg") == model.target


def test_floods_are_survived_and_counted():
    sim = _sim()
    # Far more replies than the line can carry back: whole replies are dropped (and
    # counted), the rest arrive intact; then the device answers normally.
    sim.send(b"H\r" * 600)
    sim.run(0.8)
    out = sim.receive().split(b"\r")[:-1]
    dropped = sim.read("g_tx_dropped")
    assert dropped > 0 and len(out) + dropped == 600
    assert all(line == b"H0.000" for line in out)
    # Binary noise without any terminator, then a resync CR: one ?E4, no hang.
    noise = bytes(np.random.default_rng(7).integers(0, 256, 5000, dtype=np.uint8)).replace(b"\r", b"").replace(b"\n", b"")
    assert _exchange(sim, [noise, b"\r", b"S45#9\r", b"H#8\r"], 3, max_s=2.0) == [b"?E4", b"SK#9", b"H0.000#8"]
    assert sim.read("g_speed_mdeg") == 45_000  # not reset to the power-up 30
    assert sim.read("g_isr_overruns") == 0


@pytest.mark.parametrize("deg", [99_999.999, -99_999.999, 12_345.678])
def test_multi_turn_counts_hold_the_whole_position_range(deg):
    sim = _sim()
    sim.plant.set_angle(deg_to_rad(deg))
    sim.step(2)
    sim._feed_encoder(sim.cycle)  # the counter chip follows the moved table
    sim.step(2)
    (line,) = _exchange(sim, [b"H#1\r"], 1)
    value = PositionExpected(b"H", b"#1").check(line)
    want = round(deg * 1000)
    assert abs(value - want) <= 1  # one count is 0.37 mdeg; no wrap anywhere in range


def _scenario_bounds(events, duration):
    from scancell.hardware.avr_compare import side_by_side

    a, p = side_by_side(events, duration)
    return a, p, rad_to_deg(np.abs(a.angle - p.angle)), rad_to_deg(np.abs(a.speed - p.speed))


# Bounds (derivation in docs/avr.md "Agreement"): position 0.01 deg; table speed
# 0.2 deg/s away from the ramps.
POS_BOUND_DEG = 0.01
SPEED_BOUND_DEG_S = 0.2


def test_agrees_with_python_core_p90_s30_a60():
    a, p, dx, dv = _scenario_bounds([(0.0, "send", b"S30"), (0.0, "send", b"A60"), (0.0, "send", b"P90")], 4.2)
    assert a.replies == [b"SK", b"AK", b"PK"]
    assert dx.max() <= POS_BOUND_DEG
    cruise = (a.t > 0.7) & (a.t < 2.9)  # ramps end at ~0.5 s and start at ~3.0 s
    assert dv[cruise].max() <= SPEED_BOUND_DEG_S
    assert abs(rad_to_deg(a.angle[-1]) - 90.0) <= 0.011  # both stop in the 0.01 deg window


def test_agrees_with_python_core_target_changed_mid_motion():
    a, p, dx, dv = _scenario_bounds([(0.0, "send", b"P90"), (1.5, "send", b"P20")], 4.5)
    assert dx.max() <= POS_BOUND_DEG
    assert abs(rad_to_deg(a.angle[-1]) - 20.0) <= 0.011
    assert rad_to_deg(a.angle).max() > 35.0  # it really was re-planned while moving


def test_agrees_with_python_core_under_a_load_step():
    a, p, dx, dv = _scenario_bounds([(0.0, "send", b"P90"), (1.5, "load", 5.0)], 2.5)
    assert dx.max() <= POS_BOUND_DEG
    after = (a.t > 1.7) & (a.t < 2.5)  # cruising again after the step
    assert dv[after].max() <= SPEED_BOUND_DEG_S


def test_agrees_with_python_core_multi_turn_p720():
    a, p, dx, dv = _scenario_bounds([(0.0, "send", b"S90"), (0.0, "send", b"A720"), (0.0, "send", b"P720")], 8.8)
    assert dx.max() <= POS_BOUND_DEG
    cruise = (a.t > 0.3) & (a.t < 7.9)
    assert dv[cruise].max() <= SPEED_BOUND_DEG_S
    assert abs(rad_to_deg(a.angle[-1]) - 720.0) <= 0.011


def test_trigger_latch_agrees_with_python_core():
    times = [0.3 + 0.2371 * i for i in range(12)]  # not on tick boundaries
    a, p, dx, dv = _scenario_bounds([(0.0, "send", b"P90")] + [(t, "trigger", None) for t in times], 3.3)
    assert len(a.latched) == len(p.latched) == len(times)
    # The firmware reads the counter a few microseconds after the edge (ISR entry +
    # SPI): <= 3 counts at 30 deg/s; the core latches the exact count.
    assert np.abs(np.array(a.latched) - np.array(p.latched)).max() <= 3
    assert len(set(a.latched)) == len(times)  # it moved between triggers
