"""Adaptive scanning on the cavity workpiece (a small case) through the dynamic simulation."""


def test_adaptive_round_runs_in_the_dynamic_simulation():
    """One adaptive round through the whole-cell simulation (arm servo, firmware,
    online planner, trigger, latch, the realistic probe) on top of a kinematic
    predefined pass: it plans reachable sweeps and raises the coverage."""
    from scancell.diagrams import scanning as S
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.diagrams.scenario import load_scenario
    from scancell.scanning.passes import ScanPlan, propose_passes

    plan = propose_passes("mold", step=0.004)
    top = S.plan_scan(ScanPlan("mold", plan.passes[:1]), n_angles=36)
    first = S.kinematic_plan_scan(top, LaserProbeConfig())
    scenario = load_scenario(scenario_name="Default", scenario_text="{workpiece: mold}")
    res = S.adaptive_rounds("mold", [first], scenario, max_rounds=1, max_regions=2, n_angles=36)
    r0, r1 = res["rounds"][0], res["rounds"][-1]
    assert r1["round"] == 1 and r1["profiles"] > 20, res["rounds"]
    assert r1["coverage"] >= r0["coverage"] + 0.01, res["rounds"]
    assert 0.5 < res["visible_share"] <= 1.0
    # The round's executed trajectory went through the check of the predefined scan's:
    # every logged sample (10 ms apart), joint limits and SceneGraph clearance.
    from scancell.diagrams.builder import LOG_PERIOD
    from scancell.diagrams.scan_cli import check_lines, check_status

    chk = r1["check"]
    assert r1["completed"] and abs(chk.n_samples - r1["sim_time_s"] / LOG_PERIOD) <= 2
    assert chk.ok and 0 < chk.probe_clearance < 0.1 and chk.joint_margin.min() > 0, chk
    lines = check_lines([("adaptive round 1", chk)])
    assert len(lines) == 1 and "adaptive round 1" in lines[0] and lines[0].endswith(": OK")
    assert check_status([("adaptive round 1", chk)]) == 0
