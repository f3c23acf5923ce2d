"""Scenarios: what to simulate, as a dataclass schema loaded from YAML.

Like Drake's ``examples/hardware_sim``: ``load_scenario(filename=...)`` reads a YAML
file with ``pydrake.common.yaml.yaml_load_typed`` into ``Scenario``; unknown keys and
wrong types are errors that name the file and the problem.  The table driver is a
tagged union, so one line swaps simulation for hardware::

    table: !SimTable {}                          # firmware core on the plant's table joint
    table: !SerialTable {url: /dev/ttyUSB0}      # a real (or emulated) table over serial
    table: !LcmTable {lcm_url: "udpm://239.255.76.67:7667?ttl=0"}   # through table-bridge

Units at this edge are the files': degrees, millimetres, Hz; ``Scenario`` converts.
"""


import dataclasses as dc
import math
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from scancell import units
from scancell.models import cell as C


@dc.dataclass
class SimTable:
    """The table firmware core (scancell.hardware.firmware) on the plant's table joint."""

    # Firmware loop rate (Hz); the plant steps at the same period.
    loop_hz: float = 1000.0


@dc.dataclass
class SerialTable:
    """A table over a serial line (pyserial URL: a device path, pty path, socket://...).
    The simulation is paced to the wall clock."""

    url: str = ""
    timeout_s: float = 0.5
    # How often the table position is read with `H` (Hz).
    poll_hz: float = 50.0


@dc.dataclass
class LcmTable:
    """A table behind `scancell table-bridge`, which owns the serial port and speaks LCM."""

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    channel_prefix: str = "SCANCELL_TABLE"
    # How often the bridge publishes the table status (Hz); informational here.
    status_hz: float = 50.0


TableDriver = typing.Union[SimTable, SerialTable, LcmTable]


@dc.dataclass
class PlannerConfig:
    """The online Ray Shooting planner and the table limits it plans within."""

    omega_max_deg_s: float = 30.0
    accel_max_deg_s2: float = 60.0
    lookahead: int = 45
    n_rays: int = 21


@dc.dataclass
class Scenario:
    """One scan of one workpiece, end to end."""

    workpiece: str = "cylinder"
    # A predefined pattern ("" = the one for the workpiece class) or a scan path file.
    pattern: str = ""
    path_file: str = ""
    dt_s: float = 0.2
    standoff_mm: float = 150.0
    # Only the first N locations (0 = all): short runs for tests and previews.
    max_locations: int = 0
    flags: str = "RIGHTY ABOVE NOFLIP"
    map_angles: int = 360
    planner: PlannerConfig = dc.field(default_factory=PlannerConfig)
    table: TableDriver = dc.field(default_factory=SimTable)
    # Probe acquisitions per second (the sync trigger to the table and arm latches).
    trigger_hz: float = 25.0
    # Simulated seconds (0 = the whole scan, plus pauses).
    duration_s: float = 0.0
    meshcat: bool = False
    # Table angle at the start (deg); empty = the brightest cell of location 0.
    start_angle_deg: typing.Optional[float] = None

    def check(self, source: str = "scenario") -> "Scenario":
        """Value checks the schema cannot express; ValueError naming the field."""
        def bad(field, why):
            raise ValueError(f"{source}: {field}: {why}")

        if self.workpiece not in C.WORKPIECES:
            bad("workpiece", f"unknown {self.workpiece!r}; choose one of {sorted(C.WORKPIECES)}")
        for name in ("dt_s", "trigger_hz", "standoff_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                bad(name, f"must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            bad("duration_s", f"must be >= 0, got {self.duration_s!r}")
        if self.max_locations < 0:
            bad("max_locations", "must be >= 0")
        if self.map_angles < 8:
            bad("map_angles", "must be >= 8")
        p = self.planner
        for name in ("omega_max_deg_s", "accel_max_deg_s2"):
            v = getattr(p, name)
            if not (math.isfinite(v) and v > 0):
                bad(f"planner.{name}", f"must be a finite number > 0, got {v!r}")
        if isinstance(self.table, SimTable):
            if not (math.isfinite(self.table.loop_hz) and self.table.loop_hz >= 100):
                bad("table.loop_hz", f"must be >= 100 Hz, got {self.table.loop_hz!r}")
            period = 1.0 / self.table.loop_hz
            ratio = (1.0 / self.trigger_hz) / period
            if abs(ratio - round(ratio)) > 1e-9:
                bad("trigger_hz", "the trigger period must be a whole number of firmware ticks")
        elif isinstance(self.table, SerialTable):
            if not self.table.url:
                bad("table.url", "a !SerialTable needs a url (device path, pty path or socket://host:port)")
        if self.start_angle_deg is not None and not math.isfinite(self.start_angle_deg):
            bad("start_angle_deg", "must be finite")
        from scancell.planning.kinematics import ConfigFlags

        try:
            ConfigFlags.parse(self.flags)
        except ValueError as err:
            bad("flags", str(err))
        return self

    # -- SI views ------------------------------------------------------------------------
    @property
    def standoff(self) -> float:
        return units.mm_to_m(self.standoff_mm)

    @property
    def omega_max(self) -> float:
        return units.deg_to_rad(self.planner.omega_max_deg_s)

    @property
    def accel_max(self) -> float:
        return units.deg_to_rad(self.planner.accel_max_deg_s2)

    @property
    def start_angle(self) -> typing.Optional[float]:
        return None if self.start_angle_deg is None else units.deg_to_rad(self.start_angle_deg)


def load_scenario(filename=None, data: typing.Optional[str] = None) -> Scenario:
    """A Scenario from a YAML file (or text); errors name the file and the problem."""
    source = str(filename) if filename is not None else "<scenario text>"
    if filename is not None and not Path(filename).is_file():
        raise ValueError(f"{source}: no such scenario file")
    try:
        if filename is not None:
            scenario = yaml_load_typed(schema=Scenario, filename=str(filename), defaults=Scenario())
        else:
            scenario = yaml_load_typed(schema=Scenario, data=data or "{}", defaults=Scenario())
    except (RuntimeError, ValueError, TypeError, AssertionError) as err:
        # yaml_load_typed names the field for unknown keys, not for wrong types.
        raise ValueError(f"{source}: {type(err).__name__ if not str(err) else ''}{err} "
                         f"(check the field types against scancell.diagrams.scenario.Scenario)") from None
    return scenario.check(source)
