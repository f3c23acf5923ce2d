"""Adaptive scanning on the cavity workpiece (a small case)."""

from scancell.diagrams.scanning import adaptive_scan
from scancell.planning.scan_paths import predefined_path


def test_adaptive_round_raises_mold_coverage():
    # The predefined pass: the planar raster over the mold's top (sees the rim only).
    first = predefined_path("mold", "planar", line_spacing=0.04)
    res = adaptive_scan("mold", first, n_angles=36, max_regions=6)
    assert res["new_locations"] > 0 and res["scanned_new"] > 0
    assert res["after"] >= res["before"] + 0.05, (res["before"], res["after"])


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
