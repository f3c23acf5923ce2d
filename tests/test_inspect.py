"""scancell inspect: the configuration-map explorer shows what the map says, cell by cell."""

import base64
import re

import numpy as np
import pytest

from scancell import units
from scancell.diagrams.builder import prepare_scan
from scancell.diagrams.inspect import ANGLE_SLIDER, LOCATION_SLIDER, READOUTS, MapInspector
from scancell.diagrams.scan_visualizer import make_meshcat
from scancell.diagrams.scenario import load_scenario


@pytest.fixture(scope="module")
def inspector():
    scenario = load_scenario(scenario_text="{max_locations: 40}")
    prepared = prepare_scan(scenario)
    return MapInspector(scenario, prepared, make_meshcat(serve=False))


def test_every_readout_equals_the_map_on_its_grid(inspector):
    cmap = inspector.prepared.cmap
    rng = np.random.default_rng(5)
    cells = [(int(i), int(k)) for i, k in zip(rng.integers(0, cmap.n_angles, 25), rng.integers(0, cmap.n_locations, 25))]
    black = np.argwhere(cmap.values == 0)
    cells += [tuple(black[0]), tuple(black[len(black) // 2])]  # forbidden cells too
    seen_black = seen_free = 0
    for i, k in cells:
        rep = inspector.evaluate(float(cmap.angles[i]), k)
        assert rep.f_R == pytest.approx(cmap.values[i, k], abs=1e-9), (i, k, rep.lines())
        assert rep.f_R == pytest.approx(rep.ik * rep.joint * rep.wrist * rep.clearance, abs=1e-12)
        seen_black += rep.f_R == 0
        seen_free += rep.f_R > 0.5
        if rep.valid:  # the arm is drawn at that cell: the plant's table and joints are set
            x = inspector.plant.GetPositions(inspector._pc)
            assert x[inspector._table] == pytest.approx(cmap.angles[i])
            np.testing.assert_allclose(x[inspector._arm], rep.q)
    assert seen_black >= 2 and seen_free >= 1


def test_show_draws_the_map_the_cursor_and_the_closest_pairs(inspector):
    cmap = inspector.prepared.cmap
    i = int(np.argmax(cmap.values[:, 10]))
    rep = inspector.show(float(cmap.angles[i]), 10)
    m = inspector.meshcat
    assert m.HasPath("/inspect/map/cells") and m.HasPath("/inspect/map/cursor")
    assert rep.pairs, "no body pair within 100 mm: the designed probe gap alone is 60 mm"
    assert all(rep.pairs[n][2] <= rep.pairs[n + 1][2] for n in range(len(rep.pairs) - 1))
    a, b, d, p_A, p_B = rep.pairs[0]
    assert np.linalg.norm(p_A - p_B) == pytest.approx(abs(d), abs=1e-6)
    for n in range(len(rep.pairs)):
        assert m.HasPath(f"/inspect/pairs/{n}/line")
    assert any("probe_body - workpiece" in line or "workpiece - probe_body" in line for line in rep.lines())


def test_sliders_move_the_cell_and_the_readouts_follow(inspector):
    m = inspector.meshcat
    cmap = inspector.prepared.cmap
    inspector.add_controls(0.0, 0)
    i = int(np.argmax(cmap.values[:, 25]))
    m.SetSliderValue(ANGLE_SLIDER, units.rad_to_deg(cmap.angles[i]))
    m.SetSliderValue(LOCATION_SLIDER, 25)
    rep = inspector.poll(None)
    assert rep.k == 25 and rep.theta == pytest.approx(cmap.angles[i])
    assert m.GetSliderValue("f_R") == pytest.approx(rep.f_R, abs=1e-3) and rep.f_R > 0
    m.SetSliderValue("f_R", 0.0)  # a user drags a read-only readout: it comes back
    assert inspector.poll(rep) is rep
    assert m.GetSliderValue("f_R") == pytest.approx(rep.f_R, abs=1e-3)
    assert set(READOUTS) <= set(m.GetSliderNames())


def test_inspect_command_writes_the_view_and_refuses_a_bad_location(tmp_path, capsys):
    import msgpack

    from scancell import cli

    html = tmp_path / "inspect.html"
    assert cli.main(["inspect", "--scenario-text", "{max_locations: 20}", "--location", "5", "--html", str(html),
                     "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "location 5, table angle" in out and "f_R =" in out
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html.read_text())
    paths = {msgpack.unpackb(base64.b64decode(b), strict_map_key=False).get("path") for b in blobs}
    assert "/inspect/map/cells" in paths and "/inspect/map/cursor" in paths
    assert cli.main(["inspect", "--scenario-text", "{max_locations: 20}", "--location", "20", "--quiet"]) == 1
    assert "--location must be in 0..19" in capsys.readouterr().err
