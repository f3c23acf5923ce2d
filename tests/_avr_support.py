"""Shared by the AVR firmware tests: the toolchain gate.

Without avr-gcc / simavr the tests skip with a message naming the Debian packages;
under ``CI=true`` a missing toolchain is a failure, never a skip.
"""

from __future__ import annotations

import os

import pytest

from scancell.hardware import avr_table


def require_avr() -> None:
    problem = avr_table.toolchain_problem()
    if problem is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and the AVR toolchain is missing: {problem}")
        pytest.skip(problem)
    avr_table.ensure_built()
