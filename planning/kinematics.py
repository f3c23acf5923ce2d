"""Arm kinematics: DH forward kinematics, closed-form IK, V+ configuration flags,
the 7-DOF composition with the rotary table, and location <-> transform conversion.

Pure numpy (+ numba for the IK kernel); no Drake.  Batched over any leading shape.

Frames (monogram notation, ``X_AB`` = pose of B in A, 4x4 homogeneous, metres):

- ``W`` world = arm base frame (J1 axis along z);
- ``F`` flange (the DH model of docs/arm.md + d6);
- ``P`` probe measuring point, ``X_FP`` = translation of ``probe_standoff`` along z_F;
- ``T`` table_top, the workpiece frame: ``X_WT(theta)`` turns about the table axis.
- ``O`` the part (workpiece) frame, bottom centre: ``X_TO`` from the layout's part
  setup; it is T itself for the default (centred, yaw 0) setup.

Configuration flags (Adept V+ names), the one definition used everywhere:

- **RIGHTY / LEFTY** -- the shoulder branch.  RIGHTY: the wrist centre is in front of
  the J1 axis along the arm's own reach direction (c1, s1), i.e. the arm reaches
  forward, the normal working pose; LEFTY: it is behind (the arm reaches back over
  itself, q1 turned by pi).
- **ABOVE / BELOW** -- the elbow branch.  ABOVE: the elbow lies above the line from
  the shoulder (J2 axis) to the wrist centre, seen in the arm's vertical plane with
  the reach direction to the right (for LEFTY the plane is seen from the other side,
  so that ABOVE is always the elbow-up branch).  The zero pose q = 0 is BELOW; the
  ready pose q = (0, -90, 180, 0, 0, 0) deg is ABOVE.
- **FLIP / NOFLIP** -- the wrist branch: FLIP <=> q5 < 0.

IK branch index ``b = 4*LEFTY + 2*BELOW + FLIP``: branch 0 is RIGHTY ABOVE NOFLIP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from scancell import limits, units
from scancell.models import cell as C
from scancell.models.cell import DEFAULT_LAYOUT, CellLayout

N_BRANCHES = 8
# The arm configuration flags of a scan unless told otherwise (branch 0).
DEFAULT_FLAGS = "RIGHTY ABOVE NOFLIP"
_A1, _A2, _A3 = (float(v) for v in C.DH_A[:3])
_D1, _D4 = float(C.DH_D[0]), float(C.DH_D[3])
_D6 = float(C.D6_FLANGE)
_DH_A, _DH_D = C.DH_A.astype(float), C.DH_D.astype(float)
_PHI3 = float(np.arctan2(_A3, _D4))
_COS_PHI3, _SIN_PHI3 = float(np.cos(_PHI3)), float(np.sin(_PHI3))
_R3 = float(np.hypot(_A3, _D4))
_LO = C.JOINT_LOWER.astype(float)
_HI = C.JOINT_UPPER.astype(float)
# Slack on the joint limits so that a joint exactly at a limit survives round-off.
_LIMIT_SLACK = 1e-12
# Below this |sin q5| the wrist is treated as singular and q4 is held (pose error
# from holding it is at most 2 * this).
WRIST_SINGULAR_SIN = 1e-10
# Reach slack: the elbow discriminant may be this far below 0 from round-off.
_REACH_SLACK = 1e-12


# -- rigid transforms ------------------------------------------------------------------
def rot_z(theta) -> np.ndarray:
    """(..., 3, 3) rotations about z."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def rot_y(theta) -> np.ndarray:
    """(..., 3, 3) rotations about y."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2], R[..., 1, 1] = c, s, -s, c, 1.0
    return R


def make_transform(R, p) -> np.ndarray:
    """(..., 4, 4) from rotations (..., 3, 3) and translations (..., 3)."""
    R, p = np.asarray(R, dtype=float), np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    X = np.zeros(shape + (4, 4))
    X[..., :3, :3] = R
    X[..., :3, 3] = p
    X[..., 3, 3] = 1.0
    return X


def invert_transform(X) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    X = np.asarray(X, dtype=float)
    Rt = np.swapaxes(X[..., :3, :3], -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, X[..., :3, 3]))


def _as_transform_array(X, name: str) -> np.ndarray:
    """X as a float array of shape (..., 4, 4); ValueError naming ``name`` otherwise."""
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: not a numeric array ({err})") from None
    if X.ndim < 2 or X.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {X.shape}")
    return X


def check_transforms(X, name: str = "X", tol: float = 1e-6) -> np.ndarray:
    """Returns X as a float array (..., 4, 4); ValueError if it is not rigid."""
    X = _as_transform_array(X, name)
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name}: contains NaN or inf")
    if np.any(np.abs(X[..., 3, :] - [0.0, 0.0, 0.0, 1.0]) > tol):
        raise ValueError(f"{name}: bottom row is not [0, 0, 0, 1]")
    R = X[..., :3, :3]
    err = np.abs(np.einsum("...ki,...kj->...ij", R, R) - np.eye(3)).max(axis=(-1, -2))
    if np.any(err > tol):
        raise ValueError(f"{name}: rotation part is not orthonormal (max |R^T R - I| = {err.max():.3g})")
    if np.any(np.linalg.det(R) < 0):
        raise ValueError(f"{name}: rotation part is a reflection (det < 0)")
    return X


def _check_q(q, name="q") -> np.ndarray:
    try:
        q = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: not a numeric array ({err})") from None
    if q.ndim < 1 or q.shape[-1] != 6:
        raise ValueError(f"{name}: expected shape (..., 6) joint angles, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: contains NaN or inf")
    return q


# -- forward kinematics ----------------------------------------------------------------
def dh_transforms(q) -> np.ndarray:
    """(..., 6, 4, 4): A_1..A_6 of the standard DH model for joint angles q (..., 6)."""
    q = _check_q(q)
    th = q + C.DH_THETA_OFFSET
    ct, st = np.cos(th), np.sin(th)
    ca, sa = np.cos(C.DH_ALPHA), np.sin(C.DH_ALPHA)
    A = np.zeros(q.shape + (4, 4))
    A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * ca, st * sa, C.DH_A * ct
    A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * ca, -ct * sa, C.DH_A * st
    A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = sa, ca, C.DH_D
    A[..., 3, 3] = 1.0
    return A


def fk_frames(q) -> np.ndarray:
    """(..., 7, 4, 4): X_W1 .. X_W6 (DH frames) and X_WF (flange)."""
    A = dh_transforms(q)
    out = np.empty(A.shape[:-3] + (7, 4, 4))
    X = A[..., 0, :, :]
    out[..., 0, :, :] = X
    for i in range(1, 6):
        X = X @ A[..., i, :, :]
        out[..., i, :, :] = X
    out[..., 6, :, :] = X
    out[..., 6, :3, 3] += _D6 * X[..., :3, 2]
    return out


def fk(q) -> np.ndarray:
    """(..., 6) joint angles (rad) -> (..., 4, 4) flange pose X_WF."""
    return fk_frames(q)[..., 6, :, :]


def wrist_bend(q, check: bool = True) -> np.ndarray:
    """Angle between the axes of joints 4 and 6 (0 = straight, singular wrist), in
    [0, pi/2]: the distance of q5 from either alignment (0 or 180 deg).  ``check=False``
    skips the input checks (NaN rows of unsolved IK branches pass through)."""
    q = _check_q(q) if check else np.asarray(q, dtype=float)
    return np.abs(np.arcsin(np.clip(np.sin(q[..., 4]), -1.0, 1.0)))


# -- inverse kinematics (one numba kernel, scalar per pose) --------------------------------
@numba.njit(cache=True, error_model="numpy")
def _shift_into_limits(v, lo, hi):
    """Wraps v to [-pi, pi), then tries +-2 pi to fit [lo, hi]; returns (v, ok)."""
    v = v - 2.0 * np.pi * np.floor((v + np.pi) / (2.0 * np.pi))  # [-pi, pi), no trig
    if lo - _LIMIT_SLACK <= v <= hi + _LIMIT_SLACK:
        return v, True
    for k in (-1.0, 1.0):
        w = v + k * 2.0 * np.pi
        if lo - _LIMIT_SLACK <= w <= hi + _LIMIT_SLACK:
            return w, True
    return v, False


@numba.njit(cache=True, error_model="numpy")
def _ik_one(X, q4_prev, lo, hi, q_out, valid_out):
    """All 8 branches for one flange pose X (4x4) into q_out (8, 6), valid_out (8,)."""
    px = X[0, 3] - _D6 * X[0, 2]
    py = X[1, 3] - _D6 * X[1, 2]
    pz = X[2, 3] - _D6 * X[2, 2]
    r = np.sqrt(px * px + py * py)
    phi1 = np.arctan2(py, px)
    y1 = _D1 - pz
    for sh in range(2):  # 0 RIGHTY, 1 LEFTY
        s = 1.0 if sh == 0 else -1.0
        q1 = phi1 if sh == 0 else phi1 + np.pi
        x1 = s * r - _A1
        K = (x1 * x1 + y1 * y1 - _A2 * _A2 - _R3 * _R3) / (2.0 * _A2)
        disc = _R3 * _R3 - K * K
        reach = disc >= -_REACH_SLACK
        sq = np.sqrt(disc) if disc > 0.0 else 0.0
        c1, s1 = np.cos(q1), np.sin(q1)
        for el in range(2):  # 0 ABOVE, 1 BELOW
            # ABOVE <=> s * v > 0 with v = -cos(q3 - phi3) * R3 (module docstring).
            cq = -s * sq if el == 0 else s * sq
            q3 = _PHI3 + np.arctan2(K, cq)
            # sin/cos of q3 - phi3 are K/R3 and cq/R3: u = K, v = -cq (no trig needed).
            u, v = K, -cq
            # q2 turns (a2 + u, v) onto (x1, y1); both have the same length rho.
            rho2 = x1 * x1 + y1 * y1
            if rho2 > 0.0:
                c2 = (x1 * (_A2 + u) + y1 * v) / rho2
                s2 = (y1 * (_A2 + u) - x1 * v) / rho2
            else:
                c2, s2 = 1.0, 0.0
            q2 = np.arctan2(s2, c2)
            sp, cp = K / _R3, cq / _R3  # sin, cos of q3 - phi3
            c3 = cp * _COS_PHI3 - sp * _SIN_PHI3
            s3 = sp * _COS_PHI3 + cp * _SIN_PHI3
            # R_W3 = Rz(q1) Rx(-pi/2) Rz(th) Rx(-pi/2) with th = q2 + q3 - pi, so
            # M = Rx(-pi/2) Rz(th) Rx(-pi/2) = [[cth, 0, -sth], [0, -1, 0], [-sth, 0, -cth]].
            cth, sth = -(c2 * c3 - s2 * s3), -(s2 * c3 + c2 * s3)
            m00, m01, m02 = cth, 0.0, -sth
            m10, m11, m12 = 0.0, -1.0, 0.0
            m20, m21, m22 = -sth, 0.0, -cth
            # R_W3 = Rz(q1) @ M
            w00 = c1 * m00 - s1 * m10
            w01 = c1 * m01 - s1 * m11
            w02 = c1 * m02 - s1 * m12
            w10 = s1 * m00 + c1 * m10
            w11 = s1 * m01 + c1 * m11
            w12 = s1 * m02 + c1 * m12
            w20, w21, w22 = m20, m21, m22
            # R_36 = R_W3^T R_WF = Rz(q4) Ry(-q5) Rz(q6 - pi)
            r02 = w00 * X[0, 2] + w10 * X[1, 2] + w20 * X[2, 2]
            r12 = w01 * X[0, 2] + w11 * X[1, 2] + w21 * X[2, 2]
            r22 = w02 * X[0, 2] + w12 * X[1, 2] + w22 * X[2, 2]
            r00 = w00 * X[0, 0] + w10 * X[1, 0] + w20 * X[2, 0]
            r10 = w01 * X[0, 0] + w11 * X[1, 0] + w21 * X[2, 0]
            r20 = w02 * X[0, 0] + w12 * X[1, 0] + w22 * X[2, 0]
            s5 = np.sqrt(r02 * r02 + r12 * r12)
            q5 = np.arctan2(s5, r22)  # NOFLIP branch, q5 in [0, pi]
            nr = np.sqrt(s5 * s5 + r22 * r22)
            c5, s5_ = r22 / nr, s5 / nr
            if s5 > WRIST_SINGULAR_SIN:
                q4 = np.arctan2(-r12, -r02)
                c4, s4 = -r02 / s5, -r12 / s5
            else:
                q4 = q4_prev
                c4, s4 = np.cos(q4), np.sin(q4)
            # q6 from Rz(q6 - pi) = Ry(q5) Rz(-q4) R_36, consistent with the q4 taken:
            # its first column is (c5 (c4 r00 + s4 r10) + s5 r20, -s4 r00 + c4 r10, .).
            mm00 = c5 * (c4 * r00 + s4 * r10) + s5_ * r20
            mm10 = -s4 * r00 + c4 * r10
            q6 = np.arctan2(mm10, mm00) + np.pi
            for wr in range(2):  # 0 NOFLIP, 1 FLIP
                b = 4 * sh + 2 * el + wr
                if wr == 0:
                    qq = (q1, q2, q3, q4, q5, q6)
                else:
                    if s5 > WRIST_SINGULAR_SIN:
                        qq = (q1, q2, q3, q4 + np.pi, -q5, q6 + np.pi)
                    else:
                        qq = (q1, q2, q3, q4, -q5, q6)
                ok = reach
                for j in range(6):
                    vj, okj = _shift_into_limits(qq[j], lo[j], hi[j])
                    q_out[b, j] = vj
                    ok = ok and okj
                # FLIP means q5 < 0: at q5 = 0 exactly no FLIP configuration reaches
                # the pose (its -q5 is -0.0, whose flags read NOFLIP), so the branch
                # has no solution rather than a copy of NOFLIP's under the wrong flags.
                if wr == 1 and not q_out[b, 4] < 0.0:
                    ok = False
                valid_out[b] = ok


# Codes of _rigid_error, reported by ik() as ValueErrors.
_RIGID_ERRORS = {
    1: "contains NaN or inf",
    2: "bottom row is not [0, 0, 0, 1]",
    3: "rotation part is not orthonormal",
    4: "rotation part is a reflection (det < 0)",
}


@numba.njit(cache=True, error_model="numpy")
def _rigid_error(X, tol):
    """0 if X (4x4) is a finite rigid transform, else a code of _RIGID_ERRORS."""
    for i in range(4):
        for j in range(4):
            if not np.isfinite(X[i, j]):
                return 1
    if abs(X[3, 0]) > tol or abs(X[3, 1]) > tol or abs(X[3, 2]) > tol or abs(X[3, 3] - 1.0) > tol:
        return 2
    for i in range(3):
        for j in range(3):
            d = X[0, i] * X[0, j] + X[1, i] * X[1, j] + X[2, i] * X[2, j] - (1.0 if i == j else 0.0)
            if abs(d) > tol:
                return 3
    det = (X[0, 0] * (X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1])
           - X[0, 1] * (X[1, 0] * X[2, 2] - X[1, 2] * X[2, 0])
           + X[0, 2] * (X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0]))
    if det < 0.0:
        return 4
    return 0


@numba.njit(cache=True, error_model="numpy")
def _ik_batch(X, q4_prev, lo, hi, q_out, valid_out, check):
    """IK of every pose; with check, stops at the first non-rigid pose and returns
    (its index, error code), else (-1, 0)."""
    if check:
        for k in range(X.shape[0]):
            code = _rigid_error(X[k], 1e-6)
            if code:
                return k, code
    for k in range(X.shape[0]):
        _ik_one(X[k], q4_prev[k], lo, hi, q_out[k], valid_out[k])
    return -1, 0


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _ik_batch_parallel(X, q4_prev, lo, hi, q_out, valid_out, check):
    """_ik_batch over all cores (large batches only: a thread launch costs ~us)."""
    bad = np.zeros(X.shape[0], dtype=np.int64)
    if check:
        for k in numba.prange(X.shape[0]):
            bad[k] = _rigid_error(X[k], 1e-6)
        for k in range(X.shape[0]):
            if bad[k]:
                return k, bad[k]
    for k in numba.prange(X.shape[0]):
        _ik_one(X[k], q4_prev[k], lo, hi, q_out[k], valid_out[k])
    return -1, 0


_PARALLEL_MIN = 4096


def ik_near(X_WF, q_prev, branch: int):
    """``ik_near_kernel`` for Python callers: (q (6,), whether the branch is valid)."""
    q = np.empty(6)
    ok = bool(ik_near_kernel(np.ascontiguousarray(X_WF, dtype=float), np.asarray(q_prev, dtype=float), branch, q))
    return q, ok


@numba.njit(cache=True, error_model="numpy")
def ik_near_kernel(X_WF, q_prev, branch, q_out):
    """IK of one flange pose X_WF (4, 4) on one branch, for an online follower: the
    branch's q (as ``ik``: shifted into the limits) into ``q_out`` (6,), then each
    joint moved by the multiple of 2 pi that brings it nearest ``q_prev`` where the
    limits allow; returns whether the branch is valid (``q_out`` is meaningless
    otherwise).  ``q_prev[3]`` is kept for q4 at the wrist singularity."""
    q = np.empty((N_BRANCHES, 6))
    valid = np.empty(N_BRANCHES, dtype=np.bool_)
    _ik_one(X_WF, q_prev[3], _LO, _HI, q, valid)
    ok = valid[branch]
    for i in range(6):
        v = q[branch, i]
        if ok:
            near = q_prev[i] + ((v - q_prev[i] + np.pi) % (2.0 * np.pi) - np.pi)
            if _LO[i] <= near <= _HI[i]:
                v = near
        q_out[i] = v
    return ok


def ik(X_WF, q4_prev=0.0, check: bool = True):
    """Closed-form IK of flange poses.

    Args:
        X_WF: (..., 4, 4) flange poses in the arm base frame.
        q4_prev: (...,) or scalar; q4 to keep when the wrist is singular (q5 = 0).
        check: validate the transforms (rigid, finite); turn off only for inputs
            built here (the configuration map builder).
    Returns:
        q (..., 8, 6) joint angles (rad) with every joint shifted by +-2 pi into its
        limits where possible, and valid (..., 8): reachable and within limits.
        Branch b = 4*LEFTY + 2*BELOW + FLIP (module docstring).
    """
    X = _as_transform_array(X_WF, "X_WF")  # rigidity is checked inside the kernel
    lead = X.shape[:-2]
    limits.check_size("ik: X_WF", int(np.prod(lead, dtype=np.float64)), "MAX_IK_POSES", "poses")
    Xf = np.ascontiguousarray(X.reshape(-1, 4, 4))
    if np.ndim(q4_prev) == 0:
        q4 = np.full(Xf.shape[0], float(q4_prev))
    else:
        q4 = np.ascontiguousarray(np.broadcast_to(np.asarray(q4_prev, dtype=float), lead).reshape(-1))
    if not np.all(np.isfinite(q4)):
        raise ValueError("q4_prev: contains NaN or inf")
    n = Xf.shape[0]
    q = np.empty((n, N_BRANCHES, 6))
    valid = np.empty((n, N_BRANCHES), dtype=np.bool_)
    kernel = _ik_batch_parallel if n >= _PARALLEL_MIN else _ik_batch
    bad, code = kernel(Xf, q4, _LO, _HI, q, valid, check)
    if bad >= 0:
        where = f" (pose {np.unravel_index(bad, lead) if lead else ''})" if lead else ""
        raise ValueError(f"X_WF{where}: {_RIGID_ERRORS[code]}")
    return q.reshape(lead + (N_BRANCHES, 6)), valid.reshape(lead + (N_BRANCHES,))


# -- configuration flags ---------------------------------------------------------------
_FLAG_WORDS = {
    "RIGHTY": ("righty", True), "LEFTY": ("righty", False),
    "ABOVE": ("above", True), "BELOW": ("above", False),
    "NOFLIP": ("noflip", True), "FLIP": ("noflip", False),
}



@dataclass(frozen=True)
class ConfigFlags:
    """The three V+ configuration flags of one arm configuration (module docstring)."""

    righty: bool = True
    above: bool = True
    noflip: bool = True

    @classmethod
    def parse(cls, text) -> "ConfigFlags":
        """From words like 'RIGHTY ABOVE NOFLIP' (any order, case-insensitive,
        separated by spaces, commas or '+'); unnamed flags take the defaults."""
        if isinstance(text, ConfigFlags):
            return text
        if not isinstance(text, str):
            raise ValueError(f"configuration flags must be a string like 'RIGHTY ABOVE NOFLIP', got {text!r}")
        words = text.replace(",", " ").replace("+", " ").upper().split()
        kw = {}
        for w in words:
            if w not in _FLAG_WORDS:
                raise ValueError(f"unknown configuration flag {w!r}; use RIGHTY/LEFTY, ABOVE/BELOW, NOFLIP/FLIP")
            field, value = _FLAG_WORDS[w]
            if field in kw and kw[field] != value:
                raise ValueError(f"contradictory configuration flags in {text!r}")
            kw[field] = value
        return cls(**kw)

    @property
    def branch(self) -> int:
        return 4 * (not self.righty) + 2 * (not self.above) + (not self.noflip)

    @classmethod
    def from_branch(cls, b: int) -> "ConfigFlags":
        if not 0 <= int(b) < N_BRANCHES:
            raise ValueError(f"IK branch index must be 0..7, got {b}")
        b = int(b)
        return cls(righty=not (b & 4), above=not (b & 2), noflip=not (b & 1))

    def __str__(self) -> str:
        return " ".join((
            "RIGHTY" if self.righty else "LEFTY",
            "ABOVE" if self.above else "BELOW",
            "NOFLIP" if self.noflip else "FLIP",
        ))


ALL_FLAGS = tuple(ConfigFlags.from_branch(b) for b in range(N_BRANCHES))


def config_flags(q):
    """(..., 6) joint angles -> (righty, above, noflip) boolean arrays (...,)."""
    q = _check_q(q)
    q2, q3 = q[..., 1], q[..., 2]
    c3, s3 = np.cos(q3), np.sin(q3)
    u = _D4 * s3 - _A3 * c3
    v = -_A3 * s3 - _D4 * c3
    # Wrist centre along the reach direction, from the J1 axis (frame 1's x + a1).
    reach = _A1 + np.cos(q2) * (_A2 + u) - np.sin(q2) * v
    righty = reach >= 0.0
    above = np.where(righty, v, -v) > 0.0
    noflip = q[..., 4] >= 0.0
    return righty, above, noflip


def branch_of(q) -> np.ndarray:
    """IK branch index (...,) of joint vectors (..., 6)."""
    righty, above, noflip = config_flags(q)
    return 4 * (~righty) + 2 * (~above) + (~noflip)


def pick_branch(q, valid, flags):
    """The IK solution with the given flags: (q (..., 8, 6), valid (..., 8)) ->
    (q (..., 6), valid (...,))."""
    b = ConfigFlags.parse(flags).branch
    return q[..., b, :], valid[..., b]


# -- the 7-DOF composition -------------------------------------------------------------
def X_WT(theta, layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(..., 4, 4) pose of the table_top frame T in W at table angle(s) theta."""
    if np.ndim(theta) == 0:  # one angle: the online systems' hot path
        c, s = np.cos(theta), np.sin(theta)
        return np.array([[c, -s, 0.0, layout.table_xy[0]], [s, c, 0.0, layout.table_xy[1]],
                         [0.0, 0.0, 1.0, layout.table_top_z], [0.0, 0.0, 0.0, 1.0]])
    theta = np.asarray(theta, dtype=float)
    p = np.array([layout.table_xy[0], layout.table_xy[1], layout.table_top_z])
    return make_transform(rot_z(theta), np.broadcast_to(p, theta.shape + (3,)))


def X_TO(layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(4, 4) pose of the part frame O in table_top T: the layout's part setup
    (``part_xy`` on the table top, turned by ``part_yaw`` about the table axis)."""
    return make_transform(rot_z(float(layout.part_yaw)), [layout.part_xy[0], layout.part_xy[1], 0.0])


def X_FP(layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(4, 4) pose of the probe measuring point P in the flange frame F."""
    return make_transform(np.eye(3), [0.0, 0.0, layout.probe_standoff])


def flange_target(X_TP, theta, layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Flange pose X_WF the arm must reach to put the probe at location X_TP
    (probe pose in table_top) when the table is at theta.  X_TP (..., 4, 4) and
    theta (...) broadcast: X_WF = X_WT(theta) X_TP X_PF."""
    X_TP = np.asarray(X_TP, dtype=float)
    return X_WT(theta, layout) @ X_TP @ invert_transform(X_FP(layout))


# The compiled paths of the online systems compute products as numpy's ``@`` does
# (OpenBLAS here): each entry summed in k order, with fused multiply-adds where the
# CPU has them -- so their poses are numpy's, bit for bit (tests/test_kinematics.py
# and tests/test_scan_probe.py hold them together).
@numba.njit(cache=True, fastmath={"contract"})
def dot3_as_blas(a0, a1, a2, b0, b1, b2):
    """a0 b0 + a1 b1 + a2 b2 as a matrix product's entry (comment above)."""
    acc = 0.0
    acc += a0 * b0
    acc += a1 * b1
    acc += a2 * b2
    return acc


@numba.njit(cache=True, fastmath={"contract"})
def _matmul4(A, B, C):
    """C = A B for (4, 4) transforms, as numpy's ``@`` (comment above)."""
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for k in range(4):
                acc += A[i, k] * B[k, j]
            C[i, j] = acc


@numba.njit(cache=True)
def flange_target_kernel(X_TP, c, s, table_xy, table_top_z, X_PF, X_WF):
    """``flange_target`` of one location X_TP (4, 4) at one table angle given by its
    cosine ``c`` and sine ``s`` (as ``X_WT`` takes them, ``np.cos`` / ``np.sin``),
    into ``X_WF`` (4, 4); ``X_PF`` is ``invert_transform(X_FP(layout))``.  The
    online follower's compiled path: the same entries as ``X_WT(theta) @ X_TP @ X_PF``."""
    X = np.zeros((4, 4))
    X[0, 0], X[0, 1], X[0, 3] = c, -s, table_xy[0]
    X[1, 0], X[1, 1], X[1, 3] = s, c, table_xy[1]
    X[2, 2], X[2, 3], X[3, 3] = 1.0, table_top_z, 1.0
    tmp = np.empty((4, 4))
    _matmul4(X, X_TP, tmp)
    _matmul4(tmp, X_PF, X_WF)


@numba.njit(cache=True)
def probe_in_table_kernel(ct, st, ca, sa, c, s, table_xy, table_top_z, standoff, X_TP):
    """X_TP = inv(X_WT(theta)) X_WF(q) X_FP for one pose, into ``X_TP`` (4, 4), from
    the cosines and sines of the DH angles (``ct``, ``st``: of q + DH_THETA_OFFSET;
    ``ca``, ``sa``: of DH_ALPHA) and of the table angle (c, s), as numpy gives them:
    the entries of ``dh_transforms`` / ``fk`` / ``X_WT`` composed in the same order
    (``scanning.alignment.probe_in_table``'s one-pose path; a test holds them equal)."""
    X = np.empty((4, 4))
    A = np.zeros((4, 4))
    tmp = np.empty((4, 4))
    for i in range(6):
        A[0, 0], A[0, 1], A[0, 2], A[0, 3] = ct[i], -st[i] * ca[i], st[i] * sa[i], _DH_A[i] * ct[i]
        A[1, 0], A[1, 1], A[1, 2], A[1, 3] = st[i], ct[i] * ca[i], -ct[i] * sa[i], _DH_A[i] * st[i]
        A[2, 1], A[2, 2], A[2, 3] = sa[i], ca[i], _DH_D[i]
        A[3, 3] = 1.0
        if i == 0:
            X[:, :] = A
        else:
            _matmul4(X, A, tmp)
            X[:, :] = tmp
    for k in range(3):
        X[k, 3] += _D6 * X[k, 2]
    # X_WP = X_WF X_FP (a translation by the stand-off along z_F).
    F = np.zeros((4, 4))
    F[0, 0], F[1, 1], F[2, 2], F[3, 3], F[2, 3] = 1.0, 1.0, 1.0, 1.0, standoff
    X_WP = np.empty((4, 4))
    _matmul4(X, F, X_WP)
    # inv(X_WT): R^T, -R^T p (a 3-term sum per entry, in order, as einsum does here).
    inv = np.zeros((4, 4))
    inv[0, 0], inv[0, 1], inv[1, 0], inv[1, 1], inv[2, 2], inv[3, 3] = c, s, -s, c, 1.0, 1.0
    px, py, pz = table_xy[0], table_xy[1], table_top_z
    for k in range(3):
        inv[k, 3] = -(inv[k, 0] * px + inv[k, 1] * py + inv[k, 2] * pz)
    _matmul4(inv, X_WP, X_TP)


def probe_pose(q, layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """X_WP: the probe measuring point in W for joint angles q (..., 6)."""
    return fk(q) @ X_FP(layout)


# -- locations: (X, Y, Z mm; yaw, pitch, roll deg, Z-Y-Z as in V+) <-> X_TP ---------------
def zyz_to_rotation(yaw, pitch, roll) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rz(roll) (radians), batched."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_z(roll)


def rotation_to_zyz(R):
    """(..., 3, 3) -> (yaw, pitch, roll) radians with pitch in [0, pi]; at pitch 0 or
    pi (gimbal lock) yaw is 0 and roll carries the whole turn."""
    R = np.asarray(R, dtype=float)
    sp = np.hypot(R[..., 0, 2], R[..., 1, 2])
    pitch = np.arctan2(sp, R[..., 2, 2])
    yaw = np.where(sp > 1e-12, np.arctan2(R[..., 1, 2], R[..., 0, 2]), 0.0)
    # roll from Rz(roll) = Ry(-pitch) Rz(-yaw) R, exact for the yaw taken.
    M = rot_y(-pitch) @ rot_z(-yaw) @ R
    roll = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return yaw, pitch, roll


def location_to_transform(loc) -> np.ndarray:
    """(..., 6) locations (x, y, z mm; yaw, pitch, roll deg, Z-Y-Z) -> (..., 4, 4) m."""
    loc = np.asarray(loc, dtype=float)
    if loc.ndim < 1 or loc.shape[-1] != 6:
        raise ValueError(f"a location has 6 numbers (x, y, z mm, yaw, pitch, roll deg), got shape {loc.shape}")
    if not np.all(np.isfinite(loc)):
        raise ValueError("location contains NaN or inf")
    ang = units.deg_to_rad(loc[..., 3:])
    return make_transform(zyz_to_rotation(ang[..., 0], ang[..., 1], ang[..., 2]), units.mm_to_m(loc[..., :3]))


def transform_to_location(X) -> np.ndarray:
    """(..., 4, 4) m -> (..., 6) locations (x, y, z mm; yaw, pitch, roll deg)."""
    X = check_transforms(X)
    yaw, pitch, roll = rotation_to_zyz(X[..., :3, :3])
    ang = units.rad_to_deg(np.stack([yaw, pitch, roll], axis=-1))
    # One name for the half turn: -180 (a sign of round-off) is written as +180.
    ang = np.where(ang <= -180.0 + 1e-9, ang + 360.0, ang)
    return np.concatenate([units.m_to_mm(X[..., :3, 3]), ang], axis=-1)
