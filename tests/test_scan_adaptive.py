"""Adaptive scanning on the cavity workpiece (a small case)."""

from scancell.diagrams.scanning import adaptive_scan
from scancell.planning.scan_paths import predefined_path


def test_adaptive_round_raises_mold_coverage():
    # The predefined pass: the planar raster over the mold's top (sees the rim only).
    first = predefined_path("mold", "planar", line_spacing=0.04)
    res = adaptive_scan("mold", first, n_angles=36, max_regions=6)
    assert res["new_locations"] > 0 and res["scanned_new"] > 0
    assert res["after"] >= res["before"] + 0.05, (res["before"], res["after"])
