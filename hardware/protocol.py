"""The table's ASCII protocol, version 2 (docs/protocol.md): messages and bytes.

Messages carry SI values (radians, rad/s, rad/s^2); this module is the edge where
they become degrees on the wire, in whole millidegrees (3 decimals) both ways.

Every reply names its command (``H12.500#17``, ``PK#17``, ``SE3#4``, ``?E1``) and
echoes the host's optional tag ``#0..255``, so a host can tell its reply from a late
one to an earlier command.  The device side uses :class:`CommandParser` (framing +
parsing, never raises) and :func:`format_reply`; the host side uses
:func:`format_command` and :func:`parse_reply` (strict: a reply is one whole line of
the grammar, anything else is None).  One number grammar and one millidegree
conversion serve both directions.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

from scancell.units import deg_to_rad, rad_to_deg

VERSION = 2
CR = b"\r"
LF = b"\n"
MAX_LINE = 16  # bytes before the terminator; the MCU's receive buffer
DECIMALS = 3  # the host formats every number with exactly this many decimals
MDEG_PER_DEG = 1000  # the wire's resolution: 0.001 deg, both directions
RESOLUTION_DEG = 1.0 / MDEG_PER_DEG
MAX_TAG = 255  # tags cycle 0..255 ("#" + 1..3 digits)
DEFAULT_BAUDRATE = 115200  # 8N1; a client / scenario parameter
BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop

# Command letters.
READ_POSITION = "H"
READ_LATCHED = "L"
MOVE_TO = "P"
MOVE_BY = "R"
SET_SPEED = "S"
SET_ACCEL = "A"
NO_VALUE_OPS = frozenset((READ_POSITION, READ_LATCHED))  # take no number
VALUE_OPS = frozenset((MOVE_TO, MOVE_BY, SET_SPEED, SET_ACCEL))  # carry one number
OPS = NO_VALUE_OPS | VALUE_OPS
NO_OP = "?"  # reply letter of a line without a valid op (E1, E4, E5)
_OP_BYTES = frozenset(op.encode("ascii")[0] for op in OPS)

# A decimal number: optional sign, digits with an optional fraction of at most 3
# digits (no exponent, no nan/inf, no spaces): what an MCU's number scanner accepts.
_NUMBER = re.compile(rb"([+-]?)(?:([0-9]+)(?:\.([0-9]{0,3}))?|\.([0-9]{1,3}))\Z")
_TAG = re.compile(rb"[0-9]{1,3}\Z")
# One reply line, terminator stripped: letter, payload, optional canonical tag.
_REPLY = re.compile(rb"([HLPRSA?])(?:(-?[0-9]+\.[0-9]{3})|(K)|E([1-5]))(?:#(0|[1-9][0-9]{0,2}))?\Z")


class ErrorCode(IntEnum):
    """Error replies ``<letter>E<code>``: the command was not executed."""

    UNKNOWN_COMMAND = 1  # first byte is not one of H L P R S A
    BAD_NUMBER = 2  # missing/malformed number, > 3 decimals, argument after H/L, bad tag
    OUT_OF_RANGE = 3  # number well formed but outside the firmware's limits
    LINE_TOO_LONG = 4  # more than MAX_LINE bytes before the terminator
    BAD_TERMINATOR = 5  # line ended by \n instead of \r


@dataclass(frozen=True)
class Command:
    """One command; ``value`` in SI (rad, rad/s, rad/s^2), None for H and L.

    ``tag`` (0..255 or None) is the transport's: the device echoes it in the reply."""

    op: str
    value: float | None = None
    tag: int | None = None


@dataclass(frozen=True)
class PositionReply:
    angle: float  # rad (table), multi-turn


@dataclass(frozen=True)
class AckReply:
    pass


@dataclass(frozen=True)
class ErrorReply:
    code: ErrorCode


Reply = PositionReply | AckReply | ErrorReply
ACK = AckReply()


@dataclass(frozen=True)
class Answer:
    """A reply as it is on the wire: the letter of the command it answers (``?``
    when the line had no valid op), the reply, the echoed tag (None: untagged)."""

    op: str
    reply: Reply
    tag: int | None = None


# ------------------------------------------------------------ numbers


def to_mdeg(value_si: float) -> int:
    """An SI angle (or speed, acceleration) as whole millidegrees: the wire's unit.
    ValueError when not finite."""
    if not math.isfinite(value_si):
        raise ValueError(f"not a finite number: {value_si!r}")
    return round(rad_to_deg(value_si) * MDEG_PER_DEG)


def from_mdeg(mdeg: int) -> float:
    """Whole millidegrees -> SI radians."""
    return deg_to_rad(mdeg / MDEG_PER_DEG)


def format_mdeg(mdeg: int) -> bytes:
    """Millidegrees as ``[-]d.ddd`` (exactly 3 decimals; zero is ``0.000``)."""
    sign = "-" if mdeg < 0 else ""
    whole, frac = divmod(abs(int(mdeg)), MDEG_PER_DEG)
    return f"{sign}{whole}.{frac:03d}".encode("ascii")


def format_number(deg: float) -> bytes:
    """Degrees as ``[-]d.ddd`` rounded to the millidegree (never ``-0.000``)."""
    return format_mdeg(round(float(deg) * MDEG_PER_DEG))


def parse_mdeg(text: bytes) -> int | None:
    """The number grammar -> whole millidegrees (exact, no float); None if not a
    number of the grammar (including more than 3 decimals)."""
    m = _NUMBER.match(text)
    if m is None:
        return None
    sign, whole, frac, frac_only = m.groups()
    if whole is None:
        whole, frac = b"0", frac_only
    mdeg = int(whole) * MDEG_PER_DEG + int((frac or b"").ljust(DECIMALS, b"0"))
    return -mdeg if sign == b"-" else mdeg


def line_time(n_bytes: int, baudrate: int = DEFAULT_BAUDRATE) -> float:
    """Seconds ``n_bytes`` take on an 8N1 line at ``baudrate``."""
    return n_bytes * BITS_PER_BYTE / baudrate


# ---------------------------------------------------------------- host side


def format_command(cmd: Command, tag: int | None = None) -> bytes:
    """Command -> wire bytes, ``\\r`` included; ``tag`` (default ``cmd.tag``) 0..255.

    ValueError for an unknown op, a missing or non-finite value, a bad tag or a
    value too large for the device's 16-byte line."""
    tag = cmd.tag if tag is None else tag
    if cmd.op in NO_VALUE_OPS:
        body = cmd.op.encode("ascii")
    elif cmd.op in VALUE_OPS:
        if cmd.value is None or not math.isfinite(cmd.value):
            raise ValueError(f"command {cmd.op} needs a finite value, got {cmd.value!r}")
        body = cmd.op.encode("ascii") + format_mdeg(to_mdeg(cmd.value))
    else:
        raise ValueError(f"unknown command {cmd.op!r}")
    if tag is not None:
        if not (isinstance(tag, int) and 0 <= tag <= MAX_TAG):
            raise ValueError(f"tag must be an int in 0..{MAX_TAG}, got {tag!r}")
        body += b"#%d" % tag
    if len(body) > MAX_LINE:
        raise ValueError(f"command {body!r} is {len(body)} bytes, more than the device's {MAX_LINE}: "
                         f"value {rad_to_deg(cmd.value):.6g} deg out of the protocol's range")
    return body + CR


def parse_reply(line: bytes) -> Answer | None:
    """One reply line (terminator stripped or not) -> Answer; None unless the line is
    exactly one reply of the grammar (docs/protocol.md "Replies")."""
    if line.endswith(CR):
        line = line[:-1]
    m = _REPLY.match(line)
    if m is None:
        return None
    letter, position, ack, code, tag = m.groups()
    op = letter.decode("ascii")
    if position is not None:
        if op not in NO_VALUE_OPS:
            return None
        mdeg = parse_mdeg(position)
        if mdeg == 0 and position.startswith(b"-"):
            return None  # "-0.000" is not a reply
        reply: Reply = PositionReply(from_mdeg(mdeg))
    elif ack is not None:
        if op not in VALUE_OPS:
            return None
        reply = ACK
    else:
        err = ErrorCode(int(code))
        if op == NO_OP:
            # ?E1 (tag if it parsed); ?E2 (a malformed tag: none to echo); ?E4, ?E5 untagged.
            if err == ErrorCode.OUT_OF_RANGE or (err != ErrorCode.UNKNOWN_COMMAND and tag is not None):
                return None
        elif err not in (ErrorCode.BAD_NUMBER, ErrorCode.OUT_OF_RANGE):
            return None  # E1, E4, E5 never carry an op letter
        reply = ErrorReply(err)
    if tag is not None:
        tag = int(tag)
        if tag > MAX_TAG:
            return None
    return Answer(op, reply, tag)


# -------------------------------------------------------------- device side


def format_reply(reply: Reply, op: str = NO_OP, tag: int | None = None) -> bytes:
    """Reply to command ``op`` (tag echoed if not None) -> wire bytes, ``\\r`` included."""
    if isinstance(reply, PositionReply):
        body = op.encode("ascii") + format_mdeg(to_mdeg(reply.angle))
    elif isinstance(reply, AckReply):
        body = op.encode("ascii") + b"K"
    else:
        body = op.encode("ascii") + b"E%d" % int(reply.code)
    if tag is not None:
        body += b"#%d" % tag
    return body + CR


def format_answer(answer: Answer) -> bytes:
    return format_reply(answer.reply, answer.op, answer.tag)


def parse_line(line: bytes) -> Command | Answer:
    """One complete non-empty line (no terminator, at most MAX_LINE bytes) -> the
    command, or the error Answer to send back (tag parsed first: docs/protocol.md)."""
    op = chr(line[0]) if line[0] in _OP_BYTES else NO_OP
    tag = None
    hash_at = line.rfind(b"#")
    if hash_at >= 0:
        text = line[hash_at + 1:]
        if not _TAG.match(text) or int(text) > MAX_TAG:
            return Answer(op, ErrorReply(ErrorCode.BAD_NUMBER))
        tag = int(text)
        line = line[:hash_at]
    if op == NO_OP:
        return Answer(NO_OP, ErrorReply(ErrorCode.UNKNOWN_COMMAND), tag)
    rest = line[1:]
    if op in NO_VALUE_OPS:
        if rest:
            return Answer(op, ErrorReply(ErrorCode.BAD_NUMBER), tag)
        return Command(op, None, tag)
    mdeg = parse_mdeg(rest)
    if mdeg is None:
        return Answer(op, ErrorReply(ErrorCode.BAD_NUMBER), tag)
    return Command(op, from_mdeg(mdeg), tag)


_TOO_LONG = Answer(NO_OP, ErrorReply(ErrorCode.LINE_TOO_LONG))
_BAD_TERMINATOR = Answer(NO_OP, ErrorReply(ErrorCode.BAD_TERMINATOR))


class CommandParser:
    """Byte stream -> commands and error answers; the device's receive side.

    ``feed`` never raises and keeps at most MAX_LINE bytes: an overlong line is
    discarded as it arrives and answered ``?E4`` at its terminator.  ``\\r`` ends a
    line; ``\\n`` also ends one but answers ``?E5`` (so a host sending \\n learns it
    at once instead of hanging).  Empty lines are ignored, which makes ``\\r\\n`` and
    a host's resynchronising bare ``\\r`` harmless.
    """

    __slots__ = ("_buf", "_overflow")

    def __init__(self):
        self._buf = bytearray()
        self._overflow = False

    def reset(self) -> None:
        self._buf.clear()
        self._overflow = False

    def feed(self, data: bytes) -> list[Command | Answer]:
        out: list[Command | Answer] = []
        buf = self._buf
        start = 0
        n = len(data)
        while start < n:
            # Find the next terminator of either kind.
            i_cr = data.find(CR, start)
            i_lf = data.find(LF, start)
            if i_cr < 0 and i_lf < 0:
                self._append(data[start:])
                break
            if i_cr < 0 or (0 <= i_lf < i_cr):
                end, bad_term = i_lf, True
            else:
                end, bad_term = i_cr, False
            self._append(data[start:end])
            start = end + 1
            if self._overflow:
                out.append(_TOO_LONG)
            elif buf:
                out.append(_BAD_TERMINATOR if bad_term else parse_line(bytes(buf)))
            buf.clear()
            self._overflow = False
        return out

    def _append(self, chunk: bytes) -> None:
        if self._overflow or not chunk:
            return
        if len(self._buf) + len(chunk) > MAX_LINE:
            self._buf.clear()
            self._overflow = True
        else:
            self._buf += chunk
