"""The rotary table's numbers, in one place: motor, gears, encoder, firmware.

SI inside (V, ohm, N m, kg m^2, rad, s).  Degrees appear only where the protocol
speaks them (the limit and default fields say deg in their names and are converted
by the properties below, through ``scancell.units``).

Sources and reasoning
---------------------
* The paper's table (docs/system.md): 12 V DC motor, optical quadrature encoder on
  the motor, spur-gear chain 1:480, 8-bit MCU driving the motor by PWM, velocity loop
  = trapezoid profile + PID with two gain sets.  The physical numbers shared with the
  URDF (gear ratio, rotor and gear inertia, the disc) live in ``models/cell.py``; this
  module derives the table's inertia from them.
* Motor: the paper names no part.  The numbers are those of a 12 V, ~10 W coreless
  brushed motor of the 23 mm class (Faulhaber 2342-012CR / Maxon RE-25 order of
  magnitude): R ~ 1.9 ohm, k_t = k_e ~ 13.4 mN m/A, rotor ~ 5.8 g cm^2, no-load
  speed ~ 8100 rpm, friction ~ 1 mN m.  Through 1:480 that is ~100 deg/s no-load at
  the table and ~40 N m stall torque: a table of this kind.
* Encoder: 512 lines, x4 quadrature decoding = 2048 counts per motor turn
  (983 040 per table turn, 0.000366 deg per count).
* Gears: the chain's own inertia and its drag are lumped on the motor shaft (a
  4-stage spur chain of ~0.6 efficiency: its loss modelled as extra Coulomb torque).
* Table: 2 kg aluminium disc of radius 0.15 m (models/cell.py) -> 0.0225 kg m^2, plus
  a default workpiece of 0.01 kg m^2.  Reflected through 480^2 both are small next
  to the rotor: the loop's behaviour barely depends on the workpiece.
* Electrical time constant L/R (~0.1 ms) is far below the 1 ms loop period, so the
  motor is modelled without inductance (current follows voltage instantly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scancell import limits
from scancell.models import cell
from scancell.units import deg_to_rad


@dataclass(frozen=True)
class MotorParams:
    """12 V brushed DC motor, quantities on the motor shaft."""

    supply_voltage: float = 12.0  # V, H-bridge supply: duty 1.0 = 12 V
    resistance: float = 1.9  # ohm, terminal resistance
    torque_constant: float = 0.0134  # N m / A
    back_emf_constant: float = 0.0134  # V s / rad (= k_t in SI for an ideal motor)
    rotor_inertia: float = cell.TABLE_MOTOR_ROTOR_INERTIA  # kg m^2
    viscous_friction: float = 2e-7  # N m s / rad, bearings + brushes
    coulomb_friction: float = 1.0e-3  # N m, motor's own friction torque


@dataclass(frozen=True)
class MechanicsParams:
    """Gear chain, table, encoder."""

    gear_ratio: float = cell.TABLE_GEAR_RATIO  # motor turns per table turn (URDF drake:gear_ratio)
    gear_inertia: float = cell.TABLE_GEAR_INERTIA  # kg m^2 on the motor shaft, pinion + intermediate gears
    gear_coulomb_friction: float = 1.5e-3  # N m on the motor shaft, the chain's drag
    table_inertia: float = cell.table_disc_inertia()[1]  # kg m^2 about the axis: the URDF's disc
    workpiece_inertia: float = 0.01  # kg m^2, a mid-size part
    encoder_lines: int = 512  # optical disc lines per motor turn
    quadrature: int = 4  # x4 decoding: both edges of both channels

    def __post_init__(self):
        lo, hi = limits.WORKPIECE_INERTIA_RANGE
        if not (math.isfinite(self.workpiece_inertia) and lo <= self.workpiece_inertia <= hi):
            raise ValueError(f"workpiece_inertia must be in [{lo:g}, {hi:g}] kg m^2, got {self.workpiece_inertia!r}")
        for name in ("gear_ratio", "gear_inertia", "table_inertia"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    @property
    def counts_per_motor_turn(self) -> int:
        return self.encoder_lines * self.quadrature

    @property
    def counts_per_table_turn(self) -> float:
        return self.counts_per_motor_turn * self.gear_ratio

    @property
    def rad_per_count(self) -> float:
        """Table angle per encoder count."""
        return math.tau / self.counts_per_table_turn


@dataclass(frozen=True)
class GainSet:
    """Velocity PID gains, table side: duty per (rad/s), per rad, per (rad/s^2)."""

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class ControllerParams:
    """What the table's firmware is built with."""

    loop_hz: float = 1000.0  # control loop rate: a timer interrupt on the 8-bit MCU
    pwm_steps: int = 255  # 8-bit PWM: duty is quantized to 1/255
    # Two gain sets (the paper's, docs/system.md), tuned by a grid search on this model (with and
    # without feedforward, and with 2x gear drag / 2.5x gear inertia in the plant):
    # the plant's speed/duty gain is ~1.87 rad/s at the table, its mechanical time
    # constant ~13 ms.  Ramping: a stiff P follows the ramp (0.14 deg/s worst error
    # with the PID alone).  Constant speed: a softer P (less encoder-quantization
    # noise into the PWM) and some D; the large I rejects a 5 N m step load in ~40 ms.
    ramp_gains: GainSet = field(default_factory=lambda: GainSet(kp=3.0, ki=300.0, kd=0.002))
    cruise_gains: GainSet = field(default_factory=lambda: GainSet(kp=1.0, ki=300.0, kd=0.003))
    # Model feedforward (back-EMF, friction, inertia) from the nominal motor numbers,
    # so the PID only corrects the model's error.  False = PID alone.
    feedforward: bool = True
    # Position correction added to the reference speed (1/s): the velocity loop alone
    # would let position lag accumulate; this pulls the table onto the profile.
    position_gain: float = 15.0
    speed_filter_hz: float = 150.0  # first-order filter on the count-difference speed
    derivative_filter_hz: float = 50.0  # first-order filter on the D term
    integrator_limit: float = 0.5  # |I term| in duty units (anti-windup clamp)
    # Stop: profile finished and the table within the window and nearly still.
    stop_window_deg: float = 0.01
    stop_speed_deg_s: float = 0.5
    settle_timeout_s: float = 1.0  # give up settling (e.g. blocked table) and stop
    # Power-up motion parameters and the accepted ranges (E3 outside them).
    default_speed_deg_s: float = 30.0
    default_accel_deg_s2: float = 60.0
    max_speed_deg_s: float = 90.0  # no-load table speed is ~100 deg/s at 12 V
    max_accel_deg_s2: float = 720.0  # well under the ~9000 deg/s^2 stall-torque limit
    max_position_deg: float = 99999.999  # |P target|: ~278 turns, far from counter overflow

    def __post_init__(self):
        lo, hi = limits.LOOP_HZ_RANGE
        if not (math.isfinite(self.loop_hz) and lo <= self.loop_hz <= hi):
            raise ValueError(f"firmware loop_hz must be in [{lo:g}, {hi:g}] Hz, got {self.loop_hz!r}")

    @property
    def dt(self) -> float:
        return 1.0 / self.loop_hz

    @property
    def default_speed(self) -> float:
        return deg_to_rad(self.default_speed_deg_s)

    @property
    def default_accel(self) -> float:
        return deg_to_rad(self.default_accel_deg_s2)

    @property
    def max_speed(self) -> float:
        return deg_to_rad(self.max_speed_deg_s)

    @property
    def max_accel(self) -> float:
        return deg_to_rad(self.max_accel_deg_s2)

    @property
    def max_position(self) -> float:
        return deg_to_rad(self.max_position_deg)

    @property
    def stop_window(self) -> float:
        return deg_to_rad(self.stop_window_deg)

    @property
    def stop_speed(self) -> float:
        return deg_to_rad(self.stop_speed_deg_s)


@dataclass(frozen=True)
class TableParams:
    """Everything about the table: the physical model and its firmware."""

    motor: MotorParams = field(default_factory=MotorParams)
    mechanics: MechanicsParams = field(default_factory=MechanicsParams)
    controller: ControllerParams = field(default_factory=ControllerParams)

    @property
    def gear_ratio(self) -> float:
        return self.mechanics.gear_ratio

    @property
    def motor_side_inertia(self) -> float:
        """Rotor + gear chain on the motor shaft: the URDF's drake:rotor_inertia."""
        return self.motor.rotor_inertia + self.mechanics.gear_inertia

    @property
    def load_inertia(self) -> float:
        """Table + workpiece, table side."""
        return self.mechanics.table_inertia + self.mechanics.workpiece_inertia

    @property
    def reflected_inertia(self) -> float:
        """Everything on the table axis, table side: N^2 (rotor + gears) + table + part."""
        return self.gear_ratio**2 * self.motor_side_inertia + self.load_inertia

    @property
    def total_motor_inertia(self) -> float:
        """Everything reflected to the motor shaft."""
        return self.motor_side_inertia + self.load_inertia / self.gear_ratio**2

    @property
    def motor_coulomb_friction(self) -> float:
        """Motor + gear chain Coulomb torque, motor side."""
        return self.motor.coulomb_friction + self.mechanics.gear_coulomb_friction


DEFAULT_PARAMS = TableParams()
