"""Scans with the simulated probe, and what they are worth.

- ``kinematic_scan``: the cell in Drake (plant + scene graph + the laser probe), the
  arm put at the IK of each location at the planned table angle, one forced
  acquisition per location: the real renderer and probe system without dynamics
  (fast; the tests' scan).  The latched table angle is the planned angle quantized
  to the table's encoder counts (``TableController.counts_from_angle``); the angle
  "read later" is the true angle ``read_delay`` after the acquisition (default one
  acquisition period), also encoder-quantized.
- ``evaluate``: latched and un-latched clouds, their distances to the surface as
  rendered and to the ideal shape, coverage of the scanned side.
- ``write_outputs``: PLY + NPZ of the cloud, a PNG, a JSON summary.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scancell import units
from scancell.models.cell import DEFAULT_LAYOUT, JOINT_NAMES
from scancell.planning import kinematics as K
from scancell.planning.alignment import align_profiles, alignment_errors
from scancell.planning.table_trajectory import step as eq34_step
from scancell.planning.point_cloud import PointCloud, SurfaceMesh, coverage, distance_stats, ideal_distances

# A sample is covered when a cloud point lies this close: above half the default
# helix's profile spacing (3.1 mm around the cylinder), so an evenly scanned band
# counts as covered.
COVERAGE_RADIUS = 0.002
SURFACE_SAMPLE_SPACING = 0.001
# The probe sees a surface up to this incidence angle (from the beam).
MAX_INCIDENCE_DEG = 80.0


@dataclass
class ScanRun:
    profiles: list
    workpiece: str
    path: object = None
    reachable: np.ndarray | None = None
    timing: dict = field(default_factory=dict)
    # True table angle per profile (kinematic scans know it): for alignment errors.
    theta_true: np.ndarray | None = None


def table_quantize(theta):
    """Encoder-quantized table angle(s): what the firmware latches / reports."""
    from scancell.hardware.firmware import TableController

    c = _controller_cache.setdefault("c", TableController())
    th = np.atleast_1d(np.asarray(theta, dtype=float))
    return np.array([c.counts_from_angle(t) for t in th]) * c.rad_per_count


_controller_cache: dict = {}


def kinematic_scan(workpiece: str, path, theta, omega=None, accel=None, config=None, layout=DEFAULT_LAYOUT,
                   flags: str = "RIGHTY ABOVE NOFLIP", read_delay: float | None = None, diagram_parts=None) -> ScanRun:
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


# -- what the scan is worth ---------------------------------------------------------------
def scanned_side(samples, normals, X_TP, line, radius: float = COVERAGE_RADIUS) -> np.ndarray:
    """Surface samples inside the nominal measuring field of some location X_TP
    (n, 4, 4): within ``radius`` of its laser plane, inside the line's fan and the
    depth range, facing the probe (incidence below MAX_INCIDENCE_DEG).  Occlusion is
    not considered: an occluded sample counts as scanned side, and as missed."""
    from scipy.spatial import cKDTree

    samples, normals = np.asarray(samples, dtype=float), np.asarray(normals, dtype=float)
    inside = np.zeros(len(samples), dtype=bool)
    lo, hi = line.depth_range
    standoff = line.layout.probe_standoff
    half_slope = 0.5 * line.line_length / standoff
    cos_max = np.cos(units.deg_to_rad(MAX_INCIDENCE_DEG))
    # Every point of a field lies within this distance of its P (the fan's far corners).
    reach = np.hypot(half_slope * hi, max(hi - standoff, standoff - lo)) + radius
    tree = cKDTree(samples)
    for X, near in zip(X_TP, tree.query_ball_point(X_TP[:, :3, 3], reach)):
        near = np.asarray(near, dtype=np.int64)
        if not len(near):
            continue
        R, t = X[:3, :3], X[:3, 3]
        p = (samples[near] - t) @ R  # in P
        d = p[:, 2] + standoff  # depth from the flange
        ok = ((np.abs(p[:, 1]) <= radius) & (d >= lo) & (d <= hi) & (np.abs(p[:, 0]) <= half_slope * d)
              & (-(normals[near] @ R[:, 2]) > cos_max))
        inside[near[ok]] = True
    return inside


def cloud_accuracy(cloud: PointCloud, mesh: SurfaceMesh, workpiece: str) -> dict:
    d = mesh.distances(cloud.points)
    out = {"rendered": distance_stats(d)}
    di = ideal_distances(cloud.points, workpiece)
    out["ideal"] = distance_stats(di) if di is not None else dict(out["rendered"], same_as_rendered=True)
    return out


def evaluate(run: ScanRun, line, layout=DEFAULT_LAYOUT, radius: float = COVERAGE_RADIUS, whole_part: bool = False,
             unlatched: bool = True) -> dict:
    """Accuracy (latched and un-latched) and coverage of a scan (see module docstring)."""
    t0 = time.perf_counter()
    mesh = SurfaceMesh.of_workpiece(run.workpiece)
    cloud = align_profiles(run.profiles, "latched", layout)
    t_align = time.perf_counter() - t0
    res = {"workpiece": run.workpiece, "n_profiles": len(run.profiles), "n_points": len(cloud),
           "align_s": t_align, "points_per_s_aligned": len(cloud) / max(t_align, 1e-12), "sigma": line.sigma}
    res["latched"] = cloud_accuracy(cloud, mesh, run.workpiece)
    kinds = ["latched"]
    if unlatched and all(np.isfinite(p.theta_read_later) for p in run.profiles):
        res["unlatched"] = cloud_accuracy(align_profiles(run.profiles, "read_later", layout), mesh, run.workpiece)
        kinds.append("unlatched")
    if run.theta_true is not None:
        for kind in kinds:
            e = alignment_errors(run.profiles, run.theta_true, theta="latched" if kind == "latched" else "read_later",
                                 layout=layout)
            res[kind]["alignment"] = distance_stats(e)
    samples, normals, _ = mesh.sample(SURFACE_SAMPLE_SPACING)
    cov_all, covered = coverage(cloud.points, samples, radius)
    res["coverage_part"] = cov_all
    if run.path is not None and not whole_part:
        ok = run.reachable if run.reachable is not None else np.ones(len(run.path), bool)
        side = scanned_side(samples, normals, run.path.X_TP[ok], line, radius)
        res["coverage_scanned_side"] = float(covered[side].mean()) if side.any() else 0.0
        res["scanned_side_share"] = float(side.mean())
    res["coverage_radius"] = radius
    res["cloud"] = cloud
    return res


def summary_lines(res: dict) -> list:
    mm = units.m_to_mm
    out = [f"{res['workpiece']}: {res['n_profiles']} profiles, {res['n_points']} points "
           f"(noise sigma {mm(res['sigma']):.3f} mm along the beam)"]
    for key, label in (("latched", "latched  "), ("unlatched", "un-latched")):
        if key not in res:
            continue
        r, i = res[key]["rendered"], res[key]["ideal"]
        out.append(f"  {label} distance to the rendered surface: RMS {mm(r['rms']):.4f} mm, p99 {mm(r['p99']):.4f} mm, "
                   f"max {mm(r['max']):.4f} mm")
        out.append(f"  {label} distance to the ideal shape     : RMS {mm(i['rms']):.4f} mm, p99 {mm(i['p99']):.4f} mm, "
                   f"max {mm(i['max']):.4f} mm" + (" (planar faces: the rendered surface)" if i.get("same_as_rendered") else ""))
        if "alignment" in res[key]:
            a = res[key]["alignment"]
            out.append(f"  {label} alignment error (vs the true pose): RMS {mm(a['rms']):.4f} mm, max {mm(a['max']):.4f} mm")
    if "coverage_scanned_side" in res:
        out.append(f"  coverage of the scanned side ({res['scanned_side_share']:.1%} of the part): "
                   f"{res['coverage_scanned_side']:.1%} within {mm(res['coverage_radius']):g} mm of a point")
    out.append(f"  coverage of the whole part (all but the bottom): {res['coverage_part']:.1%}")
    return out


def write_outputs(res: dict, out: Path, stem: str = "cloud", extra_lines=()) -> list:
    """PLY + NPZ + PNG + JSON summary in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cloud = res["cloud"]
    files = [cloud.write_ply(out / f"{stem}.ply"), cloud.save_npz(out / f"{stem}.npz")]
    files.append(plot_cloud(cloud, out / f"{stem}.png", title=f"{res['workpiece']}: {len(cloud)} points"))
    summary = {k: v for k, v in res.items() if k != "cloud"}
    from scancell.atomic import write_bytes as atomic_write_bytes

    text = json.dumps(summary, indent=2, default=float) + "\n"
    files.append(atomic_write_bytes(out / f"{stem}_summary.json", text.encode()))
    lines = summary_lines(res) + list(extra_lines)
    files.append(atomic_write_bytes(out / f"{stem}_summary.txt", ("\n".join(lines) + "\n").encode()))
    return files


def plot_cloud(cloud: PointCloud, file, title: str = "", max_points: int = 60000, covered=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scancell.atomic import write_bytes as atomic_write_bytes

    rng = np.random.default_rng(0)
    p = cloud.points
    sel = rng.choice(len(p), min(len(p), max_points), replace=False) if len(p) > max_points else np.arange(len(p))
    p = units.m_to_mm(p[sel])
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.2, c=p[:, 2], cmap="viridis")
    ax.set_xlabel("x mm"), ax.set_ylabel("y mm")
    # Room for the z label beside its ticks (a tall part's box fills the panel).
    ax.set_zlabel("z mm", labelpad=14)
    ax.tick_params(axis="z", pad=6)
    ax.set_box_aspect(np.ptp(p, axis=0) + 1e-9, zoom=0.85)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.scatter(p[:, 0], p[:, 1], s=0.2, c=p[:, 2], cmap="viridis")
    ax2.set_aspect("equal"), ax2.set_xlabel("x mm"), ax2.set_ylabel("y mm"), ax2.set_title("top view")
    fig.suptitle(title)
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(Path(file), buf.getvalue())


# -- adaptive scanning ---------------------------------------------------------------------
def adaptive_scan(workpiece: str, first_path, config=None, n_angles: int = 72, radius: float = COVERAGE_RADIUS,
                  tilts_deg=(0.0, 25.0, 45.0), region_size: float = 0.03, max_regions: int | None = None,
                  layout=DEFAULT_LAYOUT, progress: bool = False) -> dict:
    """A predefined pass, then one adaptive round: locations aimed at the regions the
    pass missed, kept where the configuration map has a free table angle and the
    beam is not occluded, planned (Ray Shooting) and scanned; merged.  Returns the
    coverage of the part (all but the bottom) before and after, and the runs."""
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.planning import adaptive as A
    from scancell.planning.configuration_map import ConfigurationMap, build_configuration_map
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.planning.scan_paths import ScanPath

    config = config or LaserProbeConfig(periodic=False)
    parts = make_probe_diagram(workpiece, replace(config, periodic=False), layout)
    mesh = SurfaceMesh.of_workpiece(workpiece)
    samples, normals, _ = mesh.sample(SURFACE_SAMPLE_SPACING)

    def scan(path):
        cmap, traj = plan_table(path, workpiece, n_angles=n_angles, progress=progress, layout=layout)
        return scan_planned(path, cmap, traj)

    def scan_planned(path, cmap, traj):
        keep = np.array([cmap.inrange(traj.theta[j], j) for j in range(len(path))])
        sub = ScanPath(path.X_TP[keep], dt=path.dt, standoff=path.standoff, workpiece=workpiece)
        return kinematic_scan(workpiece, sub, traj.theta[keep], traj.omega[keep], np.resize(traj.accel, len(path))[keep],
                              config, layout, diagram_parts=parts)

    first = scan(first_path)
    cloud0 = align_profiles(first.profiles, "latched", layout)
    before, covered = coverage(cloud0.points, samples, radius)
    regions = A.missed_regions(samples, normals, covered, region_size)
    regions.sort(key=lambda r: -len(r["indices"]))
    regions = regions[:max_regions] if max_regions else regions
    cands, owner, tilt_of = [], [], []
    for k, reg in enumerate(regions):
        for tilt, (X, targets) in A.region_sweeps(reg, tilts_deg, standoff=first_path.standoff, layout=layout).items():
            ok = ~A.occluded(X, targets, mesh.triangles, layout)
            if ok.any():
                cands.append(X[ok])
                owner += [k] * int(ok.sum())
                tilt_of += [tilt] * int(ok.sum())
    if not cands:
        return {"before": before, "after": before, "regions": len(regions), "new_locations": 0, "first": first}
    X_all = np.concatenate(cands)
    owner, tilt_of = np.array(owner), np.array(tilt_of)
    cand_path = ScanPath(X_all, dt=first_path.dt, standoff=first_path.standoff, workpiece=workpiece)
    cmap_all = build_configuration_map(cand_path, workpiece=workpiece, n_angles=n_angles, progress=progress, layout=layout)
    free = cmap_all.values.max(axis=0) > 0  # some table angle is not black
    # Per region: the tilt whose sweep has the most reachable locations.
    chosen = []
    for k in range(len(regions)):
        best = None
        for tilt in tilts_deg:
            idx = np.nonzero((owner == k) & (tilt_of == tilt) & free)[0]
            if len(idx) and (best is None or len(idx) > len(best)):
                best = idx
        if best is not None:
            chosen.append(best)
    if not chosen:
        return {"before": before, "after": before, "regions": len(regions), "new_locations": 0, "first": first}
    cols = np.concatenate(chosen)
    new_path = ScanPath(X_all[cols], dt=first_path.dt, standoff=first_path.standoff, workpiece=workpiece, name="adaptive")
    cmap = ConfigurationMap(values=cmap_all.values[:, cols], dt=cmap_all.dt, meta=dict(cmap_all.meta), path=new_path)
    theta0 = cmap.brightest_angle(0)
    traj = plan_ray_shooting(cmap, theta0, 0.0)
    second = scan_planned(new_path, cmap, traj)
    profiles = list(first.profiles) + [replace_index(p, len(first.profiles) + i) for i, p in enumerate(second.profiles)]
    merged = align_profiles(profiles, "latched", layout)
    after, _ = coverage(merged.points, samples, radius)
    return {"before": before, "after": after, "regions": len(regions), "new_locations": len(new_path),
            "scanned_new": len(second.profiles), "first": first, "second": second, "cloud": merged,
            "cloud_before": cloud0}


def replace_index(profile, index):
    from dataclasses import replace as dc_replace

    return dc_replace(profile, index=index)
