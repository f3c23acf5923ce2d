"""The simulated laser probe, trigger-latched alignment, clouds and their files."""

import numpy as np
import pytest

from scancell.diagrams import scanning as S
from scancell.diagrams.probe import LaserProbeConfig
from scancell.scanning import evaluation as E
from scancell.scanning.alignment import LaserLine, Profile, align_profiles, alignment_errors, depth_line_to_probe_points
from scancell.scanning.point_cloud import PointCloud, SurfaceMesh
from scancell.planning.scan_paths import ScanPath, predefined_path

SIGMA = LaserLine().sigma
BOUND = 2 * SIGMA + 0.005e-3  # the acceptance bound on the RMS distance


@pytest.fixture(scope="module")
def moving_scan():
    """80 helix locations on the cylinder, the table turning with the helix so each
    location stays beside the arm (theta = 110 deg - its azimuth: -15 deg/s)."""
    full = predefined_path("cylinder")
    path = ScanPath(full.X_TP[:80], dt=full.dt, standoff=full.standoff, workpiece="cylinder")
    azimuth = np.unwrap(np.arctan2(path.X_TP[:, 1, 3], path.X_TP[:, 0, 3]))
    theta = np.deg2rad(110.0) - azimuth
    omega = np.gradient(theta, path.dt)
    run = S.kinematic_scan("cylinder", path, theta, omega, None, LaserProbeConfig())
    return run


def test_kinematic_scan_latched_cloud_is_within_the_noise_bound(moving_scan):
    assert moving_scan.reachable.all()
    res = E.evaluate(moving_scan, LaserLine(), unlatched=False)
    r = res["latched"]["rendered"]
    assert r["n"] > 20000
    assert r["rms"] <= BOUND, r
    # The noise is along the beam, so the RMS distance is close to sigma (not far below).
    assert r["rms"] > 0.5 * SIGMA
    assert res["latched"]["alignment"]["max"] < 2e-6  # encoder quantization only
    assert res["coverage_scanned_side"] >= 0.95


def test_unlatched_alignment_is_worse_when_the_table_moves(moving_scan):
    lat = alignment_errors(moving_scan.profiles, moving_scan.theta_true, theta="latched")
    later = alignment_errors(moving_scan.profiles, moving_scan.theta_true, theta="read_later")
    # 15 deg/s for one 40 ms acquisition period at r = 60 mm: ~0.63 mm.
    assert np.sqrt(np.mean(later**2)) > 0.5e-3
    assert np.sqrt(np.mean(later**2)) > 100 * np.sqrt(np.mean(lat**2))


def test_aligning_a_chunk_at_a_time_gives_the_same_cloud_and_reports_progress(moving_scan, monkeypatch):
    from scancell.scanning import alignment as A

    whole = align_profiles(moving_scan.profiles)
    monkeypatch.setattr(A, "ALIGN_CHUNK_PROFILES", 7)  # chunks of 7 profiles, the last one short
    seen = []
    chunked = align_profiles(moving_scan.profiles, on_progress=lambda k, n: seen.append((k, n)))
    n = len(moving_scan.profiles)
    assert seen[-1] == (n, n) and len(seen) == -(-n // 7) and [k for k, _ in seen] == sorted(k for k, _ in seen)
    for a, b in ((whole.points, chunked.points), (whole.normals, chunked.normals), (whole.profile, chunked.profile)):
        np.testing.assert_array_equal(a, b)
    assert whole.meta == chunked.meta


def test_ply_opens_with_trimesh_and_holds_the_npz_points(moving_scan, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    cloud = align_profiles(moving_scan.profiles)
    ply, npz = cloud.write_ply(tmp_path / "c.ply"), cloud.save_npz(tmp_path / "c.npz")
    loaded = trimesh.load(ply)
    back = PointCloud.load_npz(npz)
    np.testing.assert_array_equal(np.asarray(loaded.vertices), back.points)
    np.testing.assert_array_equal(back.points, cloud.points)
    assert not list(tmp_path.glob("*.tmp*"))  # atomic writes leave nothing behind


def test_simulated_scan_pairs_profiles_with_their_latched_pose():
    """The real diagram (arm servo, table firmware, trigger, latches): the probe's
    deferred pairing gives each profile the pose of its own trigger instant."""
    from scancell.diagrams.scan_cli import simulate_scan
    from scancell.diagrams.scenario import load_scenario

    scenario = load_scenario(scenario_name="Default", scenario_text="{max_locations: 8, map_angles: 90}")
    run, cell, _ = simulate_scan(scenario, progress=False)
    assert len(run.profiles) >= 30
    err = alignment_errors(run.profiles, run.theta_true)
    assert err.max() < 5e-6, err.max()
    mesh = SurfaceMesh.of_workpiece("cylinder")
    d = mesh.distances(align_profiles(run.profiles).points)
    assert np.sqrt(np.mean(d**2)) <= BOUND


def test_bad_input_gives_clear_errors():
    line = LaserLine()
    with pytest.raises(ValueError, match="no profiles"):
        align_profiles([])
    with pytest.raises(ValueError, match="NaN"):
        Profile(np.array([[0.0, 0.0, np.nan]]), [0], np.zeros(6), 0.0)
    with pytest.raises(ValueError, match="latched table angle"):
        Profile(np.zeros((1, 3)), [0], np.zeros(6), np.nan)
    with pytest.raises(ValueError, match="all 1 profiles are empty"):
        align_profiles([Profile(np.zeros((0, 3)), [], np.zeros(6), 0.0)])
    with pytest.raises(ValueError, match="400 values"):
        depth_line_to_probe_points(np.zeros(10), line)
    with pytest.raises(ValueError, match="NaN"):
        PointCloud(np.array([[np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="missing"):
        align_profiles([Profile(np.zeros((1, 3)), [0], np.zeros(6), 0.0)], theta="read_later")
    with pytest.raises(ValueError, match="odd number of rows"):
        LaserLine(height_px=2)


def test_depth_line_keeps_only_the_measuring_range():
    line = LaserLine()
    row = np.full(line.width_px, 0.15)
    row[:10] = np.inf  # too far
    row[10:20] = 0.0  # too close
    pts, pix = depth_line_to_probe_points(row, line)
    assert len(pts) == line.width_px - 20 and pix[0] == 20
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-12)  # 150 mm = the probe frame
    assert np.isclose(np.ptp(pts[:, 0]), line.line_length * (line.width_px - 1) / line.width_px * (pix.size / pix.size), rtol=0.1)


def test_library_distances_equal_the_exact_grid_search():
    """libigl's AABB distances against the hand-written exact reference, on a small
    noisy cloud with outliers on every workpiece."""
    from scancell.scanning.point_cloud import grid_search_distances

    rng = np.random.default_rng(3)
    for wp in ("cylinder", "sphere", "mold", "block"):
        mesh = SurfaceMesh.of_workpiece(wp)
        pts, nrm, _ = mesh.sample(0.004)
        pts = pts[:3000] + rng.normal(0, 2e-5, (min(3000, len(pts)), 1)) * nrm[:3000]
        pts[::50] += rng.normal(0, 3e-3, pts[::50].shape)
        d_lib, d_ref = mesh.distances(pts), grid_search_distances(mesh.triangles, pts)
        assert d_lib.shape == d_ref.shape and d_ref.max() > 1e-3
        np.testing.assert_allclose(d_lib, d_ref, rtol=0, atol=1e-12)


def _brute_first_hits(triangles, o, d):
    """Reference first hits: every ray against every triangle (Moller-Trumbore, double)."""
    a, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    tri, t = np.full(len(o), -1), np.full(len(o), np.inf)
    for i in range(len(o)):
        p = np.cross(d[i], e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(all="ignore"):
            s = o[i] - a
            u = np.einsum("ij,ij->i", s, p) / det
            q = np.cross(s, e1)
            v = (q @ d[i]) / det
            ti = np.einsum("ij,ij->i", e2, q) / det
        ok = (np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (ti > 0)
        if ok.any():
            k = np.nonzero(ok)[0][np.argmin(ti[ok])]
            tri[i], t[i] = k, ti[k]
    return tri, t


def test_first_ray_hits_equal_a_brute_force_reference():
    """Embree's first hits (t solved again in double on the hit triangle) against every
    ray x every triangle, on rays from all around each workpiece: the probe model's
    camera line of sight and the visibility ceiling rest on these."""
    rng = np.random.default_rng(5)
    for wp in ("cylinder", "sphere", "mold", "block", "stepped"):
        mesh = SurfaceMesh.of_workpiece(wp)
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        o = rng.uniform(lo - 0.2, hi + 0.2, (300, 3))
        d = rng.uniform(lo, hi, (300, 3)) - o  # toward the part ...
        d[::3] = rng.normal(size=(100, 3))  # ... and anywhere
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        tri, t = mesh.first_hits(o, d)
        ref_tri, ref_t = _brute_first_hits(mesh.triangles, o, d)
        assert (ref_tri >= 0).sum() > 100 and (ref_tri < 0).sum() > 0
        # Misses agree; hits agree in t to 1 nm (an edge may be shared: the t is the same).
        np.testing.assert_array_equal(tri < 0, ref_tri < 0)
        np.testing.assert_allclose(t[tri >= 0], ref_t[tri >= 0], rtol=0, atol=1e-9)
        # max_t cuts hits beyond it.
        tri_c, t_c = mesh.first_hits(o, d, max_t=0.2)
        np.testing.assert_array_equal(tri_c >= 0, (ref_tri >= 0) & (ref_t <= 0.2))


def test_geometry_the_renderer_leaves_out_is_never_in_the_cameras_view():
    """UNSEEN_BODIES (drawn by no renderer) against the camera's view: points on
    their surfaces, for random arm configurations within the joint limits, never fall
    between the clipping planes inside (a widened) field of view -- while the bodies
    the renderer keeps (the base, links 1-2, the table) do, in some configurations."""
    from pydrake.geometry import Box, Cylinder, Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from scancell.diagrams.probe import _NEAR_CLIP, PROBE_BODY, UNSEEN_BODIES
    from scancell.models import cell as C
    from scancell.models.loader import add_scan_cell

    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    add_scan_cell(plant, "cylinder", collision=False)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    insp = sg.model_inspector()
    rng = np.random.default_rng(0)
    shapes = []  # (body name, body, surface points in the body frame)
    for gid in insp.GetAllGeometryIds(Role.kPerception):
        shape, body = insp.GetShape(gid), plant.GetBodyFromFrameId(insp.GetFrameId(gid))
        if isinstance(shape, Box):
            half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
            p = rng.uniform(-1, 1, (300, 3))
            k = rng.integers(0, 3, 300)
            p[np.arange(300), k] = np.sign(p[np.arange(300), k])
            p *= half
        elif isinstance(shape, Cylinder):
            a, z = rng.uniform(0, 2 * np.pi, 300), rng.uniform(-0.5, 0.5, 300) * shape.length()
            r = np.where(np.arange(300) % 3 == 0, shape.radius() * np.sqrt(rng.random(300)), shape.radius())
            z = np.where(r < shape.radius(), np.sign(z) * shape.length() / 2, z)  # caps, then the side
            p = np.c_[r * np.cos(a), r * np.sin(a), z]
        else:
            continue  # the workpiece mesh: always drawn
        X_BG = insp.GetPoseInFrame(gid).GetAsMatrix4()
        shapes.append((body.name(), body, p @ X_BG[:3, :3].T + X_BG[:3, 3]))
    line = LaserLine()
    tan_x, tan_y = 1.5 * (line.width_px / 2) / line.focal_px, 50 * (line.height_px / 2) / line.focal_px
    far = line.depth_range[1] + 0.01
    qi = [plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES]
    x = np.zeros(plant.num_positions())
    seen = set()
    camera = plant.GetBodyByName(PROBE_BODY)
    for _ in range(600):
        x[qi] = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER)
        plant.SetPositions(ctx, x)
        X_CW = plant.EvalBodyPoseInWorld(ctx, camera).inverse()
        for name, body, p in shapes:
            X_CB = (X_CW @ plant.EvalBodyPoseInWorld(ctx, body)).GetAsMatrix4()
            c = p @ X_CB[:3, :3].T + X_CB[:3, 3]
            z = c[:, 2]
            if np.any((z >= _NEAR_CLIP) & (z <= far) & (np.abs(c[:, 0]) <= tan_x * z) & (np.abs(c[:, 1]) <= tan_y * z)):
                seen.add(name)
    assert not seen & set(UNSEEN_BODIES), f"in the camera's view: {seen & set(UNSEEN_BODIES)}"
    assert {"base_link", "link1", "table_disc"} <= seen  # the check finds what can be seen
    from scancell.diagrams.probe import hide_unseen_geometry

    assert hide_unseen_geometry(plant, sg) >= len(UNSEEN_BODIES)
    left = {plant.GetBodyFromFrameId(insp.GetFrameId(g)).name() for g in insp.GetAllGeometryIds(Role.kPerception)}
    assert not left & set(UNSEEN_BODIES) and {"base_link", "link1", "link2", "workpiece"} <= left


def test_noise_free_profiles_lie_on_the_surface_whatever_the_view():
    """An ideal probe (no noise, no model) sees the block's top from views tilted
    30 deg along the laser line and 30 deg across it: every point lies on the face.
    The renderer casts pixel u's ray through its centre (u + 0.5 in its pixel
    coordinates); a half-pixel slip (0.05 mm at 150 mm) moves points along x_P or
    y_P, which a tilted face shows: ~25 um here."""
    from scancell.planning.scan_paths import _frames_from_view
    from scancell.scanning.passes import ScanPass, ScanPlan

    x = np.linspace(-0.03, 0.03, 5)
    top = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.06)])
    t = np.deg2rad(30.0)
    X = []
    for view, line_dir in (((np.sin(t), 0.0, -np.cos(t)), (1.0, 0.0, 0.0)),  # tilted along the line
                           ((0.0, np.sin(t), -np.cos(t)), (1.0, 0.0, 0.0))):  # tilted across it
        X.append(_frames_from_view(top, np.tile(view, (len(x), 1)), np.tile(line_dir, (len(x), 1)), 0.150))
    path = ScanPath(np.concatenate(X), dt=0.2, workpiece="block")
    planned = S.plan_scan(ScanPlan("block", [ScanPass("tilted", path)]), n_angles=36)
    run = S.kinematic_plan_scan(planned, LaserProbeConfig(line=LaserLine(sigma=0.0), model=None))
    assert len(run.profiles) == 10
    d = SurfaceMesh.of_workpiece("block").distances(align_profiles(run.profiles).points)
    assert len(d) > 3000 and d.max() < 2e-6, d.max()


def test_compiled_profile_steps_equal_their_numpy_formulas():
    """The probe's per-profile compiled steps against the numpy they replaced: the
    depth row's points in P (elementwise: bitwise), the probe pose in T of one
    latched pose (``probe_in_table``'s one-pose path against its batched path) and
    the camera rays of the probe model."""
    from scancell.models import cell as C
    from scancell.planning import kinematics as K
    from scancell.scanning.alignment import probe_in_table
    from scancell.scanning.probe_model import ProbeModel, _camera_rays

    line = LaserLine()
    rng = np.random.default_rng(9)
    lo, hi = line.depth_range
    for _ in range(20):
        d = rng.uniform(lo - 0.02, hi + 0.02, line.width_px).astype(np.float32)
        d[rng.random(line.width_px) < 0.1] = np.inf
        d[rng.random(line.width_px) < 0.05] = np.nan
        p, u = depth_line_to_probe_points(d, line)
        z = d.astype(float)
        keep = np.nonzero(np.isfinite(z) & (z >= lo) & (z <= hi))[0]
        x = (keep.astype(float) + 0.5 - line.center_x) / line.focal_px * z[keep]
        np.testing.assert_array_equal(u, keep)
        np.testing.assert_array_equal(p, np.column_stack([x, np.zeros(len(x)), z[keep]]) - K.X_FP()[:3, 3])
    layout = C.DEFAULT_LAYOUT
    camera_P = ProbeModel().camera_in_P(layout.probe_standoff)
    for _ in range(50):
        q, theta = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER), rng.uniform(-np.pi, np.pi)
        X = probe_in_table(q, theta, layout)
        ref = K.invert_transform(K.X_WT(theta, layout)) @ K.probe_pose(q, layout)
        assert np.abs(X - ref).max() <= 1e-15  # equal here, bit for bit (kinematics.dot3_as_blas)
        pts = rng.normal(0, 0.03, (int(rng.integers(1, 400)), 3))
        R, t = X[:3, :3].copy(), X[:3, 3].copy()
        cam, ray, dist = np.empty(3), np.empty(pts.shape), np.empty(len(pts))
        _camera_rays(pts, R, t, camera_P, cam, ray, dist)
        ray_ref = pts @ R.T + t - (R @ camera_P + t)
        dist_ref = np.linalg.norm(ray_ref, axis=1)
        np.testing.assert_allclose(dist, dist_ref, rtol=1e-15, atol=0)
        np.testing.assert_allclose(ray, ray_ref / dist_ref[:, None], rtol=0, atol=1e-15)
