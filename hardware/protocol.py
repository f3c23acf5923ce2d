"""The table's ASCII protocol (SYSTEM.md §2, docs/protocol.md): messages and bytes.

Messages carry SI values (radians, rad/s, rad/s^2); this module is the edge where
they become degrees on the wire.  The device side uses :class:`CommandParser`
(framing + parsing, never raises) and :func:`format_reply`; the host side uses
:func:`format_command` and :func:`parse_reply`.  Both directions share one number
grammar and one number formatter.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

from scancell.units import deg_to_rad, rad_to_deg

CR = b"\r"
LF = b"\n"
MAX_LINE = 16  # bytes before the terminator; the MCU's receive buffer

# Command letters.
READ_POSITION = "H"
READ_LATCHED = "L"
MOVE_TO = "P"
MOVE_BY = "R"
SET_SPEED = "S"
SET_ACCEL = "A"
_NO_ARG = frozenset(b"HL")
_WITH_ARG = frozenset(b"PRSA")

# A decimal number: optional sign, digits with an optional fraction (no exponent,
# no nan/inf, no spaces): what an MCU's hand-written number scanner accepts.
_NUMBER = re.compile(rb"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)\Z")


class ErrorCode(IntEnum):
    """Error replies ``E<code>``: the command was not executed."""

    UNKNOWN_COMMAND = 1  # first byte is not one of H L P R S A
    BAD_NUMBER = 2  # missing/malformed number, or an argument after H or L
    OUT_OF_RANGE = 3  # number well formed but outside the firmware's limits
    LINE_TOO_LONG = 4  # more than MAX_LINE bytes before the terminator
    BAD_TERMINATOR = 5  # line ended by \n instead of \r


@dataclass(frozen=True)
class Command:
    """One command; ``value`` in SI (rad, rad/s, rad/s^2), None for H and L."""

    op: str
    value: float | None = None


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


def format_number(deg: float) -> bytes:
    """Degrees as ``nnn.n``: one decimal, no padding, no ``-0.0``."""
    text = f"{deg:.1f}"
    if text == "-0.0":
        text = "0.0"
    return text.encode("ascii")


def parse_number(text: bytes) -> float | None:
    """The shared number grammar; None when ``text`` is not a number."""
    if not _NUMBER.match(text):
        return None
    return float(text)


# ---------------------------------------------------------------- host side


def format_command(cmd: Command) -> bytes:
    """Command -> wire bytes, ``\\r`` included."""
    if cmd.op in (READ_POSITION, READ_LATCHED):
        return cmd.op.encode("ascii") + CR
    if cmd.op not in (MOVE_TO, MOVE_BY, SET_SPEED, SET_ACCEL):
        raise ValueError(f"unknown command {cmd.op!r}")
    if cmd.value is None or not math.isfinite(cmd.value):
        raise ValueError(f"command {cmd.op} needs a finite value, got {cmd.value!r}")
    return cmd.op.encode("ascii") + format_number(rad_to_deg(cmd.value)) + CR


def parse_reply(line: bytes) -> Reply | None:
    """One reply line (terminator stripped or not) -> Reply; None if not a reply."""
    if line.endswith(CR):
        line = line[:-1]
    if line == b"K":
        return ACK
    if line[:1] == b"E" and line[1:].isdigit() and len(line) <= 4:
        try:
            return ErrorReply(ErrorCode(int(line[1:])))
        except ValueError:
            return None
    value = parse_number(line)
    if value is None:
        return None
    return PositionReply(deg_to_rad(value))


# -------------------------------------------------------------- device side


def format_reply(reply: Reply) -> bytes:
    """Reply -> wire bytes, ``\\r`` included."""
    if isinstance(reply, PositionReply):
        return format_number(rad_to_deg(reply.angle)) + CR
    if isinstance(reply, AckReply):
        return b"K" + CR
    return b"E%d" % int(reply.code) + CR


def parse_line(line: bytes) -> Command | ErrorReply:
    """One complete line (no terminator, at most MAX_LINE bytes) -> command or error."""
    op = line[0]
    if op in _NO_ARG:
        if len(line) != 1:
            return ErrorReply(ErrorCode.BAD_NUMBER)
        return Command(chr(op))
    if op not in _WITH_ARG:
        return ErrorReply(ErrorCode.UNKNOWN_COMMAND)
    value = parse_number(line[1:])
    if value is None:
        return ErrorReply(ErrorCode.BAD_NUMBER)
    return Command(chr(op), deg_to_rad(value))


class CommandParser:
    """Byte stream -> commands and error replies; the device's receive side.

    ``feed`` never raises and keeps at most MAX_LINE bytes: an overlong line is
    discarded as it arrives and answered ``E4`` at its terminator.  ``\\r`` ends a
    line; ``\\n`` also ends one but answers ``E5`` (so a host sending \\n learns it at
    once instead of hanging).  Empty lines are ignored, which makes ``\\r\\n`` and a
    host's resynchronising bare ``\\r`` harmless.
    """

    __slots__ = ("_buf", "_overflow")

    def __init__(self):
        self._buf = bytearray()
        self._overflow = False

    def reset(self) -> None:
        self._buf.clear()
        self._overflow = False

    def feed(self, data: bytes) -> list[Command | ErrorReply]:
        out: list[Command | ErrorReply] = []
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
                out.append(ErrorReply(ErrorCode.LINE_TOO_LONG))
            elif buf:
                if bad_term:
                    out.append(ErrorReply(ErrorCode.BAD_TERMINATOR))
                else:
                    out.append(parse_line(bytes(buf)))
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
