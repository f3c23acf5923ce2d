"""Scan paths, the value function and configuration maps ."""

import numpy as np
import pytest

from scancell.models import cell as C
from scancell.planning import kinematics as K
from scancell.planning import value as V
from scancell.planning.configuration_map import ConfigurationMap, build_configuration_map
from scancell.planning.scan_paths import PATTERNS, ScanPath, predefined_path

PATTERN_CASES = [("cylinder", "cylinder"), ("sphere", "sphere"), ("block", "planar"), ("mold", "mold")]


@pytest.fixture(scope="module")
def default_map():
    return build_configuration_map(predefined_path("cylinder"), n_angles=180, progress=False)


def test_default_scan_needs_the_table(default_map):
    black = default_map.black
    mixed = black.any(axis=0) & (~black).any(axis=0)
    assert mixed.mean() > 0.5, "most columns should have both black and free cells"
    assert not (~black).all(axis=1).any(), "no single table angle may be free for the whole path"
    assert not black.all(axis=0).any(), "every location of the default scan is reachable at some angle"
    assert default_map.meta["n_collision_queries"] > 0


def test_joint_factor_zero_at_and_beyond_limits_one_at_mid_range():
    mid = 0.5 * (C.JOINT_LOWER + C.JOINT_UPPER)
    assert V.joint_range_factor(mid, 0.2) == pytest.approx(1.0)
    for j in range(6):
        for val in (C.JOINT_LOWER[j], C.JOINT_UPPER[j], C.JOINT_LOWER[j] - 0.1, C.JOINT_UPPER[j] + 0.1):
            q = mid.copy()
            q[j] = val
            assert V.joint_range_factor(q, 0.2) == 0.0
    # Smaller exponent: flatter top (closer to 1 away from the limits).
    q = mid.copy()
    q[0] = C.JOINT_LOWER[0] + 0.2 * (C.JOINT_UPPER[0] - C.JOINT_LOWER[0])
    assert V.joint_range_factor(q, 0.1) > V.joint_range_factor(q, 1.0)


def test_straight_wrist_gives_zero_and_bent_wrist_one():
    q = np.deg2rad([0, -90, 180, 0, 0, 0])
    p = V.ValueParams()
    assert V.wrist_factor(q, p.wrist_zero_deg, p.wrist_full_deg) == 0.0
    q[4] = np.deg2rad(45)
    assert V.wrist_factor(q, p.wrist_zero_deg, p.wrist_full_deg) == 1.0
    q[4] = np.deg2rad(-3)
    assert V.wrist_factor(q, p.wrist_zero_deg, p.wrist_full_deg) == 0.0


def _solve(X_TP, theta, flags="RIGHTY ABOVE NOFLIP"):
    q, valid = K.ik(K.flange_target(X_TP, theta))
    return K.pick_branch(q, valid, flags)


def test_collision_factor_probe_into_table_is_zero_clear_pose_is_one():
    checker = V.CollisionChecker("cylinder")
    margin = V.ValueParams().clearance_margin
    down = K.zyz_to_rotation(0.0, np.pi, 0.0)
    theta = np.pi  # the point (0.1, 0, .) of the table faces the robot
    # The probe body ends 60 mm before its measuring point: 90 mm down puts it 30 mm into the disc.
    into_table = K.make_transform(down, [0.10, 0.0, -0.09])
    q, ok = _solve(into_table, theta)
    assert ok
    d = checker.min_distance(q, theta, margin)
    assert d[0] < 0 and V.clearance_factor(d, margin)[0] == 0.0
    assert any("probe_body" in pair or "link6" in pair for pair in checker.penetrating_pairs(q, theta))
    clear = K.make_transform(down, [0.0, -0.10, 0.40])  # high above the table, beside the part
    q, ok = _solve(clear, theta)
    assert ok
    d = checker.min_distance(q, theta, margin)
    assert d[0] >= margin and V.clearance_factor(d, margin)[0] == 1.0


def test_rotating_the_path_shifts_the_map_along_the_angle_axis():
    path = predefined_path("cylinder")
    path = ScanPath(path.X_TP[::8], dt=path.dt, name="sub")
    params = V.ValueParams(collision=False)
    base = build_configuration_map(path, n_angles=120, params=params, progress=False)
    d = base.d_theta
    for cells in (37, 10.3, -52.6):
        m = build_configuration_map(path.rotated(cells * d), n_angles=120, params=params, progress=False)
        # X_WT(theta) Rz(phi) = X_WT(theta + phi): the rotated map at theta is the old one at theta + phi.
        mismatch = [np.mean(m.black != np.roll(base.black, -k, axis=0)) for k in range(120)]
        best = int(np.argmin(mismatch))
        assert min(abs(best - cells % 120), 120 - abs(best - cells % 120)) <= 1.0, (cells, best)
        if float(cells).is_integer():
            np.testing.assert_allclose(m.values, np.roll(base.values, -int(cells), axis=0), atol=1e-9)


def test_map_wraps_and_interpolates():
    values = np.zeros((8, 3))
    values[0, :] = 1.0
    values[7, :] = 0.5
    cmap = ConfigurationMap.from_array(values, dt=0.1)
    d = cmap.d_theta
    assert cmap.lookup(2 * np.pi, 1) == pytest.approx(1.0)  # 2 pi is angle 0
    assert cmap.lookup(-d / 4, 0) == pytest.approx(0.75 * 1.0 + 0.25 * 0.5)  # between cells 7 and 0
    assert cmap.lookup(-d / 4 + 4 * np.pi, 0) == pytest.approx(0.875)  # many turns away, same
    assert cmap.inrange(7 * d + 0.4 * d, 2) and not cmap.inrange(3 * d, 2)
    assert cmap.lookup(3 * d, 0) == 0.0  # on a black cell: 0


def test_map_npz_round_trip_with_path(tmp_path, default_map):
    f = default_map.save(tmp_path / "m.npz")
    m = ConfigurationMap.load(f)
    np.testing.assert_array_equal(m.values, default_map.values)
    assert m.dt == default_map.dt and m.meta == default_map.meta
    np.testing.assert_array_equal(m.path.X_TP, default_map.path.X_TP)
    with pytest.raises(ValueError, match="not a configuration map"):
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        ConfigurationMap.load(tmp_path / "junk.npz")


def test_from_array_rejects_bad_values():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        ConfigurationMap.from_array(np.full((4, 4), 2.0), 0.1)
    with pytest.raises(ValueError, match="NaN"):
        ConfigurationMap.from_array(np.full((4, 4), np.nan), 0.1)
    with pytest.raises(ValueError, match="dt"):
        ConfigurationMap.from_array(np.ones((4, 4)), 0.0)


@pytest.mark.parametrize("workpiece, pattern", PATTERN_CASES)
def test_every_pattern_builds_round_trips_and_maps(tmp_path, workpiece, pattern):
    path = predefined_path(workpiece, pattern)
    assert len(path) >= 50
    # The aimed surface points lie on the workpiece surface, the probe looks at them.
    assert np.all(np.isfinite(path.surface_points()))
    f = path.save_csv(tmp_path / "p.csv")
    back = ScanPath.load_csv(f)
    assert back.to_csv_text() == f.read_text()  # file -> path -> file: the same bytes
    np.testing.assert_allclose(back.X_TP, path.X_TP, atol=1e-12)
    assert back.dt == path.dt and back.standoff == pytest.approx(path.standoff) and back.workpiece == workpiece
    g = path.save_npz(tmp_path / "p.npz")
    nb = ScanPath.load_npz(g)
    np.testing.assert_array_equal(nb.X_TP, path.X_TP)  # NPZ: bit for bit
    cmap = build_configuration_map(path, n_angles=72, progress=False, workers=1)
    assert cmap.values.shape == (72, len(path))
    assert cmap.free_fraction() > 0.0
    assert not cmap.black.all(axis=0).any(), "every location must be reachable at some table angle"
    if pattern in ("cylinder", "sphere"):  # the block top and the mold cavity are reachable from every angle
        assert cmap.free_fraction() < 1.0


def test_cylinder_surface_points_are_on_the_cylinder():
    path = predefined_path("cylinder")
    r, h = C.workpiece("cylinder").size
    p = path.surface_points()
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), r, atol=1e-12)
    assert p[:, 2].min() > 0 and p[:, 2].max() < h
    # z_P points at the axis.
    z = path.X_TP[:, :3, 2]
    np.testing.assert_allclose(np.sum(z[:, :2] * p[:, :2], axis=1), -r, atol=1e-12)


def test_best_flags_have_at_least_the_default_free_area():
    path = predefined_path("cylinder")
    path = ScanPath(path.X_TP[::6], dt=path.dt)
    default = build_configuration_map(path, n_angles=90, params=V.ValueParams(collision=False), progress=False)
    best = build_configuration_map(path, n_angles=90, params=V.ValueParams(collision=False, flags="best"), progress=False)
    assert best.free_fraction() >= default.free_fraction()
    assert best.meta["flags"] in {str(f) for f in K.ALL_FLAGS}


BAD_CSV = [
    ("", "empty scan path"),
    ("# dt_s=0.2\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n", "empty scan path"),
    ("# dt_s=0.2\nx,y,z,a,b,c\n1,2,3,4,5,6\n", ":2: expected the column header"),
    ("# dt_s=0.2\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5\n", ":3: expected 6 values"),
    ("# dt_s=0.2\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5,6\n1,two,3,4,5,6\n", ":4: y_mm is not a number"),
    ("# dt_s=0.2\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,nan,4,5,6\n", ":3: z_mm is nan"),
    ("# dt_s=0.2\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,200,6\n", ":3: pitch_deg = 200 is outside"),
    ("x_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5,6\n", "no time step"),
    ("# dt_s=-1\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5,6\n", "dt must be > 0"),
    ("# dt_s=0.2 standoff_mm=300\nx_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5,6\n", "stand-off"),
]


@pytest.mark.parametrize("text, message", BAD_CSV)
def test_malformed_csv_names_file_line_and_problem(tmp_path, text, message):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        ScanPath.load_csv(f)
    assert str(f) in str(err.value)


def test_unknown_pattern_and_impossible_combinations():
    with pytest.raises(ValueError, match="unknown scan pattern"):
        predefined_path("cylinder", "spiral")
    with pytest.raises(ValueError, match="cavity"):
        predefined_path("cylinder", "mold")
    with pytest.raises(ValueError, match="flat top"):
        predefined_path("sphere", "planar")
    assert set(PATTERNS) == {"cylinder", "sphere", "planar", "mold"}
