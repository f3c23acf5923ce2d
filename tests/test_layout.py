"""The layout study: part setups, the Dask engine against the serial reference, faults,
resume, and the command's files."""

import json
import os
import signal

import numpy as np
import pytest

from scancell.models import cell as C
from scancell.planning import kinematics as K
from scancell.planning import layout_engine as E
from scancell.planning import layout_study as L

# Small maps so that the tests stay fast: 72 angles, the first 12 locations of each path.
CONFIG = L.StudyConfig(n_angles=72, max_locations=12)
JOBS = [("cylinder", "cylinder"), ("mold", "mold")]
SETUPS = L.grid_setups([0.35, 0.45, 0.55], [-0.10, 0.0, 0.10], [0.10])
TASKS = L.make_tasks(SETUPS, JOBS)


def canonical(records):
    """Scores only, as text (NaN compares equal to itself there)."""
    return [json.dumps(L.scores_only(r), sort_keys=True) for r in records]


def file_keys(results_file):
    lines = open(results_file).read().splitlines()
    assert "study" in json.loads(lines[0])
    return [json.loads(x)["key"] for x in lines[1:] if "error" not in json.loads(x)]


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster of 2 worker processes for the engine tests (start-up and the
    workers' imports paid once)."""
    import logging

    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    run = E.serial_reference(TASKS, CONFIG, tmp_path_factory.mktemp("serial") / "results.jsonl")
    assert run.complete and run.n_computed == len(TASKS)
    return run


# -- part setups ------------------------------------------------------------------------
def test_part_off_the_table_is_a_clear_error():
    with pytest.raises(ValueError, match="off the table"):
        C.CellLayout(part_xy=(0.2, 0.0))
    with pytest.raises(ValueError, match="setup x450_y0_z100_yaw0_off200"):
        L.make_tasks([L.Setup(part_offset=0.2)], JOBS)


def test_part_setup_is_the_same_in_the_plant_and_in_the_scan_path():
    from scancell.models.loader import make_cell_plant
    from scancell.planning.scan_paths import predefined_path

    layout = C.CellLayout(table_xy=(0.42, 0.05), part_xy=(0.04, -0.03), part_yaw=0.7)
    plant, _, diagram, inst = make_cell_plant("block", layout)
    ctx = plant.CreateDefaultContext()
    theta = 0.3
    plant.GetJointByName("table_joint").set_angle(ctx, theta)
    X_WO = plant.GetFrameByName("workpiece", inst.workpiece).CalcPoseInWorld(ctx).GetAsMatrix4()
    np.testing.assert_allclose(X_WO, K.X_WT(theta, layout) @ K.X_TO(layout), atol=1e-12)
    path = predefined_path("mold", "mold")
    placed = path.placed(layout)
    np.testing.assert_allclose(placed.X_TP, K.X_TO(layout) @ path.X_TP, atol=1e-15)
    assert path.placed(C.DEFAULT_LAYOUT) is path


def test_a_turned_part_turns_the_map():
    """A part setup turned by k map cells about the table axis (its offset and its
    yaw) gives the map of the unturned setup shifted by k rows: the kinematic chain
    (ScanPath.placed, X_TO) and the Drake weld agree on the part setup."""
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.scan_paths import predefined_path
    from scancell.planning.value import CollisionChecker

    k, n = 5, CONFIG.n_angles
    phi = 2 * np.pi * k / n
    off = np.array([0.04, 0.01])
    base = C.CellLayout(part_xy=tuple(off), part_yaw=0.2)
    turned = C.CellLayout(part_xy=tuple(K.rot_z(phi)[:2, :2] @ off), part_yaw=0.2 + phi)
    path = predefined_path("mold", "mold")
    maps = [build_configuration_map(path.placed(lay), workpiece="mold", layout=lay, n_angles=n, progress=False,
                                    checker=CollisionChecker("mold", lay)) for lay in (base, turned)]
    v0, v1 = maps[0].values, maps[1].values
    assert np.ptp(v0, axis=0).max() > 0.3  # the map varies with the angle: a shift is visible
    np.testing.assert_allclose(v1, np.roll(v0, -k, axis=0), atol=1e-6)
    assert not np.allclose(v1, v0, atol=1e-3)


# -- the engine -----------------------------------------------------------------------------
def test_local_cluster_equals_serial(serial, cluster, tmp_path):
    run = E.run_study(TASKS, CONFIG, tmp_path / "results.jsonl", scheduler=cluster.scheduler_address, progress=False)
    assert run.n_workers == 2 and run.complete
    assert canonical(run.records) == canonical(serial.records)
    assert len({r["worker"] for r in run.records}) == 2  # both workers took tasks
    assert sorted(file_keys(tmp_path / "results.jsonl")) == sorted(t.key for t in TASKS)
    # Plausibility of what is compared: the setups do differ.
    assert len({round(r["rs_cost"], 6) for r in serial.records}) > len(TASKS) // 2


def test_worker_killed_mid_study_completes_with_every_task_once(serial, tmp_path):
    import logging

    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.CRITICAL) as cluster:
        killed = []

        def kill_a_worker(rec, run):
            if not killed:  # after the first result: SIGKILL one worker process
                pid = min(n.pid for n in cluster.workers.values())
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        run = E.run_study(TASKS, CONFIG, tmp_path / "results.jsonl", scheduler=cluster.scheduler_address,
                          progress=False, on_result=kill_a_worker)
        # The nanny restarts the killed worker; let it come back before the cluster
        # closes (a close during the restart can time out on a loaded machine).
        cluster.wait_for_workers(2, timeout=120)
        assert killed[0] not in {n.pid for n in cluster.workers.values()}
    assert run.complete and run.n_computed == len(TASKS)
    keys = file_keys(tmp_path / "results.jsonl")
    assert sorted(keys) == sorted(t.key for t in TASKS)  # each exactly once
    assert canonical(run.records) == canonical(serial.records)


def test_failed_task_is_retried(serial, tmp_path):
    tasks = TASKS[:4]
    run = E.run_study(tasks, CONFIG, tmp_path / "results.jsonl", n_workers=2, progress=False, retries=1,
                      task_fn=E.FailOnce(str(tmp_path)))  # the default engine: its own LocalCluster
    assert run.engine == "dask LocalCluster(2 workers)" and run.complete and run.n_failed == 0
    assert sorted(os.listdir(tmp_path)) == sorted([t.engine_key for t in tasks] + ["results.jsonl"])
    assert canonical(run.records) == canonical(serial.records[:4])
    # With no retries the injected fault is recorded, and the next run retries it.
    run0 = E.run_study(TASKS[4:6], CONFIG, tmp_path / "r0.jsonl", scheduler="serial", progress=False, retries=0,
                       task_fn=E.FailOnce(str(tmp_path)))
    assert run0.n_failed == 2 and not run0.complete
    run1 = E.run_study(TASKS[4:6], CONFIG, tmp_path / "r0.jsonl", scheduler="serial", progress=False)
    assert run1.complete and run1.n_computed == 2


def test_interrupted_study_resumes_without_recomputing(serial, cluster, tmp_path):
    f = tmp_path / "results.jsonl"

    def interrupt(rec, run):
        if run.n_computed == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        E.run_study(TASKS, CONFIG, f, scheduler=cluster.scheduler_address, progress=False, on_result=interrupt)
    done = file_keys(f)
    assert len(done) == 5
    with open(f, "ab") as fh:  # a result torn by a kill mid-write
        fh.write(b'{"key": "x450_y0_z100_yaw0_off0|cylinder|cyl')
    run = E.run_study(TASKS, CONFIG, f, scheduler=cluster.scheduler_address, progress=False)
    assert run.n_resumed == 5 and run.n_computed == len(TASKS) - 5 and run.n_torn == 1
    keys = file_keys(f)
    assert keys[:5] == done and sorted(keys) == sorted(t.key for t in TASKS)
    assert canonical(run.records) == canonical(serial.records)
    # A finished study run again computes nothing.
    again = E.run_study(TASKS, CONFIG, f, scheduler="serial", progress=False)
    assert again.n_computed == 0 and again.complete


def test_resume_with_other_settings_names_the_field(tmp_path):
    f = tmp_path / "results.jsonl"
    E.ResultsFile(f, CONFIG)
    with pytest.raises(ValueError, match=r"results.jsonl:1: study config n_angles = 72 in the file, 36 now"):
        E.ResultsFile(f, L.StudyConfig(n_angles=36, max_locations=12))
    f.write_text('{"study": ' + json.dumps(CONFIG.to_dict()) + '}\nnot json\n{"key": "a"}\n')
    with pytest.raises(ValueError, match=r"results.jsonl:2: not a JSON line"):
        E.ResultsFile(f, CONFIG)


# -- scores and files -------------------------------------------------------------------------
def test_ranking_and_scenario(serial, tmp_path):
    ranked = L.rank_setups(L.score_setups(serial.records, n_jobs=len(JOBS)))
    assert len(ranked) == len(SETUPS)
    keys = [s.rank_key() for s in ranked]
    assert keys == sorted(keys)
    best = ranked[0]
    assert best.rs_cost == pytest.approx(sum(r["rs_cost"] for r in best.tasks))
    text = L.scenario_yaml(best.setup, "cylinder", "cylinder", CONFIG)
    from scancell.diagrams.scenario import load_scenario

    scenario = load_scenario(data=text)
    assert scenario.workpiece == "cylinder" and scenario.pattern == "cylinder"
    np.testing.assert_allclose(scenario.cell_layout.table_xy, (best.setup.table_x, best.setup.table_y), atol=1e-12)
    assert scenario.cell_layout.table_top_z == pytest.approx(best.setup.table_z, abs=1e-12)
    turned = L.Setup(part_yaw=np.pi / 6)
    if L.scenario_places_parts():
        assert "part_yaw_deg: 30" in L.scenario_yaml(turned, "mold", "mold", CONFIG)
    else:
        with pytest.raises(ValueError, match="x450_y0_z100_yaw30_off0: the scenario schema cannot express it"):
            L.scenario_yaml(turned, "mold", "mold", CONFIG)


def test_lhs_is_seeded_and_within_ranges():
    r = {"table_x": (0.3, 0.6), "table_y": (-0.2, 0.2)}
    a, b = L.lhs_setups(16, r, seed=3), L.lhs_setups(16, r, seed=3)
    assert a == b and len(set(a)) == 16
    x = np.array([s.table_x for s in a])
    assert x.min() >= 0.3 and x.max() <= 0.6
    # Latin: each of the 16 strata of x holds one sample.
    assert sorted(np.floor((x - 0.3) / 0.3 * 16).astype(int)) == list(range(16))
    assert {s.table_z for s in a} == {C.DEFAULT_LAYOUT.table_top_z}


def test_command_writes_the_files(tmp_path, capsys):
    from scancell.cli import main

    out = tmp_path / "study"
    args = ["layout", "--workpieces", "mold", "--table-x", "400,500", "--table-y=-50:50:2", "--part-yaw", "0,90",
            "--max-locations", "10", "--serial", "--quiet", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "8 setups x 1 scans" in text and "best of 8 setups" in text
    import csv

    from scancell.diagrams.scenario import load_scenario

    ranked = list(csv.DictReader(open(out / "layouts.csv")))
    chosen = next(r for r in ranked if L.scenario_places_parts() or float(r["part_yaw_deg"]) == 0)
    assert (chosen is ranked[0]) == ("note: the scenario schema has no part setup" not in text)
    scenario = load_scenario(out / "best_mold_mold.yaml")
    np.testing.assert_allclose(scenario.cell_layout.table_xy,
                               (float(chosen["table_x_mm"]) / 1e3, float(chosen["table_y_mm"]) / 1e3), atol=1e-12)
    rows = (out / "layouts.csv").read_text().splitlines()
    assert len(rows) == 1 + 8 and rows[0].startswith("rank,")
    assert (out / "heatmap.png").read_bytes()[:4] == b"\x89PNG"
    # The written scenario loads and is planned as is (its first 4 locations, to stay
    # quick).  The study ranks setups on the contact-only map; a scan's map keeps the
    # required clearances (scancell.limits), which the mold path's first location can
    # miss at every table angle: then the run is refused, naming it, before anything runs.
    sim = tmp_path / "sim"
    status = main(["simulate", "--scenario", str(out / "best_mold_mold.yaml"), "--max-locations", "4",
                   "--out", str(sim), "--quiet"])
    run = capsys.readouterr()
    if status == 0:
        assert "scan completed" in run.out
    else:
        assert status == 1 and "is on a black cell of location 0" in run.err and not sim.exists(), run.err
    assert main(args) == 0  # resumed: nothing computed
    assert "0 computed, 8 resumed" in capsys.readouterr().out
    assert main(["layout", "--table-x", "4x0", "--serial", "--out", str(out)]) == 1
    assert "--table-x '4x0': expected" in capsys.readouterr().err


def test_study_killed_with_sigkill_resumes(serial, tmp_path):
    """The command killed (SIGKILL, no clean-up) mid-study; the same study resumed
    computes only what the file lacks."""
    import subprocess
    import sys
    import time

    out = tmp_path / "study"
    f = out / "results.jsonl"
    cmd = [sys.executable, "-m", "scancell.cli", "layout", "--workpieces", "cylinder", "mold",
           "--table-x", "350,450,550", "--table-y=-100,0,100", "--table-z", "100", "--angles", "72",
           "--max-locations", "12", "--serial", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if f.exists() and len(f.read_bytes().splitlines()) >= 1 + 3:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    done = file_keys(f)
    assert 3 <= len(done) < len(TASKS)
    run = E.run_study(TASKS, CONFIG, f, scheduler="serial", progress=False)
    assert run.n_resumed == len(done) and run.n_computed == len(TASKS) - len(done)
    assert sorted(file_keys(f)) == sorted(t.key for t in TASKS)
    assert canonical(run.records) == canonical(serial.records)
