"""The --html Meshcat recording renders the cell in a real headless browser."""

import os
import subprocess
import sys

import numpy as np

from _chromium import screenshot


def test_html_recording_renders_the_cell(tmp_path):
    html = tmp_path / "recording.html"
    out = tmp_path / "sim"
    run = subprocess.run(
        [sys.executable, "-m", "scancell.cli", "simulate", "--scenario-name", "Default",
         "--max-locations", "6", "--out", str(out), "--html", str(html), "--quiet", "--no-check"],
        capture_output=True, text=True, timeout=300, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert run.returncode == 0, run.stdout + run.stderr
    assert html.stat().st_size > 100_000  # self-contained: three.js and the scene inline
    shot = screenshot(html, tmp_path / "shot.png", virtual_ms=8000)
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    body = img[40:]  # below the controls bar
    lum = body.mean(axis=-1)
    # Meshcat's background is a light grey gradient; the cell (dark table housing and
    # arm base, white links, the orange probe) stands out from it.  A page whose WebGL
    # failed is uniform or shows only the background.
    dark = np.mean(lum < 0.3)
    orange = np.mean((body[..., 0] > 0.7) & (body[..., 2] < 0.35))
    assert dark > 0.002, f"no dark cell parts in the screenshot ({dark:.4f})"
    assert body.std() > 0.05
    assert orange > 0.0 or dark > 0.005
