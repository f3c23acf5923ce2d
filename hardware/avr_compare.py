"""The C firmware (in simavr) against the Python firmware core, same physics.

:func:`side_by_side` runs one scenario -- protocol lines, load steps and sync
triggers at given times -- twice: on :class:`~scancell.hardware.avr_table.AvrTableSim`
(the ELF; the bytes go through its UART at the real baud rate) and on
:class:`~scancell.hardware.firmware.TableSim` (the Python core).  Each Python command
is executed between the same two control ticks as the AVR executed it (read from
the firmware's reply counter), so the two runs see the same inputs at the same
ticks; what differs is the arithmetic (fixed point vs float64) and the real
firmware's timing (the counter is read, and the PWM written, some microseconds after
the tick).  Tests assert bounds on the difference; ``bench/avr_agreement.py`` plots it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import protocol as pr
from .firmware import TableSim
from .table_params import TableParams

# Scenario events: (time s, kind, value); kinds: "send" (a protocol line without
# its CR, bytes), "load" (table load torque, N m), "trigger" (sync pulse).
Event = tuple[float, str, object]


@dataclass
class Trace:
    t: np.ndarray  # s
    angle: np.ndarray  # rad, the plant's table angle after each tick
    speed: np.ndarray  # rad/s, the plant's table speed
    duty: np.ndarray  # the H-bridge duty in [-1, 1]
    replies: list = field(default_factory=list)  # reply lines (bytes, no CR)
    latched: list = field(default_factory=list)  # latched counts after each trigger


def _parse_line(line: bytes) -> pr.Command | None:
    """The command of a protocol line (the device-side parser), None if malformed."""
    item = pr.parse_line(line) if 0 < len(line) <= pr.MAX_LINE else None
    return item if isinstance(item, pr.Command) else None


def side_by_side(events: list[Event], duration: float, params: TableParams | None = None) -> tuple[Trace, Trace]:
    """(AVR trace, Python trace) of one scenario; see the module doc."""
    from .avr_table import AvrTableSim

    params = params or TableParams()
    events = sorted(events, key=lambda e: e[0])
    avr = AvrTableSim(params)
    dt = avr.dt
    n = round(duration / dt)
    # ---- the AVR run; remember after which tick each line was answered
    rec = np.zeros((n, 4))
    line_ticks: list[int] = []
    line_window: list[int] = []
    motion_starts: list[tuple[int, int]] = []  # (window index, base tick)
    motions = avr.read("g_motions")
    lines_sent: list[bytes] = []
    latched_a = []
    ei = 0
    answered = avr.read("g_lines")
    trig_seen = avr.read("g_triggers")
    for i in range(n):
        # Events up to the next tick; a trigger inside the coming period keeps its
        # exact instant (a pulse at that AVR cycle), the rest act at this tick.
        while ei < len(events) and events[ei][0] < avr.time + dt - 1e-12:
            t, kind, value = events[ei]
            if kind == "send":
                avr.send(bytes(value) + b"\r")
                lines_sent.append(bytes(value))
            elif kind == "load":
                avr.plant.load_torque = float(value)
            elif kind == "trigger":
                avr.trigger(t)
            ei += 1
        k = avr.tick
        avr.step()
        lines = avr.read("g_lines")
        line_ticks += [k] * (lines - answered)
        line_window += [i] * (lines - answered)
        answered = lines
        m = avr.read("g_motions")
        if m != motions:
            motions = m
            motion_starts.append((i, avr.read("g_motion_base")))
        trig = avr.read("g_triggers")
        if trig != trig_seen:
            trig_seen = trig
            latched_a.append(avr.read("g_latched"))
        rec[i] = avr.time, avr.plant.angle, avr.plant.speed, avr.duty
    replies_a = [r for r in avr.receive().split(b"\r") if r]
    avr.close()
    a = Trace(rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], replies_a, latched_a)

    # ---- the Python run, commands at the AVR's ticks
    sim = TableSim(params)
    sim.step(1)  # the AVR's time starts at its first tick (the plant at rest until then)
    # A motion command acts from its profile's base tick (the planner may finish
    # after the next tick: the base is when the start state was sampled); other
    # commands act when answered, but never after a later line's tick (order).
    for j, reply in enumerate(replies_a[: len(line_ticks)]):
        if reply[:2] in (b"PK", b"RK"):
            later = [b for w, b in motion_starts if w >= line_window[j]]
            if later:
                line_ticks[j] = later[0]
    for j in range(len(line_ticks) - 2, -1, -1):
        line_ticks[j] = min(line_ticks[j], line_ticks[j + 1])
    cmds = [(tk, _parse_line(line)) for tk, line in zip(line_ticks, lines_sent)]
    rec_p = np.zeros((n, 4))
    latched_p = []
    ci = ei = 0
    others = [e for e in events if e[1] != "send"]
    for i in range(n):
        while ei < len(others) and others[ei][0] < sim.time + dt - 1e-12:
            t, kind, value = others[ei]
            if kind == "load":
                sim.plant.load_torque = float(value)
            elif kind == "trigger":
                sim.trigger(max(t, sim.time))  # exact count at t (held duty until the tick)
            ei += 1
        while ci < len(cmds) and cmds[ci][0] <= sim.tick:
            cmd = cmds[ci][1]
            if cmd is not None:
                sim.command(cmd)
            ci += 1
        sim.step()
        rec_p[i] = sim.time, sim.plant.angle, sim.plant.speed, sim.state.duty
        if sim.state.triggers != len(latched_p):
            latched_p.append(sim.state.latched_counts)
    p = Trace(rec_p[:, 0], rec_p[:, 1], rec_p[:, 2], rec_p[:, 3], [], latched_p)
    return a, p
