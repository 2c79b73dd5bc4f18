"""Robot backend ``kinematic``: the two-Panda cell without physics (numpy only, no pybullet).

For fast runs where contact physics does not matter: developing a planner, an intention
model or an operator plugin, smoke tests, long dataset sweeps. It is not the study backend;
``pybullet`` is the default, and only its sessions are the figures of record.

What it models:

* The same cell as ``pybullet``: two Pandas at the same bases, the same table, the same
  initial block layout for a seed (``subta_sim.layout.place_blocks``), the same
  end-effector frame (``panda_grasptarget``: z the approach, y the finger direction).
* Arms: forward kinematics of the Panda's joint chain (the joint origins of the Panda URDF
  that ships with pybullet_data, a fact table below); a damped-least-squares IK with joint
  limits, warm-started from the current joints, with a null-space pull toward the home
  posture. The arm reaches its commanded joints within the control period (kinematic).
* Safety limits, as in every backend: the target is clamped into the workspace box, its
  linear and angular speed are limited, joint targets stay ``joint_limit_margin_rad``
  inside the limits, the joint speed is limited, and the EE's own motion (forward
  kinematics of the joint step) is bounded by the linear speed limit.
* Grasping: when a gripper closes, it takes the block whose centre lies between its
  fingers (within ``grasp_tolerance_m`` of the grasp point across and along the fingers,
  ``grasp_depth_m`` along the approach) and whose extent along the finger direction fits
  the open gripper; the block then moves rigidly with the hand. Closing on nothing closes
  the fingers.
* Releasing: the block drops straight down onto the highest surface under its footprint
  (the table or the top of a block) and lies level on its most vertical face, keeping its
  yaw; off the table it falls to the floor (lost). After a pick-up the blocks that stood
  on it drop the same way.

What it does not model: contact and friction. Arms pass through blocks, the table and each
other (there is no clearance guard); nothing is knocked, pushed, tipped or dropped while
carried; a block set half over an edge lies level on it. Sessions with it are therefore much
more successful than with ``pybullet``.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import HANDS, DeviceNotConnectedError, Robot, RobotCommand, RobotObservation, SessionContext
from subta.geometry import Pose, quat_from_matrix, quat_from_rpy, quat_multiply, quat_to_matrix, vnorm
from subta_sim.layout import _corners, footprints_overlap, place_blocks
from subta_sim.limits import limit_ee_target
from subta_sim.limits import solve as _solve
from subta_sim.params import PybulletParams

__all__ = ["KinematicRobot", "KinematicParams", "box_near", "fk_floats", "joint_frames", "link_boxes", "set_link_boxes",
           "panda_fk", "panda_dls", "PANDA_LIMITS", "native"]

_PB = PybulletParams.model_fields


def _same(name: str, **kw: Any) -> Any:
    """A field with the pybullet backend's default and description (one source for both)."""
    f = _PB[name]
    return Field(f.default, description=f.description, **kw)


Vec3 = tuple[float, float, float]


class KinematicParams(BaseModel):
    """Parameters of the physics-free cell (the shared ones default as in ``pybullet``)."""

    model_config = ConfigDict(extra="forbid")

    left_base_m: Vec3 = _same("left_base_m")
    right_base_m: Vec3 = _same("right_base_m")
    base_yaw_deg: float = _same("base_yaw_deg")
    table_min_m: tuple[float, float] = _same("table_min_m")
    table_max_m: tuple[float, float] = _same("table_max_m")
    table_height_m: float = _same("table_height_m", gt=0)
    home_joints: tuple[float, float, float, float, float, float, float] = _same("home_joints")
    block_x_range_m: tuple[float, float] = _same("block_x_range_m")
    block_y_range_m: tuple[float, float] = _same("block_y_range_m")
    block_clearance_m: float = _same("block_clearance_m", ge=0)
    block_min_center_distance_m: float = _same("block_min_center_distance_m", ge=0)
    assembly_center_m: tuple[float, float] = _same("assembly_center_m")
    assembly_radius_m: float = _same("assembly_radius_m", ge=0)
    placement_attempts: int = _same("placement_attempts", ge=1)
    workspace_min_m: Vec3 = _same("workspace_min_m")
    workspace_max_m: Vec3 = _same("workspace_max_m")
    max_ee_speed_m_s: float = _same("max_ee_speed_m_s", gt=0)
    max_ee_angular_speed_deg_s: float = _same("max_ee_angular_speed_deg_s", gt=0)
    max_joint_speed_rad_s: float = _same("max_joint_speed_rad_s", gt=0)
    joint_limit_margin_rad: float = _same("joint_limit_margin_rad", ge=0)
    gripper_open_width_m: float = _same("gripper_open_width_m", gt=0, le=0.08)
    ik_iterations: int = Field(20, ge=1, description="DLS iterations at most per command and arm.")
    ik_residual_m: float = Field(1e-4, gt=0, description="DLS stops once the position error is below this (and "
                                 "the orientation error below ten times this, in rad).")
    ik_damping: float = Field(0.03, gt=0, description="DLS damping (m).")
    ik_stall_ratio: float = _same("ik_stall_ratio", gt=0)
    ik_restart_residual_m: float = _same("ik_restart_residual_m", ge=0)
    ik_nullspace_gain: float = _same("ik_nullspace_gain", ge=0, le=1)
    ik_nullspace_joints: tuple[int, ...] = _same("ik_nullspace_joints")
    gripper_speed_m_s: float = _same("gripper_speed_m_s", gt=0)
    grasp_tolerance_m: float = Field(0.01, ge=0, description="Closing fingers take a block that lies between them "
                                     "and under their pads, with this much to spare across the pads and along "
                                     "the fingers.")
    grasp_depth_m: float = Field(0.02, ge=0, description="... and this much along the approach axis.")


# The Panda's joint chain (pybullet_data franka_panda/panda.urdf): each arm joint's origin
# (xyz, rpy) in its parent frame, then a rotation about its z axis; the fixed frames after
# joint 7: flange (z 0.107), hand (yaw -pi/4), grasp target (z 0.105).
_CHAIN = (
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
)
_TOOL_XYZ = (0.0, 0.0, 0.107 + 0.105)
_TOOL_YAW = -math.pi / 4
_FLIP = np.array([0.0, 0.0, 1.0, 0.0])  # half a turn about the EE's approach axis
# URDF position limits of the seven arm joints (rad), the same file.
PANDA_LIMITS = (
    np.array([-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671]),
    np.array([2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671]),
)


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    return quat_to_matrix(quat_from_rpy(r, p, y))


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_ORIGINS_F = tuple((*xyz, tuple(float(v) for v in _rpy_matrix(*rpy).ravel())) for xyz, rpy in _CHAIN)


try:  # the C port of _fk_floats and of KinematicRobot._ik's loop (plugins/subta_sim/_pandakin.c)
    from subta_sim import _pandakin as _PK_BUILT
except ImportError:  # pragma: no cover - built without a C compiler
    _PK_BUILT = None
else:
    _PK_BUILT.set_chain([(o[0], o[1], o[2], *o[3]) for o in _ORIGINS_F], _TOOL_XYZ[2], _TOOL_YAW)
_PK = None if os.environ.get("SUBTA_KIN_PURE") == "1" else _PK_BUILT


def native(enabled: bool | None = None) -> bool:
    """Whether the Panda kinematics runs in C (``subta_sim._pandakin``); ``native(False)`` turns it
    off for this process (as ``SUBTA_KIN_PURE=1`` does), ``native(True)`` on again where it is
    built. Returns the state after the call. The forward kinematics is the same to the bit either
    way; the IK's solve differs in the last bits (docs/robot.md)."""
    global _PK
    if enabled is not None:
        _PK = _PK_BUILT if enabled else None
    return _PK is not None


def joint_frames(q: Any, base_p: Any, base_r: Any) -> list[tuple[list[float], list[float]]]:
    """Each arm joint's frame after its rotation (the frame of the link it moves), then the EE frame
    of :func:`fk_floats`, as (origin, rotation row-major): the chain of :func:`fk_floats` in plain
    floats."""
    frames: list[tuple[list[float], list[float]]] = []
    ee_p, ee_r, _ = _fk_floats(q, base_p, base_r, frames)
    frames.append((ee_p, ee_r))
    return frames


def set_link_boxes(rows: list) -> bool:
    """Give the C kinematics each link's box (``None``, or ``(frame, cx, cy, cz, hx, hy, hz)``: centre
    and half extents in the frame of arm joint ``frame``, 0-6, -1 for the base, 7 for the EE frame of
    :func:`fk_floats`). Returns whether
    :func:`link_boxes` can run (the extension is built and on)."""
    if _PK is None:
        return False
    _PK.set_link_boxes(rows)
    return True


def link_boxes(q: Any, base_p: Any, base_r: Any, pad: float) -> list[float]:
    """The world boxes of the links given to :func:`set_link_boxes` at arm joints ``q``, each grown
    by ``pad``, flat (lower corner, upper corner: 6 floats a link; a link without geometry gets an
    empty box, lower corner 1e9 and upper -1e9, which is 2e9 from any box). C only: call :func:`set_link_boxes` first."""
    return _PK.link_boxes(q, base_p, base_r, float(pad))


def box_near(a: Any, b: Any, reach: float, by_gap: bool) -> list[list[int]]:
    """The pairs ``[i, j]`` of box ``i`` of ``a`` and box ``j`` of ``b`` at most ``reach`` apart.

    ``a`` and ``b`` are flat sequences of 6 floats a box (its lower corner, then its upper one).
    The pairs come row-major (by ``i``, then ``j``), or with ``by_gap`` closest first (ties stay
    row-major). In C where ``subta_sim._pandakin`` is built, in numpy otherwise; the two compute
    the same distances (the robot's clearance guard only prefilters with them: docs/robot.md).
    """
    if _PK is not None:
        return _PK.box_near(a, b, float(reach), bool(by_gap))
    ba = np.asarray(a, dtype=float).reshape(-1, 2, 3)
    bb = np.asarray(b, dtype=float).reshape(-1, 2, 3)
    lo_a, hi_a = ba[:, None, 0, :], ba[:, None, 1, :]
    lo_b, hi_b = bb[None, :, 0, :], bb[None, :, 1, :]
    gap = np.maximum(np.maximum(lo_b - hi_a, lo_a - hi_b), 0.0)
    gaps = np.sqrt(np.sum(gap * gap, axis=-1))
    near = np.argwhere(gaps <= reach)
    if by_gap and len(near) > 1:
        near = near[np.argsort(gaps[near[:, 0], near[:, 1]], kind="stable")]
    return near.tolist()


def _fk_floats(q, base_p, base_r, frames: list | None = None) -> tuple[list[float], list[float], list[tuple]]:
    """Forward kinematics in plain floats (a few times cheaper than 3x3 numpy products at this
    size): the EE position, its rotation (row-major, 9 floats), and each joint's (origin, z axis).
    ``frames``, if given, gets each joint's frame after its rotation as (origin, rotation)."""
    px, py, pz = base_p
    r = list(base_r)
    axes = []
    for (ox, oy, oz, ro), qi in zip(_ORIGINS_F, q, strict=True):
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
        px, py, pz = px + r0 * ox + r1 * oy + r2 * oz, py + r3 * ox + r4 * oy + r5 * oz, pz + r6 * ox + r7 * oy + r8 * oz
        a0, a1, a2, a3, a4, a5, a6, a7, a8 = ro
        r = [r0 * a0 + r1 * a3 + r2 * a6, r0 * a1 + r1 * a4 + r2 * a7, r0 * a2 + r1 * a5 + r2 * a8,
             r3 * a0 + r4 * a3 + r5 * a6, r3 * a1 + r4 * a4 + r5 * a7, r3 * a2 + r4 * a5 + r5 * a8,
             r6 * a0 + r7 * a3 + r8 * a6, r6 * a1 + r7 * a4 + r8 * a7, r6 * a2 + r7 * a5 + r8 * a8]
        axes.append(((px, py, pz), (r[2], r[5], r[8])))
        c, sn = math.cos(qi), math.sin(qi)
        r0, r1, r3, r4, r6, r7 = r[0], r[1], r[3], r[4], r[6], r[7]
        r[0], r[1] = c * r0 + sn * r1, c * r1 - sn * r0
        r[3], r[4] = c * r3 + sn * r4, c * r4 - sn * r3
        r[6], r[7] = c * r6 + sn * r7, c * r7 - sn * r6
        if frames is not None:
            frames.append(([px, py, pz], list(r)))
    tz = _TOOL_XYZ[2]
    px, py, pz = px + r[2] * tz, py + r[5] * tz, pz + r[8] * tz
    c, sn = math.cos(_TOOL_YAW), math.sin(_TOOL_YAW)
    r0, r1, r3, r4, r6, r7 = r[0], r[1], r[3], r[4], r[6], r[7]
    r[0], r[1] = c * r0 + sn * r1, c * r1 - sn * r0
    r[3], r[4] = c * r3 + sn * r4, c * r4 - sn * r3
    r[6], r[7] = c * r6 + sn * r7, c * r7 - sn * r6
    return [px, py, pz], r, axes


def fk_floats(q: list[float], base_p: list[float], base_r: list[float]) -> tuple[list[float], list[float]]:
    """The EE position and rotation (row-major, 9 floats) for arm joints ``q`` (plain floats, base
    rotation row-major), in C where built; the same to the bit either way."""
    if _PK is not None:
        return _PK.fk(q, base_p, base_r)
    p, r, _ = _fk_floats(q, base_p, base_r)
    return p, r


def panda_fk(q: np.ndarray, base_p: np.ndarray, base_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World EE (grasp target) position and rotation matrix for arm joints ``q``."""
    ql = [float(v) for v in q]
    bp = [float(v) for v in base_p]
    br = [float(v) for v in np.asarray(base_r, dtype=float).ravel()]
    if _PK is not None:
        p, r = _PK.fk(ql, bp, br)
    else:
        p, r, _ = _fk_floats(ql, bp, br)
    return np.array(p), np.array(r).reshape(3, 3)


def panda_dls(seed: np.ndarray, pos: np.ndarray, r_t: np.ndarray, base_p: Any, base_r: Any,
              lo: np.ndarray, hi: np.ndarray, rest: np.ndarray, gain: np.ndarray, n_it: int, lam2: float,
              tol_m: float, stall: float) -> tuple[np.ndarray, bool, float]:
    """Joint-limited DLS IK of one Panda from ``seed`` toward the EE pose (``pos``, rotation ``r_t``),
    in C where ``subta_sim._pandakin`` is built (the same steps; see :func:`native`).

    Each iteration is one step ``dq = J^T (J J^T + l^2 I)^-1 (e - J n) + n`` (``e`` the pose error
    with 0.1 m per radian, ``n = gain * (rest - q)`` the pull toward ``rest`` in the null space); a
    joint held at its limit and pushed further out sits the step out and the others solve the
    rest; a step is at most 0.3 rad; the joints stay in ``[lo, hi]``. It stops once the position
    error is below ``tol_m`` and the angle below ``10 * tol_m`` rad, after ``n_it`` steps, or when
    the residual stops falling by ``stall``. Returns the joints, whether a limit held one, and the
    residual (m, plus 0.1 m per rad).
    """
    qj = np.clip(seed, lo, hi)
    bp_f = [float(v) for v in base_p]
    br_f = [float(v) for v in np.asarray(base_r, dtype=float).ravel()]
    if _PK is not None:  # the same loop in C
        ql, lim, res = _PK.dls(qj.tolist(), [float(v) for v in pos], [float(v) for v in np.asarray(r_t).ravel()],
                               bp_f, br_f, lo.tolist(), hi.tolist(), rest.tolist(), gain.tolist(), n_it, lam2,
                               tol_m, stall)
        return np.array(ql), lim, res
    t00, t01, t02, t10, t11, t12, t20, t21, t22 = (float(v) for v in np.asarray(r_t).ravel())
    px, py, pz = (float(v) for v in pos)
    damp = lam2 * np.eye(6)
    at_limit = False
    resid = math.inf
    for it in range(n_it + 1):
        (cx, cy, cz), rl, axes = _fk_floats(qj.tolist(), bp_f, br_f)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rl
        ex, ey, ez = px - cx, py - cy, pz - cz
        # orientation error: the axis-angle of R_t R^T (its skew part and its trace), in floats
        wx = 0.5 * ((t20 * r10 + t21 * r11 + t22 * r12) - (t10 * r20 + t11 * r21 + t12 * r22))
        wy = 0.5 * ((t00 * r20 + t01 * r21 + t02 * r22) - (t20 * r00 + t21 * r01 + t22 * r02))
        wz = 0.5 * ((t10 * r00 + t11 * r01 + t12 * r02) - (t00 * r10 + t01 * r11 + t02 * r12))
        tr = (t00 * r00 + t01 * r01 + t02 * r02 + t10 * r10 + t11 * r11 + t12 * r12
              + t20 * r20 + t21 * r21 + t22 * r22)
        sn = math.sqrt(wx * wx + wy * wy + wz * wz)
        ang = math.atan2(sn, (tr - 1.0) / 2.0)
        k = ang / sn if sn > 1e-12 else 0.0
        en = math.sqrt(ex * ex + ey * ey + ez * ez)
        prev, resid = resid, en + 0.1 * ang
        if (en < tol_m and ang < 10.0 * tol_m) or it == n_it:
            break
        if it >= 3 and resid > stall * prev:
            break  # no more progress (a joint at its limit, a target out of reach)
        rows: list[list[float]] = [[], [], [], [], [], []]
        for (ox, oy, oz), (zx, zy, zz) in axes:  # z x (p - o), and z (0.1 m per rad)
            dx, dy, dz = cx - ox, cy - oy, cz - oz
            rows[0].append(zy * dz - zz * dy)
            rows[1].append(zz * dx - zx * dz)
            rows[2].append(zx * dy - zy * dx)
            rows[3].append(0.1 * zx)
            rows[4].append(0.1 * zy)
            rows[5].append(0.1 * zz)
        jac = np.array(rows)
        err = np.array((ex, ey, ez, 0.1 * k * wx, 0.1 * k * wy, 0.1 * k * wz))
        pull = gain * (rest - qj)
        free = None
        for _ in range(3):
            # dq = J^T (J J^T + l^2 I)^-1 (e - J n) + n: the task step plus the pull n in the null
            # space. A joint held at its limit, pushed further out, sits the step out and the
            # others solve the rest.
            jf, nf = (jac, pull) if free is None else (jac[:, free], pull[free])
            y = _solve(jf @ jf.T + damp, (err - jf @ nf)[:, None])[:, 0]
            d = jf.T @ y + nf
            if free is None:
                dq = d
            else:
                dq = np.zeros(7)
                dq[free] = d
            blocked = ((qj + dq < lo) & (dq < 0) & (qj <= lo + 1e-6)) | ((qj + dq > hi) & (dq > 0) & (qj >= hi - 1e-6))
            if not blocked.any():
                break
            at_limit = True
            free = ~blocked if free is None else free & ~blocked
            if not free.any():
                dq = np.zeros(7)
                break
        big = float(np.max(np.abs(dq)))
        if big > 0.3:
            dq *= 0.3 / big
        raw = qj + dq
        qj = np.clip(raw, lo, hi)
        at_limit = at_limit or bool(np.any(qj != raw))
    return qj, at_limit, resid


def _box_extent(r: np.ndarray, size: np.ndarray, u: np.ndarray) -> float:
    """Extent of a box (rotation ``r``, edge lengths ``size``) along unit direction ``u``."""
    return float(np.sum(np.abs(r.T @ u) * size))


class _KArm:
    def __init__(self, base_p: np.ndarray, base_r: np.ndarray, q: np.ndarray):
        self.base_p, self.base_r = base_p, base_r
        self.q = q.copy()
        self.q_cmd = q.copy()
        self.target_p, r = panda_fk(q, base_p, base_r)
        self.target_q = quat_from_matrix(r)
        self.closed = False
        self.flipped = False  # driving the half-turn twin of the commanded orientation
        self.ik_goal: np.ndarray | None = None  # joints of the branch the arm is moving over to
        self.width = 0.0
        self.held: str | None = None
        self.rel: tuple[np.ndarray, np.ndarray] | None = None  # block in the EE frame while held


class KinematicRobot(Robot):
    """Two kinematic Pandas and rigid blocks; see the module docstring for what is modelled."""

    def __init__(self, params: KinematicParams):
        self.params = params
        self._arms: dict[str, _KArm] = {}
        self._blocks: dict[str, list[np.ndarray]] = {}  # name -> [position, rotation matrix]
        self._size = np.zeros(3)
        self._connected = False
        self._period = 0.05
        self.safety_counts: dict[str, int] = {}
        self.sim_time_s = 0.0
        self.initial_block_poses: dict[str, Pose] = {}

    # ------------------------------------------------------------------ lifecycle
    def connect(self, ctx: SessionContext) -> RobotObservation:
        prm = self.params
        self._period = 1.0 / float(ctx.rate_hz) if ctx.rate_hz else 0.05
        self.safety_counts = {k: 0 for k in ("invalid_target", "workspace", "ee_speed", "ee_angular_speed",
                                             "joint_limit", "joint_speed", "ee_speed_joint", "wrist_flip",
                                             "ik_restart")}
        self.sim_time_s = 0.0
        m = prm.joint_limit_margin_rad
        self._lo, self._hi = PANDA_LIMITS[0] + m, PANDA_LIMITS[1] - m
        home = np.clip(np.asarray(prm.home_joints, dtype=float), self._lo, self._hi)
        base_r = _rot_z(math.radians(prm.base_yaw_deg))
        self._arms = {h: _KArm(np.asarray(b, dtype=float), base_r, home)
                      for h, b in (("left", prm.left_base_m), ("right", prm.right_base_m))}
        for arm in self._arms.values():
            arm.width = prm.gripper_open_width_m
        task = ctx.task
        self._size = np.asarray(task.size_m, dtype=float)
        poses = place_blocks(
            int(task.n_blocks), tuple(float(v) for v in task.size_m), int(ctx.seed), x_range=prm.block_x_range_m,
            y_range=prm.block_y_range_m, clearance=prm.block_clearance_m,
            min_center_distance=prm.block_min_center_distance_m, keep_free_center=prm.assembly_center_m,
            keep_free_radius=prm.assembly_radius_m, attempts=prm.placement_attempts)
        self.initial_block_poses = dict(poses)
        self._blocks = {n: [pose.p.copy(), pose.rotation] for n, pose in poses.items()}
        self._connected = True
        return self.observe()

    def close(self) -> None:
        self._connected = False

    def _require(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError("kinematic robot: call connect() first")

    # ------------------------------------------------------------------ commands
    def _rest(self, arm: _KArm, pos: np.ndarray) -> np.ndarray:
        """The null-space rest posture for a target at ``pos``: home, the base joint turned toward it."""
        rest = np.clip(np.asarray(self.params.home_joints, dtype=float), self._lo, self._hi)
        local = arm.base_r.T @ (pos - arm.base_p)
        if math.hypot(local[0], local[1]) > 0.05:
            rest[0] = float(np.clip(math.atan2(local[1], local[0]), self._lo[0], self._hi[0]))
        return rest

    def _ik(self, arm: _KArm, pos: np.ndarray, quat: np.ndarray, seed: np.ndarray | None = None,
            iterations: int | None = None) -> tuple[np.ndarray, bool, float]:
        """Joint-limited DLS from ``seed`` (the commanded joints); returns the joints, whether a
        limit held one, and the miss (m, plus 0.1 m per rad)."""
        prm = self.params
        r_t = quat_to_matrix(quat)
        rest = self._rest(arm, pos)
        n_it = iterations or prm.ik_iterations
        lam2 = prm.ik_damping ** 2
        gain = np.zeros(7)
        for j in prm.ik_nullspace_joints:
            if 1 <= j <= 7:
                gain[j - 1] = prm.ik_nullspace_gain
        return panda_dls(arm.q_cmd if seed is None else seed, pos, r_t, arm.base_p, arm.base_r, self._lo, self._hi,
                         rest, gain, n_it, lam2, prm.ik_residual_m, prm.ik_stall_ratio)

    def command(self, cmd: RobotCommand) -> None:
        self._require()
        prm, c = self.params, self.safety_counts
        for hand in HANDS:
            arm = self._arms[hand]
            pose = cmd.ee_target.get(hand) if cmd.ee_target else None
            if pose is not None:
                pos, q = limit_ee_target(pose, arm.target_p, arm.target_q, prm, self._period, c)
                arm.target_p, arm.target_q = pos, q
                seed = arm.ik_goal if arm.ik_goal is not None else arm.q_cmd
                q_ik, at_limit, resid = self._ik(arm, pos, self._driven(arm, q), seed)
                if arm.ik_goal is not None:  # moving over to another branch (below)
                    near = float(np.max(np.abs(q_ik - arm.q_cmd))) < 0.05
                    arm.ik_goal = None if near or resid > prm.ik_restart_residual_m else q_ik
                elif prm.ik_restart_residual_m > 0 and resid > prm.ik_restart_residual_m:
                    # stuck (a wrist wound against its limit): a solve from the rest posture; if it
                    # gets much closer the arm moves over to that branch at the joint speed limit,
                    # seeding from it until it is there, as in the pybullet backend
                    q_alt, lim_alt, r_alt = self._ik(arm, pos, self._driven(arm, q), self._rest(arm, pos),
                                                     3 * prm.ik_iterations)
                    if r_alt < 0.5 * resid:
                        q_ik, at_limit, resid = q_alt, lim_alt, r_alt
                        arm.ik_goal = q_alt
                        c["ik_restart"] += 1
                if arm.ik_goal is None and at_limit and resid > 1e-3 and not arm.closed and arm.held is None:
                    # The wrist is at a limit: the gripper's half-turn twin serves as well (the
                    # fingers are symmetric) and may be within reach, as in the pybullet backend.
                    arm.flipped = not arm.flipped
                    q_alt, lim_alt, r_alt = self._ik(arm, pos, self._driven(arm, q))
                    if r_alt < 0.5 * resid:
                        q_ik, at_limit = q_alt, lim_alt
                        c["wrist_flip"] += 1
                    else:
                        arm.flipped = not arm.flipped
                if at_limit:
                    c["joint_limit"] += 1
                dq = q_ik - arm.q_cmd
                dq_max = prm.max_joint_speed_rad_s * self._period
                big = float(np.max(np.abs(dq)))
                if big > dq_max:
                    c["joint_speed"] += 1
                    dq = dq * (dq_max / big)
                arm.q_cmd = self._limit_ee_motion(arm, np.clip(arm.q_cmd + dq, self._lo, self._hi))
            closed = bool(cmd.gripper_closed.get(hand, arm.closed)) if cmd.gripper_closed else arm.closed
            if closed != arm.closed:
                arm.closed = closed
                if not closed:
                    self._open(arm)

    @staticmethod
    def _driven(arm: _KArm, q: np.ndarray) -> np.ndarray:
        """The orientation the arm drives for commanded ``q``: ``q`` or its half turn about the approach axis."""
        return quat_multiply(q, _FLIP) if arm.flipped else q

    def _limit_ee_motion(self, arm: _KArm, q_new: np.ndarray) -> np.ndarray:
        """Shorten the joint step so the EE moves at most the linear speed limit in a period."""
        dmax = self.params.max_ee_speed_m_s * self._period
        p0 = panda_fk(arm.q, arm.base_p, arm.base_r)[0]
        if vnorm(panda_fk(q_new, arm.base_p, arm.base_r)[0] - p0) <= dmax:
            return q_new
        self.safety_counts["ee_speed_joint"] += 1
        step = q_new - arm.q
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if vnorm(panda_fk(arm.q + mid * step, arm.base_p, arm.base_r)[0] - p0) <= dmax:
                lo = mid
            else:
                hi = mid
        return arm.q + lo * step

    # ------------------------------------------------------------------ grasping
    def _ee(self, arm: _KArm) -> tuple[np.ndarray, np.ndarray]:
        return panda_fk(arm.q, arm.base_p, arm.base_r)

    def _close_step(self, hand: str, arm: _KArm, dt: float) -> None:
        """Fingers closing (at ``gripper_speed_m_s`` each): they take the block between them
        when the gap comes down to its width, or close on nothing."""
        prm = self.params
        gap = max(0.0, arm.width - 2.0 * prm.gripper_speed_m_s * dt)
        p, r = self._ee(arm)
        other = {a.held for h, a in self._arms.items() if h != hand}
        best, best_d = None, math.inf
        for name, (bp, br) in self._blocks.items():
            if name in other:
                continue
            loc = r.T @ (bp - p)
            if float(vnorm(loc)) > 0.3:
                continue
            ext = np.abs(r.T @ br) @ self._size  # the block's extent along the EE axes
            # between the fingers (it fits, and it is within their span), under the pads across
            # (x) and along the approach (z), and reached by the closing fingers this step
            if ext[1] > arm.width or ext[1] < gap:
                continue
            if abs(loc[1]) > 0.5 * (arm.width - ext[1]) + prm.grasp_tolerance_m:
                continue
            if abs(loc[0]) > 0.5 * ext[0] + prm.grasp_tolerance_m or abs(loc[2]) > 0.5 * ext[2] + prm.grasp_depth_m:
                continue
            d = abs(float(loc[1]))
            if d < best_d:
                best, best_d = name, d
        if best is None:
            arm.width = gap
            return
        bp, br = self._blocks[best]
        # Parallel fingers square the block up as they close: it turns about the approach axis
        # until the face nearest the fingers lies flat against them, and is centred between them.
        loc_p, loc_r = r.T @ (bp - p), r.T @ br
        k = int(np.argmax(np.abs(loc_r[1, :])))
        ax, ay = float(loc_r[0, k]), float(loc_r[1, k])
        phi = math.atan(ax / ay) if abs(ay) > 1e-12 else 0.0
        loc_r = _rot_z(phi) @ loc_r
        loc_p = np.array([loc_p[0], 0.0, loc_p[2]])
        arm.held, arm.width = best, _box_extent(loc_r, self._size, np.array([0.0, 1.0, 0.0]))
        arm.rel = (loc_p, loc_r)
        self._blocks[best] = [p + r @ loc_p, r @ loc_r]
        self._settle_all()  # what stood on it drops

    def _open(self, arm: _KArm) -> None:
        arm.width = self.params.gripper_open_width_m
        if arm.held is not None:
            name = arm.held
            arm.held, arm.rel = None, None
            self._settle(name)

    def _footprint(self, name: str) -> tuple[np.ndarray, float, float]:
        """A block's footprint corners, bottom and top z (as it is now, axis-aligned view of its box)."""
        bp, br = self._blocks[name]
        k = int(np.argmax(np.abs(br[2, :])))
        j, i = [a for a in range(3) if a != k]
        yaw = math.atan2(br[1, j], br[0, j])
        half_h = 0.5 * _box_extent(br, self._size, np.array([0.0, 0.0, 1.0]))
        return _corners(float(bp[0]), float(bp[1]), yaw, self._size[j], self._size[i]), bp[2] - half_h, bp[2] + half_h

    def _settle(self, name: str) -> None:
        """Lay block ``name`` level on its most vertical face and drop it onto what is under it."""
        prm = self.params
        bp, br = self._blocks[name]
        k = int(np.argmax(np.abs(br[2, :])))
        v = br[:, k] * (1.0 if br[2, k] >= 0 else -1.0)
        axis = np.cross(v, [0.0, 0.0, 1.0])
        s = vnorm(axis)
        if s > 1e-12:  # the smallest rotation that makes that axis vertical
            ang = math.atan2(s, float(v[2]))
            kx = axis / s
            kk = np.array([[0.0, -kx[2], kx[1]], [kx[2], 0.0, -kx[0]], [-kx[1], kx[0], 0.0]])
            rot = np.eye(3) + math.sin(ang) * kk + (1.0 - math.cos(ang)) * (kk @ kk)
            br = rot @ br
        br = quat_to_matrix(quat_from_matrix(br))  # re-orthonormalised
        self._blocks[name] = [bp, br]
        corners, bottom, _top = self._footprint(name)
        half_h = 0.5 * self._size[k]
        (x0, y0), (x1, y1) = prm.table_min_m, prm.table_max_m
        if not (x0 <= bp[0] <= x1 and y0 <= bp[1] <= y1):
            support = -prm.table_height_m  # off the table: the floor
        else:
            support = 0.0
            for other in self._blocks:
                if other == name or any(a.held == other for a in self._arms.values()):
                    continue
                oc, _ob, ot = self._footprint(other)
                if ot <= bottom + 0.01 and ot > support and footprints_overlap(corners, oc):
                    support = ot
        self._blocks[name] = [np.array([bp[0], bp[1], support + half_h]), br]

    def _settle_all(self) -> None:
        held = {a.held for a in self._arms.values()}
        for name in sorted((n for n in self._blocks if n not in held), key=lambda n: self._blocks[n][0][2]):
            self._settle(name)

    # ------------------------------------------------------------------ time and sensing
    def step(self, dt_s: float) -> None:
        self._require()
        for hand, arm in self._arms.items():
            arm.q = arm.q_cmd.copy()
            if arm.closed and arm.held is None and arm.width > 0.0:
                self._close_step(hand, arm, float(dt_s))
            if arm.held is not None and arm.rel is not None:
                p, r = self._ee(arm)
                self._blocks[arm.held] = [p + r @ arm.rel[0], r @ arm.rel[1]]
        self.sim_time_s += float(dt_s)

    def observe(self) -> RobotObservation:
        self._require()
        ee, width, joints, grasped = {}, {}, {}, {}
        for hand, arm in self._arms.items():
            p, r = self._ee(arm)
            q_ee = quat_from_matrix(r)
            if arm.flipped:  # report the representative the caller commanded
                q_ee = quat_multiply(q_ee, _FLIP)
            ee[hand] = Pose(tuple(float(v) for v in p), tuple(float(v) for v in q_ee))
            width[hand] = float(arm.width)
            joints[hand] = [float(v) for v in arm.q]
            grasped[hand] = arm.held
        blocks = {n: Pose(tuple(float(v) for v in bp), tuple(float(v) for v in quat_from_matrix(br)))
                  for n, (bp, br) in self._blocks.items()}
        return RobotObservation(ee=ee, gripper_width_m=width, joints=joints, grasped=grasped, blocks=blocks)

    def joint_limits(self, hand: str) -> tuple[np.ndarray, np.ndarray]:  # noqa: ARG002 - both arms alike
        """URDF position limits of the seven arm joints."""
        return PANDA_LIMITS[0].copy(), PANDA_LIMITS[1].copy()
