"""What the commands print says what it means: clearances per body group, quiet Meshcat."""

import logging

import numpy as np

from scancell.models import cell as C
from scancell.planning.value import CollisionChecker

ARM = {"base_link", *(f"link{i}" for i in range(1, 7))}


def test_clearance_per_group_is_the_minimum_over_that_groups_pairs():
    checker = CollisionChecker("cylinder")
    rng = np.random.default_rng(7)
    q = np.deg2rad([0, -90, 180, 0, 45, 0]) + rng.normal(0, 0.2, size=(12, 6))
    theta = rng.uniform(0, 2 * np.pi, 12)
    all_pairs = checker.min_distance(q, theta, 0.1)
    grouped = checker.min_distance(q, theta, 0.1, groups=({"probe_body"}, ARM))
    # Brute force from the SceneGraph pairs, named.
    for k in range(len(q)):
        checker.plant.SetPositions(checker._pc, checker.positions(q[k], theta[k]))
        qo = checker._port.Eval(checker._sc)
        insp = qo.inspector()
        probe = arm = 0.1
        for p in qo.ComputeSignedDistancePairwiseClosestPoints(0.1):
            names = {checker.plant.GetBodyFromFrameId(insp.GetFrameId(i)).name() for i in (p.id_A, p.id_B)}
            if "probe_body" in names:
                probe = min(probe, p.distance)
            elif names & ARM:
                arm = min(arm, p.distance)
        assert grouped[k, 0] == probe and grouped[k, 1] == arm
        assert min(grouped[k]) >= all_pairs[k]  # pairs of neither group (table vs part) are left out
    assert np.any(grouped[:, 0] != grouped[:, 1])
    # The closest pair of a group is named, at the distance the group reports.
    k = int(np.argmin(grouped[:, 0]))
    d, a, b = checker.closest_pair(q[k], theta[k], 0.1, {"probe_body"})
    assert d == grouped[k, 0] and "probe_body" in (a, b)


def test_a_recording_only_meshcat_is_quiet_and_a_served_one_says_where(caplog):
    from scancell.diagrams.scan_visualizer import make_meshcat

    with caplog.at_level(logging.INFO, logger="drake"):
        make_meshcat(serve=False)
    assert not any("Meshcat listening" in r.getMessage() for r in caplog.records)
    with caplog.at_level(logging.INFO, logger="drake"):
        m = make_meshcat(serve=True)
    assert any("Meshcat listening" in r.getMessage() for r in caplog.records)
    assert m.web_url().startswith("http://localhost:")


def test_table_bridge_names_sessions_by_number_and_a_short_id(tmp_path, monkeypatch):
    """A new simulation's session is logged as 'session N (..., id ...abcd)', not 16 hex digits."""
    import io
    import os

    from scancell.diagrams.lcm_table import batch_to_message
    from scancell.diagrams.table_bridge import TableBridge
    from scancell.diagrams.table_messages import TableCommandBatch
    from scancell.hardware import protocol as pr
    from scancell.hardware.emulator import TableEmulator

    monkeypatch.setenv("SCANCELL_TABLE_TOKEN_FILE", str(tmp_path / "bridge.token"))
    out = io.StringIO()
    with TableEmulator() as emu:
        bridge = TableBridge(emu.url, lcm_url="memq://", out=out, channel_prefix=f"SCANCELL_MSG_{os.getpid()}")
        try:
            stranger = batch_to_message(TableCommandBatch(1, (pr.Command("S", 0.1),)), 0x77770000000A1B2, 0)
            bridge._on_command(stranger.encode())  # no token: refused, named the same short way
            for session in (0x3A5F00000000BEEF, 0x1234567890ABCDEF):
                msg = batch_to_message(TableCommandBatch(1, (pr.Command("S", 0.1),)), session, 0, key=bridge.key)
                bridge._on_command(msg.encode())
        finally:
            bridge.close()
    log = out.getvalue()
    assert "session 1 (a new simulation, id ...beef)" in log and "session 2 (a new simulation, id ...cdef)" in log
    assert "3a5f00000000beef" not in log and "session id ...a1b2" in log
