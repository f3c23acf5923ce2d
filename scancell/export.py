"""Programs for a real cell: a planned or simulated scan as files the cell's tools read.

Three formats (docs/export.md has their exact structure):

- ``csv``: a 7-axis joint trajectory, columns ``time_s`` and the URDF joint names
  ``joint1`` … ``joint6``, ``table_joint`` (radians);
- ``ros``: the same as a ROS 2 ``trajectory_msgs/msg/JointTrajectory`` in YAML
  (``joint_names``, ``points`` with ``positions``, ``velocities``, ``time_from_start``
  {sec, nanosec});
- ``vplus``: an Adept V+ program for the arm controller: the scan's locations as
  ``TRANS`` locations of the probe in the arm base frame (``TOOL`` = the probe's
  measuring point), the configuration flags (``RIGHTY``/``ABOVE``/``NOFLIP`` …), a
  straight-line motion per location at the scan's speed, and the table synchronised by
  the table's serial protocol commands (docs/protocol.md) issued at each location.

Pure numpy (no Drake): a :class:`ScanProgram` is built from an offline plan
(:func:`program_from_plan`: the scan path, a ``TableTrajectory``, IK at the planned
angles) or from a simulation's logs (:func:`program_from_simulation`), and each writer
has a reader beside it, so every file is checked by parsing it back.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field

import numpy as np
import yaml

from scancell import atomic, units
from scancell.hardware import protocol as pr
from scancell.hardware.firmware import eval_profile, plan_trapezoid
# The one rule for a planned step's table commands (the online planner's too).
from scancell.hardware.motion_commands import TableStep, end_commands, step_commands, turn_commands  # noqa: F401
from scancell.models import cell as C
from scancell.planning import kinematics as K
from scancell.planning.value import smoothstep
from scancell.scanning import passes as SP

JOINT_NAMES = (*C.JOINT_NAMES, "table_joint")
FORMATS = ("csv", "ros", "vplus")
# V+ numbers: 4 decimals, so a location round-trips to 0.0005 mm and its rotation to
# < 0.0002 deg (three Euler angles, each within 0.00005 deg).
VPLUS_DECIMALS = 4
# The table is "there" within this of a pause target (the V+ program's wait loop).
ARRIVE_DEG = 0.3
# A pause's turn is sampled at least this often (deg of table turn) in the joint
# trajectory, so the samples follow the table's trapezoid (the arm holds meanwhile).
TURN_SAMPLE_DEG = 3.0


@dataclass(frozen=True)
class JointTrajectory:
    """Samples of the 7 axes: ``t`` (T,) s, ``positions`` and ``velocities`` (T, 7) in
    rad and rad/s, columns in :data:`JOINT_NAMES` order."""

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1 or len(t) < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError("joint trajectory times must be finite and strictly increasing")
        for name in ("positions", "velocities"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (len(t), len(JOINT_NAMES)) or not np.all(np.isfinite(a)):
                raise ValueError(f"joint trajectory {name}: expected finite ({len(t)}, 7), got {a.shape}")


@dataclass(frozen=True)
class PauseWay:
    """A pause's way out of the part's swept envelope and back in, as the simulation's
    arm follower takes it (scanning/passes.py: ``retract_pose``, ``way_out_fraction``,
    ``way_back``), for the V+ program: ``brake``, the table commands on leaving the
    location (to rest at its limits); ``out`` (m, 4, 4), the probe poses in the arm
    base frame the arm moves through while the table brakes, ``out_time`` (s) per
    motion (the last pose is held while the table turns); ``into`` (m2, 4, 4), after
    the turn: onto ``into[0]`` by a joint move in ``across_time`` (outside the envelope),
    then straight lines through the others and onto the location, ``into_time`` each."""

    brake: TableStep
    out: np.ndarray
    out_time: float
    into: np.ndarray
    across_time: float
    into_time: float


@dataclass(frozen=True)
class ScanProgram:
    """What the exporters write.  ``X_WP`` (n, 4, 4): the probe's pose in the arm base
    frame at each location (at that location's table angle); ``speed`` (n,): the probe's
    speed (m/s) on the straight line into each location ([0] = 0); ``steps``: the table
    commands at the start (``steps[0]``, before the first location), on leaving each
    location k for k + 1 (``steps[k + 1]``) and after the last one (``steps[n]``: brake
    to rest), len n + 1; ``joints``: the 7-axis trajectory; ``ways``: {k: PauseWay} for
    each pause that ends on location k and takes the probe out of the part's swept
    envelope (steps[k] is then its turn)."""

    joints: JointTrajectory
    X_WP: np.ndarray
    speed: np.ndarray
    steps: tuple
    flags: str
    X_FP: np.ndarray
    dt: float
    source: str = ""
    ways: dict = field(default_factory=dict)


def _probe_speeds(X_WP, times) -> np.ndarray:
    d = np.linalg.norm(np.diff(X_WP[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], d / np.diff(times)])


# -- builders ----------------------------------------------------------------------------
def _pause_way(X_a, X_b, q_a, q_b, theta_a, omega_a, theta_b, limits, envelope, retract_time: float,
               resume_time: float, dt: float, branch: int, layout, where: str):
    """The samples of a pause from location X_a (in T; the arm at q_a, the table at
    theta_a turning at omega_a) to X_b (q_b at theta_b), as the simulation takes it:
    the table brakes to rest (``end_commands``) while the probe goes out of the swept
    ``envelope`` along X_a's way out (``passes.retract_pose`` at ``way_out_fraction``
    of ``retract_time``, or as long as the braking takes), following the braking
    table; the table turns (trapezoid at its limits) under the held arm; in
    ``resume_time`` the arm comes back (``passes.way_back``: across in joint space
    onto X_b's way out and in along it, or, if neither location's way leaves the
    envelope, onto q_b in joint space).  Returns (t (m,) from the pause's start, P (m,
    7) joints + table, duration, PauseWay or None); the last sample is the location,
    at ``duration``.  ValueError naming ``where`` if a pose of the way has no IK."""
    brake = end_commands(theta_a, omega_a, limits)
    braking = plan_trapezoid(theta_a, omega_a, brake.target, limits.omega_max, limits.accel_max)
    t_out = max(retract_time, braking[-1][0])
    way_out = SP.retract_waypoints(X_a, envelope, layout)
    length = float(np.linalg.norm(np.diff(way_out, axis=0), axis=1).sum())
    m_out = max(int(math.ceil(t_out / dt - 1e-9)), int(math.ceil(length / SP.TRANSFER_STEP)), 1)
    tau = t_out * np.arange(1, m_out + 1) / m_out
    rows_t, rows = [], []
    q = np.asarray(q_a, dtype=float)

    def solve(X_TP, theta, q_prev, what):
        q_new, ok = K.ik_near(K.flange_target(X_TP, theta, layout), q_prev, branch)
        if not ok:
            raise ValueError(f"{where}: no IK solution for the pause's {what} at table angle "
                             f"{units.rad_to_deg(theta):.3f} deg")
        return q_new

    for ti, w in zip(tau, SP.way_out_fraction(tau, retract_time)):
        th = eval_profile(braking, ti)[0]
        q = solve(SP.retract_pose(X_a, envelope, w, layout), th, q, "way out")
        rows_t.append(ti)
        rows.append(np.append(q, th))
    q_hold, theta_rest = q, brake.target
    out_poses = K.probe_pose(np.array([r[:6] for r in rows]), layout)
    turn = plan_trapezoid(theta_rest, 0.0, theta_b, limits.omega_max, limits.accel_max)
    t_turn = turn[-1][0]
    m_turn = max(1, int(math.ceil(units.rad_to_deg(abs(theta_b - theta_rest)) / TURN_SAMPLE_DEG)))
    for i in range(1, m_turn + 1 if t_turn > 0 else 1):
        ti = t_turn * i / m_turn
        rows_t.append(t_out + ti)
        rows.append(np.append(q_hold, eval_profile(turn, ti)[0] if i < m_turn else theta_b))
    t0 = t_out + t_turn
    leaves = SP.leaves_envelope(X_a, X_b, envelope, layout)
    way_in = SP.retract_waypoints(X_b, envelope, layout)
    length = float(np.linalg.norm(np.diff(way_in, axis=0), axis=1).sum())
    m_half = max(int(math.ceil(0.5 * resume_time / dt - 1e-9)), int(math.ceil(length / SP.TRANSFER_STEP)), 1)
    u = np.arange(1, 2 * m_half) / (2 * m_half)  # the location itself (u = 1) is the caller's
    into = []
    q = q_hold
    if leaves:
        q_across = solve(SP.retract_pose(X_b, envelope, 1.0, layout), theta_b, q_hold, "way in")
    for ui in u:
        if leaves:
            half, w = SP.way_back(ui)
            if half == "across":
                q = (1 - w) * q_hold + w * q_across
            else:
                q = solve(SP.retract_pose(X_b, envelope, w, layout), theta_b, q, "way in")
        else:  # onto q_b in joint space, smooth start and stop (as the follower)
            w = float(smoothstep(ui))
            q = (1 - w) * q_hold + w * np.asarray(q_b, dtype=float)
        rows_t.append(t0 + ui * resume_time)
        rows.append(np.append(q, theta_b))
        if leaves and ui > 0.5:
            into.append(q)
    duration = t0 + resume_time
    way = None
    if leaves:
        # V+: across onto X_b's way out (u = 0.5, a joint move), then straight lines in
        # through the samples after it and onto the location: m_half motions.
        way = PauseWay(brake, out_poses, t_out / m_out, K.probe_pose(np.vstack([q_across, *into]), layout),
                       0.5 * resume_time, 0.5 * resume_time / m_half)
    return np.array(rows_t), np.array(rows), duration, way


def program_from_plan(path, traj, flags: str, limits, layout=C.DEFAULT_LAYOUT, resume_time: float = 1.0,
                      q4_prev: float = 0.0, envelope=None, retract_time: float = 0.0) -> ScanProgram:
    """A scan planned offline: location k at the planned table angle theta[k], the arm at
    the IK of that location with ``flags``.  A pause (Algorithm 1) with the part's swept
    ``envelope`` (``passes.swept_envelope``) and a ``retract_time``: the simulation's
    way (``_pause_way``: brake while the probe goes out of the envelope, turn, back in
    along the same way in ``resume_time``); without them the arm holds while the table
    turns at its limits (trapezoid time), then moves onto the next location in
    ``resume_time`` s.  ValueError naming the location if one has no IK solution with
    the flags."""
    n = len(path)
    if traj.n != n:
        raise ValueError(f"table trajectory has {traj.n} locations, the scan path {n}")
    fl = K.ConfigFlags.parse(flags)
    X_WF = K.flange_target(path.X_TP, traj.theta, layout)
    q = np.empty((n, 6))
    for k in range(n):
        # Sequential, as the arm follower: the first location's IK, then each the IK
        # nearest the last (joints 4 and 6 range over more than a turn: the IK's own
        # angle, in (-180, 180], would jump a turn where it wraps, and a joint
        # trajectory controller would spin the wrist round; q4 is held through a
        # singular wrist).
        if k == 0:
            qs, valid = K.ik(X_WF[k], q4_prev=q4_prev)
            ok = bool(valid[fl.branch])
            q[k] = qs[fl.branch]
        else:
            q[k], ok = K.ik_near(X_WF[k], q[k - 1], fl.branch)
        if not ok:
            raise ValueError(f"location {k}: no IK solution with {fl} at the planned table angle "
                             f"{units.rad_to_deg(traj.theta[k]):.3f} deg")
    pauses = set(traj.pauses)
    retract = envelope is not None and retract_time > 0
    t_loc = np.empty(n)
    t_loc[0] = 0.0
    rows_t, rows_q = [0.0], [np.append(q[0], traj.theta[0])]
    steps = [turn_commands(traj.theta[0], limits)]
    ways = {}
    for k in range(n - 1):
        if k in pauses and retract:
            tw, Pw, duration, way = _pause_way(path.X_TP[k], path.X_TP[k + 1], q[k], q[k + 1], traj.theta[k],
                                               traj.omega[k], traj.theta[k + 1], limits, envelope, retract_time,
                                               resume_time, traj.dt, fl.branch, layout, f"pause after location {k}")
            rows_t.extend(t_loc[k] + tw)
            rows_q.extend(Pw)
            t_loc[k + 1] = t_loc[k] + duration
            steps.append(turn_commands(traj.theta[k + 1], limits))
            if way is not None:
                ways[k + 1] = way
        elif k in pauses:
            turn = plan_trapezoid(traj.theta[k], 0.0, traj.theta[k + 1], limits.omega_max, limits.accel_max)[-1][0]
            rows_t.append(t_loc[k] + turn)
            rows_q.append(np.append(q[k], traj.theta[k + 1]))
            t_loc[k + 1] = t_loc[k] + turn + resume_time
            steps.append(turn_commands(traj.theta[k + 1], limits))
        else:
            t_loc[k + 1] = t_loc[k] + traj.dt
            steps.append(step_commands(traj.theta[k + 1], traj.omega[k + 1], traj.accel[k], limits))
        rows_t.append(t_loc[k + 1])
        rows_q.append(np.append(q[k + 1], traj.theta[k + 1]))
    steps.append(end_commands(traj.theta[-1], traj.omega[-1], limits))
    t, P = np.array(rows_t), np.array(rows_q)
    V = np.gradient(P, t, axis=0) if len(t) > 1 else np.zeros_like(P)
    X_WP = K.probe_pose(q, layout)
    return ScanProgram(JointTrajectory(t, P, V), X_WP, _probe_speeds(X_WP, t_loc), tuple(steps),
                       str(fl), K.X_FP(layout), traj.dt, source=f"planned ({traj.planner or 'table planner'})",
                       ways=ways)


def program_from_simulation(t, q, theta, plan_t, plan, dt: float, flags: str, limits, theta0: float,
                            layout=C.DEFAULT_LAYOUT, X_TP=None, envelope=None, retract_time: float = 0.0,
                            resume_time: float = 1.0) -> ScanProgram:
    """A simulated scan, from its logs (``scancell simulate``'s trajectories.npz): the
    joint trajectory is every logged sample of the arm joints ``q`` (T, 6) and the table
    angle ``theta`` (T,); velocities by central differences.  The locations are where
    the arm was at each planner step (``plan_t``, ``plan`` rows (k, theta, omega, accel,
    theta_next, omega_next, paused): one per location left, the last location one dt
    after the last row), with the commands that step sent.  With the scan's locations
    ``X_TP`` (in T), the part's swept ``envelope`` and the ``retract_time``, each pause
    gets its way out and in for the V+ program (``_pause_way`` from the measured state
    at the pause; the joint trajectory is the logged one, which went that way)."""
    t = np.asarray(t, dtype=float)
    P = np.column_stack([np.asarray(q, dtype=float), np.asarray(theta, dtype=float)])
    keep = np.concatenate([[True], np.diff(t) > 0])  # a logger may repeat its last instant
    t, P = t[keep], P[keep]
    V = np.gradient(P, t, axis=0) if len(t) > 1 else np.zeros_like(P)
    plan = np.asarray(plan, dtype=float).reshape(-1, 7)
    plan_t = np.asarray(plan_t, dtype=float)
    if len(plan_t) < 1:
        raise ValueError("the simulation has no planner steps: nothing was scanned")
    t_loc = np.append(plan_t, min(plan_t[-1] + dt, t[-1]))
    q_loc = np.column_stack([np.interp(t_loc, t, P[:, j]) for j in range(6)])
    steps = [turn_commands(theta0, limits)]
    for row in plan:
        if row[6]:
            steps.append(turn_commands(row[4], limits))
        else:
            steps.append(step_commands(row[4], row[5], row[3], limits))
    steps.append(end_commands(plan[-1, 4], plan[-1, 5], limits))
    X_WP = K.probe_pose(q_loc, layout)
    fl = K.ConfigFlags.parse(flags)
    ways = {}
    if X_TP is not None and envelope is not None and retract_time > 0:
        for i, row in enumerate(plan):
            k = int(row[0])
            if row[6] and k + 1 < len(X_TP) and i + 1 < len(q_loc):
                way = _pause_way(X_TP[k], X_TP[k + 1], q_loc[i], q_loc[i + 1], row[1], row[2], row[4], limits,
                                 envelope, retract_time, resume_time, dt, fl.branch, layout,
                                 f"pause after location {k}")[3]
                if way is not None:
                    ways[i + 1] = way
    return ScanProgram(JointTrajectory(t, P, V), X_WP, _probe_speeds(X_WP, t_loc), tuple(steps),
                       str(fl), K.X_FP(layout), dt, source="simulated", ways=ways)


# -- CSV -----------------------------------------------------------------------------------
CSV_HEADER = ("time_s", *JOINT_NAMES)


def csv_text(joints: JointTrajectory) -> str:
    """``time_s,joint1,…,table_joint`` (radians), numbers as ``repr`` (exact round trip)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for ti, row in zip(joints.t, joints.positions):
        w.writerow([repr(float(ti)), *(repr(float(v)) for v in row)])
    return out.getvalue()


def read_csv(text: str, source: str = "<csv>") -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), positions (T, 7)) of a joint trajectory CSV; ValueError naming the line."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or tuple(rows[0]) != CSV_HEADER:
        raise ValueError(f"{source}: line 1: expected the header {','.join(CSV_HEADER)}")
    data = []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(CSV_HEADER):
            raise ValueError(f"{source}: line {i}: expected {len(CSV_HEADER)} values, got {len(row)}")
        try:
            data.append([float(v) for v in row])
        except ValueError as err:
            raise ValueError(f"{source}: line {i}: {err}") from None
    a = np.array(data, dtype=float).reshape(-1, len(CSV_HEADER))
    return a[:, 0], a[:, 1:]


# -- ROS 2 trajectory_msgs/msg/JointTrajectory ------------------------------------------------
def _duration(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def ros_message(joints: JointTrajectory, frame_id: str = "world") -> dict:
    """The message as a plain dict (the YAML ``ros2 topic pub`` and rosbag tools read)."""
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": frame_id},
        "joint_names": list(JOINT_NAMES),
        "points": [
            {"positions": [float(v) for v in p], "velocities": [float(v) for v in v_],
             "accelerations": [], "effort": [], "time_from_start": _duration(float(ti))}
            for ti, p, v_ in zip(joints.t, joints.positions, joints.velocities)
        ],
    }


def ros_yaml(joints: JointTrajectory) -> str:
    head = ("# trajectory_msgs/msg/JointTrajectory, generated by scancell export.\n"
            "# Positions in rad (table_joint: the rotary table), velocities in rad/s.\n")
    return head + yaml.safe_dump(ros_message(joints), sort_keys=False, default_flow_style=None, width=1 << 16)


def read_ros_yaml(text: str, source: str = "<yaml>") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, positions (T, 7), velocities (T, 7)) of a JointTrajectory YAML in
    :data:`JOINT_NAMES` order (its joint_names may come in any order)."""
    msg = yaml.safe_load(text)
    try:
        names = list(msg["joint_names"])
        order = [names.index(n) for n in JOINT_NAMES]
        pts = msg["points"]
        t = np.array([p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in pts])
        pos = np.array([[p["positions"][i] for i in order] for p in pts], dtype=float)
        vel = np.array([[p["velocities"][i] for i in order] for p in pts], dtype=float)
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ValueError(f"{source}: not a JointTrajectory with the joints {', '.join(JOINT_NAMES)} ({err!r})") from None
    return t, pos, vel


# -- Adept V+ --------------------------------------------------------------------------------
def _num(v: float, decimals: int = VPLUS_DECIMALS) -> str:
    s = f"{v:.{decimals}f}"
    return "0." + "0" * decimals if s == "-0." + "0" * decimals else s


def _trans(X) -> str:
    loc = K.transform_to_location(X)
    return "TRANS(" + ", ".join(_num(v) for v in loc) + ")"


def table_line(cmd, tag: int) -> tuple[str, str]:
    """A table command with its tag and the reply that acknowledges it (protocol v2:
    the reply names its command and echoes the tag; docs/protocol.md)."""
    wire = pr.format_command(cmd, tag).rstrip(pr.CR).decode("ascii")
    return wire, pr.format_reply(pr.ACK, cmd.op, tag).rstrip(pr.CR).decode("ascii")


def vplus_text(program: ScanProgram, name: str = "scan", serial: str = "SERIAL:1") -> str:
    """The V+ program (docs/export.md): ``.PROGRAM <name>()`` runs the scan, the
    locations are set by ``<name>.locs()``, ``<name>.tbl`` sends one table command and
    checks its acknowledgement, ``<name>.wait`` polls the table until it reaches a
    target."""
    if not re.fullmatch(r"[a-z][a-z0-9_.]{0,14}", name):
        raise ValueError(f"V+ program name {name!r}: lowercase letters, digits, '.', '_', at most 15 characters")
    n = len(program.X_WP)
    flags = K.ConfigFlags.parse(program.flags)
    words = str(flags).split()
    tag = 0
    L = []
    L.append(f".PROGRAM {name}()")
    L.append(f"; Generated by scancell export: {program.source} scan, {n} locations, dt = {program.dt:g} s.")
    L.append("; Locations: the probe's measuring point in the arm base frame (mm, deg, Z-Y-Z yaw pitch roll)")
    L.append("; with TOOL = the measuring point on the flange.  Table: its serial protocol on " + serial + ".")
    L.append("    AUTO lun")
    L.append(f"    ATTACH (lun, 4) \"{serial}\"")
    L.append(f"    CALL {name}.locs()")
    L.append(f"    TOOL {_trans(program.X_FP)}")
    for w in words:
        L.append(f"    {w}")
    L.append(f"    DURATION {_num(program.dt, 3)} ALWAYS")
    way_index = _way_indices(program)

    def straight(X_from, X_to, seconds, target):
        v = units.m_to_mm(np.linalg.norm(X_to[:3, 3] - X_from[:3, 3])) / seconds
        L.append(f"    SPEED {_num(max(v, 0.001), 3)} MMPS")
        L.append(f"    MOVES {target}")

    for k in range(n):
        step = program.steps[k]
        way = program.ways.get(k)
        L.append(f"; location {k + 1}")
        if way is not None:
            # The pause's way out, as the simulation takes it: the table brakes to rest
            # while the probe goes out of the part's swept envelope (docs/export.md).
            L.append("; pause: brake, the probe out of the part's swept envelope")
            for cmd in way.brake.commands:
                line, ack = table_line(cmd, tag)
                tag = (tag + 1) % 256
                L.append(f"    CALL {name}.tbl(lun, \"{line}\", \"{ack}\")")
            L.append(f"    DURATION {_num(way.out_time, 3)} ALWAYS")
            prev = program.X_WP[k - 1]
            for j, X in enumerate(way.out):
                straight(prev, X, way.out_time, f"way[{way_index[k][0] + j}]")
                prev = X
            L.append("    BREAK")
            L.append("; pause: the table turns under the held arm")
        for cmd in step.commands:
            line, ack = table_line(cmd, tag)
            tag = (tag + 1) % 256
            L.append(f"    CALL {name}.tbl(lun, \"{line}\", \"{ack}\")")
        if step.wait:
            L.append(f"    CALL {name}.wait(lun, {_num(units.rad_to_deg(step.target), 3)})")
        if way is not None:
            L.append("; pause: across onto the location's way out, then in along it")
            first = way_index[k][0] + len(way.out)
            L.append(f"    DURATION {_num(way.across_time, 3)} ALWAYS")
            L.append(f"    MOVE way[{first}]")
            L.append(f"    DURATION {_num(way.into_time, 3)} ALWAYS")
            prev = way.into[0]
            for j, X in enumerate(way.into[1:], start=1):
                straight(prev, X, way.into_time, f"way[{first + j}]")
                prev = X
            straight(prev, program.X_WP[k], way.into_time, f"loc[{k + 1}]")
            L.append("    BREAK")
            L.append(f"    DURATION {_num(program.dt, 3)} ALWAYS")
        elif k == 0 or step.wait:
            # Onto the first location / back onto the scan after a pause: joint motion.
            L.append(f"    MOVE loc[{k + 1}]")
            L.append("    BREAK")
        else:
            L.append(f"    SPEED {_num(units.m_to_mm(program.speed[k]), 3)} MMPS")
            L.append(f"    MOVES loc[{k + 1}]")
    L.append("    BREAK")
    L.append("; after the last location")
    for cmd in program.steps[n].commands:
        line, ack = table_line(cmd, tag)
        tag = (tag + 1) % 256
        L.append(f"    CALL {name}.tbl(lun, \"{line}\", \"{ack}\")")
    L.append("    DETACH (lun)")
    L.append(".END")
    L.append("")
    L.append(f".PROGRAM {name}.locs()")
    L.append("; The scan's locations (probe poses in the arm base frame).")
    for k in range(n):
        L.append(f"    SET loc[{k + 1}] = {_trans(program.X_WP[k])}")
    if program.ways:
        L.append("; The pauses' ways out of the part's swept envelope and back in.")
        for k in sorted(program.ways):
            way = program.ways[k]
            for j, X in enumerate([*way.out, *way.into]):
                L.append(f"    SET way[{way_index[k][0] + j}] = {_trans(X)}")
    L.append(".END")
    L.append("")
    L.append(f".PROGRAM {name}.tbl(lun, $cmd, $ack)")
    L.append("; One table command: send it (CR-terminated), read the reply, stop unless acknowledged.")
    L.append("    AUTO $reply")
    L.append("    WRITE (lun) $cmd, $CHR(13), /S")
    L.append("    READ (lun) $reply")
    L.append("    IF $reply <> $ack THEN")
    L.append("        TYPE \"table: \", $cmd, \" -> \", $reply")
    L.append("        HALT")
    L.append("    END")
    L.append(".END")
    L.append("")
    L.append(f".PROGRAM {name}.wait(lun, target)")
    L.append("; Poll the table's position (H) until it is within "
             f"{ARRIVE_DEG:g} deg of the target (a pause or the start).")
    L.append("    AUTO $reply, pos")
    L.append("    DO")
    L.append("        WRITE (lun) \"H\", $CHR(13), /S")
    L.append("        READ (lun) $reply")
    L.append("        pos = VAL($MID($reply, 2, 15))")
    L.append(f"    UNTIL ABS(pos-target) < {ARRIVE_DEG:g}")
    L.append(".END")
    return "\n".join(L) + "\n"


def _way_indices(program: ScanProgram) -> dict:
    """{k: (first, count)}: the V+ ``way[]`` locations of the pause ending on location k."""
    out, j = {}, 1
    for k in sorted(program.ways):
        m = len(program.ways[k].out) + len(program.ways[k].into)
        out[k] = (j, m)
        j += m
    return out


_SET = re.compile(r"^\s*SET (loc|way)\[(\d+)\] = TRANS\(([^)]*)\)\s*$")
_TOOL = re.compile(r"^\s*TOOL TRANS\(([^)]*)\)\s*$")
_TBL = re.compile(r'^\s*CALL [a-z0-9_.]+\.tbl\(lun, "([^"]*)", "([^"]*)"\)\s*$')
_SPEED = re.compile(r"^\s*SPEED ([-0-9.]+) MMPS\s*$")
_MOVE = re.compile(r"^\s*(MOVES?) (loc|way)\[(\d+)\]\s*$")
_FLAG_WORDS = {"RIGHTY", "LEFTY", "ABOVE", "BELOW", "FLIP", "NOFLIP"}


def parse_vplus(text: str) -> dict:
    """The structure of a program written by :func:`vplus_text`: ``locations`` (n, 6)
    (mm, deg), ``ways`` (m, 6) the pauses' way locations, ``tool`` (6,), ``flags``
    (str), ``moves`` [(instruction, location)] onto the scan's locations,
    ``speeds_mm_s`` per MOVES onto one, ``motions`` every motion in order
    [(instruction, "loc" or "way", index)], ``way_speeds_mm_s`` per MOVES onto a way
    location, ``table`` [(line, ack)] in order, ``table_at`` the location each table
    command is issued at.  ValueError naming the line if a statement is malformed."""
    locs, ways, tool, flags, moves, speeds, table, table_at = {}, {}, None, [], [], [], [], []
    motions, way_speeds = [], []
    current, speed = 0, None
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith("; location "):
            current = int(s.split()[-1])
        elif s.startswith("; after the last location"):
            current = -1  # the end: after the last motion
        elif s.startswith(("SET loc[", "SET way[")):
            m = _SET.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed location: {s}")
            vals = [float(v) for v in m.group(3).split(",")]
            if len(vals) != 6:
                raise ValueError(f"line {i}: TRANS needs 6 numbers, got {len(vals)}")
            (locs if m.group(1) == "loc" else ways)[int(m.group(2))] = vals
        elif s.startswith("TOOL"):
            m = _TOOL.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed TOOL: {s}")
            tool = [float(v) for v in m.group(1).split(",")]
        elif s in _FLAG_WORDS:
            flags.append(s)
        elif ".tbl(" in s and s.startswith("CALL"):
            m = _TBL.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed table command: {s}")
            table.append((m.group(1), m.group(2)))
            table_at.append(current)
        elif s.startswith("SPEED"):
            m = _SPEED.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed SPEED: {s}")
            speed = float(m.group(1))
        elif s.startswith("MOVE"):
            m = _MOVE.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed motion: {s}")
            kind, target, k = m.group(1), m.group(2), int(m.group(3))
            motions.append((kind, target, k))
            if kind == "MOVES":
                if speed is None:
                    raise ValueError(f"line {i}: MOVES without a SPEED before it")
                (speeds if target == "loc" else way_speeds).append(speed)
            if target == "loc":
                moves.append((kind, k))
    for what, d in (("locations", locs), ("way locations", ways)):
        if sorted(d) != list(range(1, len(d) + 1)):
            raise ValueError(f"{what} are not numbered 1..n")
    return {"locations": np.array([locs[k] for k in sorted(locs)], dtype=float).reshape(-1, 6),
            "ways": np.array([ways[k] for k in sorted(ways)], dtype=float).reshape(-1, 6),
            "tool": None if tool is None else np.array(tool), "flags": " ".join(flags), "moves": moves,
            "speeds_mm_s": np.array(speeds), "motions": motions, "way_speeds_mm_s": np.array(way_speeds),
            "table": table, "table_at": table_at}


# -- files ---------------------------------------------------------------------------------
def export_text(program: ScanProgram, fmt: str) -> str:
    if fmt == "csv":
        return csv_text(program.joints)
    if fmt == "ros":
        return ros_yaml(program.joints)
    if fmt == "vplus":
        return vplus_text(program)
    raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")


def write(program: ScanProgram, fmt: str, file) -> str:
    """Writes the file atomically (complete or not at all); returns a one-line summary."""
    text = export_text(program, fmt)
    atomic.write_text(file, text)
    j = program.joints
    what = {"csv": f"{len(j.t)} samples x 7 joints", "ros": f"JointTrajectory, {len(j.t)} points",
            "vplus": f"V+ program, {len(program.X_WP)} locations, flags {program.flags}"}[fmt]
    return f"wrote {file}: {what} over {j.t[-1] - j.t[0]:.2f} s ({program.source})"
