"""The scanning package is a pure core: importing it (and each module) loads no Drake."""

import subprocess
import sys


def test_scanning_package_imports_without_pydrake():
    code = ("import sys, scancell.scanning, scancell.scanning.alignment, scancell.scanning.point_cloud, "
            "scancell.scanning.evaluation, scancell.scanning.adaptive\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'pydrake')\n"
            "assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
