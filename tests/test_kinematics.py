"""Kinematics: FK checks of docs/arm.md, IK round trips, flags, conversions, bad input."""

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from scancell.models import cell as C
from scancell.planning import kinematics as K


def wrapped_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def test_fk_matches_the_documented_checks():
    X0 = K.fk(np.zeros(6))
    np.testing.assert_allclose(X0[:3, 3], [0.255, 0.0, 0.710], atol=1e-15)
    np.testing.assert_allclose(X0[:3, :3], np.eye(3), atol=1e-15)
    Xr = K.fk(np.deg2rad([0, -90, 180, 0, 0, 0]))
    np.testing.assert_allclose(Xr[:3, 3], [0.450, 0.0, 0.695], atol=1e-15)
    np.testing.assert_allclose(Xr[:3, 2], [1.0, 0.0, 0.0], atol=1e-15)  # tool z along +x
    assert C.REACH == pytest.approx(0.6534, abs=1e-4)
    assert np.rad2deg(C.ELBOW_SINGULAR_Q3) == pytest.approx(106.97, abs=0.01)


def test_fk_is_batched_over_any_leading_shape():
    q = np.random.default_rng(0).uniform(C.JOINT_LOWER, C.JOINT_UPPER, size=(3, 5, 6))
    X = K.fk(q)
    assert X.shape == (3, 5, 4, 4)
    np.testing.assert_allclose(X[2, 4], K.fk(q[2, 4]), atol=0)


def test_flags_of_named_poses():
    assert K.ConfigFlags(*map(bool, np.array(K.config_flags(np.deg2rad([0, -90, 180, 0, 30, 0]))))) == K.ConfigFlags.parse("RIGHTY ABOVE NOFLIP")
    r, a, n = K.config_flags(np.zeros(6))
    assert bool(r) and not bool(a) and bool(n)  # q = 0: elbow below the shoulder-wrist line
    r, a, n = K.config_flags(np.deg2rad([0, -90, 180, 0, -30, 0]))
    assert not bool(n)
    # Turning q1 by pi and mirroring the arm reaches behind: LEFTY.
    r, a, n = K.config_flags(np.deg2rad([0, -150, 180, 0, 30, 0]))
    assert not bool(r)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6))
# Found by hypothesis: q5 = 0 exactly, where a FLIP copy of the NOFLIP answer (q5 = -0.0)
# read as NOFLIP; kept so every run checks it.
@example([0.9663339753991957, 0.0, 0.32097278486293807, 0.0, 0.5, 0.0])
def test_ik_round_trip_property(u):
    q = C.JOINT_LOWER + np.asarray(u) * (C.JOINT_UPPER - C.JOINT_LOWER)
    X = K.fk(q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        qs, valid = K.ik(X, q4_prev=q[3])
    b = int(K.branch_of(q))
    assert valid[b], "the branch with q's own flags must be valid"
    d = wrapped_diff(qs[b], q)
    if abs(np.sin(q[4])) > 1e-6:
        assert d.max() <= 1e-9, d
    else:
        # Singular wrist: q4 + q6 is determined, q4 is held at the given value.
        assert d[:4].max() <= 1e-9 and wrapped_diff(qs[b, 3] + qs[b, 5], q[3] + q[5]) <= 1e-9
    flags = K.config_flags(qs[b])
    assert tuple(bool(f) for f in flags) == tuple(bool(f) for f in K.config_flags(q))
    # Every valid branch reproduces the pose, within limits, with its own index's flags.
    Xs = K.fk(qs[valid])
    assert np.abs(Xs - X).max() <= 1e-9
    assert np.all(qs[valid] >= C.JOINT_LOWER - 1e-12) and np.all(qs[valid] <= C.JOINT_UPPER + 1e-12)
    assert np.all(K.branch_of(qs[valid]) == np.flatnonzero(valid))


def test_ik_round_trip_batch_of_20000():
    rng = np.random.default_rng(7)
    q = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER, size=(20000, 6))
    X = K.fk(q)
    qs, valid = K.ik(X, q4_prev=q[:, 3])
    b = K.branch_of(q)
    idx = np.arange(len(q))
    assert valid[idx, b].all()
    assert wrapped_diff(qs[idx, b], q).max() <= 1e-9
    assert np.abs(K.fk(qs[valid]) - np.repeat(X, valid.sum(1), axis=0)).max() <= 1e-9


def test_wrist_singular_holds_q4_and_has_no_nan():
    q = np.deg2rad([10, -80, 170, 33, 0, 20])
    X = K.fk(q)
    for q4_prev in (0.0, 0.3, -1.0):
        qs, valid = K.ik(X, q4_prev=q4_prev)
        assert np.all(np.isfinite(qs))
        b = int(K.branch_of(q))
        assert valid[b]
        assert qs[b, 3] == pytest.approx(np.arctan2(np.sin(q4_prev), np.cos(q4_prev)))
        np.testing.assert_allclose(K.fk(qs[b]), X, atol=1e-9)


def test_unreachable_poses_give_no_branch_no_warning():
    X = np.tile(np.eye(4), (5, 1, 1))
    X[:, :3, 3] = [[2.0, 0, 0.3], [0, 0, 3.0], [0, 0, -2.0], [1.0, 1.0, 1.0], [0.0, 0.9, 0.4]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        qs, valid = K.ik(X)
    assert not valid.any()
    assert np.all(np.isfinite(qs))


def test_shoulder_singular_pose_is_finite():
    # Wrist centre on the J1 axis.
    X = np.eye(4)
    X[:3, 3] = [0.0, 0.0, 0.5 + C.D6_FLANGE]
    qs, valid = K.ik(X)
    assert np.all(np.isfinite(qs))
    assert np.abs(K.fk(qs[valid]) - X).max(initial=0) <= 1e-9


def test_pick_branch_selects_by_flags():
    q = np.deg2rad([20, -70, 160, 10, 40, -30])
    qs, valid = K.ik(K.fk(q))
    qb, ok = K.pick_branch(qs, valid, "RIGHTY ABOVE NOFLIP")
    assert ok and wrapped_diff(qb, q).max() < 1e-9
    qb, ok = K.pick_branch(qs, valid, "flip")  # unnamed flags take the defaults
    assert K.ConfigFlags.parse("FLIP").branch == 1
    assert not ok or bool(K.config_flags(qb)[2]) is False


def test_location_conversions_round_trip():
    rng = np.random.default_rng(3)
    loc = np.column_stack([
        rng.uniform(-200, 200, (500, 3)),
        rng.uniform(-179, 179, 500), rng.uniform(1, 179, 500), rng.uniform(-179, 179, 500),
    ])
    X = K.location_to_transform(loc)
    np.testing.assert_allclose(K.transform_to_location(X), loc, atol=1e-9)
    # Gimbal lock (pitch 0): the rotation survives even though yaw/roll split differently.
    l0 = np.array([10, 20, 30, 40, 0, 50.0])
    back = K.transform_to_location(K.location_to_transform(l0))
    np.testing.assert_allclose(K.location_to_transform(back), K.location_to_transform(l0), atol=1e-12)
    assert back[3] == 0 and back[5] == pytest.approx(90)


@pytest.mark.parametrize(
    "X, message",
    [
        (np.full((4, 4), np.nan), "NaN"),
        (np.eye(3), r"shape \(\.\.\., 4, 4\)"),
        (np.diag([2.0, 1, 1, 1]), "orthonormal"),
        (np.diag([-1.0, 1, 1, 1]), "reflection"),
        (np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "bottom row"),
        ("pose", "numeric"),
    ],
)
def test_bad_transforms_raise_clear_value_errors(X, message):
    with pytest.raises(ValueError, match=message):
        K.ik(X)


def test_bad_flags_and_joint_vectors_raise():
    with pytest.raises(ValueError, match="unknown configuration flag 'SIDEWAYS'"):
        K.ConfigFlags.parse("RIGHTY SIDEWAYS")
    with pytest.raises(ValueError, match="contradictory"):
        K.ConfigFlags.parse("RIGHTY LEFTY")
    with pytest.raises(ValueError, match="0..7"):
        K.ConfigFlags.from_branch(8)
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        K.fk(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        K.fk([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="6 numbers"):
        K.location_to_transform([1, 2, 3])


def test_ik_near_kernel_equals_batched_ik_with_the_nearest_2pi_shift():
    """The arm follower's one-pose kernel against ik() + branch pick + the 2 pi shift
    nearest the previous q (where the limits allow), written in numpy."""
    rng = np.random.default_rng(11)
    q_true = rng.uniform(C.JOINT_LOWER * 0.9, C.JOINT_UPPER * 0.9, size=(300, 6))
    X = K.fk(q_true)
    q_prev = q_true + rng.normal(0, 0.3, q_true.shape) + rng.choice([-2 * np.pi, 0, 2 * np.pi], q_true.shape)
    for branch in (0, 3, 5):
        q_all, valid = K.ik(X, q4_prev=q_prev[:, 3])
        for i in range(len(X)):
            out = np.empty(6)
            ok = K.ik_near_kernel(X[i], q_prev[i], branch, out)
            assert ok == valid[i, branch]
            if ok:
                q = q_all[i, branch]
                near = q_prev[i] + ((q - q_prev[i] + np.pi) % (2 * np.pi) - np.pi)
                inside = (near >= C.JOINT_LOWER) & (near <= C.JOINT_UPPER)
                np.testing.assert_array_equal(out, np.where(inside, near, q))


def test_flange_target_kernel_equals_flange_target():
    """The arm follower's compiled X_WF = X_WT(theta) X_TP X_PF against the numpy
    composition (``flange_target``), on random locations and table angles."""
    rng = np.random.default_rng(5)
    layout = C.DEFAULT_LAYOUT
    X_PF = K.invert_transform(K.X_FP(layout))
    X_TP = K.make_transform(K.zyz_to_rotation(*rng.uniform(-np.pi, np.pi, (3, 200))), rng.normal(0, 0.2, (200, 3)))
    out = np.empty((4, 4))
    worst = 0.0
    for X, theta in zip(X_TP, rng.uniform(-np.pi, np.pi, 200)):
        K.flange_target_kernel(X, np.cos(theta), np.sin(theta), np.array(layout.table_xy), layout.table_top_z, X_PF,
                               out)
        worst = max(worst, np.abs(out - K.flange_target(X, theta, layout)).max())
    # Equal here, entry for entry (both sum in k order with fused multiply-adds); a
    # BLAS built another way may round the last bit differently.
    assert worst <= 1e-15
