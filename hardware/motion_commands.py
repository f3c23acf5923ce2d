"""The table's commands for a planned motion: one rule, used by the online planner
systems (the Drake diagram) and by the exported cell programs (``scancell export``).

A planned step from location k to k+1 (accelerate at ``a`` for Δt, reach
``omega_next`` at ``theta_next``) becomes ``S |omega_next|``, ``A |a|`` and a ``P``
one braking distance (at that A) past ``theta_next``: the firmware's trapezoid is then
still cruising at ``omega_next`` when the next step's commands arrive and start a new
profile from where the table is (commands are accepted mid-motion).  A turn (the
start, an Algorithm 1 pause) and the final stop use the table's limits.  S and A are
kept at least ``MIN_SPEED`` / ``MIN_ACCEL``: the firmware refuses S0 and A0
(docs/protocol.md).  SI values (rad, rad/s, rad/s^2); ``limits`` is any object with
``omega_max`` and ``accel_max``.
"""

from __future__ import annotations

from dataclasses import dataclass

from scancell.units import deg_to_rad

from . import protocol as pr
from .firmware import stopping_distance

MIN_SPEED = deg_to_rad(0.1)
MIN_ACCEL = deg_to_rad(1.0)


@dataclass(frozen=True)
class TableStep:
    """The commands of one step; ``target`` (rad) is the P; ``wait``: a turn that the
    scan waits for (the start, a pause)."""

    commands: tuple
    target: float
    wait: bool = False


def _commands(speed: float, accel: float, target: float, limits) -> tuple:
    speed = min(max(abs(speed), MIN_SPEED), limits.omega_max)
    accel = min(max(abs(accel), MIN_ACCEL), limits.accel_max)
    return (pr.Command("S", speed), pr.Command("A", accel), pr.Command("P", target))


def step_commands(theta_next: float, omega_next: float, accel: float, limits) -> TableStep:
    """A planned step: cruise on at ``omega_next`` past ``theta_next`` (module docstring)."""
    a_sent = min(max(abs(accel), MIN_ACCEL), limits.accel_max)
    target = theta_next + stopping_distance(omega_next, a_sent)
    return TableStep(_commands(omega_next, accel, target, limits), target)


def turn_commands(target: float, limits) -> TableStep:
    """A turn to ``target`` at the table's limits, waited for (the start, a pause)."""
    return TableStep(_commands(limits.omega_max, limits.accel_max, target, limits), target, wait=True)


def end_commands(theta: float, omega: float, limits) -> TableStep:
    """After the last location: brake to rest at the table's limits."""
    target = theta + stopping_distance(omega, limits.accel_max)
    return TableStep(_commands(limits.omega_max, limits.accel_max, target, limits), target)
