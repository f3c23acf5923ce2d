"""Whole-part scans: the realistic probe model, multi-pass plans joined by transfers,
and what they are worth (coverage, latched vs un-latched on a non-symmetric part)."""

import numpy as np
import pytest

from scancell import units
from scancell.scanning.alignment import LaserLine
from scancell.scanning.point_cloud import SurfaceMesh
from scancell.scanning.probe_model import ProbeModel, camera_sees, measure
from scancell.scanning.passes import TRANSFER_STEP, join, propose_passes

STANDOFF = 0.150


def _quad(a, b, c, d):
    return [[a, b, c], [a, c, d]]


def _floor_and_wall():
    """A floor z = 0 (x, y in +-0.1) and a wall x = 0.02, 0 <= z <= 0.05, facing -x."""
    tris = _quad([-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0])
    tris += _quad([0.02, -0.1, 0], [0.02, -0.1, 0.05], [0.02, 0.1, 0.05], [0.02, 0.1, 0])
    tris += _quad([0.02, 0.1, 0], [0.02, 0.1, 0.05], [0.02, -0.1, 0.05], [0.02, -0.1, 0])  # its back face
    return SurfaceMesh(np.array(tris, dtype=float), np.array(["floor"] * 2 + ["wall"] * 4))


def _looking_down(x, tilt_deg=0.0, y=0.0):
    """X_TP over the floor point (x, y, 0): z_P down, tilted about x_P by tilt_deg."""
    t = np.deg2rad(tilt_deg)
    z = np.array([0.0, np.sin(t), -np.cos(t)])
    xa = np.array([1.0, 0.0, 0.0])
    X = np.eye(4)
    X[:3, :3] = np.column_stack([xa, np.cross(z, xa), z])
    X[:3, 3] = [x, y, 0.0]
    return X


def test_camera_line_of_sight_is_blocked_by_the_part():
    mesh = _floor_and_wall()
    p = np.array([[0.0, 0.0, 0.0], [-0.05, 0.0, 0.0]])
    n = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    # A camera beyond the wall (x > 0.02, low) cannot see the floor in front of it.
    assert not camera_sees(p, n, np.array([0.1, 0.0, 0.02]), mesh, 1e-4).any()
    assert camera_sees(p, n, np.array([-0.05, 0.06, 0.15]), mesh, 1e-4).all()
    # A camera below the floor: the point faces away from it.
    assert not camera_sees(p, n, np.array([0.0, 0.0, -0.1]), mesh, 1e-4).any()


def test_no_return_past_the_maximum_incidence_and_noise_grows():
    mesh = _floor_and_wall()
    model = ProbeModel()
    x = np.linspace(-0.015, 0.015, 101)
    pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])  # in P: the floor, P on it
    flat = measure(pts, np.arange(101), _looking_down(-0.06), mesh, model, STANDOFF, 0, 7)
    assert len(flat.points_P) >= 95  # all but the line's ends (edges)
    def tilted(deg):  # the same floor points, seen with the view tilted (points stay on the floor)
        X = _looking_down(-0.06, deg)
        pts_T = np.column_stack([x - 0.06, np.zeros_like(x), np.zeros_like(x)])
        return measure((pts_T - X[:3, 3]) @ X[:3, :3], np.arange(101), X, mesh, model, STANDOFF, 0, 7)

    # Past 65 deg: nothing.  The camera on the far side sees the floor at 70 + 22 deg:
    # from behind, lost to the camera; on the near side at 48 deg, lost to incidence.
    assert len(tilted(-70.0).points_P) == 0 and tilted(-70.0).lost["incidence"] == 101
    assert len(tilted(70.0).points_P) == 0 and tilted(70.0).lost["camera"] == 101
    # 60 deg: half way up the dropout ramp (55-65 deg): about half return.
    half = tilted(-60.0)
    assert 30 <= len(half.points_P) <= 70 and np.allclose(np.rad2deg(half.incidence), 60.0, atol=1.0)
    assert len(tilted(-50.0).points_P) >= 95
    assert model.sigma(0.2, 0.0) > 1.7 * model.sigma(0.15, 0.0) > 1.7 * model.sigma(0.11, 0.0)
    assert model.sigma(0.15, np.deg2rad(60)) == pytest.approx(2 * model.sigma(0.15, 0.0))
    # Seeded per profile: the same index gives the same draws, another index others.
    again = measure(pts, np.arange(101), _looking_down(-0.06), mesh, model, STANDOFF, 0, 7)
    other = measure(pts, np.arange(101), _looking_down(-0.06), mesh, model, STANDOFF, 0, 8)
    np.testing.assert_array_equal(flat.points_P, again.points_P)
    assert not np.array_equal(flat.points_P[:, 2], other.points_P[:len(flat.points_P), 2])


def test_transfers_join_the_passes_in_short_steps():
    plan = propose_passes("cylinder")
    path, labels = join(plan)
    assert set(np.unique(labels)) == {-1, 0, 1, 2}
    assert len(path) == sum(len(p.path) for p in plan.passes) + int((labels < 0).sum())
    flange = path.X_TP[:, :3, 3] - STANDOFF * path.X_TP[:, :3, 2]
    jumps = np.linalg.norm(np.diff(flange, axis=0), axis=1)
    around = (labels[1:] < 0) | (labels[:-1] < 0)
    assert jumps[around].max() <= TRANSFER_STEP + 1e-9


def test_bad_plan_input_is_named():
    with pytest.raises(ValueError, match="unknown workpiece 'vase'"):
        propose_passes("vase")
    with pytest.raises(ValueError, match="max_incidence_deg"):
        ProbeModel(max_incidence_deg=95.0)


@pytest.fixture(scope="module")
def block_scan():
    """The block's whole-part scan as ``scancell plan-scan --workpiece block`` runs it:
    the passes 6 mm apart, one map and one Ray Shooting plan, simulated in the whole
    cell (arm servo, table firmware, trigger, latches, the probe)."""
    from scancell.diagrams import scanning as S
    from scancell.diagrams.scan_cli import S_SIM_STEP
    from scancell.diagrams.scenario import load_scenario
    from scancell.scanning import evaluation as E

    scenario = load_scenario(scenario_name="Default", scenario_text="{workpiece: block}")
    plan = propose_passes("block", standoff=scenario.standoff_mm / 1e3, dt=scenario.dt_s, step=S_SIM_STEP)
    planned = S.plan_scan(plan, n_angles=scenario.map_angles, flags=scenario.flags, layout=scenario.cell_layout,
                          limits=scenario.table_limits)
    from scancell.diagrams.simulate import check_trajectory

    run, cell, result = S.simulated_plan_scan(planned, scenario, progress=False)
    assert result.completed
    # Every second logged sample (20 ms apart): the wrist flips it guards against lasted 60 ms.
    return planned, E.evaluate(run, LaserLine(), model=ProbeModel()), check_trajectory(cell, result, every=2)


def test_block_multi_pass_covers_the_exposed_surface(block_scan):
    planned, res, _ = block_scan
    assert res["coverage_part"] >= 0.99, res["coverage_part"]
    names = [p["name"] for p in res["passes"]]
    assert names[:3] == planned.plan.names
    assert all(p["n_points"] > 1000 for p in res["passes"][:3])
    # Every pass alone covers less than the whole.
    assert max(p["coverage"] for p in res["passes"]) < res["coverage_part"]
    sigma = res["noise_at_median"]["sigma"]
    # The render and the latch see the same instant, the table and the arm both
    # moving: the latched cloud is as accurate as the noise, on the walls too (a
    # step between them -- sampled plant output ports -- put whole profiles ~1 mm off).
    lat = res["latched"]["rendered"]
    assert lat["rms"] <= 2 * sigma and lat["max"] < 0.3e-3, lat
    assert all(p["rms"] <= 2 * sigma for p in res["passes"][:3]), res["passes"]


def test_block_scan_stays_within_the_joint_limits_and_clear_of_the_part(block_scan):
    """The executed trajectory (every logged sample) against the joint limits and the
    cell's geometry.  The wall bands round the block's corners a few degrees a
    location: one step from wall to wall had swung the arm past joint 4's limit (by
    39 deg) and the probe body into the block (0.7 mm)."""
    *_, chk = block_scan
    assert chk.ok, (chk.clearance_text(), np.rad2deg(chk.joint_margin))
    assert chk.probe_clearance > 0.01 and chk.arm_clearance > 0.01, chk.clearance_text()


def test_latched_beats_unlatched_on_the_block(block_scan):
    """The block is not round: an angle error turns its walls, so the distance to the
    surface shows it (on a cylinder it slides points along the surface).  The
    un-latched angle is read one acquisition period (40 ms) later, with the table at
    up to ~13 deg/s as planned (faster round the corners): a wall point moves along
    its normal by that angle times its distance along the wall (up to 60 mm).
    Measured 12.7x the latched RMS (the probe's noise); the alignment error ~1500x."""
    _, res, _ = block_scan
    lat, unl = res["latched"]["rendered"]["rms"], res["unlatched"]["rendered"]["rms"]
    assert unl >= 10 * lat, (lat, unl, unl / lat)
    assert res["unlatched"]["alignment"]["rms"] >= 100 * res["latched"]["alignment"]["rms"]


def test_sphere_on_its_stem_is_one_closed_surface_and_the_stem_is_not_counted():
    """The sphere's mesh: the sphere down to the ring where the stem meets it, the
    stem, its foot; closed and turned outward (volume = sphere + stem less the cap
    inside the stem, within the facets' 0.3 %); the stem and the foot are left out of
    the surface samples that coverage counts; ideal distances see both."""
    from scancell.models import cell as C
    from scancell.scanning.point_cloud import ideal_distances

    wp = C.workpiece("sphere")
    r, r_stem, stem = wp.size
    mesh = SurfaceMesh.of_workpiece("sphere")
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    directed = {tuple(e) for e in edges}
    assert len(directed) == len(edges) and all((b, a) in directed for a, b in directed)  # closed, consistent
    T = mesh.triangles
    volume = np.einsum("ij,ij->i", T.mean(axis=1), np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi * r**3 + np.pi * r_stem**2 * stem, rel=3e-3)
    pts, _, labels = mesh.sample(0.002)
    assert set(labels) == {"side"} and pts[:, 2].min() >= stem - 1e-9
    # The lowest sampled point is at the stem's ring: the junction, 80 deg below the equator.
    assert np.rad2deg(np.arcsin((pts[:, 2].min() - wp.sphere_centre_z) / r)) == pytest.approx(-79.7, abs=0.2)
    on_stem = np.c_[r_stem * np.cos([0.3, 2.0]), r_stem * np.sin([0.3, 2.0]), [0.02, 0.1]]
    np.testing.assert_allclose(ideal_distances(on_stem, "sphere"), 0.0, atol=1e-12)
    # Samples on the facets: a quad's middle lies up to ~33 um inside the ideal sphere.
    np.testing.assert_allclose(ideal_distances(pts, "sphere"), 0.0, atol=35e-6)


def test_sphere_bands_reach_under_the_equator_down_to_the_stem():
    """Every location of the sphere's passes -- the bands under the equator, the probe
    below the sphere looking up, included -- is reachable and collision-free at some
    table angle (the configuration map: nothing left out), and a kinematic scan of
    them covers >= 99 % of the sphere (its stem is the holder, not counted)."""
    from scancell.diagrams import scanning as S
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.scanning import evaluation as E

    plan = propose_passes("sphere", step=0.003)
    assert plan.names[-1] == "band at -72 deg"
    planned = S.plan_scan(plan, n_angles=72)
    assert planned.dropped == {} and planned.plan.names == plan.names
    config = LaserProbeConfig()
    res = E.evaluate(S.kinematic_plan_scan(planned, config), config.line, model=ProbeModel())
    assert res["coverage_part"] >= 0.99, res["coverage_part"]
    assert all(p["n_points"] > 5000 for p in res["passes"]), [p["n_points"] for p in res["passes"]]
    assert res["latched"]["rendered"]["rms"] <= 2 * res["noise_at_median"]["sigma"]
    # Its joints keep off their limits at the planned table angles (the plan's joint
    # margin floor on the map); without the floor the plan rides joint 5's limit.
    from scancell.models import cell as C
    from scancell.planning import kinematics as K

    def worst_margin_deg(p):
        q, ok = K.pick_branch(*K.ik(K.flange_target(p.path.X_TP, p.traj.theta)), K.DEFAULT_FLAGS)
        assert ok.all()
        m = np.minimum(q - C.JOINT_LOWER, C.JOINT_UPPER - q)[:, [0, 1, 2, 4]]
        return np.rad2deg(m.min())

    def largest_q6_step_deg(p):
        """Joint 6 followed along the plan's locations as the arm follower does (the IK
        nearest the last q within the limits, ik_near_kernel): its largest step."""
        X_WF = K.flange_target(p.path.X_TP, p.traj.theta)
        branch = K.ConfigFlags.parse(K.DEFAULT_FLAGS).branch
        q_prev, q, steps = K.pick_branch(*K.ik(X_WF[0]), K.DEFAULT_FLAGS)[0], np.empty(6), []
        for X in X_WF[1:]:
            assert K.ik_near_kernel(X, q_prev, branch, q)
            steps.append(abs(q[5] - q_prev[5]))
            q_prev = q.copy()
        return np.rad2deg(max(steps))

    assert plan.joint_margin_deg == 4.0 and plan.q6_max_deg == 150.0
    assert worst_margin_deg(planned) >= 3.0
    assert largest_q6_step_deg(planned) < 30.0
    # Without the floor the plan rides joint 5's limit; without the joint 6 bound, the
    # arm circles the cap with the table still and joint 6 winds to +-360 deg, where
    # the follower's next IK is a turn away.
    plan.joint_margin_deg = plan.q6_max_deg = None
    free = S.plan_scan(plan, n_angles=72)
    assert worst_margin_deg(free) < 1.0
    assert largest_q6_step_deg(free) > 180.0


def test_stepped_part_is_its_true_boundary_and_its_passes_reach_everywhere():
    """The two-step block: faces turned outward, its volume and area those of the two
    steps (no face inside the solid), the bottom alone on the table; its passes (both
    tops, the two wall bands) all reachable on a configuration map."""
    from scancell.diagrams import scanning as S
    from scancell.models import cell as C

    x, y, zl, zh = C.workpiece("stepped").size
    mesh = SurfaceMesh.of_workpiece("stepped")
    T, n = mesh.triangles, mesh.face_normals()
    c = T.mean(axis=1)

    def inside(p):
        return ((np.abs(p[:, 0]) < x / 2) & (np.abs(p[:, 1]) < y / 2) & (p[:, 2] > 0)
                & (p[:, 2] < np.where(p[:, 0] < 0, zl, zh)))

    assert not inside(c + 1e-4 * n).any() and inside(c - 1e-4 * n).all()
    volume = np.einsum("ij,ij->i", c, np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])).sum() / 6
    assert volume == pytest.approx(x * y * zl + x / 2 * y * (zh - zl), rel=1e-12)
    # tops + bottom, the two ends, the long walls, the riser
    area = 2 * x * y + y * (zl + zh) + x * (zl + zh) + y * (zh - zl)
    assert mesh.areas().sum() == pytest.approx(area, rel=1e-12)
    assert set(mesh.labels[n[:, 2] < -0.5]) == {"bottom"}
    planned = S.plan_scan(propose_passes("stepped", step=0.006), n_angles=36)
    assert planned.dropped == {} and planned.plan.names == ["high top", "low top", "walls, high band",
                                                           "walls, low band"]


def test_plan_scan_command_plans_and_names_bad_input(tmp_path, capsys):
    from scancell.cli import main

    assert main(["plan-scan", "--workpiece", "block", "--plan-only", "--angles", "18", "--quiet",
                 "--out", str(tmp_path / "plan")]) == 0
    out = capsys.readouterr().out
    assert "pass 1: top" in out and "transfers:" in out
    labels = np.loadtxt(tmp_path / "plan" / "scan_path_labels.csv", skiprows=1)
    assert set(np.unique(labels)) == {-1, 0, 1, 2}
    assert main(["plan-scan", "--workpiece", "vase", "--plan-only", "--out", str(tmp_path / "bad")]) == 1
    assert "unknown workpiece 'vase'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def edge_pixels(pixels, depth, normals, model, into=None):
    """The steep-edge test written plainly in numpy: (n,) True where a return is at a steep edge: a neighbour
    pixel without a return, a depth jump, or a crease to the neighbour.  With
    ``into`` (a mask of m >= n entries, n of them True) the result is scattered onto
    the True entries of an (m,) array."""
    n = len(pixels)
    edge = np.zeros(n, dtype=bool)
    if n == 0:
        return edge if into is None else np.zeros(len(into), dtype=bool)
    gap = np.diff(pixels) != 1
    jump = np.abs(np.diff(depth)) > model.edge_jump
    crease = np.einsum("ij,ij->i", normals[1:], normals[:-1]) < np.cos(units.deg_to_rad(model.edge_angle_deg))
    bad = gap | jump | crease  # between k and k + 1
    edge[:-1] |= bad
    edge[1:] |= bad
    edge[0] = edge[-1] = True  # the line's ends: the silhouette (or the fan's edge)
    if into is not None:
        out = np.zeros(len(into), dtype=bool)
        out[np.asarray(into, dtype=bool)] = edge
        return out
    return edge


def _measure_reference(p, pix, X_TP, mesh, model, standoff, seed, index):
    """The probe model written plainly in numpy (the compiled ``_judge`` must agree)."""

    rng = np.random.default_rng([seed, index])
    R, t = X_TP[:3, :3], X_TP[:3, 3]
    p_T = p @ R.T + t
    cam = R @ model.camera_in_P(standoff) + t
    ray = p_T - cam
    dist = np.linalg.norm(ray, axis=1)
    ray /= dist[:, None]
    tri, t_hit = mesh.first_hits(np.broadcast_to(cam, p_T.shape), ray)
    nrm = mesh.face_normals()[np.maximum(tri, 0)]
    seen = (tri >= 0) & (t_hit >= dist - model.los_tolerance) & (np.einsum("ij,ij->i", ray, nrm) < 0)
    beam = p - [0.0, 0.0, -standoff]
    depth = beam[:, 2].copy()
    beam /= np.linalg.norm(beam, axis=1, keepdims=True)
    inc = np.where(seen, np.arccos(np.clip(-np.einsum("ij,ij->i", beam @ R.T, nrm), -1, 1)), np.pi / 2)
    edge = edge_pixels(pix[seen], depth[seen], nrm[seen], model, into=seen)
    a_max, a0 = units.deg_to_rad(model.max_incidence_deg), units.deg_to_rad(model.dropout_start_deg)
    steep = seen & (inc > a_max)
    dropped = rng.random(len(p)) < np.clip((inc - a0) / (a_max - a0), 0, 1)
    keep = seen & ~steep & ~edge & ~dropped
    lost = {"camera": int((~seen).sum()), "incidence": int(steep.sum()), "edge": int((seen & ~steep & edge).sum()),
            "dropout": int((seen & ~steep & ~edge & dropped).sum())}
    noisy = p + (rng.normal(0, 1, len(p)) * model.sigma(depth, np.minimum(inc, a_max)))[:, None] * beam
    return noisy[keep], pix[keep], inc[keep], lost


def test_compiled_probe_model_equals_the_numpy_reference():
    """Profiles across the cylinder's side and top edge, seen from steep to square:
    every return, every loss reason and every noisy point as the plain numpy model."""
    from scancell.planning import kinematics as K

    mesh = SurfaceMesh.of_workpiece("cylinder")
    model = ProbeModel()
    rng = np.random.default_rng(4)
    for index in range(40):
        # A line of lit points along the side near the top edge, the probe tilted.
        z = rng.uniform(0.12, 0.16)
        a = rng.uniform(-0.3, 0.3) + np.linspace(-0.3, 0.3, 300)
        tilt = rng.uniform(-1.0, 1.0)
        R = K.rot_z(rng.uniform(-0.2, 0.2)) @ np.array([[0, np.sin(tilt), np.cos(tilt)], [1, 0, 0],
                                                        [0, np.cos(tilt), -np.sin(tilt)]]).T
        X_TP = K.make_transform(R.T, [0.06 + 0.15, 0.0, z])
        p_T = np.c_[0.06 * np.cos(a), 0.06 * np.sin(a), np.minimum(z + 0.02 * np.sin(5 * a), 0.15)]
        p_P = (p_T - X_TP[:3, 3]) @ X_TP[:3, :3]
        pix = np.arange(300) + (np.arange(300) > 150) * 3  # a gap in the line
        got = measure(p_P, pix, X_TP, mesh, model, 0.15, 7, index)
        ref = _measure_reference(p_P, pix, X_TP, mesh, model, 0.15, 7, index)
        assert got.lost == ref[3]
        np.testing.assert_array_equal(got.pixels, ref[1])
        np.testing.assert_allclose(got.points_P, ref[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.incidence, ref[2], rtol=0, atol=1e-12)
