"""Protocol: exact bytes, round trips, the parser's error replies, a stream fuzz."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.hardware import protocol as pr
from scancell.units import deg_to_rad, rad_to_deg

E = pr.ErrorCode


def _deg(op, deg):
    return pr.Command(op, deg_to_rad(deg))


@pytest.mark.parametrize("cmd,wire", [
    (pr.Command("H"), b"H\r"),
    (pr.Command("L"), b"L\r"),
    (_deg("P", 123.4), b"P123.4\r"),
    (_deg("P", 720.0), b"P720.0\r"),
    (_deg("R", -15.0), b"R-15.0\r"),
    (_deg("S", 30.0), b"S30.0\r"),
    (_deg("A", 60.0), b"A60.0\r"),
    (_deg("P", -0.01), b"P0.0\r"),
])
def test_commands_format_exactly_and_parse_back(cmd, wire):
    assert pr.format_command(cmd) == wire
    (parsed,) = pr.CommandParser().feed(wire)
    assert parsed.op == cmd.op
    if cmd.value is None:
        assert parsed.value is None
    else:
        assert abs(rad_to_deg(parsed.value) - rad_to_deg(cmd.value)) <= 0.05 + 1e-9
        # Canonical lines survive parse -> format unchanged.
        assert pr.format_command(parsed) == wire


@pytest.mark.parametrize("reply,wire", [
    (pr.ACK, b"K\r"),
    (pr.PositionReply(deg_to_rad(720.0)), b"720.0\r"),
    (pr.PositionReply(deg_to_rad(-12.34)), b"-12.3\r"),
    (pr.PositionReply(deg_to_rad(-0.04)), b"0.0\r"),
    (pr.ErrorReply(E.UNKNOWN_COMMAND), b"E1\r"),
    (pr.ErrorReply(E.BAD_NUMBER), b"E2\r"),
    (pr.ErrorReply(E.OUT_OF_RANGE), b"E3\r"),
    (pr.ErrorReply(E.LINE_TOO_LONG), b"E4\r"),
    (pr.ErrorReply(E.BAD_TERMINATOR), b"E5\r"),
])
def test_replies_format_exactly_and_parse_back(reply, wire):
    assert pr.format_reply(reply) == wire
    back = pr.parse_reply(wire)
    assert pr.format_reply(back) == wire
    if isinstance(reply, pr.PositionReply):
        assert abs(rad_to_deg(back.angle) - rad_to_deg(reply.angle)) <= 0.05 + 1e-9
    else:
        assert back == reply


@given(st.floats(-99999.9, 99999.9))
def test_any_position_round_trips_to_a_tenth_of_a_degree(deg):
    wire = pr.format_reply(pr.PositionReply(deg_to_rad(deg)))
    assert wire.endswith(b"\r") and b"e" not in wire
    back = rad_to_deg(pr.parse_reply(wire).angle)
    assert abs(back - deg) <= 0.05 + 1e-6


@pytest.mark.parametrize("line,expected", [
    (b"P90\r", _deg("P", 90.0)),
    (b"P+90.\r", _deg("P", 90.0)),
    (b"R-.5\r", _deg("R", -0.5)),
    (b"S12.345\r", _deg("S", 12.345)),
    (b"H\r\n", pr.Command("H")),  # a CRLF host works: the empty \n line is ignored
    (b"\r\r\rL\r", pr.Command("L")),  # empty lines ignored
    (b"Pnan\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"Pinf\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"S-inf\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"P1e3\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"P 90\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"P\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"P.\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"P1.2.3\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"H1\r", pr.ErrorReply(E.BAD_NUMBER)),
    (b"h\r", pr.ErrorReply(E.UNKNOWN_COMMAND)),
    (b"X\r", pr.ErrorReply(E.UNKNOWN_COMMAND)),
    (b"\xff\x00\r", pr.ErrorReply(E.UNKNOWN_COMMAND)),
    (b"H\n", pr.ErrorReply(E.BAD_TERMINATOR)),
    (b"P" + b"1" * 16 + b"\r", pr.ErrorReply(E.LINE_TOO_LONG)),
    (b"P" + b"1" * 14 + b"\r", _deg("P", 11111111111111.0)),  # 15 bytes: fits
])
def test_parser_lines(line, expected):
    assert pr.CommandParser().feed(line) == [expected]


def test_overlong_line_is_dropped_in_pieces_and_next_command_survives():
    p = pr.CommandParser()
    out = []
    for _ in range(1000):  # 100 kB without a terminator: bounded memory, no reply yet
        out += p.feed(b"x" * 100)
    assert out == [] and len(p._buf) <= pr.MAX_LINE
    assert p.feed(b"\rH\r") == [pr.ErrorReply(E.LINE_TOO_LONG), pr.Command("H")]


def test_parse_reply_rejects_non_replies():
    for junk in (b"", b"KK", b"E", b"E9", b"Ex", b"nan", b"1e5", b"12.3x", b"\x00"):
        assert pr.parse_reply(junk) is None


def test_format_command_refuses_non_finite():
    for bad in (math.nan, math.inf, -math.inf, None):
        with pytest.raises(ValueError):
            pr.format_command(pr.Command("P", bad))


# --------------------------------------------------------- stream fuzz

VALID = st.sampled_from([b"H", b"L"]) | st.builds(
    lambda op, v: op + pr.format_number(v),
    st.sampled_from([b"P", b"R", b"S", b"A"]), st.floats(0.1, 999.9))
GARBAGE = st.binary(min_size=1, max_size=12).filter(lambda b: b"\r" not in b and b"\n" not in b)
NONFINITE = st.builds(lambda op, v: op + v, st.sampled_from([b"P", b"R", b"S", b"A"]),
                      st.sampled_from([b"nan", b"NaN", b"inf", b"-inf", b"1e999", b"Infinity"]))
OVERLONG = st.binary(min_size=pr.MAX_LINE + 1, max_size=200).map(
    lambda b: b.replace(b"\r", b"x").replace(b"\n", b"x"))


def _expected(kind, body):
    """What the device parser must answer to one line (None = no reply)."""
    if kind == "valid":
        return pr.parse_line(body)  # checked separately to be a Command below
    if kind == "lf":
        return pr.ErrorReply(E.BAD_TERMINATOR)
    if kind == "long":
        return pr.ErrorReply(E.LINE_TOO_LONG)
    return "error"


ITEMS = st.one_of(
    st.tuples(st.just("valid"), VALID),
    st.tuples(st.just("garbage"), GARBAGE),
    st.tuples(st.just("nonfinite"), NONFINITE),
    st.tuples(st.just("long"), OVERLONG),
    st.tuples(st.just("lf"), VALID),
)


@settings(max_examples=300, deadline=None)
@given(items=st.lists(ITEMS, min_size=1, max_size=30), cuts=st.lists(st.integers(0, 400), max_size=10))
def test_fuzz_stream_every_line_answered_in_order(items, cuts):
    stream = b"".join(body + (b"\n" if kind == "lf" else b"\r") for kind, body in items)
    parser = pr.CommandParser()
    out = []
    pos = 0
    for cut in sorted(set(c for c in cuts if c < len(stream))) + [len(stream)]:
        out += parser.feed(stream[pos:cut])  # arbitrary chunking must not matter
        pos = cut
    assert len(out) == len(items)
    for (kind, body), got in zip(items, out):
        if kind == "valid":
            assert isinstance(got, pr.Command) and got.op == chr(body[0])
            if got.value is not None:
                assert abs(rad_to_deg(got.value) - float(body[1:])) <= 1e-9 * abs(float(body[1:])) + 1e-12
        elif kind in ("garbage", "nonfinite"):
            if isinstance(got, pr.Command):
                # Random bytes may spell a valid command ("H", "P5"): then it is one.
                assert pr.parse_line(body) == got and kind == "garbage"
            else:
                assert isinstance(got, pr.ErrorReply)
                assert got.code in (E.UNKNOWN_COMMAND, E.BAD_NUMBER)
        else:
            assert got == _expected(kind, body)
