"""Cell design: score table placements and part setups over a part catalogue.

A **setup** is one cell design: the table position (x, y of its axis, the height of
its top, in the arm base frame W) and how the part sits on it (``part_yaw`` about the
table axis, ``part_offset`` from the table centre along the table's x axis at angle
0).  ``Setup.layout()`` is the ``CellLayout`` that the URDF generator, the plant, the
configuration map and the simulation all read, so the swept cell is the cell that
gets simulated.

A **task** is (setup, workpiece, pattern): build the scan path (in the part frame,
placed on the table by the setup), its configuration map on that cell, plan it with
the exact optimum (``plan_optimal``) and with Ray Shooting (``plan_ray_shooting``),
and score it (``evaluate_task``):

- ``free_fraction``: share of map cells that are not black;
- ``n_blocked``: locations black at every table angle (no plan can scan them; the
  task is then infeasible and is not planned);
- ``rs_cost``, ``rs_pauses``, ``rs_black``: the Ray Shooting plan's Eq. 7 cost
  (``cost.path_cost``, pauses priced by ``CostWeights.c_pause``), its pauses and its
  locations on black;
- ``opt_cost``: the optimum's cost (NaN where no pause-free plan exists);
- ``min_clearance_mm``: the smallest SceneGraph signed distance between the cell's
  collision geometries along the Ray Shooting plan (capped at ``CLEARANCE_CAP``);
- ``joint_margin_deg``: the smallest distance of any arm joint to its limit along it.

A setup's scores sum (cost, pauses) or take the worst (clearance, margin) over its
tasks; setups are ranked by (blocked locations, locations on black, total cost,
-clearance) -- ``rank_setups``.  Pure numpy except ``evaluate_task``, which uses the
``CollisionChecker`` it is given (Drake); the engine (``layout_engine``) owns the
checkers and the distribution.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from scancell import units
from scancell.models import cell as C

# Clearance is measured up to this distance (m): a setup farther than this from any
# contact along the whole plan scores the cap.
CLEARANCE_CAP = 0.100
# Fields of a task record that describe the run, not the result (left out when two
# runs of a study are compared).
RUN_FIELDS = ("time_map_s", "time_plan_s", "time_task_s", "cpu_task_s", "worker", "checker_reused")


@dataclass(frozen=True)
class StudyConfig:
    """What every task of a study shares (SI units).  ``max_locations`` > 0 keeps the
    first N locations of each path (quick studies and tests)."""

    n_angles: int = 72
    dt: float = 0.2
    standoff: float = 0.150
    max_locations: int = 0
    flags: str = "RIGHTY ABOVE NOFLIP"
    clearance_margin: float = 0.020
    optimal: bool = True

    def __post_init__(self):
        if not (isinstance(self.n_angles, (int, np.integer)) and self.n_angles >= 8):
            raise ValueError(f"n_angles must be an integer >= 8, got {self.n_angles!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0 s, got {self.dt!r}")
        if self.max_locations < 0 or self.max_locations == 1:
            raise ValueError(f"max_locations must be 0 (all) or >= 2, got {self.max_locations!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Setup:
    """One cell design (SI: metres, radians)."""

    table_x: float = C.DEFAULT_LAYOUT.table_xy[0]
    table_y: float = C.DEFAULT_LAYOUT.table_xy[1]
    table_z: float = C.DEFAULT_LAYOUT.table_top_z
    part_yaw: float = 0.0
    part_offset: float = 0.0

    def layout(self, base: C.CellLayout = C.DEFAULT_LAYOUT) -> C.CellLayout:
        return replace(base, table_xy=(float(self.table_x), float(self.table_y)), table_top_z=float(self.table_z),
                       part_xy=(float(self.part_offset), 0.0), part_yaw=float(self.part_yaw))

    @property
    def key(self) -> str:
        """A stable name: mm and degrees, rounded to 1e-6."""
        mm = lambda v: f"{units.m_to_mm(v):.6f}".rstrip("0").rstrip(".")  # noqa: E731
        deg = f"{units.rad_to_deg(self.part_yaw):.6f}".rstrip("0").rstrip(".")
        return f"x{mm(self.table_x)}_y{mm(self.table_y)}_z{mm(self.table_z)}_yaw{deg}_off{mm(self.part_offset)}"

    def to_edge(self) -> dict:
        """The setup in file units (mm, degrees)."""
        return {"table_x_mm": float(units.m_to_mm(self.table_x)), "table_y_mm": float(units.m_to_mm(self.table_y)),
                "table_z_mm": float(units.m_to_mm(self.table_z)),
                "part_yaw_deg": float(units.rad_to_deg(self.part_yaw)),
                "part_offset_mm": float(units.m_to_mm(self.part_offset))}

    @classmethod
    def from_edge(cls, d: dict) -> "Setup":
        return cls(table_x=units.mm_to_m(d["table_x_mm"]), table_y=units.mm_to_m(d["table_y_mm"]),
                   table_z=units.mm_to_m(d["table_z_mm"]), part_yaw=units.deg_to_rad(d["part_yaw_deg"]),
                   part_offset=units.mm_to_m(d["part_offset_mm"]))


@dataclass(frozen=True)
class Task:
    setup: Setup
    workpiece: str
    pattern: str

    @property
    def key(self) -> str:
        return f"{self.setup.key}|{self.workpiece}|{self.pattern}"

    @property
    def engine_key(self) -> str:
        """A short unique name for the engine (Dask keys)."""
        return "layout-task-" + hashlib.sha1(self.key.encode()).hexdigest()[:20]


# -- the sweep --------------------------------------------------------------------------
def grid_setups(table_x, table_y, table_z, part_yaw=(0.0,), part_offset=(0.0,)) -> list[Setup]:
    """Every combination of the given values (SI), in a fixed order."""
    return [Setup(float(x), float(y), float(z), float(a), float(o))
            for x in table_x for y in table_y for z in table_z for a in part_yaw for o in part_offset]


def lhs_setups(n: int, ranges: dict, seed: int = 0) -> list[Setup]:
    """``n`` setups from a Latin hypercube (scipy.stats.qmc) over ``ranges``:
    {field: (lo, hi)} for the Setup fields; a field with lo == hi (or absent) is
    fixed.  Seeded: the same arguments give the same setups."""
    from scipy.stats import qmc

    if n < 1:
        raise ValueError(f"the Latin hypercube needs n >= 1 samples, got {n}")
    names = ("table_x", "table_y", "table_z", "part_yaw", "part_offset")
    default = Setup()
    lo = np.array([ranges.get(k, (getattr(default, k),) * 2)[0] for k in names], dtype=float)
    hi = np.array([ranges.get(k, (getattr(default, k),) * 2)[1] for k in names], dtype=float)
    if np.any(hi < lo):
        bad = [k for k, a, b in zip(names, lo, hi) if b < a]
        raise ValueError(f"Latin hypercube range with max < min for {', '.join(bad)}")
    free = hi > lo
    X = np.tile(lo, (n, 1))
    if free.any():
        u = qmc.LatinHypercube(d=int(free.sum()), seed=seed).random(n)
        X[:, free] = lo[free] + u * (hi[free] - lo[free])
    return [Setup(*map(float, row)) for row in X]


def make_tasks(setups, jobs) -> list[Task]:
    """The product of setups and (workpiece, pattern) jobs; every setup is checked as a
    layout (ValueError naming it when, e.g., the part sits off the table)."""
    tasks = []
    for s in setups:
        try:
            s.layout()
        except ValueError as err:
            raise ValueError(f"setup {s.key}: {err}") from None
        tasks.extend(Task(s, w, p) for w, p in jobs)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("the sweep lists the same setup twice (equal values after rounding to 1e-6 mm / deg)")
    return tasks


def resolve_jobs(workpieces, patterns=None) -> tuple[list, list]:
    """(workpiece, pattern) pairs: each workpiece x each pattern that fits it (or its
    default pattern when no pattern is named).  Returns (jobs, skipped) where skipped
    lists (workpiece, pattern, why) of the pairs that do not fit."""
    from scancell.planning.scan_paths import DEFAULT_PATTERN, PATTERNS, predefined_path

    jobs, skipped = [], []
    for w in workpieces:
        wp = C.workpiece(w)
        for p in (patterns or [DEFAULT_PATTERN[wp.kind]]):
            if p not in PATTERNS:
                raise ValueError(f"unknown scan pattern {p!r}; choose one of {', '.join(PATTERNS)}")
            try:
                predefined_path(w, p)
            except ValueError as err:
                skipped.append((w, p, str(err)))
                continue
            jobs.append((w, p))
    if not jobs:
        raise ValueError("no (workpiece, pattern) pair fits: " + "; ".join(f"{w}/{p}: {why}" for w, p, why in skipped))
    return jobs, skipped


# -- one task ---------------------------------------------------------------------------
def task_path(task: Task, config: StudyConfig):
    """The task's scan path, made in the part frame and placed on the table."""
    from scancell.planning.scan_paths import load_or_make_path

    path = load_or_make_path(workpiece=task.workpiece, pattern=task.pattern, standoff=config.standoff, dt=config.dt,
                             max_locations=config.max_locations or None)
    return path.placed(task.setup.layout())


def plan_clearance_and_margin(traj, path, layout, flags: str, checker) -> tuple[float, float]:
    """(smallest signed distance m, smallest joint-limit margin rad) along a plan, over
    the locations where the arm reaches with the scan's flags (NaN if none)."""
    from scancell.planning import kinematics as K

    branch = K.ConfigFlags.parse(flags).branch
    q_all, valid_all = K.ik(K.flange_target(path.X_TP, traj.theta, layout), check=False)
    q, ok = q_all[:, branch, :], valid_all[:, branch]
    if not ok.any():
        return math.nan, math.nan
    d = checker.min_distance(q[ok], traj.theta[ok], CLEARANCE_CAP)
    margin = np.minimum(q[ok] - C.JOINT_LOWER, C.JOINT_UPPER - q[ok])
    return float(d.min()), float(margin.min())


def evaluate_task(task: Task, config: StudyConfig, checker) -> dict:
    """Map, plans and scores of one task (module docstring) on ``checker``, a
    ``value.CollisionChecker`` of this task's workpiece and layout.  Deterministic:
    the same task and config give the same scores on any worker."""
    import time

    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.cost import path_cost
    from scancell.planning.optimal import plan_optimal
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.planning.value import ValueParams

    layout = task.setup.layout()
    if checker.layout != layout or checker.workpiece != task.workpiece:
        raise ValueError(f"task {task.key}: the collision checker is for another cell "
                         f"({checker.workpiece}, {checker.layout})")
    t0 = time.perf_counter()
    path = task_path(task, config)
    params = ValueParams(flags=config.flags, clearance_margin=config.clearance_margin)
    cmap = build_configuration_map(path, workpiece=task.workpiece, layout=layout, params=params,
                                   n_angles=config.n_angles, progress=False, checker=checker)
    t1 = time.perf_counter()
    blocked = cmap.black.all(axis=0)
    rec = {"key": task.key, "workpiece": task.workpiece, "pattern": task.pattern, **task.setup.to_edge(),
           "n_locations": cmap.n_locations, "free_fraction": cmap.free_fraction(), "n_blocked": int(blocked.sum()),
           "feasible": not bool(blocked.any()),
           "start_deg": math.nan, "rs_cost": math.nan, "rs_pauses": -1, "rs_black": -1, "rs_min_value": math.nan,
           "opt_cost": math.nan, "opt_pauses": -1, "min_clearance_mm": math.nan, "joint_margin_deg": math.nan}
    if rec["feasible"]:
        theta0 = cmap.brightest_angle(0)  # as the simulation starts
        rs = plan_ray_shooting(cmap, theta0=theta0)
        c = path_cost(rs, cmap)
        d, margin = plan_clearance_and_margin(rs, path, layout, config.flags, checker)
        rec.update(start_deg=float(units.rad_to_deg(theta0)), rs_cost=c.c_path, rs_pauses=len(rs.pauses),
                   rs_black=c.n_black, rs_min_value=c.min_value, min_clearance_mm=float(units.m_to_mm(d)),
                   joint_margin_deg=float(units.rad_to_deg(margin)))
        if config.optimal:
            try:
                opt = plan_optimal(cmap, theta0=theta0)
                rec.update(opt_cost=path_cost(opt, cmap).c_path, opt_pauses=len(opt.pauses))
            except ValueError:  # no pause-free plan on the lattice: NaN, Ray Shooting still scores
                pass
    t2 = time.perf_counter()
    rec.update(time_map_s=t1 - t0, time_plan_s=t2 - t1, time_task_s=t2 - t0)
    return rec


def scores_only(rec: dict) -> dict:
    """A task record without its run fields (for comparing two runs of a study)."""
    return {k: v for k, v in rec.items() if k not in RUN_FIELDS}


# -- setups from task records -------------------------------------------------------------
@dataclass
class SetupScore:
    setup: Setup
    n_tasks: int
    n_blocked: int
    rs_black: int
    rs_cost: float
    rs_pauses: int
    opt_cost: float
    free_fraction: float
    min_clearance_mm: float
    joint_margin_deg: float
    tasks: list = field(default_factory=list, repr=False)

    @property
    def feasible(self) -> bool:
        return self.n_blocked == 0

    def rank_key(self):
        c = self.rs_cost if math.isfinite(self.rs_cost) else math.inf
        cl = self.min_clearance_mm if math.isfinite(self.min_clearance_mm) else -math.inf
        return (self.n_blocked, self.rs_black, c, -cl, self.setup.key)

    def row(self) -> dict:
        return {**self.setup.to_edge(), "key": self.setup.key, "n_tasks": self.n_tasks, "feasible": self.feasible,
                "n_blocked": self.n_blocked, "rs_black": self.rs_black, "rs_cost": self.rs_cost,
                "rs_pauses": self.rs_pauses, "opt_cost": self.opt_cost, "free_fraction": self.free_fraction,
                "min_clearance_mm": self.min_clearance_mm, "joint_margin_deg": self.joint_margin_deg}


def _nanmin(v) -> float:
    v = np.asarray(v, dtype=float)
    return float(np.nanmin(v)) if np.isfinite(v).any() else math.nan


def score_setups(records, n_jobs: int | None = None) -> list[SetupScore]:
    """Aggregate task records per setup: sums of blocked locations, black locations,
    costs (NaN unless every task is feasible) and pauses; the worst clearance and
    joint margin; the mean free fraction.  ``n_jobs``: setups with fewer task records
    (an unfinished study) are left out."""
    by = {}
    for r in records:
        by.setdefault(Setup.from_edge(r).key, []).append(r)
    out = []
    for recs in by.values():
        if n_jobs is not None and len(recs) < n_jobs:
            continue
        feasible = all(r["feasible"] for r in recs)
        opt = [r["opt_cost"] for r in recs]
        out.append(SetupScore(
            setup=Setup.from_edge(recs[0]), n_tasks=len(recs), n_blocked=sum(r["n_blocked"] for r in recs),
            rs_black=sum(max(r["rs_black"], 0) for r in recs),
            rs_cost=float(sum(r["rs_cost"] for r in recs)) if feasible else math.nan,
            rs_pauses=sum(max(r["rs_pauses"], 0) for r in recs),
            opt_cost=float(sum(opt)) if feasible and all(math.isfinite(v) for v in opt) else math.nan,
            free_fraction=float(np.mean([r["free_fraction"] for r in recs])),
            min_clearance_mm=_nanmin([r["min_clearance_mm"] for r in recs]),
            joint_margin_deg=_nanmin([r["joint_margin_deg"] for r in recs]), tasks=recs))
    return out


def rank_setups(scores) -> list[SetupScore]:
    """Best first (module docstring)."""
    return sorted(scores, key=SetupScore.rank_key)


# -- files people use ---------------------------------------------------------------------
def write_csv(rows, file) -> None:
    """Rows (dicts, same keys) as CSV, written atomically."""
    import csv
    import io

    from scancell.atomic import write_text

    out = io.StringIO()
    if rows:
        w = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    write_text(file, out.getvalue())


def layout_scenario_fields(layout: C.CellLayout) -> dict:
    """The scenario's ``layout:`` mapping of a CellLayout (file units: mm, degrees);
    the part setup only when it is not the default."""
    d = {"table_xy_mm": [float(units.m_to_mm(v)) for v in layout.table_xy],
         "table_top_z_mm": float(units.m_to_mm(layout.table_top_z))}
    if layout.table_radius != C.DEFAULT_LAYOUT.table_radius:
        d["table_radius_mm"] = float(units.m_to_mm(layout.table_radius))
    if tuple(layout.part_xy) != (0.0, 0.0) or layout.part_yaw != 0.0:
        d["part_xy_mm"] = [float(units.m_to_mm(v)) for v in layout.part_xy]
        d["part_yaw_deg"] = float(units.rad_to_deg(layout.part_yaw))
    return d


def scenario_places_parts() -> bool:
    """Whether the scenario schema carries a part setup (``layout.part_xy_mm``,
    ``layout.part_yaw_deg``); without it only centred, unturned parts can be written."""
    import dataclasses

    from scancell.diagrams.scenario import LayoutConfig

    names = {f.name for f in dataclasses.fields(LayoutConfig)}
    return {"part_xy_mm", "part_yaw_deg"} <= names


def scenario_yaml(setup: Setup, workpiece: str, pattern: str, config: StudyConfig, comment: str = "") -> str:
    """A one-scenario file (YAML, fields at the top level) that scans ``workpiece``
    with ``pattern`` on the setup's cell: ``scancell simulate --scenario FILE``.
    Every other field keeps the schema's default (a 360-angle map, the simulated
    table).  Checked by loading it back (``load_scenario``): ValueError if the schema
    cannot express the setup."""
    from scancell.diagrams.scenario import load_scenario

    def num(v):
        return f"{v:.6f}".rstrip("0").rstrip(".")

    lay = layout_scenario_fields(setup.layout())
    lines = [f"# {line}" for line in comment.splitlines()] + [
        f"workpiece: {workpiece}",
        f"pattern: {pattern}",
        f"dt_s: {num(config.dt)}",
        f"standoff_mm: {num(units.m_to_mm(config.standoff))}",
        f"flags: {config.flags}",
        "layout:",
    ]
    for k, v in lay.items():
        lines.append(f"  {k}: " + (f"[{', '.join(num(x) for x in v)}]" if isinstance(v, list) else num(v)))
    text = "\n".join(lines) + "\n"
    try:
        scenario = load_scenario(data=text)
    except ValueError as err:
        raise ValueError(f"setup {setup.key}: the scenario schema cannot express it ({err})") from None
    got, want = scenario.cell_layout, setup.layout()
    close = lambda a, b: bool(np.allclose(a, b, rtol=0, atol=1e-8))  # noqa: E731  (the file's 1e-6 mm)
    if not all(close(getattr(got, f), getattr(want, f)) for f in ("table_xy", "table_top_z", "table_radius",
                                                                  "part_xy", "part_yaw")):
        raise ValueError(f"setup {setup.key}: the scenario's layout {scenario.cell_layout} is not the setup's "
                         f"{setup.layout()}")
    return text


def plot_heatmap(scores, file, title: str = "") -> str:
    """PNG: the setups' total Ray Shooting cost and mean free fraction over the table
    position (x, y); where several setups share a position (heights, part setups) the
    best-ranked one is shown.  Infeasible positions are hatched, the best is starred."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best_at = {}
    for s in rank_setups(scores):
        best_at.setdefault((round(s.setup.table_x, 9), round(s.setup.table_y, 9)), s)
    xs = np.array(sorted({k[0] for k in best_at}))
    ys = np.array(sorted({k[1] for k in best_at}))
    grid = len(xs) * len(ys) == len(best_at) and len(xs) > 1 and len(ys) > 1
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    top = rank_setups(scores)[0] if scores else None
    for ax, (what, label, cmap_name) in zip(axes, (("rs_cost", "total Ray Shooting cost (Eq. 7), lower is better",
                                                     "viridis_r"),
                                                    ("free_fraction", "mean free fraction of the maps", "viridis"))):
        mm_x, mm_y = units.m_to_mm(xs), units.m_to_mm(ys)
        if grid:
            Z = np.full((len(ys), len(xs)), np.nan)
            for (x, y), s in best_at.items():
                Z[np.searchsorted(ys, y), np.searchsorted(xs, x)] = getattr(s, what)
            dx = np.diff(mm_x).min() / 2
            dy = np.diff(mm_y).min() / 2
            im = ax.imshow(Z, origin="lower", cmap=cmap_name, aspect="auto",
                           extent=(mm_x[0] - dx, mm_x[-1] + dx, mm_y[0] - dy, mm_y[-1] + dy))
            for (x, y), s in best_at.items():
                cx, cy = units.m_to_mm(x), units.m_to_mm(y)
                if not s.feasible:
                    ax.add_patch(plt.Rectangle((cx - dx, cy - dy), 2 * dx, 2 * dy, fill=False, hatch="xx",
                                               color="0.5", lw=0))
                    ax.text(cx, cy, f"{s.n_blocked}\nblocked", ha="center", va="center", fontsize=7, color="0.2")
                elif s.rs_pauses:
                    ax.text(cx, cy, f"{s.rs_pauses}p", ha="center", va="center", fontsize=7, color="w")
        else:
            P = np.array([[units.m_to_mm(s.setup.table_x), units.m_to_mm(s.setup.table_y), getattr(s, what)]
                          for s in best_at.values()])
            im = ax.scatter(P[:, 0], P[:, 1], c=P[:, 2], cmap=cmap_name, s=60)
            bad = np.array([not s.feasible for s in best_at.values()])
            if bad.any():
                ax.scatter(P[bad, 0], P[bad, 1], marker="x", color="0.3", s=40, label="infeasible")
                ax.legend(loc="upper right", fontsize=8)
        fig.colorbar(im, ax=ax, label=label)
        if top is not None:
            ax.plot(units.m_to_mm(top.setup.table_x), units.m_to_mm(top.setup.table_y), "*", ms=16,
                    mec="k", mfc="gold")
        ax.set_xlabel("table x in the arm base frame (mm)")
        ax.set_ylabel("table y (mm)")
    fig.suptitle(title or "layout study", fontsize=10)
    from scancell.atomic import atomic_path

    with atomic_path(file) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return str(file)


def config_from_dict(d: dict) -> StudyConfig:
    return StudyConfig(**d)


def dumps(rec: dict) -> str:
    return json.dumps(rec, sort_keys=True, allow_nan=True)
