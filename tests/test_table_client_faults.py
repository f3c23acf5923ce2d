"""The client against devices that misbehave, and ports that are not its own:
silent vs babbling devices, one host per port (serial and TCP), descriptors >= 1024."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time
import tty

import pytest

from scancell.hardware.emulator import TableEmulator
from scancell.hardware.table_client import (RotaryTableClient, TableDisconnectedError, TablePortBusyError,
                                            TableTimeoutError)
from scancell.units import deg_to_rad


def _raw_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def test_silent_device_timeout_says_nothing_came_and_the_real_elapsed_time():
    master, slave, path = _raw_pty()
    try:
        with RotaryTableClient(path, timeout=0.2, retries=2) as table:
            t0 = time.monotonic()
            with pytest.raises(TableTimeoutError) as info:
                table.position()
            took = time.monotonic() - t0
        msg = str(info.value)
        assert "nothing received" in msg and "silent" in msg
        assert "attempt 3 of 3" in msg
        # "x.xxx s in all": the figure is the real time the call took, not the timeout.
        total = float(msg.split(" s in all")[0].rsplit(" ", 1)[1])
        assert 0.6 <= total <= took + 1e-3
    finally:
        os.close(master)
        os.close(slave)


def test_babbling_device_timeout_quotes_what_came():
    master, slave, path = _raw_pty()
    stop = threading.Event()

    def babble():
        while not stop.is_set():
            try:
                os.write(master, b"\x00\xfe12.5\rK\rE3\rgarbage" * 4)
            except OSError:
                return
            time.sleep(0.005)

    th = threading.Thread(target=babble, daemon=True)
    th.start()
    try:
        with RotaryTableClient(path, timeout=0.3, retries=0) as table:
            with pytest.raises(TableTimeoutError) as info:
                table.move_to(deg_to_rad(5.0))
        msg = str(info.value)
        assert "received" in msg and "lines that were not its reply" in msg and "babbling" in msg
        assert "12.5" in msg  # the first lines are quoted
        assert "nothing received" not in msg
    finally:
        stop.set()
        th.join()
        os.close(master)
        os.close(slave)


def test_second_client_on_a_port_fails_at_open_naming_the_holder(table_device):
    with RotaryTableClient(table_device.url) as first:
        first.position()
        # Another process: the lock names this one.
        code = ("import sys; from scancell.hardware.table_client import RotaryTableClient, TablePortBusyError\n"
                f"try:\n    RotaryTableClient({table_device.url!r})\n"
                "except TablePortBusyError as e:\n    print(e); sys.exit(3)\n")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 3, proc.stderr
        assert f"pid {os.getpid()}" in proc.stdout and table_device.url in proc.stdout
        # In this process too (a second open file description).
        with pytest.raises(TablePortBusyError):
            RotaryTableClient(table_device.url)
        first.position()  # the holder is unaffected
    with RotaryTableClient(table_device.url) as again:  # released at close
        again.position()


def test_exclusive_flock_alone_also_refuses_a_second_open(table_device, tmp_path, monkeypatch):
    """Without our lock file (another tool that only flocks), pyserial's exclusive
    open still refuses, and /proc names the holder."""
    import serial

    with serial.serial_for_url(table_device.url, exclusive=True) as other:
        with pytest.raises(TablePortBusyError, match="held exclusively"):
            RotaryTableClient(table_device.url)
        assert other.is_open


def test_tcp_emulator_serves_one_controller_at_a_time():
    with TableEmulator(tcp_port=0) as emu:
        with RotaryTableClient(emu.url, timeout=0.5) as first:
            first.position()
            with pytest.raises(TableDisconnectedError, match="one at a time"):
                RotaryTableClient(emu.url, timeout=0.5)
            first.position()
        time.sleep(0.1)  # the first left: the emulator listens again
        with RotaryTableClient(emu.url, timeout=0.5) as second:
            second.position()
        assert emu.connections == 2


def test_tcp_emulator_serves_with_descriptors_above_1024():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 1300:
        pytest.fail(f"RLIMIT_NOFILE hard limit {hard} < 1300: cannot open 1100 descriptors")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 1300), hard))
    held = []
    try:
        while len(held) < 1100:
            held.append(os.open(os.devnull, os.O_RDONLY))
        assert max(held) >= 1024
        with TableEmulator(tcp_port=0) as emu:
            assert emu._listener.fileno() >= 1024
            # The client in its own process (as in use; pyserial's own reads use
            # select() too, so a host process needs descriptors below 1024).
            code = ("import sys; from scancell.hardware.table_client import RotaryTableClient\n"
                    f"with RotaryTableClient({emu.url!r}, timeout=1.0) as t:\n"
                    "    [t.position() for _ in range(50)]; t.set_speed(0.5); print('ok')\n")
            cpu0, wall0 = time.process_time(), time.monotonic()
            proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
            assert proc.stdout.strip() == "ok", proc.stderr
            time.sleep(0.3)
            # The loop waits on its selector (select() would spin at 100 % here).
            cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
            assert cpu < 0.5 * wall, (cpu, wall)
            assert emu.commands == 51 and emu.connections == 1
    finally:
        for fd in held:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def test_avr_device_serves_its_pty_with_descriptors_above_1024():
    """The AVR device's pty bridge (its own serve loop) waits on a selector too: with
    1100 descriptors open it still answers, over a pty numbered above 1024."""
    from _avr_support import require_avr

    require_avr()
    from scancell.hardware.avr_table import AvrTableEmulator

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 1300), hard))
    held = []
    try:
        while len(held) < 1100:
            held.append(os.open(os.devnull, os.O_RDONLY))
        with AvrTableEmulator() as emu:
            assert emu._master >= 1024
            code = ("from scancell.hardware.table_client import RotaryTableClient\n"
                    f"with RotaryTableClient({emu.url!r}, timeout=1.0) as t:\n"
                    "    [t.position() for _ in range(20)]; t.set_speed(0.5); print('ok')\n")
            proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
            assert proc.stdout.strip() == "ok", proc.stderr
            assert emu.dropped_replies == 0
    finally:
        for fd in held:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
