"""Shared fixtures.

``table_device``: a rotary table device on a real port, once per backend in
``TABLE_BACKENDS`` (``python``: the firmware core in ``TableEmulator`` behind a pty).
A backend is a context-manager factory yielding a :class:`TableDevice`; another
backend (e.g. the AVR firmware under a simulator) registers itself by adding an
entry.  Tests on this fixture talk to the device only through ``device.url`` and
the documented protocol (docs/protocol.md), so each backend must pass them as is;
``device.emulator`` is the in-process emulator for the python backend (None
otherwise) for the few checks that read firmware state.  ``avr``: the C firmware
(hardware/avr/) in simavr behind a pty, paced to the wall clock.

``SCANCELL_TABLE_BACKENDS=python,avr`` picks the backends to run (default: all
registered).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import pytest


@dataclass
class TableDevice:
    kind: str
    url: str
    emulator: object | None = None  # scancell.hardware.emulator.TableEmulator (python backend)


@contextlib.contextmanager
def _python_device():
    from scancell.hardware.emulator import TableEmulator

    with TableEmulator(record=True) as emu:
        yield TableDevice("python", emu.url, emu)


@contextlib.contextmanager
def _avr_device():
    # The C firmware (hardware/avr/) on a simulated ATmega2560, paced to the wall clock
    # behind its own pty; skips without the AVR toolchain (fails under CI=true).
    from _avr_support import require_avr

    require_avr()
    from scancell.hardware.avr_table import AvrTableEmulator

    with AvrTableEmulator() as emu:
        yield TableDevice("avr", emu.url)


TABLE_BACKENDS = {"python": _python_device, "avr": _avr_device}


def _selected_backends() -> list[str]:
    wanted = os.environ.get("SCANCELL_TABLE_BACKENDS")
    if not wanted:
        return list(TABLE_BACKENDS)
    names = [w.strip() for w in wanted.split(",") if w.strip()]
    unknown = [n for n in names if n not in TABLE_BACKENDS]
    if unknown:
        raise pytest.UsageError(f"SCANCELL_TABLE_BACKENDS: unknown {unknown}; known {sorted(TABLE_BACKENDS)}")
    return names


@pytest.fixture(params=_selected_backends())
def table_device(request):
    """A fresh table device (power-up state) on a real port, per backend."""
    with TABLE_BACKENDS[request.param]() as device:
        yield device
