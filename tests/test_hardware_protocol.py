"""Protocol v2: exact bytes, round trips, tags, the parser's error answers, the strict
reply grammar, a stream fuzz."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.hardware import protocol as pr
from scancell.units import deg_to_rad, rad_to_deg

E = pr.ErrorCode


def _deg(op, deg, tag=None):
    return pr.Command(op, deg_to_rad(deg), tag)


def _err(op, code, tag=None):
    return pr.Answer(op, pr.ErrorReply(code), tag)


@pytest.mark.parametrize("cmd,tag,wire", [
    (pr.Command("H"), None, b"H\r"),
    (pr.Command("L"), 0, b"L#0\r"),
    (_deg("P", 123.456), 17, b"P123.456#17\r"),
    (_deg("P", 720.0), 255, b"P720.000#255\r"),
    (_deg("R", -15.0), None, b"R-15.000\r"),
    (_deg("R", 0.15), 1, b"R0.150#1\r"),
    (_deg("S", 30.0), 9, b"S30.000#9\r"),
    (_deg("A", 60.0), 10, b"A60.000#10\r"),
    (_deg("P", -0.0004), None, b"P0.000\r"),
    (_deg("P", -99999.999), 255, b"P-99999.999#255\r"),  # the longest: 16 bytes with CR
])
def test_commands_format_exactly_and_parse_back(cmd, tag, wire):
    assert pr.format_command(cmd, tag) == wire
    (parsed,) = pr.CommandParser().feed(wire)
    assert parsed.op == cmd.op and parsed.tag == tag
    if cmd.value is None:
        assert parsed.value is None
    else:
        assert abs(rad_to_deg(parsed.value) - rad_to_deg(cmd.value)) <= 0.0005 + 1e-9
        # Canonical lines survive parse -> format unchanged.
        assert pr.format_command(parsed) == wire


@pytest.mark.parametrize("answer,wire", [
    (pr.Answer("P", pr.ACK, 17), b"PK#17\r"),
    (pr.Answer("S", pr.ACK), b"SK\r"),
    (pr.Answer("H", pr.PositionReply(deg_to_rad(123.456)), 17), b"H123.456#17\r"),
    (pr.Answer("H", pr.PositionReply(deg_to_rad(720.0)), 0), b"H720.000#0\r"),
    (pr.Answer("L", pr.PositionReply(deg_to_rad(-0.5))), b"L-0.500\r"),
    (pr.Answer("H", pr.PositionReply(deg_to_rad(-0.0004)), 3), b"H0.000#3\r"),  # never -0.000
    (_err("?", E.UNKNOWN_COMMAND), b"?E1\r"),
    (_err("?", E.UNKNOWN_COMMAND, 5), b"?E1#5\r"),
    (_err("H", E.BAD_NUMBER, 4), b"HE2#4\r"),
    (_err("P", E.OUT_OF_RANGE, 17), b"PE3#17\r"),
    (_err("?", E.LINE_TOO_LONG), b"?E4\r"),
    (_err("?", E.BAD_TERMINATOR), b"?E5\r"),
])
def test_replies_format_exactly_and_parse_back(answer, wire):
    assert pr.format_answer(answer) == wire
    back = pr.parse_reply(wire)
    assert pr.format_answer(back) == wire
    assert (back.op, back.tag) == (answer.op, answer.tag)
    if isinstance(answer.reply, pr.PositionReply):
        assert abs(rad_to_deg(back.reply.angle) - rad_to_deg(answer.reply.angle)) <= 0.0005 + 1e-9
    else:
        assert back == answer


@given(st.integers(-99999999, 99999999), st.one_of(st.none(), st.integers(0, 255)))
def test_any_position_round_trips_to_the_millidegree(mdeg, tag):
    wire = pr.format_reply(pr.PositionReply(pr.from_mdeg(mdeg)), "H", tag)
    assert wire.endswith(b"\r") and b"e" not in wire
    back = pr.parse_reply(wire)
    assert pr.to_mdeg(back.reply.angle) == mdeg and back.tag == tag


@pytest.mark.parametrize("line,expected", [
    (b"P90\r", _deg("P", 90.0)),
    (b"P+90.\r", _deg("P", 90.0)),
    (b"R-.5\r", _deg("R", -0.5)),
    (b"S12.345\r", _deg("S", 12.345)),
    (b"S12.345#200\r", _deg("S", 12.345, 200)),
    (b"P1#007\r", _deg("P", 1.0, 7)),  # tag in canonical decimal from here on
    (b"H#255\r", pr.Command("H", None, 255)),
    (b"H\r\n", pr.Command("H")),  # a CRLF host works: the empty \n line is ignored
    (b"\r\r\rL\r", pr.Command("L")),  # empty lines ignored
    (b"S12.3456\r", _err("S", E.BAD_NUMBER)),  # more than 3 decimals
    (b"S90.00000000001\r", _err("S", E.BAD_NUMBER)),
    (b"P1#256\r", _err("P", E.BAD_NUMBER)),  # tag > 255: no tag to echo
    (b"P1#1234\r", _err("P", E.BAD_NUMBER)),
    (b"P1#\r", _err("P", E.BAD_NUMBER)),
    (b"P1#x\r", _err("P", E.BAD_NUMBER)),
    (b"X#abc\r", _err("?", E.BAD_NUMBER)),
    (b"P1#2#3\r", _err("P", E.BAD_NUMBER, 3)),  # the last "#" is the tag's
    (b"#5\r", _err("?", E.UNKNOWN_COMMAND, 5)),
    (b"Pnan#9\r", _err("P", E.BAD_NUMBER, 9)),
    (b"Pinf\r", _err("P", E.BAD_NUMBER)),
    (b"S-inf\r", _err("S", E.BAD_NUMBER)),
    (b"P1e3\r", _err("P", E.BAD_NUMBER)),
    (b"P 90\r", _err("P", E.BAD_NUMBER)),
    (b"P\r", _err("P", E.BAD_NUMBER)),
    (b"P.\r", _err("P", E.BAD_NUMBER)),
    (b"P1.2.3\r", _err("P", E.BAD_NUMBER)),
    (b"H1#4\r", _err("H", E.BAD_NUMBER, 4)),
    (b"h\r", _err("?", E.UNKNOWN_COMMAND)),
    (b"X#12\r", _err("?", E.UNKNOWN_COMMAND, 12)),
    (b"\xff\x00\r", _err("?", E.UNKNOWN_COMMAND)),
    (b"H#1\n", _err("?", E.BAD_TERMINATOR)),
    (b"P" + b"1" * 16 + b"\r", _err("?", E.LINE_TOO_LONG)),
    (b"P" + b"1" * 15 + b"\r", _deg("P", 111111111111111.0)),  # 16 bytes: fits
])
def test_parser_lines(line, expected):
    assert pr.CommandParser().feed(line) == [expected]


def test_overlong_line_is_dropped_in_pieces_and_next_command_survives():
    p = pr.CommandParser()
    out = []
    for _ in range(1000):  # 100 kB without a terminator: bounded memory, no reply yet
        out += p.feed(b"x" * 100)
    assert out == [] and len(p._buf) <= pr.MAX_LINE
    assert p.feed(b"\rH#1\r") == [_err("?", E.LINE_TOO_LONG), pr.Command("H", None, 1)]


@pytest.mark.parametrize("junk", [
    b"", b"K", b"KK", b"E", b"E3", b"E3#1", b"12.5", b"0.", b"H", b"H12.5", b"H12.5000", b"H1e5",
    b"H-0.000", b"HK", b"PK#", b"PK#017", b"PK#256", b"PK#1x", b"PE1#3", b"HE4", b"?E3",
    b"?E4#2", b"?E2#2", b"SE6", b"P12.000", b"xH1.000", b"H1.000 ", b"h1.000", b"\x00",
    b"H1.000#2\r#2",
])
def test_parse_reply_is_strict(junk):
    assert pr.parse_reply(junk) is None


def test_no_fragment_of_a_reply_is_a_reply():
    """A reply cut anywhere (a flush, a lost byte) never parses as a reply: the
    grammar's letters are only at the start."""
    for wire in (b"H123.456#17", b"L-0.500#3", b"PK#17", b"PE3#255", b"?E1#5", b"HE2#4", b"H0.000"):
        for i in range(1, len(wire)):
            assert pr.parse_reply(wire[i:]) is None, wire[i:]


def test_format_command_refuses_non_finite_bad_tags_and_overlong():
    for bad in (math.nan, math.inf, -math.inf, None):
        with pytest.raises(ValueError):
            pr.format_command(pr.Command("P", bad))
    for tag in (-1, 256, 1.5):
        with pytest.raises(ValueError):
            pr.format_command(pr.Command("H"), tag)
    with pytest.raises(ValueError, match="16"):
        pr.format_command(_deg("P", 1e12), 255)
    with pytest.raises(ValueError):
        pr.format_command(pr.Command("Q", 1.0))


def test_value_ops_constant_is_the_grammar():
    assert pr.VALUE_OPS == {"P", "R", "S", "A"} and pr.NO_VALUE_OPS == {"H", "L"}
    assert pr.OPS == pr.VALUE_OPS | pr.NO_VALUE_OPS


def test_line_time_at_the_default_baud_rate():
    # A 12-byte command + 12-byte reply, 8N1.
    assert pr.line_time(24) == pytest.approx(24 * 10 / 115200)
    assert pr.line_time(24) < 2.2e-3 and pr.line_time(24, 9600) == pytest.approx(0.025)


# --------------------------------------------------------- stream fuzz

VALID = st.sampled_from([b"H", b"L", b"H#3"]) | st.builds(
    lambda op, v, tag: op + pr.format_number(v) + tag,
    st.sampled_from([b"P", b"R", b"S", b"A"]), st.floats(0.1, 999.9), st.sampled_from([b"", b"#0", b"#255"]))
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
        return _err("?", E.BAD_TERMINATOR)
    if kind == "long":
        return _err("?", E.LINE_TOO_LONG)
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
            number = body[1:].split(b"#")[0]
            if got.value is not None:
                assert pr.to_mdeg(got.value) == pr.parse_mdeg(number)
        elif kind in ("garbage", "nonfinite"):
            if isinstance(got, pr.Command):
                # Random bytes may spell a valid command ("H", "P5"): then it is one.
                assert pr.parse_line(body) == got and kind == "garbage"
            else:
                assert isinstance(got, pr.Answer) and isinstance(got.reply, pr.ErrorReply)
                assert got.reply.code in (E.UNKNOWN_COMMAND, E.BAD_NUMBER)
        else:
            assert got == _expected(kind, body)
