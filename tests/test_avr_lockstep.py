"""The AVR firmware inside the Drake diagram (``!SimTable {firmware: avr}``)."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from _avr_support import require_avr


@pytest.fixture(scope="module", autouse=True)
def _toolchain():
    require_avr()


def test_same_constructor_and_ports_as_the_python_firmware_system():
    from scancell.diagrams.avr_table_firmware import AvrTableFirmwareSystem
    from scancell.diagrams.table_firmware import TableFirmwareSystem

    assert inspect.signature(AvrTableFirmwareSystem.__init__) == inspect.signature(TableFirmwareSystem.__init__)
    a, p = AvrTableFirmwareSystem(0, 0, 2), TableFirmwareSystem(0, 0, 2)

    def ports(s):
        return ([s.get_input_port(i).get_name() for i in range(s.num_input_ports())],
                [s.get_output_port(i).get_name() for i in range(s.num_output_ports())])

    assert ports(a) == ports(p)


def test_short_scan_runs_on_the_avr_firmware_and_tracks_the_plan():
    from scancell.diagrams.builder import build_diagram
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import run_simulation

    scenario = load_scenario(scenario_name="SimTable",
                             scenario_text="{max_locations: 20, map_angles: 120, table: !SimTable {firmware: avr}}")
    cell = build_diagram(scenario)
    result = run_simulation(cell, progress=False)
    assert result.completed and result.ik_failures == 0
    assert result.firmware_errors == 0, result.firmware_error_log
    mem = cell.table.memory(cell.table.GetMyContextFromRoot(result.context))
    assert mem.replies >= len(result.plan_t) and mem.sent == ()  # every command answered, by tag
    err = result.tracking_errors(cell.prepared.path.dt)
    assert len(err) >= 5 and np.abs(err).max() < math.radians(0.2)
    assert abs(result.theta[-1] - result.theta[0]) > math.radians(5)  # the AVR did turn the table


def test_rewinding_the_context_is_refused():
    from pydrake.systems.analysis import Simulator

    from scancell.diagrams.avr_table_firmware import AvrTableFirmwareSystem

    system = AvrTableFirmwareSystem(0, 0, 2)
    sim = Simulator(system)
    system.get_input_port(1).FixValue(sim.get_mutable_context(), [0.0])
    system.get_input_port(2).FixValue(sim.get_mutable_context(), [0.0, 0.0])
    from scancell.diagrams.table_messages import TableCommandBatch
    from pydrake.common.value import AbstractValue

    system.get_input_port(0).FixValue(sim.get_mutable_context(), AbstractValue.Make(TableCommandBatch()))
    sim.AdvanceTo(0.01)
    sim2 = Simulator(system)
    ctx2 = sim2.get_mutable_context()
    system.get_input_port(0).FixValue(ctx2, AbstractValue.Make(TableCommandBatch()))
    system.get_input_port(1).FixValue(ctx2, [0.0])
    system.get_input_port(2).FixValue(ctx2, [0.0, 0.0])
    with pytest.raises(RuntimeError, match="one forward simulation"):
        sim2.AdvanceTo(0.005)


def test_cli_table_emulator_firmware_avr_prints_its_pty_and_moves():
    import subprocess
    import sys
    import time

    from scancell.hardware.table_client import RotaryTableClient
    from scancell.units import deg_to_rad, rad_to_deg

    proc = subprocess.Popen([sys.executable, "-m", "scancell.cli", "table-emulator", "--firmware", "avr",
                             "--trigger-hz", "50"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/"), (path, proc.stderr.read() if proc.poll() is not None else "")
        with RotaryTableClient(path) as table:
            table.set_speed(deg_to_rad(90.0))
            table.set_acceleration(deg_to_rad(720.0))
            table.move_to(deg_to_rad(5.0))  # ~0.17 s, then the 0.01 deg stop window
            time.sleep(0.4)
            assert table.latched_position() > 0.0  # the periodic trigger latched a moving table
            assert abs(rad_to_deg(table.position()) - 5.0) <= 0.011
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0


def test_cli_refuses_options_compiled_into_the_avr_firmware():
    import argparse

    from scancell.hardware import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    args = parser.parse_args(["table-emulator", "--firmware", "avr", "--speed", "10", "--no-feedforward"])
    with pytest.raises(ValueError, match="--speed, --no-feedforward: compiled into the AVR firmware.*avr_header"):
        args.func(args)
    args = parser.parse_args(["table-emulator", "--firmware", "avr", "--tcp", "0"])
    with pytest.raises(ValueError, match="--tcp"):
        args.func(args)
