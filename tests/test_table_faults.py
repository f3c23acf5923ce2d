"""Fault injection: the client behind a flaky line (``hardware.flaky.FlakyLink``, a
proxy on a real pty between the client and the device) that delays, duplicates,
drops and garbles the device's replies.  Every call must either return the
device's true answer to that call's command (from the proxy's transcript, taken
before any fault) or raise a named ``TableError``: never a wrong outcome."""

from __future__ import annotations

import os
import random
import time

import pytest
import serial

from scancell.hardware import protocol as pr
from scancell.hardware.conformance import DocModel, matches
from scancell.hardware.flaky import FlakyLink
from scancell.hardware.table_client import (RotaryTableClient, TableError, TableReplyError,
                                            TableTimeoutError)
from scancell.units import deg_to_rad

N_CALLS = int(os.environ.get("SCANCELL_FAULT_CALLS", "1000"))
TIMEOUT_S = 0.06


def _calls(rng: random.Random):
    """(name, client method, argument) of a random mix, valid and invalid."""
    while True:
        k = rng.random()
        if k < 0.30:
            yield "H", "position", ()
        elif k < 0.40:
            yield "L", "latched_position", ()
        elif k < 0.55:  # 1 in 3 beyond the 90 deg/s limit: E3
            yield "S", "set_speed", (deg_to_rad(rng.choice([rng.uniform(1, 90), rng.uniform(90.001, 200)])),)
        elif k < 0.65:
            yield "A", "set_acceleration", (deg_to_rad(rng.choice([rng.uniform(1, 720), 0.0, -5.0])),)
        elif k < 0.85:  # 1 in 4 out of range: E3
            target = rng.choice([rng.uniform(-720, 720)] * 3 + [rng.choice([1, -1]) * rng.uniform(1e5, 2e5)])
            yield "P", "move_to", (deg_to_rad(target),)
        else:
            yield "R", "move_by", (deg_to_rad(rng.uniform(-10, 10)),)


def _true_outcome(op: str, transcript_slice):
    """The answers the device really gave to this call's commands (letter = op)."""
    out = []
    for command, reply in transcript_slice:
        assert command[:1] == op.encode(), (op, command)  # this call's command, nobody else's
        answer = pr.parse_reply(reply) if reply is not None else None
        out.append(answer)
    return out


def test_client_behind_a_flaky_line_never_returns_a_wrong_outcome(table_device):
    rng = random.Random(11)
    faults = dict(late=0.04, duplicate=0.04, drop=0.03, garbage=0.03, noise=0.03)
    with FlakyLink(table_device.url, seed=7, late_s=(TIMEOUT_S * 1.2, TIMEOUT_S * 4), **faults) as link:
        records = []
        with RotaryTableClient(link.url, timeout=TIMEOUT_S, retries=1) as table:
            gen = _calls(rng)
            t0 = time.monotonic()
            sent = 0  # command lines the client has written (one per attempt)
            for _ in range(N_CALLS):
                op, method, args = next(gen)
                before, retried = sent, table.retried
                try:
                    result = ("ok", getattr(table, method)(*args))
                except TableReplyError as err:
                    result = ("E", int(err.code))
                except TableTimeoutError as err:
                    result = ("timeout", str(err))
                except TableError as err:  # any other named error
                    result = ("named", repr(err))
                sent += 1 + table.retried - retried
                # The proxy may record a line a little after the client wrote it: wait,
                # so each call's slice of the transcript is exactly its own commands.
                deadline = time.monotonic() + 2.0
                while len(link.commands) < sent and time.monotonic() < deadline:
                    time.sleep(0.001)
                records.append((op, before, sent, result))
            wall = time.monotonic() - t0
            discarded = table.discarded
        time.sleep(TIMEOUT_S * 8)  # let the last late replies and transcript entries land
        transcript = link.transcript()
        counts = dict(link.counts)
    assert len(transcript) == sent  # every command line the client wrote reached the device
    wrong = []
    tally = {"ok": 0, "E": 0, "timeout": 0, "named": 0}
    for op, i0, i1, (kind, value) in records:
        tally[kind] += 1
        answers = _true_outcome(op, transcript[i0:i1])
        assert i1 > i0, "every call sends its command"
        if kind == "ok":
            if op in "HL":
                ok = any(a is not None and isinstance(a.reply, pr.PositionReply)
                         and pr.to_mdeg(a.reply.angle) == pr.to_mdeg(value) for a in answers)
            else:
                ok = any(a is not None and a.reply == pr.ACK for a in answers)
        elif kind == "E":
            ok = any(a is not None and a.reply == pr.ErrorReply(pr.ErrorCode(value)) for a in answers)
        else:
            ok = True  # a named error: allowed (the call did not claim an outcome)
        if not ok:
            wrong.append((op, kind, value, transcript[i0:i1]))
    print(f"\nflaky line: {N_CALLS} calls in {wall:.1f} s: {tally}; faults injected {counts}; "
          f"client discarded {discarded} lines; wrong outcomes {len(wrong)}")
    assert wrong == []
    assert len(records) >= 1000
    # The faults really happened, and most calls still got through.
    assert all(counts[f] >= 10 for f in ("late", "duplicate", "drop", "garbage", "noise")), counts
    assert tally["E"] >= 50 and tally["ok"] >= 0.7 * N_CALLS, tally


def test_replies_through_the_proxy_are_the_devices_own(table_device):
    """The proxy's transcript is the truth: without faults it equals what a host reads
    and what docs/protocol.md prescribes."""
    with FlakyLink(table_device.url) as link, serial.serial_for_url(link.url, timeout=1.0) as port:
        lines = [b"H#1", b"S95#2", b"S30#3", b"P1e3#4", b"X#5", b"R1#6"]
        port.write(b"".join(x + b"\r" for x in lines))
        got = b""
        end = time.monotonic() + 3.0
        while got.count(b"\r") < len(lines) and time.monotonic() < end:
            got += port.read(max(1, port.in_waiting))
        got_lines = got.split(b"\r")[:-1]
        time.sleep(0.05)
        model = DocModel()
        assert [c for c, _ in link.transcript()] == lines
        assert [r for _, r in link.transcript()] == got_lines
        for line, reply in zip(lines, got_lines):
            assert matches(model.reply(line), reply), (line, reply)


# The in-process Python emulator only: the test reads its drop counter (the AVR
# counts its dropped replies in firmware; tests/test_avr_firmware.py floods it).
@pytest.mark.parametrize("table_device", ["python"], indirect=True)
def test_output_cap_drops_whole_replies_only_and_counts_them(table_device):
    """A host that writes a burst and never reads: the device drops whole replies
    (the emulator counts them); what the host reads afterwards is whole replies of
    the documented grammar, in order."""
    emu = table_device.emulator
    n = 20_000
    lines = [b"S%d.%03d#%d" % (1 + i % 89, i % 1000, i % 256) for i in range(n)]
    with serial.serial_for_url(table_device.url, timeout=0.5) as port:
        for i in range(0, n, 500):
            port.write(b"".join(x + b"\r" for x in lines[i:i + 500]))
        deadline = time.monotonic() + 10.0
        while emu.commands < n and time.monotonic() < deadline:
            time.sleep(0.02)
        assert emu.commands == n
        got = b""
        while True:
            chunk = port.read(65536)
            if not chunk:
                break
            got += chunk
    assert got.endswith(b"\r")
    replies = got.split(b"\r")[:-1]
    expected = [b"SK#%d" % (i % 256) for i in range(n)]
    dropped = emu.dropped_replies
    assert dropped > 0 and len(replies) + dropped == n
    # A subsequence of the expected replies (whole ones dropped, none cut).
    it = iter(expected)
    assert all(any(r == e for e in it) for r in replies)
    assert all(pr.parse_reply(r) is not None for r in replies)
    print(f"\nburst of {n} lines, host not reading: {len(replies)} whole replies read afterwards, "
          f"{dropped} dropped whole (counted), 0 fragments")
