"""The package as a user installs it: a wheel in a fresh venv, run from elsewhere.

Offline: the wheel is built from this tree (pip's build isolation takes setuptools from
the configured index / wheel cache), installed with ``--no-deps`` into a scratch venv
whose dependencies come from this test venv's site-packages through a ``.pth`` file
(the scratch venv's own site-packages comes first, so ``scancell`` is the wheel's, not
this tree's editable install).
"""

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, timeout=300, env=None):
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp / "dist"), str(ROOT)], cwd=tmp)
    (wheel,) = (tmp / "dist").glob("scancell-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp).stdout.strip())
    # This venv's pip installs into the scratch venv (pip >= 22.3: --python).
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)],
         cwd=tmp)
    (site / "test_venv_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp / "elsewhere"  # not the source tree: nothing may be found from the cwd
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return py, venv / "bin" / "scancell", site, work, env


def test_the_wheel_is_the_one_imported_and_ships_the_scenarios(installed):
    py, _, site, work, env = installed
    out = _run([str(py), "-c", (
        "import json, scancell, scancell.models.loader as L; from scancell import resources as R;"
        "print(json.dumps({'pkg': scancell.__file__, 'urdf': str(L.MODELS_DIR / 'scan_cell.urdf'),"
        "'names': R.scenario_names(), 'default': str(R.scenario_file())}))")], cwd=work, env=env)
    info = json.loads(out.stdout)
    for key in ("pkg", "urdf", "default"):
        assert Path(info[key]).is_relative_to(site), (key, info[key])
        assert Path(info[key]).is_file()
    assert "scancell.yaml" in info["names"]


def test_the_installed_command_line_runs_a_short_scan_from_a_packaged_scenario(installed):
    py, scancell, site, work, env = installed
    r = _run([str(scancell), "ik", "--", "-100", "0", "200", "0", "180", "0"], cwd=work, env=env)
    assert "RIGHTY" in r.stdout
    # The packaged named scenarios, found without a path (the wheel's package data).
    r = _run([str(scancell), "simulate", "--scenario-name", "Default", "--max-locations", "6", "--no-check",
              "--quiet", "--out", str(work / "sim")], cwd=work, env=env)
    assert "scan completed" in r.stdout or "completed" in r.stdout, r.stdout
    assert (work / "sim").is_dir() and any((work / "sim").iterdir())
