"""What a scan is worth: accuracy (latched and un-latched), coverage, the summary
and the output files.  Pure numpy/scipy (no Drake): the scans themselves are run by
``scancell.diagrams.scanning``.

- ``ScanRun``: the profiles of a scan and what is known about it (path, true angles);
- ``evaluate``: latched and un-latched clouds, their distances to the surface as
  rendered and to the ideal shape, coverage of the scanned side and of the part;
- ``write_outputs``: PLY + NPZ of the cloud, a PNG, a JSON + text summary.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scancell import units
from scancell.models.cell import DEFAULT_LAYOUT
from scancell.scanning.alignment import align_profiles, alignment_errors
from scancell.atomic import write_bytes as atomic_write_bytes
from scancell.scanning.point_cloud import PointCloud, SurfaceMesh, coverage, distance_stats, ideal_distances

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
    # Multi-pass scans: the pass index of each path location (-1: transfer), names.
    labels: np.ndarray | None = None
    pass_names: list | None = None


def table_quantize(theta):
    """Encoder-quantized table angle(s): what the firmware latches / reports."""
    from scancell.hardware.firmware import TableController

    c = _controller_cache.setdefault("c", TableController())
    th = np.atleast_1d(np.asarray(theta, dtype=float))
    return np.array([c.counts_from_angle(t) for t in th]) * c.rad_per_count


_controller_cache: dict = {}


# -- what the scan is worth ---------------------------------------------------------------
def scanned_side(samples, normals, X_TP, line, radius: float = COVERAGE_RADIUS) -> np.ndarray:
    """Surface samples inside the nominal measuring field of some location X_TP
    (n, 4, 4): within ``radius`` of its laser plane, inside the line's fan and the
    depth range, facing the probe (incidence below MAX_INCIDENCE_DEG).  Occlusion is
    not considered: an occluded sample counts as scanned side, and as missed."""
    samples, normals = np.asarray(samples, dtype=float), np.asarray(normals, dtype=float)
    inside = np.zeros(len(samples), dtype=bool)
    lo, hi = line.depth_range
    standoff = line.layout.probe_standoff
    half_slope = 0.5 * line.line_length / standoff
    cos_max = np.cos(units.deg_to_rad(MAX_INCIDENCE_DEG))
    X_TP = np.asarray(X_TP, dtype=float).reshape(-1, 4, 4)
    # The laser plane's slab (|y_P| <= radius) of every location at once, in batches
    # of locations (one matrix product each), then the depth, fan and incidence tests
    # on the (location, sample) pairs in a slab: a few % of all pairs.
    batch = max(1, int(4_000_000 // max(len(samples), 1)))
    for b in range(0, len(X_TP), batch):
        X = X_TP[b:b + batch]
        y_axis, t = X[:, :3, 1], X[:, :3, 3]
        y = samples @ y_axis.T - np.einsum("ki,ki->k", t, y_axis)  # (samples, locations)
        s_idx, k = np.nonzero(np.abs(y) <= radius)
        if not len(s_idx):
            continue
        R = X[k, :3, :3]
        p = np.einsum("nji,nj->ni", R, samples[s_idx] - t[k])  # R^T (s - t): in P
        d = p[:, 2] + standoff  # depth from the flange
        ok = ((d >= lo) & (d <= hi) & (np.abs(p[:, 0]) <= half_slope * d)
              & (-np.einsum("ni,ni->n", normals[s_idx], R[:, :, 2]) > cos_max))
        inside[s_idx[ok]] = True
    return inside


def cloud_accuracy(cloud: PointCloud, mesh: SurfaceMesh, workpiece: str, d=None) -> dict:
    d = mesh.distances(cloud.points) if d is None else d
    out = {"rendered": distance_stats(d)}
    di = ideal_distances(cloud.points, workpiece)
    out["ideal"] = distance_stats(di) if di is not None else dict(out["rendered"], same_as_rendered=True)
    return out


def profile_locations(run: ScanRun, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """The path location nearest each profile's latched probe pose (by the measuring
    point, then the view direction): which pass a profile belongs to."""
    from scipy.spatial import cKDTree

    from scancell.scanning.alignment import probe_in_table

    q = np.array([p.q_latched for p in run.profiles])
    th = np.array([p.theta_latched for p in run.profiles])
    X = probe_in_table(q, th, layout)
    # Position + 20 mm x view direction: separates a transfer's back-off from its pass.
    key = lambda T: np.hstack([T[:, :3, 3], 0.02 * T[:, :3, 2]])  # noqa: E731
    return cKDTree(key(run.path.X_TP)).query(key(X))[1]


CEILING_SAMPLE_SPACING = 0.002


def coverage_of_visible(mesh, points, model, radius: float = COVERAGE_RADIUS, progress: bool = False) -> dict:
    """{'visible_share': share of the exposed surface the probe could see at all,
    'coverage_of_visible': share of that the cloud covers} (2 mm samples)."""
    from scancell.scanning.visibility import visible_samples

    samples, normals, _ = mesh.sample(CEILING_SAMPLE_SPACING, seed=1)
    vis = visible_samples(mesh, samples, normals, model, progress=progress)
    _, covered = coverage(points, samples, radius)
    return {"visible_share": float(vis.mean()),
            "coverage_of_visible": float(covered[vis].mean()) if vis.any() else 0.0}


def _steps(progress: bool, total: int):
    from tqdm import tqdm

    return tqdm(total=total, desc="evaluating", unit="step", disable=not progress, leave=False)


# The un-latched cloud's distances to the surface are computed on at most this many
# of its points (a seeded random choice; its alignment error is on every point): it is
# a comparison figure, and on a big cloud the second exact distance query was the
# evaluation's largest cost.  None: every point.
UNLATCHED_DISTANCE_POINTS = 200_000


def evaluate(run: ScanRun, line, layout=DEFAULT_LAYOUT, radius: float = COVERAGE_RADIUS, whole_part: bool = False,
             unlatched: bool = True, model=None, progress: bool = False, ceiling: bool = False,
             keep_transfers: bool = False, unlatched_points: int | None = UNLATCHED_DISTANCE_POINTS) -> dict:
    """Accuracy (latched and un-latched), coverage of the exposed surface (all but the
    face on the table) and of the scanned side (a one-path scan; a multi-pass scan's
    side is the exposed surface), per pass and in total (see module docstring).  ``model``: the probe model (for the noise at the scan's median
    range and incidence); ``ceiling`` (needs ``model``): also the share of the
    exposed surface the probe could see at all (``scanning.visibility``) and the
    coverage of that.  Profiles taken on the transfers between passes are left out
    (the probe's data is not used while the arm travels between passes: the
    fastest, least accurate motion of the scan) unless ``keep_transfers``.  The
    un-latched distances are on ``unlatched_points`` of the cloud's points at most
    (``UNLATCHED_DISTANCE_POINTS``; None: all), said in the result ('n' of its stats)."""
    t0 = time.perf_counter()
    bar = _steps(progress, 6)
    on_transfer = 0
    loc = None  # the path location of each profile (multi-pass runs)
    if run.labels is not None and run.path is not None and len(run.profiles):
        loc = profile_locations(run, layout)
    if loc is not None and not keep_transfers:
        on = np.asarray(run.labels)[loc] >= 0
        on_transfer = int((~on).sum())
        if on_transfer and on.any():
            run = replace(run, profiles=[p for p, k in zip(run.profiles, on) if k],
                          theta_true=None if run.theta_true is None else np.asarray(run.theta_true)[on])
            loc = loc[on]
    mesh = SurfaceMesh.of_workpiece(run.workpiece)
    cloud = align_profiles(run.profiles, "latched", layout,
                           on_progress=lambda k, n: bar.set_postfix_str(f"aligning {k}/{n} profiles"))
    t_align = time.perf_counter() - t0
    bar.set_postfix_str("distances (latched)"), bar.update()
    res = {"workpiece": run.workpiece, "n_profiles": len(run.profiles), "n_points": len(cloud),
           "transfer_profiles_left_out": on_transfer,
           "align_s": t_align, "points_per_s_aligned": len(cloud) / max(t_align, 1e-12), "sigma": line.sigma}
    d_lat = mesh.distances(cloud.points)
    res["latched"] = cloud_accuracy(cloud, mesh, run.workpiece, d_lat)
    bar.set_postfix_str("distances (un-latched)"), bar.update()
    kinds = ["latched"]
    if unlatched and all(np.isfinite(p.theta_read_later) for p in run.profiles):
        unl = align_profiles(run.profiles, "read_later", layout, normals=False)
        if unlatched_points is not None and len(unl) > unlatched_points:
            pick = np.sort(np.random.default_rng(0).choice(len(unl), unlatched_points, replace=False))
            unl = PointCloud(unl.points[pick], None, unl.profile[pick], dict(unl.meta, of_points=len(unl)))
        res["unlatched"] = cloud_accuracy(unl, mesh, run.workpiece)
        kinds.append("unlatched")
    if run.theta_true is not None:
        for kind in kinds:
            e = alignment_errors(run.profiles, run.theta_true, theta="latched" if kind == "latched" else "read_later",
                                 layout=layout)
            res[kind]["alignment"] = distance_stats(e)
    bar.set_postfix_str("coverage"), bar.update()
    samples, normals, _ = mesh.sample(SURFACE_SAMPLE_SPACING)
    cov_all, covered = coverage(cloud.points, samples, radius)
    res["coverage_part"] = cov_all
    if model is not None and all(p.depth is not None for p in run.profiles):
        depth = np.concatenate([p.depth for p in run.profiles])
        inc = np.concatenate([p.incidence for p in run.profiles])
        d_med, a_med = float(np.median(depth)), float(np.median(inc))
        res["noise_at_median"] = {"depth": d_med, "incidence_deg": float(units.rad_to_deg(a_med)),
                                  "sigma": float(model.sigma(d_med, a_med))}
        lost = {}
        for p in run.profiles:
            for k, v in (p.lost or {}).items():
                lost[k] = lost.get(k, 0) + v
        res["lost_points"] = lost
    if ceiling and model is not None:
        res.update(coverage_of_visible(mesh, cloud.points, model, radius, progress=progress))
    bar.set_postfix_str("scanned side"), bar.update()
    if run.path is not None and not whole_part and run.labels is None:  # a multi-pass scan's side is the exposed surface
        ok = run.reachable if run.reachable is not None else np.ones(len(run.path), bool)
        side = scanned_side(samples, normals, run.path.X_TP[ok], line, radius)
        res["coverage_scanned_side"] = float(covered[side].mean()) if side.any() else 0.0
        res["scanned_side_share"] = float(side.mean())
    bar.set_postfix_str("passes"), bar.update()
    if loc is not None:
        pass_of_profile = np.asarray(run.labels)[loc]
        # Each point's pass, through its profile's position in the run.
        index = np.array([p.index for p in run.profiles])
        by_index = np.argsort(index, kind="stable")
        pass_of_point = pass_of_profile[by_index[np.searchsorted(index[by_index], cloud.profile)]]
        names = run.pass_names or [f"pass {k + 1}" for k in range(int(np.max(run.labels)) + 1)]
        res["passes"] = []
        rows = [(k, n) for k, n in enumerate(names)] + ([(-1, "transfers")] if keep_transfers else [])
        for k, name in rows:
            sel = pass_of_point == k
            entry = {"name": name, "n_profiles": int((pass_of_profile == k).sum()), "n_points": int(sel.sum())}
            if sel.any():
                entry.update(distance_stats(d_lat[sel]))
                entry["coverage"] = coverage(cloud.points[sel], samples, radius)[0]
            res["passes"].append(entry)
    bar.update()
    bar.close()
    res["coverage_radius"] = radius
    res["cloud"] = cloud
    res["covered_samples"] = (samples, covered)
    res["eval_s"] = time.perf_counter() - t0
    return res


def summary_lines(res: dict) -> list:
    mm = units.m_to_mm
    out = [f"{res['workpiece']}: {res['n_profiles']} profiles, {res['n_points']} points"
           + (f" ({res['transfer_profiles_left_out']} profiles on the transfers left out)"
              if res.get("transfer_profiles_left_out") else "")]
    for key, label in (("latched", "latched  "), ("unlatched", "un-latched")):
        if key not in res:
            continue
        r, i = res[key]["rendered"], res[key]["ideal"]
        of = f" (on {r['n']:,} of its {res['n_points']:,} points)" if r["n"] < res["n_points"] else ""
        out.append(f"  {label} distance to the rendered surface: RMS {mm(r['rms']):.4f} mm, p99 {mm(r['p99']):.4f} mm, "
                   f"max {mm(r['max']):.4f} mm{of}")
        out.append(f"  {label} distance to the ideal shape     : RMS {mm(i['rms']):.4f} mm, p99 {mm(i['p99']):.4f} mm, "
                   f"max {mm(i['max']):.4f} mm" + (" (planar faces: the rendered surface)" if i.get("same_as_rendered") else ""))
        if "alignment" in res[key]:
            a = res[key]["alignment"]
            out.append(f"  {label} alignment error (vs the true pose): RMS {mm(a['rms']):.4f} mm, max {mm(a['max']):.4f} mm")
    if "coverage_scanned_side" in res:
        out.append(f"  coverage of the scanned side ({res['scanned_side_share']:.1%} of the part): "
                   f"{res['coverage_scanned_side']:.1%} within {mm(res['coverage_radius']):g} mm of a point")
    out.append(f"  coverage of the exposed surface (all but the face on the table): {res['coverage_part']:.2%} "
               f"within {mm(res['coverage_radius']):g} mm of a point")
    if "visible_share" in res:
        out.append(f"  the probe can see {res['visible_share']:.2%} of the exposed surface at all (from anywhere "
                   f"above the table); the scan covers {res['coverage_of_visible']:.2%} of that")
    if "noise_at_median" in res:
        nm = res["noise_at_median"]
        out.append(f"  probe noise at the scan's median range {mm(nm['depth']):.1f} mm and incidence "
                   f"{nm['incidence_deg']:.1f} deg: sigma {mm(nm['sigma']) * 1e3:.1f} um (2 sigma "
                   f"{2 * mm(nm['sigma']) * 1e3:.1f} um); latched RMS {mm(res['latched']['rendered']['rms']) * 1e3:.1f} um")
    if res.get("lost_points"):
        lost = res["lost_points"]
        out.append("  lit but not returned: " + ", ".join(f"{k} {v}" for k, v in lost.items()))
    for p in res.get("passes", []):
        if not p["n_points"]:
            out.append(f"  {p['name']:<24}: no points")
            continue
        out.append(f"  {p['name']:<24}: {p['n_profiles']:5d} profiles {p['n_points']:8d} points, RMS "
                   f"{mm(p['rms']) * 1e3:6.1f} um, p99 {mm(p['p99']) * 1e3:6.1f} um, max {mm(p['max']) * 1e3:6.1f} um, "
                   f"coverage {p['coverage']:.1%}")
    return out


def write_outputs(res: dict, out: Path, stem: str = "cloud", extra_lines=(), progress: bool = False,
                  submit=None) -> list:
    """PLY + NPZ of the cloud, its picture and the coverage picture (PNG), the
    summary (JSON + TXT) in ``out``; a progress bar over the files.  ``submit(fn,
    *args, **kwargs)``: the two pictures are handed to it instead (e.g. a worker
    process: their arguments are small, the cloud's picture points chosen here);
    what it returns stands in their place in the returned list."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cloud = res["cloud"]
    summary = {k: v for k, v in res.items() if k not in ("cloud", "covered_samples")}
    lines = summary_lines(res) + list(extra_lines)
    pictures = [(plot_cloud, (PointCloud(picture_points(cloud.points)), out / f"{stem}.png"),
                 {"title": f"{res['workpiece']}: {len(cloud)} points"})]
    if "covered_samples" in res:
        samples, covered = res["covered_samples"]
        pictures.append((plot_workpiece_coverage, (res["workpiece"], samples, covered, out / f"{stem}_coverage.png"),
                         {"title": f"{res['workpiece']}: {res['coverage_part']:.2%} of the exposed surface measured"}))
    steps = [lambda: cloud.write_ply(out / f"{stem}.ply"), lambda: cloud.save_npz(out / f"{stem}.npz")]
    if submit is None:
        steps += [lambda fn=fn, a=a, k=k: fn(*a, **k) for fn, a, k in pictures]
    else:
        handed = [submit(fn, *a, **k) for fn, a, k in pictures]
        steps += [lambda h=h: h for h in handed]
    steps.append(lambda: atomic_write_bytes(out / f"{stem}_summary.json",
                                            (json.dumps(summary, indent=2, default=float) + "\n").encode()))
    steps.append(lambda: atomic_write_bytes(out / f"{stem}_summary.txt", ("\n".join(lines) + "\n").encode()))
    return [step() for step in tqdm(steps, desc="writing", unit="file", disable=not progress, leave=False)]


# The cloud's picture shows this many of its points at most (a seeded random choice).
PICTURE_POINTS = 30000


def picture_points(points, max_points: int = PICTURE_POINTS) -> np.ndarray:
    """The points a cloud's picture shows: all, or a seeded random ``max_points``."""
    p = np.asarray(points)
    if len(p) <= max_points:
        return p
    return p[np.random.default_rng(0).choice(len(p), max_points, replace=False)]


def plot_workpiece_coverage(workpiece: str, samples, covered, file, title: str = "") -> Path:
    """``plot_coverage`` on the workpiece's rendered mesh."""
    return plot_coverage(SurfaceMesh.of_workpiece(workpiece), samples, covered, file, title)


def plot_cloud(cloud: PointCloud, file, title: str = "", max_points: int = PICTURE_POINTS, covered=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = units.m_to_mm(picture_points(cloud.points, max_points))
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


def plot_coverage(mesh: SurfaceMesh, samples, covered, file, title: str = "") -> Path:
    """The part's mesh, each triangle coloured by the share of its surface samples
    that were measured (green) or not (red); two views (from the front-above and
    from the back-above, or from the back-below for a part whose exposed surface
    faces down in good part, like a sphere's underside).  The face on the table (and a sphere's stem) is grey."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LinearSegmentedColormap
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    _, tri, _ = mesh.closest(samples)
    n = len(mesh.triangles)
    hits = np.bincount(tri, weights=np.asarray(covered, dtype=float), minlength=n)
    count = np.bincount(tri, minlength=n)
    share = np.where(count > 0, hits / np.maximum(count, 1), np.nan)
    cmap = LinearSegmentedColormap.from_list("cov", ["#d62728", "#ffdd57", "#2ca02c"])
    colours = cmap(np.nan_to_num(share, nan=1.0))
    from scancell.models.generate import UNEXPOSED_LABELS

    colours[np.isnan(share) | np.isin(mesh.labels, UNEXPOSED_LABELS)] = (0.7, 0.7, 0.7, 1.0)
    T = units.m_to_mm(mesh.triangles)
    fig = plt.figure(figsize=(11, 5))
    # The second view from below when a good part of the exposed surface faces down
    # (a sphere's underside), else from the back-above.
    exposed = ~np.isin(mesh.labels, UNEXPOSED_LABELS)
    a = mesh.areas()
    down = a[exposed & (mesh.face_normals()[:, 2] < -0.3)].sum() > 0.05 * a[exposed].sum()
    for i, (elev, azim) in enumerate(((30, -60), (-30 if down else 30, 120))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(T, facecolors=colours, edgecolors="none"))
        lo, hi = T.reshape(-1, 3).min(axis=0), T.reshape(-1, 3).max(axis=0)
        ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo + 1e-9)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x mm"), ax.set_ylabel("y mm"), ax.set_zlabel("z mm")
    sm = plt.cm.ScalarMappable(cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="share of the triangle measured")
    fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write_bytes(Path(file), buf.getvalue())
