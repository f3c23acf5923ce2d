"""The required clearances (scancell.limits): the trajectory check holds them, the scan
plans' configuration maps keep them (a location closer is black, a pass location left
out), and every command that simulates a scan prints the one check."""

import numpy as np

from scancell import limits


def _check(probe_mm: float, arm_mm: float):
    from scancell.diagrams.simulate import TrajectoryCheck

    d = min(probe_mm, arm_mm) * 1e-3
    return TrajectoryCheck(min_clearance=d, worst_sample_time=0.0, joint_margin=np.full(6, 0.5), n_samples=10,
                           arm_clearance=arm_mm * 1e-3, probe_clearance=probe_mm * 1e-3,
                           arm_pair="link2 - link4", probe_pair="probe_body - workpiece", joint_speed=np.zeros(6))


def test_the_check_fails_a_run_closer_than_the_required_clearance():
    from scancell.diagrams.scan_cli import EXIT_CHECK_FAILED, check_lines, check_status

    assert 0.002 <= limits.PROBE_CLEARANCE < limits.ARM_CLEARANCE
    # 1 mm from the part: not touching, but within the probe body's floor.
    close = _check(1.0, 50.0)
    assert close.min_clearance > 0 and not close.clear and not close.ok
    lines = check_lines([("adaptive round 1", close)])
    assert "probe body 1.0 mm (probe_body - workpiece) < the 5 mm required" in lines[0] and "VIOLATED" in lines[0]
    assert lines[-1].startswith("WARNING") and check_status([("adaptive round 1", close)]) == EXIT_CHECK_FAILED
    # The arm's links have their own, wider floor.
    arm = _check(30.0, 1e3 * limits.ARM_CLEARANCE - 1.0)
    assert not arm.ok and "the 15 mm required" in arm.clearance_text()
    ok = _check(1e3 * limits.PROBE_CLEARANCE + 0.5, 1e3 * limits.ARM_CLEARANCE + 0.5)
    assert ok.ok and check_lines([("x", ok)])[0].endswith(": OK") and check_status([("x", ok)]) == 0


def _top_locations(gaps_mm):
    """Block-top raster locations, the probe lowered so its body's tip is ``gaps_mm``
    above the top (at the stand-off it is 60 mm): the probe body's clearance."""
    from scancell.models.cell import DEFAULT_LAYOUT
    from scancell.scanning.passes import propose_passes

    top = propose_passes("block").passes[0]
    X = top.path.X_TP[:len(gaps_mm)].copy()
    body_gap = top.path.standoff - DEFAULT_LAYOUT.probe_box[2]  # 150 - 90 mm
    for k, gap in enumerate(gaps_mm):
        X[k, 2, 3] -= body_gap - gap * 1e-3  # the view is straight down: lower the probe along it
    return top, X


def test_a_scan_map_blacks_out_locations_within_the_floor_and_the_plan_leaves_them_out():
    from dataclasses import replace

    from scancell.diagrams.scanning import map_plan
    from scancell.models.cell import DEFAULT_LAYOUT
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.value import ValueParams
    from scancell.scanning.passes import ScanPass, ScanPlan

    # mm: one location within the 5 mm floor, not touching; one outside it but within the
    # plan's allowance for the motion between locations (scancell.limits)
    gaps = [40.0, 40.0, 3.0, 5.5, 40.0, 40.0]
    top, X = _top_locations(gaps)
    path = replace(top.path, X_TP=X).placed(DEFAULT_LAYOUT)
    plain = build_configuration_map(path, "block", params=ValueParams(), n_angles=24, progress=False)
    floored = build_configuration_map(path, "block", params=ValueParams.required(), n_angles=24, progress=False)
    reach_plain, reach_floor = plain.values.max(axis=0) > 0, floored.values.max(axis=0) > 0
    assert reach_plain.all(), plain.values.max(axis=0)  # contact-only: the close ones stay (dim)
    assert list(reach_floor) == [True, True, False, False, True, True], floored.values.max(axis=0)
    # Elsewhere the floor only lowers a cell toward it, never raises one.
    assert np.all(floored.values <= plain.values + 1e-12)
    # A scan plan's map is the floored one: the two pass locations are left out, and
    # the pass is cut there (a transfer between its pieces, not a straight line
    # through where the probe was too close).
    plan = ScanPlan("block", [ScanPass("top, lowered", replace(top.path, X_TP=X))])
    mapped = map_plan(plan, n_angles=24)
    assert mapped.dropped == {"top, lowered": 2}
    assert mapped.plan.names == ["top, lowered, part 1", "top, lowered, part 2"]
    assert list(mapped.labels[:2]) == [0, 0] and list(mapped.labels[-2:]) == [1, 1]
    assert (mapped.labels == -1).sum() >= 1 and (mapped.labels >= 0).sum() == 4


def test_plain_scan_prints_the_trajectory_check_and_exits_by_it(tmp_path, capsys):
    from scancell.cli import main

    status = main(["scan", "--scenario-text", "{max_locations: 3, map_angles: 36}", "--quiet",
                   "--out", str(tmp_path / "scan")])
    out = capsys.readouterr().out
    line = [s for s in out.splitlines() if "trajectory check, simulated scan" in s]
    assert len(line) == 1, out
    assert "required" in line[0] or line[0].endswith(": OK")
    assert status == (3 if "VIOLATED" in line[0] else 0), out
    summary = (tmp_path / "scan" / "cloud_summary.txt").read_text()
    assert "trajectory check, simulated scan" in summary
