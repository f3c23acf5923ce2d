"""An independent reading of docs/protocol.md: the replies a conforming table device
must give, for checking devices (the emulator, the AVR firmware) from the outside.

Written from the document, not from ``protocol.py`` (it imports nothing of it), so a
bug in the implementation is not copied into its check.  :class:`DocModel` tracks
the one piece of device state the replies depend on (the last P/R target, whole
millidegrees) and answers each line with the exact expected reply bytes, or, for
``H``/``L`` (whose value depends on the motion), a :class:`PositionExpected` that
checks the reply's form.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

OPS = b"HLPRSA"
MAX_BODY = 16
LIMITS_MDEG = {b"S": 90_000, b"A": 720_000}  # 0 < value <= limit
MAX_TARGET_MDEG = 99_999_999

_NUMBER = re.compile(rb"([+-]?)(?:([0-9]+)(?:\.([0-9]{0,3}))?|\.([0-9]{1,3}))")
_POSITION = re.compile(rb"(-?)([0-9]+)\.([0-9]{3})")


@dataclass(frozen=True)
class PositionExpected:
    """An ``H``/``L`` reply: the letter, a 3-decimal number (never -0.000), the tag."""

    letter: bytes
    tag: bytes

    def check(self, line: bytes) -> int | None:
        """The reply's millidegrees, or None when it is not this reply."""
        if not (line[:1] == self.letter and line.endswith(self.tag)):
            return None
        m = _POSITION.fullmatch(line[1:len(line) - len(self.tag)])
        if m is None:
            return None
        sign, whole, frac = m.groups()
        value = int(whole) * 1000 + int(frac)
        if sign and value == 0:
            return None
        return -value if sign else value


def _number_mdeg(text: bytes) -> int | None:
    m = _NUMBER.fullmatch(text)
    if m is None:
        return None
    sign, whole, frac, frac_only = m.groups()
    if whole is None:
        whole, frac = b"0", frac_only
    value = int(whole) * 1000 + int((frac or b"").ljust(3, b"0"))
    return -value if sign == b"-" else value


class DocModel:
    """Expected reply per line (``body`` without its terminator)."""

    def __init__(self, target_mdeg: int = 0):
        self.target = target_mdeg

    def reply(self, body: bytes, terminator: bytes = b"\r"):
        """Expected reply bytes (without CR), a PositionExpected, or None (no reply)."""
        if body == b"":
            return None
        if len(body) > MAX_BODY:
            return b"?E4"  # whatever its terminator
        if terminator == b"\n":
            return b"?E5"
        op = body[:1]
        is_op = op in (b"H", b"L", b"P", b"R", b"S", b"A")
        letter = op if is_op else b"?"
        tag = b""
        if b"#" in body:
            i = body.rindex(b"#")
            digits = body[i + 1:]
            if not (1 <= len(digits) <= 3 and digits.isdigit() and int(digits) <= 255):
                return letter + b"E2"
            tag, body = b"#%d" % int(digits), body[:i]
        if not is_op:
            return b"?E1" + tag
        rest = body[1:]
        if op in (b"H", b"L"):
            return op + b"E2" + tag if rest else PositionExpected(op, tag)
        value = _number_mdeg(rest)
        if value is None:
            return op + b"E2" + tag
        if op in LIMITS_MDEG:
            return op + (b"K" if 0 < value <= LIMITS_MDEG[op] else b"E3") + tag
        new = value if op == b"P" else self.target + value
        if abs(new) > MAX_TARGET_MDEG:
            return op + b"E3" + tag
        self.target = new
        return op + b"K" + tag


def matches(expected, line: bytes) -> bool:
    """Whether ``line`` (no CR) is the expected reply."""
    if isinstance(expected, PositionExpected):
        return expected.check(line) is not None
    return line == expected
