"""Files that ship inside the package (package data), found through importlib.resources.

The scenario files live in ``scenarios/`` of the source tree and are installed as the
package ``scancell.scenarios`` (``pyproject.toml``: package-dir + package-data), so
they are found the same way from a clone, an editable install and a wheel: never from
a path built out of ``__file__``.

    from scancell import resources
    path = resources.scenario_file("scancell.yaml")       # a real file path
    resources.find_scenario_file("scenarios/scancell.yaml")  # a user's path or a packaged name
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

SCENARIOS_PACKAGE = "scancell.scenarios"
SCENARIO_SUFFIXES = (".yaml", ".yml")


def scenarios_dir():
    """The packaged scenarios folder (an importlib.resources Traversable)."""
    return importlib.resources.files(SCENARIOS_PACKAGE)


def scenario_names() -> list[str]:
    """File names of the packaged scenario files, sorted."""
    return sorted(p.name for p in scenarios_dir().iterdir() if p.name.endswith(SCENARIO_SUFFIXES))


def scenario_file(name: str) -> Path:
    """The path of the packaged scenario file ``name`` (e.g. "scancell.yaml").

    Wheels and editable installs keep package data as plain files, so this is a real
    path; a zipped install is refused with a clear error rather than extracted to a
    temporary file that would vanish.  ValueError naming the file and listing the
    packaged ones if there is no such file."""
    entry = scenarios_dir() / name
    if not entry.is_file():
        raise ValueError(f"{name}: no such packaged scenario file; packaged: {', '.join(scenario_names()) or 'none'}")
    path = Path(str(entry))
    if not path.is_file():  # pragma: no cover - only for zip imports
        raise ValueError(f"{name}: the scancell package is not installed as plain files ({entry})")
    return path


def find_scenario_file(arg: str | Path) -> Path:
    """A scenario file named on the command line: an existing path as given, else a
    packaged file of that name (``scenarios/x.yaml`` and ``x.yaml`` both find the
    packaged ``x.yaml``).  ValueError naming the argument otherwise."""
    path = Path(arg)
    if path.is_file():
        return path
    if path.name in scenario_names() and (len(path.parts) == 1 or path.parent.name == "scenarios"):
        return scenario_file(path.name)
    raise ValueError(f"{arg}: no such scenario file (not a file here, nor a packaged scenario: "
                     f"{', '.join(scenario_names()) or 'none'})")
