"""The AVR firmware's numbers, generated from :class:`TableParams` (one place).

``python -m scancell.hardware.avr_header`` writes ``hardware/avr/table_params.h``;
``tests/test_avr_header.py`` fails when the committed header differs from what this
module generates, so a change in ``table_params.py`` cannot silently leave the C
firmware on old numbers.

The firmware computes in encoder counts and control ticks (integers), so every SI
number is converted here, once:

* position ``Q24`` counts (int64): 2^-24 count = 2.2e-11 deg;
* speed ``Q16`` counts/tick in the loop (int32; 2^-16 count/tick = 5.6e-6 deg/s) and
  ``Q24`` counts/tick in the profile integrator (int64);
* acceleration ``Q24`` counts/tick^2 (int32, even values so that a/2 is exact);
* duty ``Q24`` (1.0 = 2^24); gains ``Q24`` duty per (count/tick), per
  (count/tick^2), per count;
* filter coefficients ``Q16``;
* protocol values in millidegrees (int32/int64); counts <-> millidegrees by the exact
  ratio ``CPM_NUM / CPM_DEN`` counts per millidegree.

All conversions are exact rationals or rounded to the nearest integer; the module
checks that no product the firmware forms can overflow its integer type.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction
from pathlib import Path

from .table_params import TableParams

HEADER_PATH = Path(__file__).resolve().parent / "avr" / "table_params.h"

F_CPU = 16_000_000  # Hz, the MCU clock (Arduino Mega 2560 crystal)
BAUD = 115_200  # the protocol's default line rate
Q16 = 1 << 16
Q24 = 1 << 24
INT32_MAX = (1 << 31) - 1
INT64_MAX = (1 << 63) - 1


def _mdeg(deg: float) -> int:
    """A limit in degrees as whole millidegrees (the protocol's resolution)."""
    return round(deg * 1000)


def avr_constants(params: TableParams | None = None, f_cpu: int = F_CPU, baud: int = BAUD) -> dict[str, object]:
    """Name -> value (int, float or str) of every number the firmware uses."""
    p = params or TableParams()
    c, m, mech = p.controller, p.motor, p.mechanics
    hz = c.loop_hz
    tick_cycles = f_cpu / hz
    if tick_cycles != int(tick_cycles) or not 1 <= tick_cycles <= 65536:
        raise ValueError(f"TableParams.controller.loop_hz = {hz}: {f_cpu} Hz / loop_hz must be a whole number of "
                         "cycles in 1..65536 (Timer1 CTC period)")
    cpt = mech.counts_per_table_turn
    if cpt != int(cpt):
        raise ValueError(f"counts per table turn {cpt} (encoder_lines x quadrature x gear_ratio) must be whole")
    cpm = Fraction(int(cpt), 360_000)  # counts per millidegree, exact
    rpc = mech.rad_per_count
    max_pos = _mdeg(c.max_position_deg)
    max_counts = math.ceil(max_pos * cpm)
    if max_counts * 2 > INT32_MAX:  # headroom: targets +- range and a lag never wrap
        raise ValueError(f"max_position_deg = {c.max_position_deg}: {max_counts} counts does not fit the "
                         "32-bit counter with 2x headroom")
    if max_pos * cpm.numerator * Q24 > INT64_MAX:
        raise ValueError("max_position_deg too large for Q24 millidegree->count conversion in int64")
    # UART: double speed (U2X) divisor, as Arduino's bootloader uses at 115200.
    ubrr = round(f_cpu / (8 * baud)) - 1
    baud_real = f_cpu / (8 * (ubrr + 1))
    if abs(baud_real / baud - 1) > 0.025:
        raise ValueError(f"baud {baud} at {f_cpu} Hz: UBRR {ubrr} gives {baud_real:.0f} (> 2.5 % off)")

    # One count per tick, as a table speed / acceleration in SI.
    v_unit = rpc * hz  # rad/s per (count/tick)
    a_unit = rpc * hz * hz  # rad/s^2 per (count/tick^2)

    def q24(x: float) -> int:
        return round(x * Q24)

    def q16(x: float) -> int:
        return round(x * Q16)

    alpha_v = 1.0 - math.exp(-2.0 * math.pi * c.speed_filter_hz / hz)
    alpha_d = 1.0 - math.exp(-2.0 * math.pi * c.derivative_filter_hz / hz)
    n, vs = p.gear_ratio, m.supply_voltage
    if c.feedforward:
        ff_v = m.back_emf_constant * n / vs
        ff_c = p.motor_coulomb_friction * m.resistance / (m.torque_constant * vs)
        ff_a = p.total_motor_inertia * n * m.resistance / (m.torque_constant * vs)
    else:
        ff_v = ff_c = ff_a = 0.0

    k: dict[str, object] = {
        "F_CPU_HZ": f_cpu,
        "LOOP_HZ": int(hz),
        "TICK_CYCLES": int(tick_cycles),
        "BAUD": baud,
        "UBRR_U2X": ubrr,
        "COUNTS_PER_TABLE_TURN": int(cpt),
        "CPM_NUM": cpm.numerator,  # counts per millidegree = CPM_NUM / CPM_DEN
        "CPM_DEN": cpm.denominator,
        "CPM_Q32": round(cpm * (1 << 32)),  # counts per millidegree, Q32
        "MAX_LINE": 16,
        "MAX_POSITION_MDEG": max_pos,
        "MAX_SPEED_MDEG": _mdeg(c.max_speed_deg_s),
        "MAX_ACCEL_MDEG": _mdeg(c.max_accel_deg_s2),
        "DEFAULT_SPEED_MDEG": _mdeg(c.default_speed_deg_s),
        "DEFAULT_ACCEL_MDEG": _mdeg(c.default_accel_deg_s2),
        # Planner (float): counts/tick per mdeg/s, counts/tick^2 per mdeg/s^2.
        "SPEED_PER_MDEG": float(cpm) / hz,
        "ACCEL_PER_MDEG": float(cpm) / (hz * hz),
        "PWM_STEPS": int(c.pwm_steps),
        "ALPHA_V_Q16": q16(alpha_v),
        "ALPHA_D_Q16": q16(alpha_d),
        "KPOS_Q24": q24(c.position_gain / hz),  # per tick
        "RAMP_KP_Q24": q24(c.ramp_gains.kp * v_unit),
        "RAMP_KI_Q24": q24(c.ramp_gains.ki * v_unit / hz),  # per tick
        "RAMP_KD_Q24": q24(c.ramp_gains.kd * a_unit),
        "CRUISE_KP_Q24": q24(c.cruise_gains.kp * v_unit),
        "CRUISE_KI_Q24": q24(c.cruise_gains.ki * v_unit / hz),
        "CRUISE_KD_Q24": q24(c.cruise_gains.kd * a_unit),
        "FF_V_Q24": q24(ff_v * v_unit),
        "FF_C_Q24": q24(ff_c),
        "FF_A_Q24": q24(ff_a * a_unit),
        "ILIM_Q24": q24(c.integrator_limit),
        "STOP_WINDOW_Q24": q24(c.stop_window / rpc),  # counts, Q24
        "STOP_SPEED_Q16": q16(c.stop_speed / v_unit),
        "SETTLE_TICKS": round(c.settle_timeout_s * hz),
    }
    for name in ("RAMP_KP_Q24", "CRUISE_KP_Q24", "RAMP_KI_Q24", "CRUISE_KI_Q24", "RAMP_KD_Q24", "CRUISE_KD_Q24",
                 "FF_V_Q24", "FF_A_Q24", "KPOS_Q24"):
        if not 0 <= int(k[name]) < (1 << 22):  # x Q16 operand (<= 2^26) stays < 2^48
            raise ValueError(f"{name} = {k[name]} outside the firmware's gain range [0, 2^22)")
        if int(k[name]) == 0 and name not in ("FF_V_Q24", "FF_A_Q24") and name[-6:-4] != "KD":
            raise ValueError(f"{name} rounds to 0: the gain is below the Q24 resolution")
    return k


def c_header(params: TableParams | None = None) -> str:
    """The text of ``table_params.h``."""
    k = avr_constants(params)
    lines = [
        "/* table_params.h -- GENERATED by `python -m scancell.hardware.avr_header` from",
        " * hardware/table_params.py (TableParams).  Do not edit: change TableParams and",
        " * regenerate; tests/test_avr_header.py checks this file is in sync.",
        " * Units: counts, ticks (1/LOOP_HZ s), millidegrees; QNN = fixed point with NN",
        " * fraction bits (see hardware/avr_header.py). */",
        "#ifndef TABLE_PARAMS_H",
        "#define TABLE_PARAMS_H",
        "",
    ]
    for name, v in k.items():
        if isinstance(v, float):
            text = f"{v!r}f"
        elif isinstance(v, int) and abs(v) > INT32_MAX // 2:
            text = f"{v}LL"
        elif isinstance(v, int):
            text = f"{v}L"
        else:
            text = str(v)
        lines.append(f"#define {name:<22} {text}")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def write_header(path: Path = HEADER_PATH, params: TableParams | None = None) -> Path:
    text = c_header(params)
    tmp = path.with_suffix(".h.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HEADER_PATH
    print(write_header(out))
