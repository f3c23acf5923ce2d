"""The --html Meshcat recording renders the cell in a real headless browser."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--window-size=900,700", "--virtual-time-budget=8000",
]


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("headless Chromium is needed for this test: install Debian's 'chromium' "
                    "(.ci/system-deps does it)")
    return exe


def test_html_recording_renders_the_cell(tmp_path):
    html = tmp_path / "recording.html"
    out = tmp_path / "sim"
    run = subprocess.run(
        [sys.executable, "-m", "scancell.cli", "simulate", "--scenario-name", "Default",
         "--max-locations", "6", "--out", str(out), "--html", str(html), "--quiet", "--no-check"],
        capture_output=True, text=True, timeout=300, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert run.returncode == 0, run.stdout + run.stderr
    assert html.stat().st_size > 100_000  # self-contained: three.js and the scene inline
    shot = tmp_path / "shot.png"
    subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
                    f"--screenshot={shot}", html.as_uri()], capture_output=True, timeout=120)
    assert shot.exists(), "chromium wrote no screenshot"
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
