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
from dataclasses import dataclass

import numpy as np
import yaml

from scancell import atomic, units
from scancell.hardware import protocol as pr
from scancell.hardware.firmware import plan_trapezoid
# The one rule for a planned step's table commands (the online planner's too).
from scancell.hardware.motion_commands import TableStep, end_commands, step_commands, turn_commands  # noqa: F401
from scancell.models import cell as C
from scancell.planning import kinematics as K

JOINT_NAMES = (*C.JOINT_NAMES, "table_joint")
FORMATS = ("csv", "ros", "vplus")
# V+ numbers: 4 decimals, so a location round-trips to 0.0005 mm and its rotation to
# < 0.0002 deg (three Euler angles, each within 0.00005 deg).
VPLUS_DECIMALS = 4
# The table is "there" within this of a pause target (the V+ program's wait loop).
ARRIVE_DEG = 0.3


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
class ScanProgram:
    """What the exporters write.  ``X_WP`` (n, 4, 4): the probe's pose in the arm base
    frame at each location (at that location's table angle); ``speed`` (n,): the probe's
    speed (m/s) on the straight line into each location ([0] = 0); ``steps``: the table
    commands at the start (``steps[0]``, before the first location), on leaving each
    location k for k + 1 (``steps[k + 1]``) and after the last one (``steps[n]``: brake
    to rest), len n + 1; ``joints``: the 7-axis trajectory."""

    joints: JointTrajectory
    X_WP: np.ndarray
    speed: np.ndarray
    steps: tuple
    flags: str
    X_FP: np.ndarray
    dt: float
    source: str = ""


def _probe_speeds(X_WP, times) -> np.ndarray:
    d = np.linalg.norm(np.diff(X_WP[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], d / np.diff(times)])


# -- builders ----------------------------------------------------------------------------
def program_from_plan(path, traj, flags: str, limits, layout=C.DEFAULT_LAYOUT, resume_time: float = 1.0,
                      q4_prev: float = 0.0) -> ScanProgram:
    """A scan planned offline: location k at the planned table angle theta[k], the arm at
    the IK of that location with ``flags``.  A pause (Algorithm 1) holds the arm while
    the table turns at its limits (trapezoid time), then the arm moves onto the next
    location in ``resume_time`` s.  ValueError naming the location if one has no IK
    solution with the flags."""
    n = len(path)
    if traj.n != n:
        raise ValueError(f"table trajectory has {traj.n} locations, the scan path {n}")
    fl = K.ConfigFlags.parse(flags)
    X_WF = K.flange_target(path.X_TP, traj.theta, layout)
    q = np.empty((n, 6))
    for k in range(n):  # sequential: q4 is held through a singular wrist
        qs, valid = K.ik(X_WF[k], q4_prev=q4_prev)
        if not valid[fl.branch]:
            raise ValueError(f"location {k}: no IK solution with {fl} at the planned table angle "
                             f"{units.rad_to_deg(traj.theta[k]):.3f} deg")
        q[k] = qs[fl.branch]
        q4_prev = q[k, 3]
    pauses = set(traj.pauses)
    t_loc = np.empty(n)
    t_loc[0] = 0.0
    rows_t, rows_q = [0.0], [np.append(q[0], traj.theta[0])]
    steps = [turn_commands(traj.theta[0], limits)]
    for k in range(n - 1):
        if k in pauses:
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
                       str(fl), K.X_FP(layout), traj.dt, source=f"planned ({traj.planner or 'table planner'})")


def program_from_simulation(t, q, theta, plan_t, plan, dt: float, flags: str, limits, theta0: float,
                            layout=C.DEFAULT_LAYOUT) -> ScanProgram:
    """A simulated scan, from its logs (``scancell simulate``'s trajectories.npz): the
    joint trajectory is every logged sample of the arm joints ``q`` (T, 6) and the table
    angle ``theta`` (T,); velocities by central differences.  The locations are where
    the arm was at each planner step (``plan_t``, ``plan`` rows (k, theta, omega, accel,
    theta_next, omega_next, paused): one per location left, the last location one dt
    after the last row), with the commands that step sent."""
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
    return ScanProgram(JointTrajectory(t, P, V), X_WP, _probe_speeds(X_WP, t_loc), tuple(steps),
                       str(fl), K.X_FP(layout), dt, source="simulated")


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
    for k in range(n):
        step = program.steps[k]
        L.append(f"; location {k + 1}")
        for cmd in step.commands:
            line, ack = table_line(cmd, tag)
            tag = (tag + 1) % 256
            L.append(f"    CALL {name}.tbl(lun, \"{line}\", \"{ack}\")")
        if step.wait:
            L.append(f"    CALL {name}.wait(lun, {_num(units.rad_to_deg(step.target), 3)})")
        if k == 0 or step.wait:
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


_SET = re.compile(r"^\s*SET loc\[(\d+)\] = TRANS\(([^)]*)\)\s*$")
_TOOL = re.compile(r"^\s*TOOL TRANS\(([^)]*)\)\s*$")
_TBL = re.compile(r'^\s*CALL [a-z0-9_.]+\.tbl\(lun, "([^"]*)", "([^"]*)"\)\s*$')
_SPEED = re.compile(r"^\s*SPEED ([-0-9.]+) MMPS\s*$")
_MOVE = re.compile(r"^\s*(MOVES?) loc\[(\d+)\]\s*$")
_FLAG_WORDS = {"RIGHTY", "LEFTY", "ABOVE", "BELOW", "FLIP", "NOFLIP"}


def parse_vplus(text: str) -> dict:
    """The structure of a program written by :func:`vplus_text`: ``locations`` (n, 6)
    (mm, deg), ``tool`` (6,), ``flags`` (str), ``moves`` [(instruction, location)],
    ``speeds_mm_s`` per MOVES, ``table`` [(line, ack)] in order, ``table_at`` the
    location each table command is issued at.  ValueError naming the line if a
    statement is malformed."""
    locs, tool, flags, moves, speeds, table, table_at = {}, None, [], [], [], [], []
    current = 0
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith("; location "):
            current = int(s.split()[-1])
        elif s.startswith("; after the last location"):
            current = -1  # the end: after the last motion
        elif s.startswith("SET loc["):
            m = _SET.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed location: {s}")
            vals = [float(v) for v in m.group(2).split(",")]
            if len(vals) != 6:
                raise ValueError(f"line {i}: TRANS needs 6 numbers, got {len(vals)}")
            locs[int(m.group(1))] = vals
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
            speeds.append(float(m.group(1)))
        elif s.startswith("MOVE"):
            m = _MOVE.match(line)
            if not m:
                raise ValueError(f"line {i}: malformed motion: {s}")
            moves.append((m.group(1), int(m.group(2))))
    if sorted(locs) != list(range(1, len(locs) + 1)):
        raise ValueError("locations are not numbered 1..n")
    return {"locations": np.array([locs[k] for k in sorted(locs)], dtype=float).reshape(-1, 6),
            "tool": None if tool is None else np.array(tool), "flags": " ".join(flags), "moves": moves,
            "speeds_mm_s": np.array(speeds), "table": table, "table_at": table_at}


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
