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

Parallel runs (``make test``: pytest-xdist, ``-n auto --dist loadfile``): each test
file is one work unit (its module-scoped fixtures are computed once, on one worker),
except the files in ``WALLCLOCK_FILES``, which share one unit so that no two of them
run at the same time: they pace real processes to the wall clock (LCM bridges, the
flaky-line proxy with its 60 ms client timeout) and each starts helper processes of its
own.  Each of their tests also runs *alone on the machine*: it takes an exclusive file
lock that every other test takes shared (``_machine_lock``), so the other worker waits
between two of its tests instead of starving the paced processes of a core.  Units are
handed out longest first (``HEAVY_FILES``, measured), so that no long file starts last
and runs alone.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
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


# -- CI: every test runs ----------------------------------------------------------------------
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under ``CI=true`` a skip is a failure: a missing tool or package on the CI machine
    must not pass as a green run with tests left out."""
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and not hasattr(rep, "wasxfail") and os.environ.get("CI") == "true":
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else rep.longrepr
        rep.outcome = "failed"
        rep.longrepr = f"skipped under CI=true, where every test must run: {reason}"


# -- pytest-xdist work units (see the module docstring) ------------------------------------------
WALLCLOCK_FILES = ("test_table_drivers.py", "test_lcm_bridge_security.py", "test_table_faults.py")
# The longest units first (by their --durations in a parallel run: the wall-clock unit
# ~60-120 s, test_scan_passes ~50-110 s, ...); the rest follow in collection order.  Only the order of hand-out: a file missing here still runs.
HEAVY_FILES = ("test_scan_passes.py", "test_layout.py", "test_planners_policy.py", "test_install.py",
               "test_outputs.py", "test_scan_probe.py", "test_planners_properties.py", "test_diagram.py",
               "test_table_conformance.py", "test_diagram_planners.py", "test_lower_bound_corridor.py",
               "test_planners_core.py", "test_random_cells.py")


def _work_unit(path: str) -> str:
    """The work unit of a test file (a nodeid's file part)."""
    return "wallclock" if path.rsplit("/", 1)[-1] in WALLCLOCK_FILES else path


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook: no error where xdist is absent
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile``, with the wall-clock-paced files in one unit.  (A scheduler of
    our own rather than xdist_group marks and ``--dist loadgroup``: pytest-xdist 3.8 marks
    a group in the node id, which pytest 9.2 no longer lets it change, so the marks are
    silently ignored there.)"""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class FileUnits(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _work_unit(super()._split_scope(nodeid))

    return FileUnits(config, log)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    # On the xdist workers (the order they collect is the order units are handed out;
    # `make test` passes --no-loadscope-reorder so that xdist keeps it).
    if not hasattr(config, "workerinput"):
        return
    rank = {name: i for i, name in enumerate(("wallclock",) + HEAVY_FILES)}

    def key(item):
        unit = _work_unit(item.nodeid.split("::", 1)[0])
        return rank.get(unit.rsplit("/", 1)[-1], len(rank))

    items[:] = sorted(items, key=key)  # stable: inside a unit, collection order


@contextlib.contextmanager
def _machine_lock(config, exclusive: bool):
    """Shared (any test) or exclusive (a wall-clock-paced test) hold on the machine
    across the xdist workers of one run; a no-op without xdist.  A gate taken first
    gives the exclusive side precedence: once it waits, no new shared holder starts."""
    uid = getattr(config, "workerinput", {}).get("testrunuid")
    if uid is None:
        yield
        return
    base = os.path.join(tempfile.gettempdir(), f"scancell-pytest-{uid}")
    with open(base + ".gate", "a+") as gate, open(base + ".lock", "a+") as lock:
        if exclusive:
            fcntl.flock(gate, fcntl.LOCK_EX)
            fcntl.flock(lock, fcntl.LOCK_EX)
        else:
            fcntl.flock(gate, fcntl.LOCK_SH)
            fcntl.flock(lock, fcntl.LOCK_SH)
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            fcntl.flock(gate, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Setup, call and teardown of a wall-clock-paced test (its module fixtures included)
    under the exclusive lock; every other test under the shared one."""
    exclusive = _work_unit(item.nodeid.split("::", 1)[0]) == "wallclock"
    with _machine_lock(item.config, exclusive):
        yield
