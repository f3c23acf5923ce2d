"""Shared by the AVR firmware tests: the toolchain gate.

Without avr-gcc / simavr the tests skip with a message naming the Debian packages;
under ``CI=true`` a missing toolchain is a failure, never a skip.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from scancell.hardware import avr_table


def require_avr() -> None:
    problem = avr_table.toolchain_problem()
    if problem is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and the AVR toolchain is missing: {problem}")
        pytest.skip(problem)
    avr_table.ensure_built()


def fuzz_items(rng: np.random.Generator, n: int) -> list[tuple[str, bytes]]:
    """Valid commands (random op, number, tag), binary garbage, LF-terminated and
    over-long lines, in proportions fixed here (not tuned on the firmware)."""
    items = []
    for _ in range(n):
        r = rng.random()
        tag = b"" if rng.random() < 0.3 else b"#%d" % rng.integers(0, 256)
        if r < 0.55:
            op = b"HLPRSA"[rng.integers(0, 6):][:1]
            if op in (b"H", b"L"):
                body = op + tag
            else:
                m = int(rng.integers(-300_000, 1_000_000))
                body = op + f"{'-' if m < 0 else ''}{abs(m) // 1000}.{abs(m) % 1000:03d}".encode() + tag
            items.append(("valid", body))
        elif r < 0.85:
            g = rng.integers(0, 256, rng.integers(1, 20), dtype=np.uint8).tobytes()
            g = g.replace(b"\r", b"").replace(b"\n", b"") or b"?"
            items.append(("garbage", g))
        elif r < 0.95:
            items.append(("lf", b"S%d%s" % (rng.integers(1, 90), tag)))
        else:
            items.append(("long", b"P" + b"9" * int(rng.integers(16, 60))))
    return items


def exchange(sim, lines: list[bytes], n_replies: int, max_s: float = 5.0) -> list[bytes]:
    """Send ``lines`` to an AvrTableSim's UART; step until ``n_replies`` come back."""
    sim.send(b"".join(lines))
    buf = b""
    for _ in range(round(max_s / sim.dt)):
        sim.step()
        buf += sim.receive()
        if buf.count(b"\r") >= n_replies:
            break
    got = buf.split(b"\r")
    assert got[-1] == b"" and len(got) == n_replies + 1, (lines, buf)
    return got[:-1]


def run_fuzz(sim, items, batch: int = 20, target: int = 0, progress=None) -> int:
    """Stream ``items`` to the firmware ``batch`` lines at a time (a host that reads
    its replies) and check every reply against the documented model
    (``test_table_conformance.doc_reply``); returns the model's final target (mdeg)."""
    from test_table_conformance import POSITION, doc_reply

    for start in range(0, len(items), batch):
        chunk = items[start:start + batch]
        wire = [body + (b"\n" if kind == "lf" else b"\r") for kind, body in chunk]
        for (kind, body), line in zip(chunk, exchange(sim, wire, len(chunk))):
            if kind == "lf":
                assert line == b"?E5", (body, line)
            elif kind == "long":
                assert line == b"?E4", (body, line)
            else:
                want, target = doc_reply(body, target)
                if isinstance(want, tuple):
                    assert line[:1] == want[1] and line.endswith(want[2]), (body, line)
                    assert POSITION.match(line[1:len(line) - len(want[2])]), (body, line)
                else:
                    assert line == want, (kind, body, line)
        if progress is not None:
            progress.update(len(chunk))
    return target
