"""Bounded inputs and errors that name the file, the place and the problem: scan path
CSV/NPZ, configuration maps, IK batches, planner limits, trajectories, emulator
options (scancell.limits holds the bounds)."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from scancell import limits
from scancell.planning.configuration_map import ConfigurationMap
from scancell.planning.kinematics import ik
from scancell.planning.optimal import plan_optimal
from scancell.planning.scan_paths import ScanPath, cylinder_pattern
from scancell.planning.table_trajectory import TableLimits, TableTrajectory
from scancell.units import deg_to_rad

HEADER = "# dt_s=0.2 standoff_mm=150\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n"
ROW = "100.0,0.0,50.0,0.0,90.0,0.0\n"


def test_a_200k_row_csv_is_refused_at_the_limit_naming_file_and_line(tmp_path):
    f = tmp_path / "huge.csv"
    f.write_text(HEADER + ROW * 200_000)
    with pytest.raises(ValueError) as info:
        ScanPath.load_csv(f)
    msg = str(info.value)
    assert f"{f}:{2 + limits.MAX_SCAN_LOCATIONS + 1}" in msg and "100,000 locations" in msg
    assert "SCANCELL_MAX_SCAN_LOCATIONS" in msg  # how to raise it


def test_the_location_limit_can_be_raised_or_lowered(tmp_path, monkeypatch):
    f = tmp_path / "p.csv"
    f.write_text(HEADER + ROW * 20)
    assert len(ScanPath.load_csv(f)) == 20
    monkeypatch.setenv("SCANCELL_MAX_SCAN_LOCATIONS", "10")
    with pytest.raises(ValueError, match=r"p.csv:13: more than 10 locations"):
        ScanPath.load_csv(f)
    monkeypatch.setenv("SCANCELL_MAX_SCAN_LOCATIONS", "many")
    with pytest.raises(ValueError, match="SCANCELL_MAX_SCAN_LOCATIONS='many' is not a number"):
        ScanPath.load_csv(f)


def test_a_scan_path_file_too_big_is_refused_before_reading(tmp_path, monkeypatch):
    f = tmp_path / "p.csv"
    f.write_text(HEADER + ROW * 20)
    monkeypatch.setenv("SCANCELL_MAX_SCAN_PATH_FILE_BYTES", "100")
    with pytest.raises(ValueError, match=r"p.csv: scan path file: .* bytes is more than the limit of 100 bytes"):
        ScanPath.load_csv(f)


def test_csv_header_values_are_named_with_file_and_line(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("# name=x\n# dt_s=0.2 standoff_mm=abc\n" + HEADER.split("\n", 1)[1] + ROW)
    with pytest.raises(ValueError, match=r"p.csv:2: header standoff_mm='abc' is not a number"):
        ScanPath.load_csv(f)
    f.write_text("# dt_s=fast\n" + HEADER.split("\n", 1)[1] + ROW)
    with pytest.raises(ValueError, match=r"p.csv:1: header dt_s='fast' is not a number"):
        ScanPath.load_csv(f)


def test_a_utf8_bom_csv_is_accepted(tmp_path):
    path = cylinder_pattern(0.05, 0.1, turns=1.0, per_turn=10)
    f = tmp_path / "bom.csv"
    f.write_bytes(b"\xef\xbb\xbf" + path.to_csv_text().encode())
    back = ScanPath.load_csv(f)
    assert len(back) == len(path) and np.allclose(back.X_TP, path.X_TP, atol=1e-8)


def _npz_with_header_only(f, name: str, shape: tuple, dtype="<f8"):
    """An NPZ whose member claims ``shape`` but holds no data: what a small file
    that inflates to gigabytes looks like to a reader that trusts the header."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(f, "w") as z:
        z.writestr(f"{name}.npy", buf.getvalue())
        z.writestr("dt.npy", _npy(np.float64(0.2)))


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def test_an_npz_that_would_inflate_to_gigabytes_is_refused_from_its_header(tmp_path):
    f = tmp_path / "bomb.npz"
    _npz_with_header_only(f, "values", (100_000, 120_000))  # 96 GB of float64
    assert f.stat().st_size < 1000
    with pytest.raises(ValueError) as info:
        ConfigurationMap.load(f)
    msg = str(info.value)
    assert str(f) in msg and "'values'" in msg and "(100000, 120000)" in msg and "limit" in msg
    f2 = tmp_path / "path.npz"
    _npz_with_header_only(f2, "X_TP", (5_000_000, 4, 4))  # 640 MB, but 5e6 locations
    with pytest.raises(ValueError, match=r"path.npz: scan path: 5,000,000 locations is more than the limit"):
        ScanPath.load_npz(f2)


def test_a_text_file_named_npz_is_named_as_such(tmp_path):
    f = tmp_path / "map.npz"
    f.write_text("theta,location,value\n0,0,0.5\n")
    with pytest.raises(ValueError) as info:
        ConfigurationMap.load(f)
    msg = str(info.value)
    assert str(f) in msg and "not an NPZ" in msg and "text" in msg and "pickle" not in msg
    with pytest.raises(ValueError, match="not a scan path NPZ: the file is not an NPZ"):
        ScanPath.load_npz(f)


def test_object_arrays_are_refused(tmp_path):
    f = tmp_path / "obj.npz"
    _npz_with_header_only(f, "values", (3,), dtype="|O")
    with pytest.raises(ValueError, match=r"obj.npz: array 'values' holds Python objects"):
        ConfigurationMap.load(f)


def test_configuration_map_value_errors_name_the_file(tmp_path):
    f = tmp_path / "bad_values.npz"
    np.savez(f, values=np.full((4, 3), 1.5), dt=0.2)
    with pytest.raises(ValueError, match=r"bad_values.npz: configuration map values must lie in \[0, 1\]"):
        ConfigurationMap.load(f)
    np.savez(f, values=np.full((4, 3), 0.5), dt=-1.0)
    with pytest.raises(ValueError, match=r"bad_values.npz: .*dt must be > 0"):
        ConfigurationMap.load(f)


def test_an_ik_batch_above_the_limit_fails_before_allocating():
    X = np.broadcast_to(np.eye(4), (50_000_000, 4, 4))  # a view: no memory
    with pytest.raises(ValueError, match=r"ik: X_WF: 50,000,000 poses is more than the limit of 10,000,000"):
        ik(X)


@pytest.mark.parametrize("kw", [dict(omega_max=1e-12), dict(omega_max=1e12), dict(accel_max=1e-12),
                                dict(accel_max=1e12)])
def test_absurd_planner_limits_are_refused(kw):
    with pytest.raises(ValueError, match=r"table limit (omega_max|accel_max) = .* is outside"):
        TableLimits(**kw)


def test_a_lattice_above_the_limit_is_refused_before_allocating(monkeypatch):
    cmap = ConfigurationMap.from_array(np.full((36, 50), 0.8), dt=0.2)
    monkeypatch.setenv("SCANCELL_MAX_LATTICE_CELLS", "1000")
    with pytest.raises(ValueError, match=r"optimal planner: lattice of .* cells is more than the limit of 1,000"):
        plan_optimal(cmap, 0.0, 0.0)


@pytest.mark.parametrize("dt", [-0.1, 0.0, float("nan"), float("inf")])
def test_trajectory_integrate_rejects_bad_time_steps(dt):
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        TableTrajectory.integrate(0.0, 0.0, [0.1, 0.2], dt)


def test_trajectory_integrate_rejects_non_finite_input():
    with pytest.raises(ValueError, match=r"accel has NaN or inf at step\(s\) \[1\]"):
        TableTrajectory.integrate(0.0, 0.0, [0.1, float("nan")], 0.2)
    with pytest.raises(ValueError, match="must be finite"):
        TableTrajectory.integrate(float("nan"), 0.0, [0.1], 0.2)


@pytest.mark.parametrize("args,message", [
    (["--workpiece-inertia", "-1"], "argument --workpiece-inertia: -1 is outside [0, 10] kg m^2"),
    (["--workpiece-inertia", "nan"], "argument --workpiece-inertia: nan is outside"),
    (["--tcp", "70000"], "argument --tcp: 70000 is not a TCP port (0..65535"),
    (["--tcp", "x"], "argument --tcp: not a port number: 'x'"),
    (["--speed", "inf"], "argument --speed: inf is outside (0, 90]"),
    (["--accel", "0"], "argument --accel: 0 is outside (0, 720]"),
    (["--trigger-hz", "-5"], "argument --trigger-hz: -5 is outside"),
])
def test_emulator_options_are_checked(args, message, capsys):
    import argparse

    from scancell.hardware import cli

    parser = argparse.ArgumentParser(prog="scancell")
    cli.register(parser.add_subparsers(dest="command"))
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["table-emulator", *args])
    assert info.value.code == 2 and message in capsys.readouterr().err


def test_emulator_option_error_from_the_command_line():
    proc = subprocess.run([sys.executable, "-m", "scancell.cli", "table-emulator", "--workpiece-inertia", "-1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--workpiece-inertia: -1 is outside [0, 10]" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_table_params_refuse_bad_workpiece_inertia():
    from dataclasses import replace

    from scancell.hardware.table_params import MechanicsParams

    for bad in (-1.0, float("nan"), 1e6):
        with pytest.raises(ValueError, match="workpiece_inertia"):
            replace(MechanicsParams(), workpiece_inertia=bad)


def test_the_wire_refuses_more_than_three_decimals():
    from scancell.hardware import protocol as pr

    (answer,) = pr.CommandParser().feed(b"S90.00000000001\r")  # 15 bytes: fits, 11 decimals
    assert answer == pr.Answer("S", pr.ErrorReply(pr.ErrorCode.BAD_NUMBER))
    (answer,) = pr.CommandParser().feed(b"S90.001\r")
    from scancell.hardware.firmware import TableController

    ctrl = TableController()
    assert ctrl.command(ctrl.initial_state(), answer) == pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
    assert deg_to_rad(90.001) > ctrl.params.controller.max_speed
