"""Shared by the AVR firmware tests: the toolchain gate.

Without avr-gcc / simavr the tests skip with a message naming the Debian packages;
under ``CI=true`` a missing toolchain is a failure, never a skip.
"""

from __future__ import annotations

import importlib.util
import os
import random
import sys
from pathlib import Path

import pytest

from scancell.hardware import avr_table
from scancell.hardware.conformance import DocModel, matches

ROOT = Path(__file__).resolve().parents[1]


def require_avr() -> None:
    problem = avr_table.toolchain_problem()
    if problem is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and the AVR toolchain is missing: {problem}")
        pytest.skip(problem)
    avr_table.ensure_built()


def fuzz_lines(n: int, seed: int) -> list[tuple[bytes, bytes]]:
    """``n`` random (body, terminator) lines from bench/fuzz.py's generator, the one
    the Python emulator's fuzz uses (knows the grammar's alphabet, not the firmware)."""
    spec = importlib.util.spec_from_file_location("scancell_bench_fuzz", ROOT / "bench" / "fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    rng = random.Random(seed)
    return [mod.fuzz_line(rng) for _ in range(n)]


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


def run_fuzz(sim, lines, batch: int = 20, model: DocModel | None = None, progress=None) -> DocModel:
    """Stream ``lines`` to the firmware ``batch`` at a time (a host that reads its
    replies) and check every reply against the documented model
    (``scancell.hardware.conformance.DocModel``); returns the model (its target)."""
    model = model or DocModel()
    for start in range(0, len(lines), batch):
        chunk = lines[start:start + batch]
        expected = [model.reply(body, term) for body, term in chunk]
        got = iter(exchange(sim, [b"".join(body + term for body, term in chunk)],
                            sum(e is not None for e in expected)))
        for (body, term), want in zip(chunk, expected):
            if want is not None:
                line = next(got)
                assert matches(want, line), (body, term, want, line)
        if progress is not None:
            progress.update(len(chunk))
    return model
