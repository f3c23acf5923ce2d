"""Scans with the simulated probe in a Drake diagram (the Drake half of scanning;
what a scan is worth is ``scancell.scanning.evaluation``).

- ``kinematic_scan``: the cell in Drake (plant + scene graph + the laser probe), the
  arm put at the IK of each location at the planned table angle, one forced
  acquisition per location: the real renderer and probe system without dynamics
  (fast; the tests' scan).  The latched table angle is the planned angle quantized
  to the table's encoder counts (``TableController.counts_from_angle``); the angle
  "read later" is the true angle ``read_delay`` after the acquisition (default one
  acquisition period), also encoder-quantized.
- ``make_probe_diagram``: the cell with the workpiece and the probe, no dynamics.
- ``plan_scan`` / ``kinematic_plan_scan`` / ``simulated_plan_scan``: a multi-pass
  whole-part scan (``scanning.passes``) joined into one path, mapped and planned
  once, scanned kinematically or in the whole-cell simulation.
- ``adaptive_rounds``: after scans, rounds of sweeps at the surface nobody measured,
  each planned and run in the whole-cell simulation, until coverage stops improving.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from scancell.models.cell import DEFAULT_LAYOUT, JOINT_NAMES
from scancell.planning import kinematics as K
from scancell.planning.table_trajectory import step as eq34_step
from scancell.scanning.alignment import align_profiles
from scancell.scanning.evaluation import COVERAGE_RADIUS, SURFACE_SAMPLE_SPACING, ScanRun, table_quantize
from scancell.scanning.point_cloud import SurfaceMesh, coverage


def kinematic_scan(workpiece: str, path, theta, omega=None, accel=None, config=None, layout=DEFAULT_LAYOUT,
                   flags: str = K.DEFAULT_FLAGS, read_delay: float | None = None, diagram_parts=None) -> ScanRun:
    """One forced acquisition per location of ``path`` at table angles ``theta`` (n,)
    (with speeds ``omega`` and accelerations ``accel`` for the angle read later).
    Locations the arm cannot reach at their angle are skipped (``reachable``)."""
    from scancell.diagrams.probe import LaserProbeConfig

    config = replace(config or LaserProbeConfig(), periodic=False)
    n = len(path)
    theta = np.asarray(theta, dtype=float).reshape(-1)
    if theta.shape != (n,) or not np.all(np.isfinite(theta)):
        raise ValueError(f"need {n} finite table angles (one per location), got shape {theta.shape}")
    omega = np.zeros(n) if omega is None else np.asarray(omega, dtype=float).reshape(-1)
    accel = np.zeros(n) if accel is None else np.resize(np.asarray(accel, dtype=float), n)
    delay = config.acquisition_period if read_delay is None else float(read_delay)
    t0 = time.perf_counter()
    diagram, plant, probe = diagram_parts or make_probe_diagram(workpiece, config, layout)
    ctx = diagram.CreateDefaultContext()
    pc, prc = plant.GetMyContextFromRoot(ctx), probe.GetMyContextFromRoot(ctx)
    q_all, valid = K.ik(K.flange_target(path.X_TP, theta, layout))
    q, ok = K.pick_branch(q_all, valid, flags)
    arm_idx = [plant.GetJointByName(name).position_start() for name in JOINT_NAMES]
    table_idx = plant.GetJointByName("table_joint").position_start()
    x = np.zeros(plant.num_positions())
    latched = table_quantize(theta)
    later = table_quantize(eq34_step(theta, omega, accel, delay)[0])  # the angle read `delay` later
    t_setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    count = 0
    for i in np.nonzero(ok)[0]:
        x[arm_idx] = q[i]
        x[table_idx] = theta[i]
        plant.SetPositions(pc, x)
        ctx.SetTime(i * path.dt)
        count += 1
        probe.GetInputPort("probe.trigger").FixValue(prc, [float(count)])
        probe.GetInputPort("arm.position_latched").FixValue(prc, q[i])
        probe.GetInputPort("table.position_latched").FixValue(prc, [latched[i]])
        probe.GetInputPort("table.position_measured").FixValue(prc, [later[i]])
        diagram.ExecuteForcedEvents(ctx, publish=False)
    t_scan = time.perf_counter() - t1
    profiles = probe.profiles(ctx)
    return ScanRun(profiles, workpiece, path, ok,
                   {"setup_s": t_setup, "scan_s": t_scan, "profiles_per_s": count / max(t_scan, 1e-12)},
                   theta_true=theta[ok])


def make_probe_diagram(workpiece: str, config=None, layout=DEFAULT_LAYOUT):
    """(diagram, plant, probe): the cell with the workpiece and the laser probe."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from scancell.diagrams.probe import LaserProbeConfig, add_laser_probe
    from scancell.models.loader import add_scan_cell

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    add_scan_cell(plant, workpiece, layout)
    plant.Finalize()
    probe = add_laser_probe(builder, plant, scene_graph, config or LaserProbeConfig(periodic=False))
    return builder.Build(), plant, probe


def plan_table(path, workpiece: str, n_angles: int = 360, progress: bool = False, layout=DEFAULT_LAYOUT):
    """Configuration map + Ray Shooting plan of a path: (cmap, trajectory)."""
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.ray_shooting import plan_ray_shooting

    cmap = build_configuration_map(path, workpiece=workpiece, n_angles=n_angles, progress=progress, layout=layout)
    theta0 = cmap.brightest_angle(0)
    return cmap, plan_ray_shooting(cmap, theta0, 0.0)


# -- whole-part scans: multi-pass plans --------------------------------------------------
@dataclass
class PlannedScan:
    """A scan plan joined into one path (``scanning.passes.join``), its map and the
    Ray Shooting plan of the table over it."""

    plan: object
    path: object
    labels: np.ndarray
    cmap: object
    traj: object
    theta0: float
    # Pass locations left out (no table angle reaches them), by pass name.
    dropped: dict = field(default_factory=dict)


@dataclass
class MappedPlan:
    """A scan plan joined into one path (placed on the table per the layout), its
    pass labels (-1: transfer) and its configuration map."""

    plan: object
    path: object
    labels: np.ndarray
    cmap: object
    # Pass locations left out (no table angle reaches them), by pass name.
    dropped: dict = field(default_factory=dict)


def _q4_bounded(cmap, plan, path, labels, layout, flags):
    """The map with the angles where joint 4 passes a pass's ``q4_max_deg`` made
    black at its locations (scanning/passes.py: ``ScanPass``), and, with the plan's
    ``joint_margin_deg``, those where a joint comes closer to its limit, and with
    its ``q6_max_deg`` those where joint 6 passes it (``ScanPlan``)."""
    from scancell.planning.configuration_map import ConfigurationMap
    from scancell.scanning.passes import joint_value_within, joints_within

    bounded = [k for k, p in enumerate(plan.passes) if p.q4_max_deg is not None]
    margin = getattr(plan, "joint_margin_deg", None)
    q6_max = getattr(plan, "q6_max_deg", None)
    if not bounded and margin is None and q6_max is None:
        return cmap
    branch = K.ConfigFlags.parse(cmap.meta.get("flags", flags)).branch
    v = cmap.values.copy()
    for k in bounded:
        j = np.flatnonzero(labels == k)
        X_WF = K.flange_target(path.X_TP[j][None], cmap.angles[:, None], layout)
        v[:, j] *= joint_value_within(X_WF, branch, 3, plan.passes[k].q4_max_deg)
    if margin is not None or q6_max is not None:  # every location, transfers too (ScanPlan)
        X_WF = K.flange_target(path.X_TP[None], cmap.angles[:, None], layout)
        if margin is not None:
            v *= joints_within(X_WF, branch, margin)
        if q6_max is not None:
            v *= joint_value_within(X_WF, branch, 5, q6_max)
    return ConfigurationMap(values=v, dt=cmap.dt, meta=cmap.meta, path=cmap.path)


def _runs(mask) -> list:
    """(start, stop) of each run of True in a 1-D bool array, in order."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def map_plan(plan, n_angles: int = 360, flags: str = K.DEFAULT_FLAGS, progress: bool = False,
             layout=DEFAULT_LAYOUT, tries: int = 4, max_locations: int = 0) -> MappedPlan:
    """One configuration map over every location of the plan (passes and transfers).
    Pass locations no table angle reaches are left out (counted in ``dropped``) and
    the passes re-joined; a transfer that stays out of reach is an error naming it.
    ``max_locations``: only the first N locations of the joined path (short runs)."""
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.value import ValueParams
    from scancell.scanning.passes import ScanPass, ScanPlan, join

    dropped = {}
    for attempt in range(tries):
        path, labels = join(plan, layout)
        path = path.placed(layout)
        if max_locations:
            path, labels = replace(path, X_TP=path.X_TP[:max_locations]), labels[:max_locations]
        cmap = build_configuration_map(path, workpiece=plan.workpiece, params=ValueParams.required(flags),
                                       n_angles=n_angles, progress=progress, layout=layout)
        cmap = _q4_bounded(cmap, plan, path, labels, layout, flags)
        never = cmap.values.max(axis=0) <= 0
        if not never.any():
            break
        in_pass = never & (labels >= 0)
        if not in_pass.any() or attempt == tries - 1:
            j = int(np.argmax(never))
            raise ValueError(f"{plan.workpiece} scan plan: {int(never.sum())} locations (first {j}, "
                             f"pass {labels[j]}) are out of reach at every table angle")
        passes = []
        for k, p in enumerate(plan.passes):
            bad = in_pass[labels == k]
            # A pass loses its locations out of reach and is cut where they were: its
            # pieces are joined by transfers, which the map checks.  (Closed up, the
            # arm would go straight across the gap, through what made those
            # locations black: the mold's cavity band, its corners left out for the
            # probe body's clearance, ran the body 2.3 mm from the wall.)
            pieces = _runs(~bad)
            kept = [(a, b) for a, b in pieces if b - a >= 2]  # a piece of one location is no pass
            lost = int(bad.sum()) + sum(b - a for a, b in pieces if b - a < 2)
            if lost:
                dropped[p.name] = dropped.get(p.name, 0) + lost
            for m, (a, b) in enumerate(kept):
                name = p.name if len(kept) == 1 else f"{p.name}, part {m + 1}"
                passes.append(replace(p, name=name, path=replace(p.path, X_TP=p.path.X_TP[a:b])))
        if not passes:
            raise ValueError(f"{plan.workpiece} scan plan: no pass location is within reach at any table angle")
        plan = replace(plan, passes=passes)
    return MappedPlan(plan, path, labels, cmap, dropped)


def plan_scan(plan, n_angles: int = 360, flags: str = K.DEFAULT_FLAGS, progress: bool = False,
              layout=DEFAULT_LAYOUT, limits=None, tries: int = 4) -> PlannedScan:
    """``map_plan`` and one Ray Shooting plan of the table through the map."""
    from scancell.planning.ray_shooting import plan_ray_shooting

    m = map_plan(plan, n_angles, flags, progress, layout, tries)
    theta0 = m.cmap.brightest_angle(0)
    traj = plan_ray_shooting(m.cmap, theta0, 0.0, limits=limits)
    return PlannedScan(m.plan, m.path, m.labels, m.cmap, traj, theta0, m.dropped)


def kinematic_plan_scan(planned: PlannedScan, config=None, layout=DEFAULT_LAYOUT, flags: str = K.DEFAULT_FLAGS,
                        diagram_parts=None) -> ScanRun:
    """The planned whole-part scan, kinematically (``kinematic_scan`` over the joined
    path at the planned table angles)."""
    t = planned.traj
    run = kinematic_scan(planned.plan.workpiece, planned.path, t.theta, t.omega, t.accel, config, layout, flags,
                         diagram_parts=diagram_parts)
    run.labels = planned.labels
    run.pass_names = planned.plan.names
    return run


def simulated_plan_scan(planned: PlannedScan, scenario, progress: bool = True, meshcat=None):
    """The planned whole-part scan in the whole-cell Drake diagram (arm servo, table
    firmware, online Ray Shooting over the plan's map, trigger, latches, the probe):
    (ScanRun, cell, SimulationResult)."""
    from scancell.diagrams.builder import PreparedScan, build_diagram
    from scancell.diagrams.simulate import run_simulation

    q_all, valid = K.ik(K.flange_target(planned.path.X_TP[0], planned.theta0, scenario.cell_layout))
    branch = K.ConfigFlags.parse(scenario.flags).branch
    if not valid[branch]:
        raise ValueError(f"no IK solution with {scenario.flags} for the plan's first location at its start angle")
    prepared = PreparedScan(path=planned.path, cmap=planned.cmap, theta0=planned.theta0, q0=q_all[branch])
    cell = build_diagram(scenario, prepared=prepared, probe=True, meshcat=meshcat)
    result = run_simulation(cell, progress=progress)
    profiles = cell.probe.profiles(result.context)
    theta_true = np.interp([p.time for p in profiles], result.t, result.theta)
    run = ScanRun(profiles, planned.plan.workpiece, planned.path, None,
                  {"sim_wall_s": result.wall_time, "sim_time_s": result.sim_time}, theta_true=theta_true,
                  labels=planned.labels, pass_names=planned.plan.names)
    return run, cell, result


# -- adaptive rounds through the dynamic simulation ---------------------------------------
def _renumbered(profiles, start: int) -> list:
    return [replace(p, index=start + i) for i, p in enumerate(profiles)]


def plan_reachable(plan, n_angles: int, flags: str, progress: bool = False, layout=DEFAULT_LAYOUT, tries: int = 8):
    """``plan_scan``, dropping the passes next to a location (a transfer) that no
    table angle reaches, until the rest plans: (PlannedScan or None, dropped names)."""
    from scancell.scanning.passes import ScanPlan

    dropped = []
    passes = list(plan.passes)
    for _ in range(tries):
        if not passes:
            return None, dropped
        try:
            return plan_scan(replace(plan, passes=passes), n_angles, flags, progress, layout), dropped
        except ValueError as err:
            text = str(err)
            if "out of reach" not in text:
                raise
            # "... (first J, pass K) ...": drop the pass after the failing transfer (or K).
            import re

            k = int(re.search(r"pass (-?\d+)", text).group(1))
            j = int(re.search(r"first (\d+)", text).group(1))
            if k < 0:  # a transfer: drop the pass it leads to
                from scancell.scanning.passes import join

                _, labels = join(replace(plan, passes=passes), layout)
                after = labels[j:][labels[j:] >= 0]
                k = int(after[0]) if len(after) else len(passes) - 1
            dropped.append(passes.pop(k).name)
    return None, dropped


def adaptive_rounds(workpiece: str, runs: list, scenario, max_rounds: int = 3, min_gain: float = 0.002,
                    n_angles: int = 72, tilts_deg=(0.0, 25.0, 45.0), region_size: float = 0.03,
                    max_regions: int | None = 12, radius: float = COVERAGE_RADIUS, model=None,
                    progress: bool = False, layout=DEFAULT_LAYOUT) -> dict:
    """Adaptive scanning in the dynamic simulation: after the scans ``runs`` (ScanRuns),
    rounds of (find the surface the probe could see but nobody measured; aim sweeps at
    it; keep the sweeps whose locations a configuration map can reach; join them into
    one plan with transfers; plan the table; simulate it in the whole-cell diagram with
    the probe and the latch; check its executed trajectory (``check_trajectory``);
    merge) until coverage gains less than ``min_gain`` or ``max_rounds``.  Returns
    {'rounds': [per round: regions, passes, locations, profiles, coverage,
    coverage_of_visible, and from round 1 on completed and check (a
    TrajectoryCheck)], 'runs': every ScanRun, 'visible': mask}."""
    from scancell.diagrams.simulate import check_trajectory
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.value import ValueParams
    from scancell.scanning import adaptive as A
    from scancell.scanning.passes import ScanPass, ScanPlan
    from scancell.scanning.probe_model import ProbeModel
    from scancell.scanning.visibility import visible_samples
    from scancell.planning.scan_paths import ScanPath

    model = model or ProbeModel()
    mesh = SurfaceMesh.of_workpiece(workpiece)
    samples, normals, _ = mesh.sample(SURFACE_SAMPLE_SPACING)
    visible = visible_samples(mesh, samples, normals, model, progress=progress)
    runs = list(runs)

    def on_passes(r):
        """The run's profiles, those on transfers left out (as ``evaluate`` does)."""
        if r.labels is None or r.path is None or not len(r.profiles):
            return list(r.profiles)
        from scancell.scanning.evaluation import profile_locations

        on = np.asarray(r.labels)[profile_locations(r, layout)] >= 0
        return [p for p, k in zip(r.profiles, on) if k]

    def merged_profiles():
        out = []
        for r in runs:
            out += _renumbered(on_passes(r), len(out))
        return out

    def cover():
        cloud = align_profiles(merged_profiles(), "latched", layout)
        c, covered = coverage(cloud.points, samples, radius)
        return c, covered, float(covered[visible].mean()) if visible.any() else 0.0

    c, covered, cv = cover()
    rounds = [{"round": 0, "coverage": c, "coverage_of_visible": cv, "profiles": sum(len(on_passes(r)) for r in runs)}]
    for k in range(1, max_rounds + 1):
        regions = A.missed_regions(samples, normals, covered | ~visible, region_size)
        regions.sort(key=lambda r: -len(r["indices"]))
        regions = regions[:max_regions] if max_regions else regions
        sweeps = []
        for j, reg in enumerate(regions):
            for (tilt, _), (X, targets) in A.region_sweeps(reg, tilts_deg, standoff=scenario.standoff_mm / 1e3,
                                                           layout=layout).items():
                ok = ~A.occluded(X, targets, mesh.triangles, layout)
                ok[ok] = ~A.camera_blind(X[ok], targets[ok], reg["normal"], mesh, model, layout)
                if ok.sum() >= 1:
                    sweeps.append((j, tilt, X[ok]))
        if not sweeps:
            break
        X_all = np.concatenate([s[2] for s in sweeps])
        owner = np.repeat(np.arange(len(sweeps)), [len(s[2]) for s in sweeps])
        cand = ScanPath(X_all, dt=scenario.dt_s, standoff=scenario.standoff_mm / 1e3, workpiece=workpiece)
        cmap = build_configuration_map(cand, workpiece=workpiece, params=ValueParams.required(scenario.flags),
                                       n_angles=n_angles, progress=progress, layout=layout)
        free = cmap.values.max(axis=0) > 0
        # Per region the tilt with the most reachable locations, its reachable run.
        best = {}
        for i, (j, tilt, X) in enumerate(sweeps):
            # The sweep's longest run of reachable locations (closed up over a location
            # out of reach, the arm would go straight through what made it black: the
            # probe body within its required clearance, a joint past its limit).
            a, b = max(_runs(free[owner == i]), key=lambda r: r[1] - r[0], default=(0, 0))
            # (a pass of one location is one profile, and a plan needs two)
            if b - a >= 2 and (j not in best or b - a > best[j][0]):
                best[j] = (b - a, X[a:b], tilt)
        passes = [ScanPass(f"round {k}: region {j + 1} ({tilt:g} deg)",
                           ScanPath(X, dt=scenario.dt_s, standoff=scenario.standoff_mm / 1e3, workpiece=workpiece))
                  for j, (_, X, tilt) in enumerate(best.values())]
        if not passes:
            break
        planned, dropped = plan_reachable(ScanPlan(workpiece, passes), n_angles, scenario.flags, progress, layout)
        if planned is None:
            break
        run, cell, result = simulated_plan_scan(planned, scenario, progress=progress)
        runs.append(run)
        # The round's executed trajectory through the check of the predefined scan's
        # (joint limits, SceneGraph clearance of every logged sample).
        check = check_trajectory(cell, result, progress=progress)
        c_new, covered, cv = cover()
        rounds.append({"round": k, "regions": len(regions), "passes": len(planned.plan.passes), "dropped": dropped,
                       "locations": len(planned.path), "profiles": len(on_passes(run)), "coverage": c_new,
                       "coverage_of_visible": cv, "sim_time_s": result.sim_time, "wall_s": result.wall_time,
                       "completed": result.completed, "check": check})
        gain = c_new - c
        c = c_new
        if gain < min_gain:
            break
    return {"rounds": rounds, "runs": runs, "visible_share": float(visible.mean()), "profiles": merged_profiles()}
