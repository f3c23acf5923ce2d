"""Files shipped inside the package, found through ``importlib.resources`` (never
from ``__file__`` paths, so an installed wheel finds them as a checkout does).

The scenario files live in ``scenarios/`` of the source tree and are installed as the
package ``scancell.scenarios`` (``pyproject.toml``: package-dir + package-data).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SCENARIOS_PACKAGE = "scancell.scenarios"
SCENARIO_FILE = "scancell.yaml"
SCENARIO_SUFFIXES = (".yaml", ".yml")


def scenarios_dir():
    """The packaged scenarios folder (an importlib.resources Traversable)."""
    return resources.files(SCENARIOS_PACKAGE)


def scenario_names() -> list[str]:
    """File names of the packaged scenario files, sorted."""
    return sorted(p.name for p in scenarios_dir().iterdir() if p.name.endswith(SCENARIO_SUFFIXES))


def scenario_file(name: str = SCENARIO_FILE) -> Path:
    """The path of a packaged scenario file (default: the named scenarios,
    ``scenarios/scancell.yaml`` in a checkout).  Wheels and editable installs keep
    package data as plain files, so this is a real path.  ValueError naming the file
    and listing the packaged ones if there is no such file."""
    entry = scenarios_dir().joinpath(name)
    if not entry.is_file():
        raise ValueError(f"{name}: no such packaged scenario file; packaged: {', '.join(scenario_names()) or 'none'}")
    return Path(str(entry))
