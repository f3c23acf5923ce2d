"""Outputs never mix two runs and never come half-written; bad overrides fail before
anything is written; the table's refusals reach the summary with command and time."""

import os
import stat
import subprocess
import sys

import pytest

from scancell import atomic


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_files_keep_the_umask_permissions_and_leave_no_temporaries(tmp_path):
    f = atomic.write_text(tmp_path / "a.txt", "hello")
    assert f.read_text() == "hello"
    mask = os.umask(0)
    os.umask(mask)
    assert _mode(f) == 0o666 & ~mask  # not mkstemp's 0600
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(tmp_path / "b.npz") as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_a_run_folder_is_swapped_in_whole_and_an_interrupted_run_changes_nothing(tmp_path):
    out = tmp_path / "out"
    notes = []
    with atomic.run_folder(out, replace_note=notes.append) as run:
        (run.path("first.csv")).write_text("1")
        (run.path("plot.png")).write_text("png")
    assert sorted(p.name for p in out.iterdir()) == ["first.csv", "plot.png"] and notes == []
    # An interrupted rerun: the old run stays whole, no staging folder is left.
    with pytest.raises(KeyboardInterrupt):
        with atomic.run_folder(out, replace_note=notes.append) as run:
            run.path("first.csv").write_text("2")
            raise KeyboardInterrupt
    assert sorted(p.name for p in out.iterdir()) == ["first.csv", "plot.png"]
    assert (out / "first.csv").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    # A complete rerun replaces the folder whole (no old plot next to the new CSV) and says so.
    with atomic.run_folder(out, replace_note=notes.append) as run:
        run.path("first.csv").write_text("3")
    assert sorted(p.name for p in out.iterdir()) == ["first.csv"]
    assert len(notes) == 1 and "first.csv" in notes[0] and "plot.png" in notes[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def _scancell(*args, cwd):
    return subprocess.run([sys.executable, "-m", "scancell.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_simulate_reruns_replace_the_folder_and_bad_overrides_write_nothing(tmp_path):
    out = tmp_path / "sim"
    common = ("simulate", "--scenario-text", "{max_locations: 4, map_angles: 90}", "--no-check", "--quiet",
              "--out", str(out))
    first = _scancell(*common, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    files = sorted(p.name for p in out.iterdir())
    assert "trajectories.npz" in files and "executed_table.csv" in files
    (out / "stale_from_an_old_run.png").write_text("old")
    again = _scancell(*common, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "replacing the previous contents" in again.stdout and "stale_from_an_old_run.png" in again.stdout
    assert sorted(p.name for p in out.iterdir()) == files
    # Overrides go through the scenario's validation: refused before anything runs or is written.
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    for bad, field in ((("--duration", "-1"), "duration_s"), (("--max-locations", "-478"), "max_locations"),
                       (("--scenario-text", "{max_locationz: 4}"), "max_locationz")):
        r = _scancell("simulate", *bad, "--out", str(out), cwd=tmp_path)
        assert r.returncode == 1 and field in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


def test_a_refused_table_command_is_named_with_its_time(tmp_path):
    """A planner asking more than the table gives (past the scenario check, which
    refuses such limits): the firmware answers E3 and the run's record names it."""
    from scancell.diagrams.builder import build_diagram
    from scancell.diagrams.cli import firmware_error_lines
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import run_simulation

    with pytest.raises(ValueError, match=r"limits.omega_max_deg_s: must be a finite number in \(0, 90\]"):
        load_scenario(scenario_text="{limits: {omega_max_deg_s: 120}}", scenario_name="Default")
    scenario = load_scenario(scenario_name="Default", scenario_text="{max_locations: 6, map_angles: 90}")
    scenario.limits.omega_max_deg_s = 120.0
    cell = build_diagram(scenario)
    result = run_simulation(cell, progress=False)  # the final brake asks S at the planner's top speed
    lines = firmware_error_lines(cell, result)
    assert result.firmware_errors >= 1 and lines
    assert lines[0].startswith("table refused S120.000") and "E3 (out_of_range)" in lines[0] and "t = " in lines[0]
