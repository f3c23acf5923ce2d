"""Protocol v2 conformance of every table device backend (``table_device``), over
the wire only, with expectations written from docs/protocol.md; and the client's
host rules against the same devices."""

from __future__ import annotations

import os
import re
import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scancell.hardware.conformance import DocModel, matches
from scancell.hardware.table_client import RotaryTableClient, TableReplyError
from scancell.units import deg_to_rad, rad_to_deg

# From docs/protocol.md ("Limits", "Replies"), not from the implementation.
MAX_SPEED_MDEG = 90_000
MAX_ACCEL_MDEG = 720_000
MAX_POSITION_MDEG = 99_999_999
POSITION = re.compile(rb"(-?)([0-9]+)\.([0-9]{3})\Z")


@pytest.fixture
def port(table_device):
    with serial.serial_for_url(table_device.url, timeout=1.0) as p:
        yield p


def read_lines(port, n, timeout=3.0):
    buf = b""
    end = time.monotonic() + timeout
    while buf.count(b"\r") < n and time.monotonic() < end:
        buf += port.read(max(1, port.in_waiting))
    lines = buf.split(b"\r")
    assert len(lines) == n + 1 and lines[-1] == b"", (n, buf)
    return lines[:-1]


def ask(port, *lines):
    port.reset_input_buffer()
    port.write(b"".join(line + b"\r" for line in lines))
    return read_lines(port, len(lines))


def position_mdeg(reply: bytes, letter: bytes, tag: bytes = b"") -> int:
    assert reply[:1] == letter and reply.endswith(tag), reply
    m = POSITION.match(reply[1:len(reply) - len(tag)])
    assert m, reply
    sign, whole, frac = m.groups()
    value = int(whole) * 1000 + int(frac)
    assert not (sign and value == 0), "never -0.000"
    return -value if sign else value


def test_replies_name_their_command_and_echo_the_tag(port):
    r = ask(port, b"H#17", b"L#0", b"S30#255", b"A60.5#9", b"P0#1", b"R0.000#2", b"H", b"SK")
    assert position_mdeg(r[0], b"H", b"#17") == 0 and position_mdeg(r[1], b"L", b"#0") == 0
    assert r[2:6] == [b"SK#255", b"AK#9", b"PK#1", b"RK#2"]
    position_mdeg(r[6], b"H")  # untagged command: untagged reply
    assert r[7] == b"SE2"


def test_tags_are_echoed_in_canonical_decimal(port):
    assert ask(port, b"S10#007", b"S10#000", b"S10#99") == [b"SK#7", b"SK#0", b"SK#99"]


@pytest.mark.parametrize("line,reply", [
    (b"X", b"?E1"), (b"h#3", b"?E1#3"), (b"#5", b"?E1#5"), (b"\xff\x00#12", b"?E1#12"),
    (b"P", b"PE2"), (b"P1e3#4", b"PE2#4"), (b"Pnan", b"PE2"), (b"P 90#1", b"PE2#1"),
    (b"S12.3456#8", b"SE2#8"), (b"S90.0000", b"SE2"), (b"S90.00000000001", b"SE2"),
    (b"H1#4", b"HE2#4"), (b"L#", b"LE2"), (b"P1#256", b"PE2"), (b"P1#1234", b"PE2"),
    (b"X#abc", b"?E2"), (b"P1#2#3", b"PE2#3"),
    (b"S0#1", b"SE3#1"), (b"S90.001#2", b"SE3#2"), (b"S-5", b"SE3"), (b"A0", b"AE3"),
    (b"A720.001", b"AE3"), (b"P100000", b"PE3"), (b"P-99999.9991", b"PE2"), (b"R100000#6", b"RE3#6"),
    (b"S90.000#1", b"SK#1"), (b"A720#1", b"AK#1"), (b"S0.001", b"SK"), (b"P99999.999", b"PK"),
    (b"P" + b"1" * 16, b"?E4"), (b"H#1" + b"1" * 14, b"?E4"),
])
def test_error_replies(port, line, reply):
    assert ask(port, line) == [reply]


def test_terminators_and_empty_lines(port):
    port.write(b"\r\r\rH#1\r\nS5#2\n")  # empty lines: no reply; \n ends a line with ?E5
    lines = read_lines(port, 2)
    position_mdeg(lines[0], b"H", b"#1")
    assert lines[1] == b"?E5"
    port.write(b"x" * 100_000 + b"\rL#3\r")  # an overlong line, dropped as it arrives
    lines = read_lines(port, 2, timeout=10.0)
    assert lines[0] == b"?E4"
    position_mdeg(lines[1], b"L", b"#3")


def test_targets_are_whole_millidegrees_and_r_adds_exactly(port):
    # The E3 boundary shows the device's target to the millidegree.
    assert ask(port, b"P99999.997#1", b"R0.001#2", b"R0.001#3", b"R0.001#4") == [
        b"PK#1", b"RK#2", b"RK#3", b"RE3#4"]
    assert ask(port, b"R-199999.997#5", b"R-0.001#6", b"R-.001#7") == [b"RK#5", b"RK#6", b"RE3#7"]


def test_position_replies_have_three_decimals_and_move(port):
    assert ask(port, b"S90#1", b"A720#2", b"P10#3") == [b"SK#1", b"AK#2", b"PK#3"]
    seen = []
    for tag in range(20):
        (line,) = ask(port, b"H#%d" % tag)
        seen.append(position_mdeg(line, b"H", b"#%d" % tag))
        time.sleep(0.02)
    assert seen == sorted(seen) and seen[-1] > seen[0]
    time.sleep(0.6)
    (line,) = ask(port, b"H#99")
    assert abs(position_mdeg(line, b"H", b"#99") - 10_000) <= 11  # the 0.01 deg stop window + rounding


# ------------------------------------------------------------------ stream fuzz
# Expected replies from hardware/conformance.py (written from docs/protocol.md).

_OPS = st.sampled_from([b"P", b"R", b"S", b"A"])
_NUM = st.integers(-300_000, 1_000_000).map(lambda m: ("-" if m < 0 else "") + f"{abs(m) // 1000}.{abs(m) % 1000:03d}")
_TAGS = st.one_of(st.just(b""), st.integers(0, 255).map(lambda t: b"#%d" % t))
_VALID = st.one_of(
    st.builds(lambda op, t: op + t, st.sampled_from([b"H", b"L"]), _TAGS),
    st.builds(lambda op, n, t: op + n.encode() + t, _OPS, _NUM, _TAGS))
_GARBAGE = st.binary(min_size=1, max_size=40).map(lambda b: b.replace(b"\r", b"").replace(b"\n", b"")).filter(bool)
_ITEMS = st.one_of(
    st.tuples(st.just("valid"), _VALID),
    st.tuples(st.just("garbage"), _GARBAGE),
    st.tuples(st.just("lf"), _VALID),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=st.lists(_ITEMS, min_size=1, max_size=25), long_at=st.integers(-1, 25))
def test_fuzz_every_line_answered_as_documented(table_device, items, long_at):
    with serial.serial_for_url(table_device.url, timeout=1.0) as port:
        # Target known: P0 first (the model's start).
        assert ask(port, b"P0#1") == [b"PK#1"]
        if 0 <= long_at <= len(items):
            items = items[:long_at] + [("long", os.urandom(300).replace(b"\r", b"").replace(b"\n", b""))] + items[long_at:]
        stream = b"".join(body + (b"\n" if kind == "lf" else b"\r") for kind, body in items)
        port.write(stream)
        lines = read_lines(port, len(items))
        model = DocModel(0)
        for (kind, body), line in zip(items, lines):
            want = model.reply(body, b"\n" if kind == "lf" else b"\r")
            assert matches(want, line), (kind, body, line, want)
        assert ask(port, b"H#200")[0].startswith(b"H")  # still alive, in sync


# ------------------------------------------------------------------ host rules


def test_client_moves_add_up_exactly(table_device):
    with RotaryTableClient(table_device.url, timeout=1.0) as table:
        table.move_to(deg_to_rad(99990.0))
        for _ in range(1000):
            table.move_by(deg_to_rad(0.0004))  # 0 or 1 mdeg each on the wire; the rest is kept
        for _ in range(10):
            table.move_by(deg_to_rad(0.15))
        # Target now 99990 + 0.4 + 1.5 = 99991.9 exactly: 8.099 more is the limit.
        table.move_by(deg_to_rad(8.099))
        with pytest.raises(TableReplyError) as info:
            table.move_by(deg_to_rad(0.001))
        assert info.value.code == 3
        if table_device.emulator is not None:
            with table_device.emulator.lock:
                assert table_device.emulator.sim.state.target_mdeg == MAX_POSITION_MDEG


def test_client_reads_full_resolution(table_device):
    with RotaryTableClient(table_device.url, timeout=1.0) as table:
        table.set_speed(deg_to_rad(90.0))
        table.set_acceleration(deg_to_rad(720.0))
        table.move_to(deg_to_rad(1.234))
        time.sleep(0.5)
        got = rad_to_deg(table.position())
        assert abs(got - 1.234) <= 0.011 and round(got * 1000) == pytest.approx(got * 1000, abs=1e-6)
