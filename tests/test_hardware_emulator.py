"""Emulator + client over real pseudo-terminals (and TCP): motion, latch, errors,
fuzzing, timeouts, resync, threads, the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scancell.hardware import protocol as pr
from scancell.hardware.emulator import TableEmulator
from scancell.hardware.table_client import (
    RotaryTableClient, TableDisconnectedError, TableReplyError, TableTimeoutError)
from scancell.units import deg_to_rad, rad_to_deg

TENTH = deg_to_rad(0.0005) + 1e-9  # the wire's rounding (0.001 deg)


@pytest.fixture
def emu():
    with TableEmulator() as e:
        yield e


@pytest.fixture
def table(emu):
    with RotaryTableClient(emu.url, timeout=0.5) as t:
        yield t


def _wait_stopped(emu, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with emu.lock:
            emu.advance()
            if not emu.sim.state.moving:
                return
        time.sleep(0.01)
    raise AssertionError("table still moving")


def test_emulator_prints_a_pty_path(emu):
    assert emu.url.startswith("/dev/pts/") and os.path.exists(emu.url)


def test_client_moves_table_and_reads_firmware_positions(emu, table):
    assert abs(table.position()) <= TENTH
    table.set_speed(deg_to_rad(90.0))
    table.set_acceleration(deg_to_rad(360.0))
    table.move_to(deg_to_rad(60.0))
    seen = []
    for _ in range(20):  # while moving: each read lies between the firmware's before/after
        before = emu.position()
        got = table.position()
        after = emu.position()
        assert before - TENTH <= got <= after + TENTH
        seen.append(got)
        time.sleep(0.02)
    assert seen[-1] > seen[0]  # it moved while we read
    _wait_stopped(emu)
    time.sleep(0.05)  # motor off: the shaft coasts for a few counts
    assert abs(table.position() - emu.position()) <= TENTH
    assert abs(rad_to_deg(table.position()) - 60.0) <= 0.0005 + 0.01
    table.move_by(deg_to_rad(-90.0))  # relative to the last target: ends at -30
    _wait_stopped(emu)
    assert abs(rad_to_deg(table.position()) + 30.0) <= 0.06
    with emu.lock:
        assert emu.sim.state.target == pytest.approx(deg_to_rad(-30.0))


def test_multi_turn_over_the_wire(emu, table):
    with emu.lock:  # as if the table had turned almost two full turns already
        emu.sim.plant.set_angle(deg_to_rad(715.0))
        emu.sim.state = emu.sim.controller.initial_state(emu.sim.plant.counts)
    assert abs(rad_to_deg(table.position()) - 715.0) <= 0.0005
    table.set_acceleration(deg_to_rad(720.0))
    table.move_to(deg_to_rad(720.0))  # P720.0: two full turns from 0, a 5 deg move here
    _wait_stopped(emu)
    assert abs(rad_to_deg(table.position()) - 720.0) <= 0.06
    table.move_to(0.0)  # P0 unwinds the two turns
    time.sleep(0.3)
    with emu.lock:
        assert emu.sim.state.v_ref < 0.0


def test_latch_over_the_wire(emu, table):
    table.set_speed(deg_to_rad(60.0))
    table.move_to(deg_to_rad(90.0))
    time.sleep(0.3)
    t_sim = emu.trigger()
    with emu.lock:
        truth = emu.sim.controller.latched_position(emu.sim.state)
        assert abs(truth - emu.sim.angle_at(t_sim)) < deg_to_rad(0.01)
    time.sleep(0.1)
    assert abs(table.latched_position() - truth) <= TENTH
    assert table.position() > truth + deg_to_rad(1.0)  # latched stays, table moves on


def test_periodic_trigger_latches_while_moving():
    with TableEmulator(trigger_hz=200.0) as emu, RotaryTableClient(emu.url) as table:
        table.set_speed(deg_to_rad(60.0))
        table.move_to(deg_to_rad(90.0))
        time.sleep(0.3)
        values = []
        for _ in range(5):
            before = emu.position()
            values.append(table.latched_position())
            after = emu.position()
            # Latched at most one trigger period (5 ms) before the L was handled.
            assert before - deg_to_rad(60.0) * 0.005 - TENTH <= values[-1] <= after + TENTH
            time.sleep(0.03)
        assert values == sorted(values) and values[-1] > values[0]
        with emu.lock:
            assert emu.sim.state.triggers >= 60


def test_error_replies_raise_and_leave_state(emu, table):
    with pytest.raises(TableReplyError) as info:
        table.set_speed(0.0)
    assert info.value.code == pr.ErrorCode.OUT_OF_RANGE
    with pytest.raises(TableReplyError):
        table.move_to(deg_to_rad(1e6))
    with pytest.raises(ValueError):
        table.move_to(float("nan"))  # refused before anything is sent
    with emu.lock:
        assert not emu.sim.state.moving
    assert abs(table.position()) <= TENTH  # the link still works


def test_tcp_transport():
    with TableEmulator(tcp_port=0) as emu, RotaryTableClient(emu.url) as table:
        assert emu.url.startswith("socket://127.0.0.1:")
        table.set_acceleration(deg_to_rad(720.0))
        table.set_speed(deg_to_rad(90.0))
        table.move_by(deg_to_rad(10.0))
        _wait_stopped(emu)
        assert abs(rad_to_deg(table.position()) - 10.0) <= 0.06


# ------------------------------------------------------------- bad input
# (The wire-level conformance and fuzz tests run on every device backend:
# tests/test_table_conformance.py.)


def test_emulator_survives_a_flood_and_a_vanished_reader(emu):
    port = serial.serial_for_url(emu.url, timeout=1.0)
    port.write(os.urandom(200_000))  # nobody reads the replies
    port.close()
    time.sleep(0.2)
    with RotaryTableClient(emu.url) as table:  # a new host connects: all is well
        assert abs(table.position()) <= TENTH


# ------------------------------------------------------ timeouts, resync


def _silent_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def test_silent_device_times_out_not_hangs():
    master, slave, path = _silent_pty()
    try:
        with RotaryTableClient(path, timeout=0.2, retries=1) as table:
            t0 = time.monotonic()
            with pytest.raises(TableTimeoutError, match="no reply"):
                table.position()
            assert time.monotonic() - t0 < 1.0
            t0 = time.monotonic()
            with pytest.raises(TableTimeoutError):
                table.move_by(0.1)  # not repeated: R is not idempotent
            assert time.monotonic() - t0 < 0.5
    finally:
        os.close(master)
        os.close(slave)


def test_vanished_device_raises_timeout_error():
    emu = TableEmulator().start()
    table = RotaryTableClient(emu.url, timeout=0.3)
    assert abs(table.position()) <= TENTH
    emu.stop()
    t0 = time.monotonic()
    with pytest.raises(TableTimeoutError) as info:
        table.position()
    assert time.monotonic() - t0 < 1.5
    assert isinstance(info.value, (TableDisconnectedError, TableTimeoutError))
    table.close()


class _FakeDevice:
    """A scripted device on a real pty: answers each line with ``script(line)``."""

    def __init__(self, script):
        self.master, self.slave, self.path = _silent_pty()
        self.script = script
        self.lines = []
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        buf = b""
        import select
        while not self._stop:
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            buf += os.read(self.master, 1024)
            while b"\r" in buf:
                line, buf = buf.split(b"\r", 1)
                if line:
                    self.lines.append(line)
                    os.write(self.master, self.script(line))

    def close(self):
        self._stop = True
        self.thread.join()
        os.close(self.master)
        os.close(self.slave)


def _tag(line: bytes) -> bytes:
    return line[line.rindex(b"#"):]


def test_client_skips_noise_and_stale_replies():
    # Each reply of the scripted device comes after noise and replies to *other*
    # commands (wrong letter or wrong tag), which a v1 client took for its own.
    script = iter([
        lambda t: b"\x00\xffnoise\r12.500\rH99.000#250\rLK" + t + b"\rH12.500" + t + b"\r",
        lambda t: b"PK" + t + b"\rL1.000\rH33.300" + t + b"\r0.\rL33.300" + t + b"\r",
        lambda t: b"\x13\rH-7.000#1\rH-7.0" + t + b"\rH-7.000" + t + b"\rPK\r",
    ])
    dev = _FakeDevice(lambda line: next(script)(_tag(line)))
    try:
        with RotaryTableClient(dev.path, timeout=0.5) as table:
            assert rad_to_deg(table.position()) == pytest.approx(12.5)
            assert rad_to_deg(table.latched_position()) == pytest.approx(33.3)
            assert rad_to_deg(table.position()) == pytest.approx(-7.0)
            assert table.discarded >= 8
        assert dev.lines == [b"H#0", b"L#1", b"H#2"]  # a fresh tag per command
    finally:
        dev.close()


def test_client_resyncs_after_garbage_sent_to_the_device(emu, table):
    table._ser.write(b"\x07zz")  # line noise the device sees before our command
    assert abs(table.position()) <= TENTH  # "\x07zzH#0" -> ?E1#0: not ours; timeout, retried
    table._ser.write(b"P12")  # a half-sent command left in the device buffer
    table.set_speed(deg_to_rad(20.0))  # "P12S20.000#2" -> PE2#2: not ours; retried
    with emu.lock:
        assert emu.sim.state.speed_limit == pytest.approx(deg_to_rad(20.0))
        assert not emu.sim.state.moving


def test_client_is_thread_safe(emu, table):
    errors = []

    def reader():
        try:
            for _ in range(300):
                assert isinstance(table.position(), float)
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    def writer():
        try:
            for i in range(300):
                table.set_speed(deg_to_rad(10.0 + i % 50))
        except Exception as err:  # pragma: no cover
            errors.append(err)

    threads = [threading.Thread(target=reader), threading.Thread(target=writer)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    with emu.lock:
        assert emu.sim.state.speed_limit == pytest.approx(deg_to_rad(10.0 + 299 % 50))


def test_cli_table_emulator_runs_and_stops_on_sigterm():
    proc = subprocess.Popen([sys.executable, "-m", "scancell.cli", "table-emulator", "--trigger-hz", "50"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        with RotaryTableClient(path) as table:
            table.move_to(deg_to_rad(5.0))
            time.sleep(0.3)
            assert table.latched_position() > 0.0  # the periodic trigger ran
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
