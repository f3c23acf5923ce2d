"""Scenarios: what to simulate, as a dataclass schema loaded from YAML.

Shaped like Drake's ``examples/hardware_sim``: one file (``scenarios/scancell.yaml``)
holds named scenarios, each stating only what differs from this schema's defaults;
``load_scenario(filename=..., scenario_name=..., scenario_text=...)`` reads one with
``pydrake.common.yaml.yaml_load_typed`` and merges a YAML/JSON fragment on top (the
command line's ``--scenario-text``, and the sugar flags such as ``--max-locations``,
go through the same path and the same checks).  Driver choices are tagged unions, so
one line swaps simulation for hardware::

    table: !SimTable {}                          # firmware core on the plant's table joint
    table: !SerialTable {url: /dev/ttyUSB0}      # a real (or emulated) table over serial
    table: !LcmTable {lcm_bus: table}            # through `scancell table-bridge`

Drake's own config structs are used where Drake has one: ``plant_config``
(``MultibodyPlantConfig``), ``visualization`` (``VisualizationConfig``) and
``lcm_buses`` (``DrakeLcmParams`` by bus name, wired with ``ApplyLcmBusConfig``).

Units at this edge are the files': degrees, millimetres, Hz; ``Scenario`` converts
(through ``scancell.units``).  Every error names the file, the scenario and the field.
"""



import dataclasses as dc
import math
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcmParams
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.visualization import VisualizationConfig

from scancell import limits, units
from scancell.hardware.table_params import DEFAULT_PARAMS as TABLE
from scancell.models import cell as C
from scancell.planning.kinematics import DEFAULT_FLAGS

# Bounds on what one scan can take, checked before anything is allocated: the sizes
# come from scancell.limits (raised there with $SCANCELL_<NAME> on a bigger machine).
MAX_DURATION_S = 24 * 3600.0
DT_RANGE_S = (0.01, 10.0)
# The probe measures 100-200 mm from its window (the stand-off of a location).
STANDOFF_RANGE_MM = (100.0, 200.0)

# The default LCM URL of the table bus: multicast on this host's loopback; docs/drivers.md
# says what keeps it there.
DEFAULT_TABLE_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"
# The visualization bus publishes nowhere (Meshcat is fed in-process).
NULL_LCM_URL = "memq://null"


@dc.dataclass
class SimTable:
    """The table firmware on the plant's table joint."""

    # Firmware loop rate (Hz).
    loop_hz: float = 1000.0
    # Which firmware: "python" (the firmware core, scancell.hardware.firmware) or
    # "avr" (the AVR C firmware run in simavr, in lockstep with the simulation).
    firmware: str = "python"


@dc.dataclass
class SerialTable:
    """A table over a serial line (pyserial URL: a device path, pty path, socket://...).
    The simulation is paced to the wall clock."""

    url: str = ""
    timeout_s: float = 0.5
    # How often the table position is read with `H` (Hz).
    poll_hz: float = 50.0
    # Line speed (8N1); the table firmware's documented default (docs/protocol.md).
    baudrate: int = 115200


@dc.dataclass
class LcmTable:
    """A table behind `scancell table-bridge`, which owns the serial port and speaks LCM."""

    # The name of a bus in Scenario.lcm_buses.
    lcm_bus: str = "table"
    channel_prefix: str = "SCANCELL_TABLE"
    # How often the bridge publishes the table status (Hz); informational here.
    status_hz: float = 50.0
    # No new status for this long (s, simulated = wall time) stops the run: the bridge
    # died or starves.  Raise it on a heavily loaded host; a live bridge sends one every
    # 1/status_hz.
    stale_after_s: float = 1.0


TableDriver = typing.Union[SimTable, SerialTable, LcmTable]


@dc.dataclass
class RayShooting:
    """The paper's online planner: rays of constant acceleration, p steps ahead.
    ``terminal_value`` (an option, not the paper's): price where each ray ends by the
    backward DP's cost-to-go on a coarse lattice (``value_speed_steps`` speed steps),
    and pause where that says a pause is cheaper; it lowers Ray Shooting's gap to the
    optimum most of the options measured (docs/planners.md; there with lookahead 15)."""

    lookahead: int = 45
    n_rays: int = 21
    terminal_value: bool = False
    value_speed_steps: int = 10

    def params(self):
        from scancell.planning.ray_shooting import RayShootingParams

        return RayShootingParams(lookahead=self.lookahead, n_rays=self.n_rays, terminal_value=self.terminal_value,
                                 value_speed_steps=self.value_speed_steps)


from scancell.diagrams.policy_planner_system import OptimalPolicy  # noqa: E402  (the policy's config)

Planner = typing.Union[RayShooting, OptimalPolicy]


@dc.dataclass
class SinglePath:
    """One scan path: the scenario's ``path_file``, else its ``pattern`` (empty = the
    workpiece's own predefined pattern)."""


@dc.dataclass
class WholePart:
    """The whole part: the passes ``scanning.passes.propose_passes`` gives for the
    workpiece (cylinder: a low band, a helix on the side, a raster over the top; ...),
    joined by transfer motions into one path, mapped and planned as one; then up to
    ``adaptive_rounds`` adaptive rounds through the simulation (``scancell scan``)."""

    # Location spacing along a pass (mm).  The simulation takes profiles at the
    # trigger's rate between locations too (5 per 6 mm at 0.2 s a location and 25 Hz);
    # a kinematic scan (one profile per location) uses at most 3 mm.
    step_mm: float = 6.0
    adaptive_rounds: int = 0


# What one scan covers: one path, or the whole part in passes.
ScanPlanConfig = typing.Union[SinglePath, WholePart]
# The range of WholePart.step_mm (mm): below twice the coverage radius is the useful
# end for a kinematic scan; above 50 mm a pass has too few locations to plan.
STEP_RANGE_MM = (0.5, 50.0)
MAX_ADAPTIVE_ROUNDS = 20


@dc.dataclass
class TableLimitsConfig:
    """The table limits the planner plans within (within the table's own)."""

    omega_max_deg_s: float = 30.0
    accel_max_deg_s2: float = 60.0


@dc.dataclass
class LayoutConfig:
    """Where the table stands in the cell (arm base frame W, mm) and how the part sits
    on it (its centre in the table_top frame, its turn about the table axis)."""

    table_xy_mm: typing.List[float] = dc.field(
        default_factory=lambda: [units.m_to_mm(v) for v in C.DEFAULT_LAYOUT.table_xy])
    table_top_z_mm: float = units.m_to_mm(C.DEFAULT_LAYOUT.table_top_z)
    table_radius_mm: float = units.m_to_mm(C.DEFAULT_LAYOUT.table_radius)
    part_xy_mm: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    part_yaw_deg: float = 0.0

    def cell_layout(self) -> C.CellLayout:
        return dc.replace(C.DEFAULT_LAYOUT, table_xy=tuple(units.mm_to_m(v) for v in self.table_xy_mm),
                          table_top_z=units.mm_to_m(self.table_top_z_mm),
                          table_radius=units.mm_to_m(self.table_radius_mm),
                          part_xy=tuple(units.mm_to_m(v) for v in self.part_xy_mm),
                          part_yaw=units.deg_to_rad(self.part_yaw_deg))


def _default_plant_config() -> MultibodyPlantConfig:
    # TAMSI: ~3x cheaper per step than SAP here, and nothing in the cell is meant to
    # touch (clearance is checked on the logged trajectory instead).  Unsampled output
    # ports: the probe's render (geometry poses) and the trigger's latch (state) then
    # see the same instant; sampled, they are a step apart, and a moving probe's cloud
    # is off by the distance it moves in 1 ms (block walls: latched RMS 115 um, max
    # 1.9 mm, against 37 um / 0.13 mm unsampled -- the kinematic scan's figure).
    return MultibodyPlantConfig(time_step=0.001, discrete_contact_approximation="tamsi",
                                use_sampled_output_ports=False)


def _default_visualization() -> VisualizationConfig:
    # Illustration only, at 30 Hz, into the in-process Meshcat (when one is served).
    return VisualizationConfig(lcm_bus="default", publish_period=1 / 30, publish_proximity=False,
                               publish_contacts=False, publish_inertia=False, enable_meshcat_creation=False)


def _default_lcm_buses() -> dict:
    return {"default": DrakeLcmParams(lcm_url=NULL_LCM_URL), "table": DrakeLcmParams(lcm_url=DEFAULT_TABLE_LCM_URL)}


@dc.dataclass
class Scenario:
    """One scan of one workpiece, end to end."""

    workpiece: str = "cylinder"
    # What the scan covers: !SinglePath {} (the pattern or path file below) or
    # !WholePart {step_mm, adaptive_rounds} (the workpiece's passes joined by transfers).
    scan_plan: ScanPlanConfig = dc.field(default_factory=SinglePath)
    # A predefined pattern ("" = the one for the workpiece class) or a scan path file
    # (a !SinglePath scan plan only).
    pattern: str = ""
    path_file: str = ""
    dt_s: float = 0.2
    standoff_mm: float = 150.0
    # Only the first N locations (0 = all): short runs for tests and previews.
    max_locations: int = 0
    flags: str = DEFAULT_FLAGS
    map_angles: int = 360
    layout: LayoutConfig = dc.field(default_factory=LayoutConfig)
    limits: TableLimitsConfig = dc.field(default_factory=TableLimitsConfig)
    planner: Planner = dc.field(default_factory=RayShooting)
    table: TableDriver = dc.field(default_factory=SimTable)
    # Probe acquisitions per second (the sync trigger to the table and arm latches).
    trigger_hz: float = 25.0
    # Simulated seconds (0 = the whole scan, plus pauses).
    duration_s: float = 0.0
    # Table angle at the start (deg); empty = the brightest cell of location 0.
    start_angle_deg: typing.Optional[float] = None
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    visualization: VisualizationConfig = dc.field(default_factory=_default_visualization)
    lcm_buses: typing.Mapping[str, typing.Optional[DrakeLcmParams]] = dc.field(default_factory=_default_lcm_buses)

    def check(self, source: str = "scenario") -> "Scenario":
        """Value checks the schema cannot express; ValueError naming the field."""
        def bad(field, why):
            raise ValueError(f"{source}: {field}: {why}")

        def finite_in(field, v, lo, hi, lo_open=False):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
                bad(field, f"must be a finite number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")

        if self.workpiece not in C.WORKPIECES:
            bad("workpiece", f"unknown {self.workpiece!r}; choose one of {sorted(C.WORKPIECES)}")
        if isinstance(self.scan_plan, WholePart):
            finite_in("scan_plan.step_mm", self.scan_plan.step_mm, *STEP_RANGE_MM)
            rounds = self.scan_plan.adaptive_rounds
            if not (isinstance(rounds, int) and 0 <= rounds <= MAX_ADAPTIVE_ROUNDS):
                bad("scan_plan.adaptive_rounds", f"must be a whole number in [0, {MAX_ADAPTIVE_ROUNDS}], got {rounds!r}")
            for name in ("pattern", "path_file"):
                if getattr(self, name):
                    bad(name, f"{getattr(self, name)!r} names one path, but scan_plan is !WholePart (the workpiece's "
                              "own passes); use scan_plan: !SinglePath {} for one path")
        finite_in("dt_s", self.dt_s, *DT_RANGE_S)
        finite_in("standoff_mm", self.standoff_mm, *STANDOFF_RANGE_MM)
        finite_in("duration_s", self.duration_s, 0.0, MAX_DURATION_S)
        max_locations = int(limits.limit("MAX_SCAN_LOCATIONS", limits.MAX_SCAN_LOCATIONS))
        if not (0 <= self.max_locations <= max_locations):
            bad("max_locations", f"must be in [0, {max_locations}] (0 = all), got {self.max_locations}")
        max_angles = int(limits.limit("MAX_MAP_ANGLES", limits.MAX_MAP_ANGLES))
        if not (8 <= self.map_angles <= max_angles):
            bad("map_angles", f"must be in [8, {max_angles}], got {self.map_angles} ({limits.how_to_raise('MAX_MAP_ANGLES')})")
        ctrl = TABLE.controller
        # The planner's limits must be ones the table accepts (it answers E3 above its own).
        finite_in("limits.omega_max_deg_s", self.limits.omega_max_deg_s, 0.0, ctrl.max_speed_deg_s, lo_open=True)
        finite_in("limits.accel_max_deg_s2", self.limits.accel_max_deg_s2, 0.0, ctrl.max_accel_deg_s2, lo_open=True)
        if isinstance(self.planner, RayShooting):
            if not (1 <= self.planner.lookahead <= 10_000):
                bad("planner.lookahead", f"must be in [1, 10000], got {self.planner.lookahead}")
            if not (3 <= self.planner.n_rays <= 1001):
                bad("planner.n_rays", f"must be in [3, 1001], got {self.planner.n_rays}")
            if not (2 <= self.planner.value_speed_steps <= 100):
                bad("planner.value_speed_steps", f"must be in [2, 100], got {self.planner.value_speed_steps}")
        if isinstance(self.planner, OptimalPolicy):
            for field_name, why in self.planner.problems():
                bad(field_name, why)
        finite_in("plant_config.time_step", self.plant_config.time_step, 1e-5, 0.01)
        lay = self.layout
        if len(lay.table_xy_mm) != 2:
            bad("layout.table_xy_mm", f"must be two numbers [x, y], got {lay.table_xy_mm!r}")
        for i, v in enumerate(lay.table_xy_mm):
            finite_in(f"layout.table_xy_mm[{i}]", v, -2000.0, 2000.0)
        finite_in("layout.table_top_z_mm", lay.table_top_z_mm, -1000.0, 2000.0)
        finite_in("layout.table_radius_mm", lay.table_radius_mm, 10.0, 1000.0)
        if len(lay.part_xy_mm) != 2:
            bad("layout.part_xy_mm", f"must be two numbers [x, y], got {lay.part_xy_mm!r}")
        for i, v in enumerate(lay.part_xy_mm):
            finite_in(f"layout.part_xy_mm[{i}]", v, -1000.0, 1000.0)
        finite_in("layout.part_yaw_deg", lay.part_yaw_deg, -360.0, 360.0)
        try:
            lay.cell_layout()
        except ValueError as err:
            bad("layout", str(err))
        finite_in("trigger_hz", self.trigger_hz, 0.0, 1000.0, lo_open=True)
        t = self.table
        if isinstance(t, SimTable):
            # At least the plant's rate class (100 Hz), at most what the firmware core takes.
            finite_in("table.loop_hz", t.loop_hz, 100.0, limits.LOOP_HZ_RANGE[1])
            if t.firmware not in ("python", "avr"):
                bad("table.firmware", f"must be 'python' or 'avr', got {t.firmware!r}")
            ratio = t.loop_hz / self.trigger_hz
            if abs(ratio - round(ratio)) > 1e-9:
                bad("trigger_hz", f"the trigger period must be a whole number of firmware ticks "
                                  f"({t.loop_hz:g} Hz / {self.trigger_hz:g} Hz = {ratio:g})")
        elif isinstance(t, SerialTable):
            if not t.url:
                bad("table.url", "a !SerialTable needs a url (device path, pty path or socket://host:port)")
            finite_in("table.timeout_s", t.timeout_s, 0.0, 60.0, lo_open=True)
            finite_in("table.poll_hz", t.poll_hz, 1.0, 1000.0)
            if t.baudrate not in (9600, 19200, 38400, 57600, 115200, 230400, 250000, 500000, 1000000):
                bad("table.baudrate", f"must be a standard rate (9600 ... 1000000), got {t.baudrate}")
        elif isinstance(t, LcmTable):
            if t.lcm_bus not in self.lcm_buses:
                bad("table.lcm_bus", f"no bus {t.lcm_bus!r} in lcm_buses (have {sorted(self.lcm_buses)})")
            finite_in("table.status_hz", t.status_hz, 1.0, 1000.0)
            finite_in("table.stale_after_s", t.stale_after_s, 0.0, 60.0, lo_open=True)
            if t.stale_after_s * t.status_hz < 2.0:
                bad("table.stale_after_s", f"must cover at least two status periods (2 / status_hz = "
                                           f"{2.0 / t.status_hz:g} s), got {t.stale_after_s!r}")
        if self.start_angle_deg is not None:
            finite_in("start_angle_deg", self.start_angle_deg, -1e5, 1e5)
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
        return units.deg_to_rad(self.limits.omega_max_deg_s)

    @property
    def accel_max(self) -> float:
        return units.deg_to_rad(self.limits.accel_max_deg_s2)

    @property
    def table_limits(self):
        """The planner's limits as a ``TableLimits`` (SI)."""
        from scancell.planning.table_trajectory import TableLimits

        return TableLimits(omega_max=self.omega_max, accel_max=self.accel_max)

    @property
    def whole_part(self) -> bool:
        """The scan covers the whole part in passes (``scan_plan: !WholePart``)."""
        return isinstance(self.scan_plan, WholePart)

    @property
    def start_angle(self) -> typing.Optional[float]:
        return None if self.start_angle_deg is None else units.deg_to_rad(self.start_angle_deg)

    @property
    def cell_layout(self) -> C.CellLayout:
        return self.layout.cell_layout()


# ------------------------------------------------------------------------------ loading


def default_scenario_file() -> Path:
    """The named scenarios shipped with the package (``scenarios/scancell.yaml``)."""
    from scancell.resources import scenario_file

    return scenario_file("scancell.yaml")


def _strict_yaml(text: str, source: str):
    """Parse ``text`` with PyYAML first: a syntax error or a duplicate key becomes one
    line naming the file, the line and the problem (yaml_load_typed would print a
    traceback, or silently keep the last of two keys)."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def any_tag(loader, suffix, node):
        if isinstance(node, yaml.MappingNode):
            return loader.construct_mapping(node)
        if isinstance(node, yaml.SequenceNode):
            return loader.construct_sequence(node)
        return loader.construct_scalar(node)

    def no_duplicates(loader, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in seen:
                raise ValueError(f"{source}: line {key_node.start_mark.line + 1}: duplicate key {key!r} "
                                 f"(first at line {seen[key] + 1})")
            seen[key] = key_node.start_mark.line
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    Loader.add_multi_constructor("!", any_tag)
    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, no_duplicates)
    Loader.construct_mapping = no_duplicates
    try:
        return yaml.load(text, Loader=Loader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ValueError(f"{source}: {where}YAML syntax error: {problem}") from None


def _field_types(schema):
    return {f.name: f.type for f in dc.fields(schema)} if dc.is_dataclass(schema) else {}


def _explain_type_error(schema, raw, prefix=""):
    """The dotted name of the first field whose YAML value has the wrong type, and why."""
    hints = typing.get_type_hints(schema) if dc.is_dataclass(schema) else {}
    if not isinstance(raw, dict):
        return None
    for key, value in raw.items():
        if key not in hints:
            continue
        hint = hints[key]
        name = f"{prefix}{key}"
        origin = typing.get_origin(hint)
        args = typing.get_args(hint)
        if origin is typing.Union:
            opts = [a for a in args if a is not type(None)]
            if value is None and type(None) in args:
                continue
            if len(opts) == 1:
                hint, origin, args = opts[0], typing.get_origin(opts[0]), typing.get_args(opts[0])
            else:
                for opt in opts:
                    found = _explain_type_error(opt, value, name + ".") if dc.is_dataclass(opt) else None
                    if found:
                        return found
                continue
        if dc.is_dataclass(hint):
            found = _explain_type_error(hint, value, name + ".")
            if found:
                return found
            continue
        if hint in (float, int):
            try:
                if isinstance(value, bool) or isinstance(value, (list, dict)):
                    raise ValueError
                hint(value) if hint is float else int(str(value), 10)
            except (TypeError, ValueError):
                return f"{name}: expected {'a number' if hint is float else 'a whole number'}, got {value!r}"
        elif hint is str and isinstance(value, (list, dict)):
            return f"{name}: expected text, got {value!r}"
        elif origin in (list, typing.List) and not isinstance(value, list):
            return f"{name}: expected a list, got {value!r}"
    return None


def _load(schema_defaults: Scenario, source: str, data: str, child_name: str | None = None) -> Scenario:
    raw = _strict_yaml(data, source)
    if child_name is not None:
        if not isinstance(raw, dict) or child_name not in raw:
            have = sorted(raw) if isinstance(raw, dict) else []
            raise ValueError(f"{source}: no scenario named {child_name!r} (have {', '.join(have) or 'none'})")
        raw_child = raw[child_name]
    else:
        raw_child = raw
    if raw_child is not None and not isinstance(raw_child, dict):
        raise ValueError(f"{source}: a scenario must be a mapping of fields, got {raw_child!r}")
    try:
        return yaml_load_typed(schema=Scenario, data=data if data.strip() else "{}", child_name=child_name,
                               defaults=schema_defaults)
    except (RuntimeError, ValueError, TypeError, AssertionError) as err:
        why = _explain_type_error(Scenario, raw_child or {})
        msg = why or (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(f"{source}: {msg}") from None


def load_scenario(filename=None, scenario_name: str | None = None, scenario_text: str | None = None,
                  data: str | None = None, source: str | None = None) -> Scenario:
    """A checked Scenario.

    - ``filename`` + ``scenario_name``: one named scenario of a file of them (like
      ``scenarios/scancell.yaml``); ``filename`` alone: a one-scenario file;
      ``scenario_name`` alone: the packaged ``scancell.yaml``.
    - ``data``: the scenario's YAML text instead of a file.
    - ``scenario_text``: a YAML/JSON fragment merged on top (``{max_locations: 40}``).
    Errors name the file, the scenario and the field.
    """
    if filename is None and scenario_name is not None and data is None:
        filename = default_scenario_file()
    scenario = Scenario()
    source = source or "<scenario text>"
    if filename is not None:
        path = Path(filename)
        source = str(path) + (f" [{scenario_name}]" if scenario_name else "")
        if not path.is_file():
            raise ValueError(f"{path}: no such scenario file")
        try:
            text = path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: cannot read scenario file ({err})") from None
        scenario = _load(scenario, source, text, scenario_name)
    elif data is not None:
        scenario = _load(scenario, source, data, scenario_name)
    if scenario_text:
        scenario.check(source)  # the base must be valid on its own
        source = f"{source} + --scenario-text"
        scenario = _load(scenario, source, scenario_text)
    return scenario.check(source)


def scenario_names(filename=None) -> list:
    """The scenario names of a file of named scenarios (default: the packaged one)."""
    path = Path(filename) if filename is not None else default_scenario_file()
    raw = _strict_yaml(path.read_text(encoding="utf-8-sig"), str(path))
    return sorted(raw) if isinstance(raw, dict) else []


def scenario_to_yaml(scenario: Scenario) -> str:
    """The scenario as YAML that ``load_scenario`` reads back to an equal Scenario."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)
