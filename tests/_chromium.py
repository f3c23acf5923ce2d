"""Headless Chromium for the recording tests: one set of flags, one screenshot call.

Headless Chromium now and then hangs on a ``--screenshot`` and never writes it (seen
under load, with the same page rendering on the next try): a hung browser is killed
after ``timeout`` (40 s; a screenshot takes 3-10 s here, 19 s seen at load 8; a hang cost 90 s
of a test run before) and started again with a fresh profile, up to ``tries`` times.  What
the page shows is still judged by the test on the screenshot it gets."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync",
]


def executable() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("headless Chromium is needed for this test: install Debian's 'chromium' "
                    "(.ci/system-deps does it)")
    return exe


def screenshot(page: Path, png: Path, virtual_ms: int, window=(900, 700), tries: int = 3,
               timeout: float = 40.0) -> Path:
    """A screenshot of ``page`` (``window`` pixels) after ``virtual_ms`` of virtual time."""
    exe = executable()
    for attempt in range(tries):
        profile = png.with_name(f"{png.stem}_profile{attempt}")
        try:
            subprocess.run([exe, *FLAGS, f"--window-size={window[0]},{window[1]}", f"--virtual-time-budget={virtual_ms}", f"--user-data-dir={profile}",
                            f"--screenshot={png}", Path(page).as_uri()], capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            continue  # a hung browser: killed by subprocess.run; try again
        if png.exists():
            return png
    pytest.fail(f"chromium wrote no screenshot of {page} in {tries} tries")
