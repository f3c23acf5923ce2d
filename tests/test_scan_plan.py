"""The scenario's scan plan reaches the commands: a plain `scancell scan` scans what
the scenario says (Default: the whole part in passes; Helix: one path)."""


def test_a_plain_scan_follows_the_scenarios_scan_plan(tmp_path, capsys):
    """`scancell scan` on Default scans the whole part's passes (here its first 90
    locations, kinematically: the low band), each profile's pass known; on Helix
    (one path) there are no passes and the scanned side is reported instead."""
    import json

    from scancell.cli import main

    common = ["scan", "--kinematic", "--max-locations", "90", "--scenario-text", "{map_angles: 72}", "--quiet"]
    assert main(common + ["--out", str(tmp_path / "whole")]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "whole" / "cloud_summary.json").read_text())
    names = [p["name"] for p in summary["passes"]]
    assert names == ["side, low band", "side, helix", "top, raster"], names
    assert summary["passes"][0]["n_points"] == summary["n_points"] > 10_000  # all on the low band so far
    assert "side, low band" in out and "coverage of the scanned side" not in out
    assert main(common + ["--scenario-name", "Helix", "--out", str(tmp_path / "helix")]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "helix" / "cloud_summary.json").read_text())
    assert "passes" not in summary and summary["coverage_scanned_side"] > 0.9
    assert "coverage of the scanned side" in out
