"""The table's physics: DC motor, 1:480 spur-gear chain, inertia, friction, load, encoder.

Only the emulator uses :class:`TablePlant`; a Drake simulation replaces it by the
MultibodyPlant's table joint and uses :func:`motor_torque` for the motor's
electrical law, so that law is written once.
"""

from __future__ import annotations

import math

import numba

from .table_params import TableParams


def shaft_torque(torque_constant: float, back_emf_constant: float, resistance: float, supply_voltage: float,
                 voltage: float, motor_speed: float) -> float:
    """The motor's electrical law on plain numbers (``motor_torque`` on a motor's
    parameters; ``shaft_torque_kernel`` is this same function compiled, for kernels)."""
    v = min(max(voltage, -supply_voltage), supply_voltage)
    return torque_constant * (v - back_emf_constant * motor_speed) / resistance


shaft_torque_kernel = numba.njit(cache=True)(shaft_torque)


def motor_torque(params: TableParams, voltage: float, motor_speed: float) -> float:
    """Shaft torque (N m) of the motor at ``voltage`` (V, clamped to the supply) and
    ``motor_speed`` (rad/s, motor side); no inductance (L/R << loop period)."""
    m = params.motor
    return shaft_torque(m.torque_constant, m.back_emf_constant, m.resistance, m.supply_voltage, voltage, motor_speed)


class TablePlant:
    """Motor shaft angle/speed integrated at ``substeps`` per controller tick.

    The shaft is rigid through the gears (no backlash), so the table angle is
    ``motor_angle / gear_ratio``.  Coulomb friction is integrated as an impulse that
    can stop the shaft exactly (stick), so a resting table does not chatter.
    """

    def __init__(self, params: TableParams | None = None, substeps: int = 2):
        self.params = p = params or TableParams()
        m = p.motor
        self.substeps = int(substeps)
        self.h = p.controller.dt / self.substeps
        self._j = p.total_motor_inertia
        self._kv_r = m.torque_constant / m.resistance  # N m per V
        self._damp = m.torque_constant * m.back_emf_constant / m.resistance + m.viscous_friction
        self._fc = p.motor_coulomb_friction
        self._n = p.gear_ratio
        self._vmax = m.supply_voltage
        self._cpt = p.mechanics.counts_per_motor_turn / math.tau  # counts per motor rad
        self.motor_angle = 0.0  # rad, motor side
        self.motor_speed = 0.0  # rad/s, motor side
        self.load_torque = 0.0  # N m at the table, opposing positive rotation if > 0

    # Table-side views.
    @property
    def angle(self) -> float:
        return self.motor_angle / self._n

    @property
    def speed(self) -> float:
        return self.motor_speed / self._n

    @property
    def counts(self) -> int:
        """Quadrature counter value (floor: a count is an edge passed)."""
        return math.floor(self.motor_angle * self._cpt)

    def set_angle(self, table_angle: float) -> None:
        self.motor_angle = table_angle * self._n

    def _advance(self, voltage: float, duration: float, angle: float, speed: float):
        """(angle, speed) after ``duration`` at constant ``voltage``; pure."""
        n_sub = max(1, round(duration / self.h))
        h = duration / n_sub
        v = min(max(voltage, -self._vmax), self._vmax)
        drive_h = h * (self._kv_r * v - self.load_torque / self._n)
        j, f_h, jd = self._j, self._fc * h, self._j + h * self._damp
        for _ in range(n_sub):
            # Semi-implicit: damping (back-EMF) implicit, friction as a stopping impulse.
            p = j * speed + drive_h
            if p > f_h:
                speed = (p - f_h) / jd
            elif p < -f_h:
                speed = (p + f_h) / jd
            else:
                speed = 0.0
            angle += speed * h
        return angle, speed

    def step(self, voltage: float, duration: float | None = None) -> None:
        """Advance one controller tick (or ``duration`` s) at constant ``voltage``."""
        self.motor_angle, self.motor_speed = self._advance(
            voltage, self.h * self.substeps if duration is None else duration, self.motor_angle, self.motor_speed)

    def counts_after(self, voltage: float, duration: float) -> int:
        """Counter value ``duration`` s from now at ``voltage``, without moving the
        state: what a latch input sees between two controller ticks."""
        if duration <= 0.0:
            return self.counts
        angle, _ = self._advance(voltage, duration, self.motor_angle, self.motor_speed)
        return math.floor(angle * self._cpt)

    def angle_after(self, voltage: float, duration: float) -> float:
        """Table angle ``duration`` s from now at ``voltage``; pure."""
        if duration <= 0.0:
            return self.angle
        angle, _ = self._advance(voltage, duration, self.motor_angle, self.motor_speed)
        return angle / self._n
