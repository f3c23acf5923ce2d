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
    plan: np.ndarray  # (K, 4) theta, omega measured at the step, accel planned, k
    sim_time: float
    wall_time: float
    pauses: list
    completed: bool
    ik_failures: int
    firmware_errors: int = 0

    def tracking_errors(self, dt: float):
        """Executed (measured) table angle at each scanning step vs the planned
        angle for that step (planned one step earlier from the measured state)."""
        k = self.plan[:, 3].astype(int)
        th, om, a = self.plan[:, 0], self.plan[:, 1], self.plan[:, 2]
        planned_next = th + om * dt + 0.5 * a * dt * dt
        err = []
        for i in range(len(k) - 1):
            if k[i + 1] == k[i] + 1 and self.plan_t[i + 1] - self.plan_t[i] < 1.5 * dt:
                err.append(th[i + 1] - planned_next[i])
        return np.asarray(err)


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
    pl = cell.loggers["plan"].FindLog(context)
    pg = cell.loggers["progress"].FindLog(context)
    x = st.data()
    arm_ctx = cell.arm.GetMyContextFromRoot(context)
    fails = int(cell.arm.GetOutputPort("arm.ik_failures").Eval(arm_ctx)[0])
    fw_err = 0
    if isinstance(scenario.table, SimTable):
        fw_err = cell.table.memory(cell.table.GetMyContextFromRoot(context)).errors
    # Plan log rows before the first planned step (k < 0, start) are dropped.
    plan = pl.data().T
    keep = plan[:, 3] >= 0
    return SimulationResult(
        t=st.sample_times(), q=x[cell.q_index].T, theta=x[cell.table_q_index], theta_measured=tm.data()[0],
        phase=pg.data()[0], plan_t=pl.sample_times()[keep], plan=plan[keep], sim_time=context.get_time(),
        wall_time=wall, pauses=list(mem.pauses), completed=mem.phase == DONE, ik_failures=fails,
        firmware_errors=fw_err)
