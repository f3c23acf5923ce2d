"""The scan in Meshcat: a recorded `scancell scan --html` holds the scan path on the
table, the laser and the growing cloud, and replays in a real headless Chromium with
frames that change over time inside the cell's region."""

import base64
import re

import numpy as np
import pytest



def _commands(html: str) -> list:
    """The Meshcat commands a StaticHtml page replays (msgpack, base64 in data: URLs)."""
    import msgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [msgpack.unpackb(base64.b64decode(b), strict_map_key=False) for b in blobs]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from scancell import cli

    tmp = tmp_path_factory.mktemp("scanviz")
    html = tmp / "scan.html"
    assert cli.main(["scan", "--scenario-name", "Default", "--max-locations", "20", "--out", str(tmp / "scan"),
                     "--html", str(html), "--quiet"]) == 0
    return tmp, html


def test_recording_holds_the_path_the_laser_and_the_growing_cloud(recording):
    _, html = recording
    cmds = _commands(html.read_text())
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert "/scan/table/path/line" in objects and "/scan/table/path/locations" in objects
    assert "/scan/laser/fan" in objects and "/scan/laser/line" in objects
    chunks = sorted(p for p in objects if p.startswith("/scan/table/cloud/"))
    assert len(chunks) >= 3, chunks  # 20 locations x 0.2 s at 25 Hz: ~95 profiles
    (anim,) = [c for c in cmds if c["type"] == "set_animation"]
    tracks = {a["path"]: a["clip"]["tracks"] for a in anim["animations"]}
    # The table frame (path and cloud under it) turns: its rotation changes over the recording.
    table = [t for t in tracks["/scan/table"] if t["name"] == ".quaternion"]
    assert table and len({tuple(np.round(k["value"], 9)) for k in table[0]["keys"]}) > 1
    # The laser moves with the probe and is on while scanning.
    assert any(t["name"] == ".position" for t in tracks["/scan/laser"])
    assert any(t["name"] == ".visible" and any(k["value"] for k in t["keys"]) for t in tracks["/scan/laser"])
    # Each cloud chunk is hidden at the start and appears when its profiles arrived, later for later chunks.
    appear = []
    for p in chunks:
        (vis,) = [t for t in tracks[p] if t["name"] == ".visible"]
        keys = sorted((k["time"], k["value"]) for k in vis["keys"])
        assert keys[0] == (0, False) and keys[-1][1] is True
        appear.append(keys[-1][0])
    chunk_order = sorted(range(len(chunks)), key=lambda i: int(chunks[i].rsplit("/", 1)[1]))
    assert np.all(np.diff(np.array(appear)[chunk_order]) > 0)


def test_recording_replays_in_chromium_and_frames_change_inside_the_cell(recording):
    tmp, html = recording
    import matplotlib.image as mpimg

    from _chromium import screenshot

    def shot(ms: int):
        return mpimg.imread(screenshot(html, tmp / f"shot_{ms}.png", virtual_ms=ms, window=(640, 480)))[..., :3]

    def changed(a, b):
        return (np.abs(a - b).max(axis=-1) > 0.1).mean()

    # Virtual time: the replay runs at the simulation's pace (the 4 s scan ends, then holds
    # its last frame).  Under load a page may start late, so the later frame is taken
    # again further on until it differs (a condition, not one fixed delay).
    def cell_of(img):
        """Where a frame is not Meshcat's smooth grey background (the cell's parts)."""
        lum = img.mean(axis=-1)
        sat = img.max(axis=-1) - img.min(axis=-1)
        cell = (lum < 0.3) | (sat > 0.2) | (lum > 0.85)
        cell[:30] = False  # the controls bar
        return cell

    a = shot(1000)
    for ms in (3500, 7000, 12000):
        b = shot(ms)
        if changed(a, b) > 0.005:
            break
    # Both frames show the cell (a page that had not rendered yet would "differ" too).
    for name, img in (("early", a), ("late", b)):
        assert cell_of(img).mean() > 0.05, f"the {name} frame shows only {cell_of(img).mean():.1%} of cell"
    cell = cell_of(a) | cell_of(b)
    ys, xs = np.nonzero(cell)
    box = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    diff = np.abs(a - b).max(axis=-1) > 0.1
    assert diff[box].mean() > 0.01, f"frames 1 s and 3.5 s apart differ on {diff[box].mean():.2%} of the cell"
