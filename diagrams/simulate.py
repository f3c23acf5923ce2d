"""Run a scan simulation and collect what happened (planned vs executed).

``run_simulation(cell)`` simulates until the planner is done (or the scenario's
duration), with an optional progress line, and returns a ``SimulationResult`` with
the logged trajectories.  Hardware drivers pace the simulator to the wall clock.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

import numpy as np

from scancell import limits
from scancell.atomic import atomic_path
from pydrake.systems.analysis import Simulator

from scancell.diagrams.builder import CellDiagram, initialize
from scancell.diagrams.planner_system import DONE, PAUSE, PHASE_NAMES
from scancell.diagrams.scenario import SimTable


@dataclass
class SimulationResult:
    t: np.ndarray  # (T,) log times
    q: np.ndarray  # (T, 6) executed arm joints
    theta: np.ndarray  # (T,) executed table angle (the plant's joint)
    theta_measured: np.ndarray  # (T,) the driver's measured table angle
    phase: np.ndarray  # (T,) planner phase
    plan_t: np.ndarray  # (K,) planner step times
    # (K, 7): k, theta and omega measured at the step, accel planned, theta and omega
    # planned for the next location, paused (1/0)
    plan: np.ndarray
    sim_time: float
    wall_time: float
    pauses: list
    completed: bool
    ik_failures: int
    firmware_errors: int = 0
    # (t, command, code, name) of each command the simulated firmware refused.
    firmware_error_log: tuple = ()
    # The simulator and its root context at the end, for systems' own records
    # (e.g. the probe's profiles).
    simulator: object = None
    context: object = None

    def tracking_errors(self, dt: float):
        """Executed (measured) table angle at each scanning step minus the angle
        planned for it one step earlier (steps that follow a pause are skipped)."""
        k = self.plan[:, 0].astype(int)
        follows = (k[1:] == k[:-1] + 1) & (np.diff(self.plan_t) < 1.5 * dt) & (self.plan[:-1, 6] == 0)
        return (self.plan[1:, 1] - self.plan[:-1, 4])[follows]


def run_simulation(cell: CellDiagram, duration: float | None = None, progress: bool = True,
                   realtime: float | None = None) -> SimulationResult:
    scenario = cell.scenario
    n = len(cell.prepared.path)
    dt = cell.prepared.path.dt
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    initialize(cell, context)
    if realtime is None and not isinstance(scenario.table, SimTable):
        realtime = 1.0
    if realtime:
        simulator.set_target_realtime_rate(realtime)
    planner_ctx = cell.planner.GetMyContextFromRoot(context)

    # Whole scan plus room for pauses (each up to a half turn at the limits) and the start.
    t_end = duration or scenario.duration_s or (n * dt + 20.0 + 0.25 * n * dt)
    simulator.Initialize()
    if cell.probe is not None:
        cell.probe.warm_up(context)  # the renderer's one-time set-up, before the timed loop
    # The 1 kHz Python systems allocate many short-lived objects; the cyclic GC's
    # passes over the long-lived ones (the whole pydrake world) cost ~5 % here.
    gc.collect()
    gc.freeze()
    t0 = time.perf_counter()
    # Advance a scan step at a time and look for the end between steps (a monitor
    # would be a Python call on every 1 ms step).
    chunk = dt
    last_print = 0.0
    while context.get_time() < t_end - 1e-9:
        simulator.AdvanceTo(min(t_end, context.get_time() + chunk))
        if progress and (time.perf_counter() - last_print > 0.5):
            m = cell.planner.memory(planner_ctx)
            wall = time.perf_counter() - t0
            print(f"\r  t = {context.get_time():6.1f} s  location {max(m.k, 0) + 1:4d}/{n}  "
                  f"{PHASE_NAMES[m.phase]:<6} pauses {len(m.pauses)}  ({context.get_time() / max(wall, 1e-9):4.1f}x real time)",
                  end="", flush=True)
            last_print = time.perf_counter()
        if cell.planner.memory(planner_ctx).phase == DONE:
            break
    wall = time.perf_counter() - t0
    gc.unfreeze()
    if progress:
        print()
    mem = cell.planner.memory(planner_ctx)
    st = cell.loggers["state"].FindLog(context)
    tm = cell.loggers["table_measured"].FindLog(context)
    pg = cell.loggers["phase"].FindLog(context)
    x = st.data()
    arm_ctx = cell.arm.GetMyContextFromRoot(context)
    fails = int(cell.arm.GetOutputPort("arm.ik_failures").Eval(arm_ctx)[0])
    fw_err, fw_log = 0, ()
    if isinstance(scenario.table, SimTable):
        fw_mem = cell.table.memory(cell.table.GetMyContextFromRoot(context))
        fw_err, fw_log = fw_mem.errors, fw_mem.error_log
    steps = np.array(mem.steps, dtype=float).reshape(-1, 8)
    return SimulationResult(
        t=st.sample_times(), q=x[cell.q_index].T, theta=x[cell.table_q_index], theta_measured=tm.data()[0],
        phase=pg.data()[0], plan_t=steps[:, 0], plan=steps[:, 1:], sim_time=context.get_time(),
        wall_time=wall, pauses=list(mem.pauses), completed=mem.phase == DONE, ik_failures=fails,
        firmware_errors=fw_err, firmware_error_log=fw_log, simulator=simulator, context=context)


@dataclass
class TrajectoryCheck:
    """The executed trajectory against the arm's limits and the cell's geometry."""

    min_clearance: float  # smallest signed distance of the arm or the probe over the logged samples (m)
    worst_sample_time: float
    joint_margin: np.ndarray  # (6,) smallest distance to a joint limit (rad); < 0 = outside
    n_samples: int
    # Separately (m): the arm's links against anything, the probe body against anything
    # (its designed gap to the part is the stand-off minus the body: 60 mm by default).
    arm_clearance: float = float("inf")
    probe_clearance: float = float("inf")
    arm_pair: str = ""  # the bodies of the closest pair, e.g. "link2 - link4"
    probe_pair: str = ""
    # (6,) the fastest each joint moved between two samples (rad/s; None: not known).
    joint_speed: np.ndarray | None = None
    # The clearances required of the arm's links and of the probe body (m; the cell's,
    # scancell.limits, which the scan plans' maps keep too).
    arm_required: float = limits.ARM_CLEARANCE
    probe_required: float = limits.PROBE_CLEARANCE

    def clearance_text(self) -> str:
        def one(d, pair, need):
            text = f"{d * 1e3:.1f} mm ({pair})" if pair else f">= {CHECK_DISTANCE * 1e3:.0f} mm"
            return text + (f" < the {need * 1e3:g} mm required" if d < need else "")

        return (f"clearance: arm {one(self.arm_clearance, self.arm_pair, self.arm_required)}, "
                f"probe body {one(self.probe_clearance, self.probe_pair, self.probe_required)}")

    @property
    def clear(self) -> bool:
        """The arm's links and the probe body keep their required clearances (and
        nothing else touches)."""
        return (self.arm_clearance >= self.arm_required and self.probe_clearance >= self.probe_required
                and self.min_clearance > 0.0)

    @property
    def speed_ratio(self) -> np.ndarray | None:
        """(6,) ``joint_speed`` over the joints' speed limits (> 1: too fast)."""
        from scancell.models import cell as C

        return None if self.joint_speed is None else self.joint_speed / C.JOINT_MAX_SPEED

    @property
    def ok(self) -> bool:
        fast = self.speed_ratio is not None and bool(np.any(self.speed_ratio > 1.0))
        return self.clear and bool(np.all(self.joint_margin >= 0.0)) and not fast


# Distances are computed up to this (m): beyond it a clearance reads "capped".
CHECK_DISTANCE = 0.10


def check_samples(t, q, theta, workpiece: str, layout, progress: bool = False) -> TrajectoryCheck:
    """Joint limits, joint speeds (between samples) and clearance of trajectory samples (times ``t`` (T,), arm joints
    ``q`` (T, 6), table angles ``theta`` (T,)), by the plant's own SceneGraph
    signed-distance queries (batched over worker processes; a progress bar with
    ``progress``): the one check of a simulated run and of an exported program."""
    from scancell.models import cell as C
    from scancell.planning.value import BODY_GROUPS, CollisionChecker, min_distances

    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    theta = np.asarray(theta, dtype=float)
    # Pairs with the probe body first, then the arm's links (a probe-arm pair is the probe's).
    groups = BODY_GROUPS
    d = min_distances(q, theta, max_distance=CHECK_DISTANCE, workpiece=workpiece, layout=layout, groups=groups,
                      progress=progress)
    margin = np.minimum(q - C.JOINT_LOWER, C.JOINT_UPPER - q).min(axis=0)
    step = np.diff(t)
    moving = step > 0  # a logger may repeat its last instant
    speed = (np.abs(np.diff(q, axis=0))[moving] / step[moving, None]).max(axis=0) if moving.any() else np.zeros(6)
    dm = d.min(axis=1)
    # Name the closest pair of each group at its worst sample (one query each).
    checker = CollisionChecker(workpiece, layout)
    names = []
    for g, group in enumerate(groups):
        k = int(np.argmin(d[:, g]))
        pair = checker.closest_pair(q[k], theta[k], CHECK_DISTANCE, group) if d[k, g] < CHECK_DISTANCE else None
        names.append(f"{pair[1]} - {pair[2]}" if pair else "")
    i = int(np.argmin(dm))
    return TrajectoryCheck(min_clearance=float(dm[i]), worst_sample_time=float(t[i]),
                           joint_margin=margin, n_samples=len(q), arm_clearance=float(d[:, 1].min()),
                           probe_clearance=float(d[:, 0].min()), probe_pair=names[0], arm_pair=names[1],
                           joint_speed=speed)


def check_trajectory(cell: CellDiagram, result: SimulationResult, every: int = 1,
                     progress: bool = False) -> TrajectoryCheck:
    """``check_samples`` of every ``every``-th logged sample of a run."""
    return check_samples(result.t[::every], result.q[::every], result.theta[::every], cell.scenario.workpiece,
                         cell.scenario.cell_layout, progress=progress)


# An exported joint trajectory is checked at its samples and this many points on
# each segment between them (a joint trajectory controller interpolates in joint space).
PROGRAM_CHECK_SUBSTEPS = 4


def check_program(program, workpiece: str, layout, substeps: int = PROGRAM_CHECK_SUBSTEPS,
                  progress: bool = False) -> TrajectoryCheck:
    """``check_samples`` of an exported program (``scancell.export.ScanProgram``): every
    sample of its 7-axis joint trajectory and ``substeps`` - 1 points between each two
    (linear in joint space, as a trajectory controller moves).  The V+ program's
    locations and its pauses' ``way[]`` locations are the probe poses of such samples,
    so they are checked with them."""
    j = program.joints
    s = np.arange(substeps) / substeps
    P = j.positions
    dense = (P[:-1, None, :] + s[None, :, None] * (P[1:] - P[:-1])[:, None, :]).reshape(-1, P.shape[1])
    t = (j.t[:-1, None] + s[None, :] * np.diff(j.t)[:, None]).reshape(-1)
    dense, t = np.vstack([dense, P[-1:]]), np.append(t, j.t[-1])
    return check_samples(t, dense[:, :6], dense[:, 6], workpiece, layout, progress=progress)


def check_line(chk: TrajectoryCheck) -> str:
    """The check in one line (``plan-scan``, ``export``, the adaptive rounds)."""
    from scancell import units

    speed = ""
    if chk.speed_ratio is not None:
        j = int(np.argmax(chk.speed_ratio))
        speed = (f", fastest joint {units.rad_to_deg(chk.joint_speed[j]):.0f} deg/s (joint {j + 1}, "
                 f"{chk.speed_ratio[j]:.0%} of its limit)")
    return (f"{chk.clearance_text()}, smallest joint-limit margin {units.rad_to_deg(chk.joint_margin.min()):.1f} deg "
            f"(joint {int(np.argmin(chk.joint_margin)) + 1}){speed}: {'OK' if chk.ok else 'VIOLATED'}")


def write_outputs(cell: CellDiagram, result: SimulationResult, out, check: TrajectoryCheck | None = None) -> list:
    """Executed trajectories (CSV + NPZ) and the planned-vs-executed plot (PNG)."""
    from pathlib import Path

    from scancell import units

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    npz = out / "trajectories.npz"
    with atomic_path(npz) as tmp:
        np.savez(tmp, t=result.t, q=result.q, theta=result.theta, theta_measured=result.theta_measured,
                 phase=result.phase, plan_t=result.plan_t, plan=result.plan, dt=cell.prepared.path.dt,
                 X_TP=cell.prepared.path.X_TP)
    files.append(npz)
    table_csv = out / "executed_table.csv"
    rows = np.column_stack([result.t, units.rad_to_deg(result.theta), units.rad_to_deg(result.theta_measured), result.phase])
    _savetxt(table_csv, rows, "t_s,theta_deg,theta_measured_deg,phase")
    files.append(table_csv)
    arm_csv = out / "executed_arm.csv"
    _savetxt(arm_csv, np.column_stack([result.t, units.rad_to_deg(result.q)]),
             "t_s," + ",".join(f"q{i}_deg" for i in range(1, 7)))
    files.append(arm_csv)
    plan_csv = out / "planned_steps.csv"
    _savetxt(plan_csv, np.column_stack([result.plan_t, result.plan[:, 0], units.rad_to_deg(result.plan[:, 1:6]),
                                        result.plan[:, 6]]),
             "t_s,location,theta_measured_deg,omega_measured_deg_s,accel_planned_deg_s2,"
             "theta_next_planned_deg,omega_next_planned_deg_s,paused")
    files.append(plan_csv)
    files.append(plot_planned_vs_executed(cell, result, out / "planned_vs_executed.png"))
    return files


def _savetxt(file, rows, header):
    with atomic_path(file) as tmp:
        np.savetxt(tmp, rows, delimiter=",", fmt="%.9g", header=header, comments="")


def plot_planned_vs_executed(cell: CellDiagram, result: SimulationResult, file):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scancell import units

    dt = cell.prepared.path.dt
    planned_t = result.plan_t + dt
    planned = result.plan[:, 4]
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    ax[0].plot(result.t, units.rad_to_deg(result.theta), label="executed (plant table joint)", lw=1.2)
    ax[0].plot(planned_t, units.rad_to_deg(planned), ".", ms=3, label="planned, one step ahead")
    ax[0].set_ylabel("table angle [deg]")
    ax[0].legend(fontsize=8)
    # Executed at the planned instants, by interpolation of the log.
    exe = np.interp(planned_t, result.t, result.theta)
    ax[1].plot(planned_t, units.rad_to_deg(exe - planned), lw=1)
    ax[1].set_ylabel("executed - planned [deg]")
    for i in range(6):
        ax[2].plot(result.t, units.rad_to_deg(result.q[:, i]), lw=1, label=f"q{i + 1}")
    ax[2].set_ylabel("arm joints [deg]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(fontsize=7, ncol=6)
    for p in result.pauses:
        for axis in ax:
            axis.axvline(p * dt, color="tab:red", alpha=0.2)
    fig.suptitle(f"{cell.scenario.workpiece} scan: {len(cell.prepared.path)} locations, "
                 f"{type(cell.scenario.table).__name__}, pauses {len(result.pauses)}", fontsize=10)
    fig.tight_layout()
    with atomic_path(file) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return file
