"""Files shipped inside the package, found through ``importlib.resources`` (never
from ``__file__`` paths, so an installed wheel finds them as a checkout does)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SCENARIO_FILE = "scancell.yaml"


def scenario_file() -> Path:
    """The packaged named scenarios (``scenarios/scancell.yaml`` in a checkout)."""
    return Path(str(resources.files("scancell.scenarios").joinpath(SCENARIO_FILE)))
