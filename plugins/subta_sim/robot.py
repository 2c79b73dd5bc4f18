"""Two Franka Pandas on a table in headless pybullet, with the task's blocks.

pybullet is imported in :meth:`PybulletRobot.connect`, never at module import, so that
``import subta_sim`` (done by ``subta plugins list``) stays light. Each robot owns its
own physics client (``p.DIRECT``), so several can live in one process.

End-effector frame: the Panda's ``panda_grasptarget`` link (index 11), between the
fingertips. Its z axis points out of the hand toward the fingertips (the approach
direction), its y axis is the finger opening/closing direction. A top-down grasp has
EE z = world -z.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from subta.contracts import HANDS, DeviceNotConnectedError, Robot, RobotCommand, RobotObservation, SessionContext
from subta.geometry import Pose, quat_angle_deg, quat_from_matrix, quat_from_rpy, quat_multiply, quat_to_matrix, vnorm
from subta_sim.kinematic import box_near, fk_floats, joint_frames, link_boxes, panda_dls, set_link_boxes
from subta_sim.layout import place_blocks
from subta_sim.limits import finite as _finite
from subta_sim.limits import limit_ee_target
from subta_sim.limits import solve as _solve
from subta_sim.params import PybulletParams

__all__ = ["PybulletRobot", "PybulletParams", "EE_LINK", "ARM_JOINTS", "FINGER_JOINTS"]

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
EE_LINK = 11  # panda_grasptarget
_FLIP = np.array([0.0, 0.0, 1.0, 0.0])  # 180 degrees about the EE's approach (z) axis
HAND_LINK = 8  # panda_hand
SAFETY_KEYS = ("invalid_target", "workspace", "ee_speed", "ee_angular_speed", "joint_limit", "joint_speed",
               "ee_speed_joint", "clearance")

_EYE = [np.eye(k) for k in range(8)]

# Kinematics clients of closed robots, kept for the next robot of the same cell in this process:
# (the cell's key, client id, table body, {hand: twin body}). Loading the two twins' URDFs is
# about 50 ms, a few per cent of a short session, and a study or benchmark runs many sessions in
# one process. A kept client has only the table and the two twins (the block copies are removed),
# and the twins are put back at the joints they load with, so a robot that takes one starts from
# the same state as one that builds its own: the client is never stepped, and what the guard and
# the IK ask of it depends only on the bodies' poses and joints.
_KIN_POOL: list[tuple[tuple, int, int, dict[str, int]]] = []
_KIN_POOL_MAX = 2
_KIN_POOL_LOCK = threading.Lock()
_ZERO3 = [0.0, 0.0, 0.0]
_ZEROS9 = [0.0] * 9
# The links' boxes of the clearance guard from the Panda's own kinematics are grown by this much
# (m) around the collision meshes' vertices: three times the meshes' collision margin (1 mm: the
# closest-point queries measure from the vertices' hull grown by it), so they hold whatever those
# queries can find (pybullet's own boxes are grown by 4 mm).
_LINK_BOX_PAD = 0.003
_TABLE_LOW_Z = slice(6 * 3 + 2, 6 * (HAND_LINK + 2), 6)  # the lower z of links 2 to the hand in _link_boxes' list
_UNBOUNDED = np.full(7, 1e9)  # joint "limits" of the wrist-flip check's IK, which ignores them


class _Arm:
    """Per-arm state: body id, limits, last commanded target and joint targets."""

    def __init__(self, body: int):
        self.body = body
        self.lower = np.zeros(7)
        self.upper = np.zeros(7)
        self.max_force = np.zeros(7)
        self.ik_lower: list[float] = []
        self.ik_upper: list[float] = []
        self.ik_range: list[float] = []
        self.ik_rest: list[float] = []
        self.target_p = np.zeros(3)
        self.target_q = np.array([0.0, 0.0, 0.0, 1.0])
        self.q_cmd = np.zeros(7)
        self.ik_seed: list[float] = []
        self.ik_goal: np.ndarray | None = None  # a better IK branch the arm is moving over to
        self.guard_history = 0  # bit i: the clearance guard shortened this arm's move i control periods ago
        self.blocked_restart_at = -1e9  # sim time of the last restart tried for that reason
        self.closed = False
        self.finger_target = 0.04
        self.constraint: int | None = None
        self.attached: str | None = None
        self.lost_contact_steps = 0
        self.grasped: str | None = None
        self.twin = -1
        self.base_inv_p: Any = (0.0, 0.0, 0.0)
        self.base_inv_q: Any = (0.0, 0.0, 0.0, 1.0)
        self.base_rot = np.eye(3)  # pybullet's Jacobians are in the base (COM) frame
        self.base_pos = np.zeros(3)
        self.base_floats: tuple[list[float], list[float]] = ([], [])  # base_pos and base_rot (row-major) as floats
        # The parallel gripper looks the same turned 180 degrees about its approach axis.
        # When the commanded orientation is only reachable turned, the arm drives the turned
        # one and reports the EE in the commanded representative (see _choose_flip).
        self.flipped = False
        self.released: str | None = None  # the block just let go, while the fingers are still around it
        self.released_at = 0.0  # sim time the gripper opened on it
        self.ik_consts: tuple | None = None  # the DLS IK's per-arm arrays (limits with margin, gains), built once


class PybulletRobot(Robot):
    """Simulated bimanual Panda cell (component ``robot:pybullet``)."""

    def __init__(self, params: PybulletParams | dict | None = None):
        if params is None:
            params = PybulletParams()
        elif isinstance(params, dict):
            params = PybulletParams.model_validate(params)
        self.params: PybulletParams = params
        self.safety_counts: dict[str, int] = {k: 0 for k in SAFETY_KEYS}
        self._ee_choice: dict[str, int] = {}  # hand -> the equivalent the last command was driven to
        self._p: Any = None
        self._cid: int | None = None
        self._kin_cid: int | None = None
        self._kin_key_now: tuple = ()
        self._kin_table = -1
        self._arms: dict[str, _Arm] = {}
        self._blocks: dict[str, int] = {}
        self._block_names: dict[int, str] = {}
        self._period = 0.05
        self._twin_q: dict[int, bytes] = {}  # kinematics twin body -> the joints it is at
        self._clear_memo: dict[tuple, Any] = {}  # clearance parts and link boxes per posture (see _violation)
        self._ee_memo: dict[tuple, tuple] = {}  # (twin, posture) -> EE pose (see _twin_ee)
        self._arms_last_over: list[int] | None = None  # the link pair last found too close (see _arms_part)
        self._n_links = 0
        self._native_boxes = False  # the guard's link boxes from the Panda's own kinematics (_fit_link_boxes)
        self._kin_blocks: dict[str, int] = {}  # block copies in the kinematics client (block clearance)
        self.sim_time_s = 0.0
        self.initial_block_poses: dict[str, Pose] = {}

    # ------------------------------------------------------------------ lifecycle
    def _require(self) -> Any:
        if self._cid is None:
            raise DeviceNotConnectedError("PybulletRobot: call connect() first (or the robot was closed)")
        return self._p

    def connect(self, ctx: SessionContext) -> RobotObservation:
        import pybullet as p
        import pybullet_data

        if self._cid is not None:
            self.close()
        prm = self.params
        self._p = p
        cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("pybullet: could not start a DIRECT physics client")
        self._cid = cid
        # The kinematics-only twin for the guards and the IK (never stepped): a kept one of the
        # same cell, or a new one below.
        urdf = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        # What the kept client's bodies depend on; with the process, so a forked child never takes
        # its parent's client.
        kin_key = (os.getpid(), urdf, tuple(prm.table_min_m), tuple(prm.table_max_m), float(prm.table_thickness_m),
                   tuple(prm.left_base_m), tuple(prm.right_base_m), float(prm.base_yaw_deg))
        with _KIN_POOL_LOCK:
            kept = next((e for e in _KIN_POOL if e[0] == kin_key), None)
            if kept is not None:
                _KIN_POOL.remove(kept)
        if kept is not None and not p.isConnected(physicsClientId=kept[1]):
            kept = None
        self._kin_cid = kept[1] if kept is not None else p.connect(p.DIRECT)
        self._kin_key_now = kin_key
        self._twin_q = {}
        self._clear_memo = {}
        self._ee_memo = {}
        self._arm_of_twin: dict[int, _Arm] = {}
        self._arms_last_over = None
        self._period = 1.0 / float(ctx.rate_hz) if ctx.rate_hz else 0.05
        self.safety_counts = {k: 0 for k in SAFETY_KEYS}
        self._ee_choice = {}
        self.sim_time_s = 0.0
        kw = {"physicsClientId": cid}
        p.resetSimulation(**kw)
        p.setGravity(0.0, 0.0, prm.gravity_m_s2, **kw)
        p.setTimeStep(1.0 / prm.physics_hz, **kw)
        p.setPhysicsEngineParameter(numSolverIterations=prm.solver_iterations, numSubSteps=0,
                                    deterministicOverlappingPairs=1, enableConeFriction=int(prm.cone_friction),
                                    useSplitImpulse=int(prm.split_impulse), **kw)

        # Table: a static box whose top face is z = 0.
        (x0, y0), (x1, y1) = prm.table_min_m, prm.table_max_m
        half = [(x1 - x0) / 2, (y1 - y0) / 2, prm.table_thickness_m / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **kw)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.45, 0.35, 1.0], **kw)
        # Rigid bodies (useMaximalCoordinates) or links-free multibodies for the table, floor and blocks.
        rigid = prm.rigid_blocks
        self._table = p.createMultiBody(0.0, col, vis, [(x0 + x1) / 2, (y0 + y1) / 2, -half[2]],
                                        useMaximalCoordinates=rigid, **kw)
        soft = {} if prm.table_contact_stiffness is None else {
            "contactStiffness": float(prm.table_contact_stiffness), "contactDamping": float(prm.table_contact_damping)}
        p.changeDynamics(self._table, -1, lateralFriction=prm.table_friction, **soft, **kw)

        # A floor under the table, so a block pushed off the table lies there (lost) instead
        # of falling for ever.
        fcol = p.createCollisionShape(p.GEOM_PLANE, **kw)
        self._floor = p.createMultiBody(0.0, fcol, -1, [0.0, 0.0, -prm.table_height_m], useMaximalCoordinates=rigid,
                                        **kw)

        # The kinematics twin gets the same table, for the arm-table clearance check.
        if kept is not None:
            self._kin_table = kept[2]
        else:
            kcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self._kin_cid)
            self._kin_table = p.createMultiBody(0.0, kcol, -1, [(x0 + x1) / 2, (y0 + y1) / 2, -half[2]],
                                                physicsClientId=self._kin_cid)
        base_q = quat_from_rpy(0.0, 0.0, math.radians(prm.base_yaw_deg))
        # Only render() draws the arms' visual meshes (the vision trackers draw their own copy);
        # without them pybullet draws the collision meshes.
        drawn = prm.draw_arms or bool(getattr(ctx.config, "video", False))
        arm_flags = p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES if drawn else p.URDF_IGNORE_VISUAL_SHAPES
        home = np.asarray(prm.home_joints, dtype=float)
        self._arms = {}
        for hand, base in (("left", prm.left_base_m), ("right", prm.right_base_m)):
            body = p.loadURDF(urdf, list(base), list(base_q), useFixedBase=True, flags=arm_flags, **kw)
            arm = _Arm(body)
            if kept is not None:
                arm.twin = kept[3][hand]
                # back at the joints a freshly loaded twin has (zero)
                for j in (*ARM_JOINTS, *FINGER_JOINTS):
                    p.resetJointState(arm.twin, j, 0.0, 0.0, physicsClientId=self._kin_cid)
            else:
                # The twin is never drawn: without its visual meshes it loads in a fifth of the time.
                arm.twin = p.loadURDF(urdf, list(base), list(base_q), useFixedBase=True,
                                      flags=p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=self._kin_cid)
            self._n_links = p.getNumJoints(arm.twin, physicsClientId=self._kin_cid)
            # The IK works in the base link's inertial (COM) frame, which pybullet reports as the base pose.
            com_p, com_q = p.getBasePositionAndOrientation(body, **kw)
            arm.base_inv_p, arm.base_inv_q = p.invertTransform(com_p, com_q)
            arm.base_rot = np.asarray(p.getMatrixFromQuaternion(com_q, **kw), dtype=float).reshape(3, 3)
            arm.base_pos = np.asarray(base, dtype=float)
            arm.base_floats = (arm.base_pos.tolist(), arm.base_rot.ravel().tolist())  # for the native kinematics
            for i, j in enumerate(ARM_JOINTS):
                info = p.getJointInfo(body, j, **kw)
                arm.lower[i], arm.upper[i] = info[8], info[9]
                arm.max_force[i] = min(prm.arm_force_n, info[10]) if info[10] > 0 else prm.arm_force_n
            f_lo, f_hi = [], []
            for j in FINGER_JOINTS:
                info = p.getJointInfo(body, j, **kw)
                f_lo.append(info[8])
                f_hi.append(info[9])
                p.changeDynamics(body, j, lateralFriction=prm.finger_friction, **kw)
            home_c = np.clip(home, arm.lower + prm.joint_limit_margin_rad, arm.upper - prm.joint_limit_margin_rad)
            arm.ik_lower = [*arm.lower.tolist(), *f_lo]
            arm.ik_upper = [*arm.upper.tolist(), *f_hi]
            arm.ik_range = [hi - lo for lo, hi in zip(arm.ik_lower, arm.ik_upper, strict=True)]
            open_half = prm.gripper_open_width_m / 2
            rest = home_c.copy()
            rest[2] += prm.elbow_out_rad * (1.0 if hand == "left" else -1.0)
            rest = np.clip(rest, arm.lower + prm.joint_limit_margin_rad, arm.upper - prm.joint_limit_margin_rad)
            arm.ik_rest = [*rest.tolist(), open_half, open_half]
            for i, j in enumerate(ARM_JOINTS):
                p.resetJointState(body, j, float(home_c[i]), **kw)
            for j in FINGER_JOINTS:
                p.resetJointState(body, j, open_half, **kw)
            # The floor (0.75 m under the table top) is there for blocks pushed off the table;
            # no arm link can reach it, so the arms are not tested against it: the plane's
            # unbounded box overlaps every link's, and its narrow-phase tests were about a tenth
            # of each physics step.
            for link in range(-1, p.getNumJoints(body, **kw)):
                p.setCollisionFilterPair(self._floor, body, -1, link, 0, **kw)
            arm.q_cmd = home_c.copy()
            arm.ik_seed = list(arm.ik_rest)
            arm.finger_target = open_half
            st = p.getLinkState(body, EE_LINK, computeForwardKinematics=True, **kw)
            arm.target_p = np.asarray(st[4], dtype=float)
            arm.target_q = np.asarray(st[5], dtype=float)
            self._arms[hand] = arm
            if hand == "left":
                self._native_boxes = self._fit_link_boxes(arm)
            self._arm_of_twin[arm.twin] = arm
            self._apply_arm(arm)
            self._apply_gripper(arm)

        # Blocks, lying flat in the pick-up band.
        task = ctx.task
        size = tuple(float(v) for v in task.size_m)
        prof = task.spec.block
        poses = place_blocks(
            int(task.n_blocks), size, int(ctx.seed), x_range=prm.block_x_range_m, y_range=prm.block_y_range_m,
            clearance=prm.block_clearance_m, min_center_distance=prm.block_min_center_distance_m,
            keep_free_center=prm.assembly_center_m, keep_free_radius=prm.assembly_radius_m,
            attempts=prm.placement_attempts)
        self.initial_block_poses = dict(poses)
        bhalf = [size[0] / 2, size[1] / 2, size[2] / 2]
        bcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=bhalf, **kw)
        bvis = p.createVisualShape(p.GEOM_BOX, halfExtents=bhalf, rgbaColor=list(prof.color_rgba), **kw)
        self._blocks, self._block_names = {}, {}
        for name, pose in poses.items():
            bid = p.createMultiBody(float(prof.mass_kg), bcol, bvis, list(pose.position), list(pose.quaternion),
                                    useMaximalCoordinates=rigid, **kw)
            p.changeDynamics(bid, -1, lateralFriction=float(prof.friction), spinningFriction=0.001,
                             rollingFriction=0.0, **kw)
            if prm.friction_anchor:
                p.changeDynamics(bid, -1, frictionAnchor=1, **kw)
            if prm.block_sleeping:
                p.changeDynamics(bid, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, **kw)
            self._blocks[name] = bid
            self._block_names[bid] = name
        self._kin_blocks = {}
        if prm.arm_block_clearance_m > 0:
            # Collision-only copies of the blocks in the kinematics client, moved to where the
            # blocks are before every guard check.
            kbcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=bhalf, physicsClientId=self._kin_cid)
            for name, pose in poses.items():
                self._kin_blocks[name] = p.createMultiBody(0.0, kbcol, -1, list(pose.position), list(pose.quaternion),
                                                           physicsClientId=self._kin_cid)
        return self.observe()

    def _keep_kin(self) -> bool:
        """Give the kinematics client to the pool for the next robot; False if it is not kept."""
        p, kc = self._p, self._kin_cid
        if kc is None or len(_KIN_POOL) >= _KIN_POOL_MAX or len(self._arms) != len(HANDS):
            return False
        try:
            for kb in self._kin_blocks.values():
                p.removeBody(kb, physicsClientId=kc)
            twins = {h: a.twin for h, a in self._arms.items()}
            if p.getNumBodies(physicsClientId=kc) != 1 + len(twins):
                return False
        except Exception:  # noqa: BLE001 - a client in a bad state is closed instead
            return False
        with _KIN_POOL_LOCK:
            if len(_KIN_POOL) >= _KIN_POOL_MAX:
                return False
            _KIN_POOL.append((self._kin_key_now, kc, self._kin_table, twins))
        return True

    def close(self) -> None:
        if self._kin_cid is not None and self._keep_kin():
            self._kin_cid = None
        for cid in (self._cid, self._kin_cid):
            if cid is not None:
                with contextlib.suppress(Exception):  # already gone
                    self._p.disconnect(physicsClientId=cid)
        self._cid = None
        self._kin_cid = None
        self._arms = {}
        self._blocks = {}
        self._block_names = {}
        self._kin_blocks = {}

    def __del__(self) -> None:  # best effort; never raise from a finalizer
        with contextlib.suppress(Exception):
            self.close()

    # ------------------------------------------------------------------ control
    def _apply_arm(self, arm: _Arm) -> None:
        p, cid = self._p, self._cid
        vmax = self.params.max_joint_speed_rad_s
        for i, j in enumerate(ARM_JOINTS):
            p.setJointMotorControl2(arm.body, j, p.POSITION_CONTROL, targetPosition=float(arm.q_cmd[i]),
                                    force=float(arm.max_force[i]), maxVelocity=vmax, physicsClientId=cid)

    def _apply_gripper(self, arm: _Arm) -> None:
        p, cid, prm = self._p, self._cid, self.params
        target = 0.0 if arm.closed else prm.gripper_open_width_m / 2
        arm.finger_target = target
        for j in FINGER_JOINTS:
            p.setJointMotorControl2(arm.body, j, p.POSITION_CONTROL, targetPosition=target,
                                    force=prm.gripper_force_n, maxVelocity=prm.gripper_speed_m_s,
                                    physicsClientId=cid)

    def _limit_target(self, arm: _Arm, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        return limit_ee_target(pose, arm.target_p, arm.target_q, self.params, self._period, self.safety_counts)

    def command(self, cmd: RobotCommand) -> None:
        self._require()
        prm = self.params
        moved: list[str] = []
        previous = {h: a.q_cmd.copy() for h, a in self._arms.items()}
        for hand in HANDS:
            arm = self._arms[hand]
            if arm.released is not None:
                self._forget_released_when_clear(arm)
            pose = cmd.ee_target.get(hand) if cmd.ee_target else None
            self._ee_choice.pop(hand, None)
            if pose is not None:
                alts = cmd.ee_equivalents.get(hand) if cmd.ee_equivalents else None
                if alts and prm.ee_equivalents and prm.ik_solver != "pybullet":
                    pose, self._ee_choice[hand] = self._choose_equivalent(arm, [pose, *alts])
                pose = self._choose_flip(arm, pose)
                pos, q = self._limit_target(arm, pose)
                arm.target_p, arm.target_q = pos, q
                if prm.ik_solver != "pybullet":
                    q_lim, at_limit = self._dls_with_restart(arm, pos, q)
                    if at_limit:
                        self.safety_counts["joint_limit"] += 1
                else:
                    q_lim = self._pybullet_ik(arm, pos, q)
                dq = q_lim - arm.q_cmd
                dq_max = prm.max_joint_speed_rad_s * self._period
                if np.any(np.abs(dq) > dq_max):
                    self.safety_counts["joint_speed"] += 1
                    dq = dq * (dq_max / float(np.max(np.abs(dq))))  # keep the direction of the joint motion
                arm.q_cmd = self._limit_joint_step_by_ee_speed(arm, arm.q_cmd + dq)
                moved.append(hand)
            closed = bool(cmd.gripper_closed.get(hand, arm.closed)) if cmd.gripper_closed else arm.closed
            if closed != arm.closed:
                arm.closed = closed
                if not closed:
                    if prm.flip_release_clearance_m > 0:
                        arm.released = arm.attached if arm.attached is not None else arm.grasped
                        arm.released_at = self.sim_time_s
                    self._detach(arm)
                self._apply_gripper(arm)
        if moved:
            if self._kin_blocks:
                for name, kb in self._kin_blocks.items():
                    bp, bq = self._p.getBasePositionAndOrientation(self._blocks[name], physicsClientId=self._cid)
                    self._p.resetBasePositionAndOrientation(kb, bp, bq, physicsClientId=self._kin_cid)
            before = {h: self._arms[h].q_cmd.copy() for h in moved}
            self._keep_clear(previous)
            for hand in moved:
                arm = self._arms[hand]
                guarded = not np.array_equal(arm.q_cmd, before[hand])
                # The guard's count over the last 2 * ik_blocked_restart_ticks periods, not a run
                # in a row: an arm blocked against the table alternates shortened moves, an
                # escape, and one clear move back toward the target (a limit cycle a run in a row
                # never counts).
                window = max(1, 2 * prm.ik_blocked_restart_ticks)
                arm.guard_history = ((arm.guard_history << 1) | int(guarded)) & ((1 << window) - 1)
                if guarded:
                    # The clearance guard's escape and partial moves come after the speed
                    # limit: bound the EE step again, so the limit holds whatever they chose.
                    arm.q_cmd = self._limit_joint_step_by_ee_speed(arm, arm.q_cmd)
                seed = arm.q_cmd.copy()
                # Null-space bias: the IK is local and warm-started, so the arm's redundant
                # elbow rotation (joint 3) would drift; pull the seed a little toward the rest
                # posture every call, so the elbows stay up and apart.
                k = prm.ik_redundancy_pull
                if k > 0:
                    seed[2] += k * (arm.ik_rest[2] - seed[2])
                arm.ik_seed = [*seed.tolist(), *arm.ik_seed[7:]]
                self._apply_arm(arm)

    def _dls_with_restart(self, arm: _Arm, pos: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, bool]:
        """Warm-started DLS; when it is stuck far from the target (a joint at its limit, a wrist
        wound the wrong way) a second solve from the rest posture is tried, and if it gets
        much closer the arm moves over to that branch (at the joint speed limit), seeding
        from the new branch until it is there, so the warm start cannot pull it back."""
        prm = self.params
        rest = self._rest_for(arm, pos)
        seed = arm.ik_goal if arm.ik_goal is not None else arm.q_cmd
        q_sol, resid, at_limit = self._solve_ik(arm, pos, q, seed, rest=rest)
        if arm.ik_goal is not None:
            if float(np.max(np.abs(q_sol - arm.q_cmd))) < 0.05 or resid > prm.ik_restart_residual_m:
                arm.ik_goal = None  # arrived on the new branch (or it does not serve any more)
            else:
                arm.ik_goal = q_sol
            return q_sol, at_limit
        if prm.ik_restart_residual_m > 0 and resid > prm.ik_restart_residual_m:
            good = [c for c in self._restart_solves(arm, pos, q, rest) if c[1] < 0.5 * resid and self._may_move_to(arm, c[0])]
            if good:
                # The closest of those, one that is clear of the table and the other arm first.
                q_alt, r_alt, lim_alt = min(good, key=lambda c: (not self._clear_with(arm, c[0]), c[1]))
                self.safety_counts["ik_restart"] = self.safety_counts.get("ik_restart", 0) + 1
                arm.ik_goal = q_alt
                return q_alt, lim_alt
        elif (prm.ik_blocked_restart_ticks > 0 and arm.guard_history.bit_count() >= prm.ik_blocked_restart_ticks
              and self.sim_time_s - arm.blocked_restart_at >= 1.0):
            # The target is reachable on this branch, but the way there is blocked (an elbow on
            # the table, a forearm against the other arm): another branch may reach it clear.
            arm.blocked_restart_at = self.sim_time_s
            for q_alt, r_alt, lim_alt in self._restart_solves(arm, pos, q, rest):
                if (r_alt <= prm.ik_restart_residual_m and float(np.max(np.abs(q_alt - arm.q_cmd))) > 0.3
                        and self._may_move_to(arm, q_alt) and self._clear_with(arm, q_alt)):
                    self.safety_counts["ik_restart_blocked"] = self.safety_counts.get("ik_restart_blocked", 0) + 1
                    arm.ik_goal = q_alt
                    return q_alt, lim_alt
        return q_sol, at_limit

    def _choose_equivalent(self, arm: _Arm, cands: list[Pose]) -> tuple[Pose, int]:
        """The first of equivalent EE targets that the joint-limited IK reaches from where the arm
        is (within ``ik_restart_residual_m``), and its index; the first one when none does. The
        caller orders them (the commanded one first): an equivalent is taken only where the
        commanded one would need the arm to move over to another branch (a wrist unwinding)."""
        prm = self.params
        for k, c in enumerate(cands):
            q = np.asarray(c.quaternion, dtype=float)
            if arm.flipped:
                q = quat_multiply(q, _FLIP)
            pos = np.asarray(c.position, dtype=float)
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q))):
                continue
            _, resid, _ = self._solve_ik(arm, pos, q, arm.q_cmd, rest=self._rest_for(arm, pos),
                                         iterations=3 * prm.ik_iterations)
            if resid <= prm.ik_restart_residual_m:
                if k:
                    self.safety_counts["ee_equivalent"] = self.safety_counts.get("ee_equivalent", 0) + 1
                return c, k
        return cands[0], 0

    def _may_move_to(self, arm: _Arm, q_alt: np.ndarray) -> bool:
        """Whether a restart may take the arm over to ``q_alt``: not, with ``ik_restart_unwinds_held`` off,
        to one with the wrist turned more than half a turn while the gripper is closed or its open
        fingers are still around the block just let go."""
        if self.params.ik_restart_unwinds_held or not (arm.closed or arm.released is not None):
            return True
        if abs(float(q_alt[6]) - float(arm.q_cmd[6])) <= math.pi:
            return True
        self.safety_counts["ik_unwind_refused"] = self.safety_counts.get("ik_unwind_refused", 0) + 1
        return False

    def _restart_solves(self, arm: _Arm, pos: np.ndarray, q: np.ndarray,
                        rest: np.ndarray) -> list[tuple[np.ndarray, float, bool]]:
        """The IK restarts' solutions: from the rest posture and, with ``ik_restart_wrist_turn``,
        from the rest posture with joint 7 turned half a turn (the wrist the other way round,
        which the solve from the rest posture does not reach: the arm standing a block up beside
        the table with joint 6 at its limit, docs/robot.md)."""
        prm = self.params
        its = 3 * prm.ik_iterations
        out = [self._solve_ik(arm, pos, q, rest, rest=rest, iterations=its)]
        if prm.ik_restart_wrist_turn:
            turned = rest.copy()
            turned[6] += -math.pi if turned[6] > 0 else math.pi
            m = prm.joint_limit_margin_rad
            turned[6] = min(max(turned[6], arm.lower[6] + m), arm.upper[6] - m)
            out.append(self._solve_ik(arm, pos, q, turned, rest=rest, iterations=its))
        return out

    def _clear_with(self, arm: _Arm, q_arm: np.ndarray) -> bool:
        """Whether ``arm`` at joints ``q_arm``, the other arm where it is commanded, is clear."""
        return self._violation({h: (q_arm if a is arm else a.q_cmd) for h, a in self._arms.items()},
                               clear_only=True) <= 1e-9

    def _rest_for(self, arm: _Arm, pos: np.ndarray) -> np.ndarray:
        """Null-space rest posture for a target at ``pos``: the home posture with the base
        joint turned toward the target (so the elbow stays up, in the vertical plane
        through base and target, instead of swinging sideways toward the other arm)."""
        rest = np.asarray(arm.ik_rest[:7], dtype=float).copy()
        if self.params.ik_azimuth_rest:
            local = arm.base_rot.T @ (np.asarray(pos, dtype=float) - arm.base_pos)
            if math.hypot(local[0], local[1]) > 0.05:
                rest[0] = math.atan2(local[1], local[0])
        m = self.params.joint_limit_margin_rad
        return np.clip(rest, arm.lower + m, arm.upper - m)

    def _pybullet_ik(self, arm: _Arm, pos: np.ndarray, q: np.ndarray) -> np.ndarray:
        """pybullet's null-space IK (warm-started), clipped to the limits, with a DLS fallback."""
        p, prm = self._p, self.params
        lp, lq = p.multiplyTransforms(arm.base_inv_p, arm.base_inv_q, pos.tolist(), q.tolist())
        sol = p.calculateInverseKinematics(
            arm.body, EE_LINK, lp, lq,
            lowerLimits=arm.ik_lower, upperLimits=arm.ik_upper, jointRanges=arm.ik_range,
            restPoses=arm.ik_rest, currentPositions=arm.ik_seed,
            maxNumIterations=prm.ik_iterations, residualThreshold=prm.ik_residual_m,
            physicsClientId=self._cid)
        q_ik = np.asarray(sol[:7], dtype=float)
        if not np.all(np.isfinite(q_ik)):
            self.safety_counts["invalid_target"] += 1
            q_ik = arm.q_cmd.copy()
        m = prm.joint_limit_margin_rad
        q_lim = np.clip(q_ik, arm.lower + m, arm.upper - m)
        if np.any(np.abs(q_lim - q_ik) > 1e-9):
            self.safety_counts["joint_limit"] += 1
            # pybullet's null-space IK, clipped at a limit, can leave the wrist stalled
            # and the arm swinging away from the target (seen in wrist turns). Then
            # a joint-limited solve from the current joints is used if it gets closer.
            r_pb = self._residual(arm, q_lim, pos, q)
            if r_pb > prm.ik_fallback_residual_m:
                q_dls, r_dls, _ = self._solve_ik(arm, pos, q, arm.q_cmd)
                if r_dls < r_pb:
                    q_lim = q_dls
                    self.safety_counts["ik_fallback"] = self.safety_counts.get("ik_fallback", 0) + 1
        return q_lim

    def _residual(self, arm: _Arm, qj: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> float:
        """Pose error (m + 0.1 m/rad) of arm joints ``qj`` from the target, on the kinematics twin."""
        p_ee, q_ee = self._twin_pose(arm, qj)
        return vnorm(p_ee - pos) + 0.1 * math.radians(
            quat_angle_deg(q_ee, np.asarray(quat, dtype=float)))

    def _ik_consts(self, arm: _Arm) -> tuple:
        """The DLS IK's per-arm arrays, built once: limits less the margin (arrays and lists), the
        null-space gains, the rest posture's finger joints, its arm joints, and l^2 I."""
        c = arm.ik_consts
        if c is None:
            prm = self.params
            m = prm.joint_limit_margin_rad
            lo, hi = arm.lower + m, arm.upper - m
            gain = np.zeros(7)
            for j in prm.ik_nullspace_joints:
                gain[j - 1] = prm.ik_nullspace_gain
            c = arm.ik_consts = (lo, hi, lo.tolist(), hi.tolist(), gain, [float(v) for v in arm.ik_rest[7:9]],
                                 np.asarray(arm.ik_rest[:7], dtype=float), 0.03 ** 2 * _EYE[6])
        return c

    def _solve_ik(self, arm: _Arm, pos: Any, quat: Any, seed: np.ndarray,
                  rest: np.ndarray | None = None, iterations: int | None = None) -> tuple[np.ndarray, float, bool]:
        """Joint-limited damped-least-squares IK from ``seed`` on the kinematics twin (with
        ``ik_solver: native``, the same steps on the Panda's own kinematics: ``panda_dls``).

        Returns the joints, the residual (position error in m plus 0.1 m per radian of
        orientation error) and whether a joint limit stopped the solution. Joints are kept
        ``joint_limit_margin_rad`` inside the URDF limits throughout (a joint that would go
        past its limit is held there and the others solve the rest), so the solution
        never has to be clipped afterwards: pybullet's own null-space IK, clipped, lets the
        wrist stall at a limit and the arm swing away from the target.

        Each iteration is one step ``dq = J^T (J J^T + l^2 I)^-1 e + (I - J^T (J J^T + l^2 I)^-1 J) n``
        (``e`` the pose error, ``n`` the pull toward ``rest`` in the null space). It runs a few
        times per arm and tick, so it is written for small arrays: the orientation error
        comes from quaternions in plain floats, and one linear solve gives both terms.
        """
        p, kc, prm = self._p, self._kin_cid, self.params
        lo, hi, lo_l, hi_l, gain, fingers, rest0, damp = self._ik_consts(arm)
        if prm.ik_solver == "native":  # the same steps on the Panda's own kinematics (subta_sim.kinematic)
            q_n, lim_n, res_n = self._native_dls(arm, seed, pos, quat, lo, hi,
                                                 rest0 if rest is None else np.asarray(rest, dtype=float),
                                                 iterations or prm.ik_iterations)
            return q_n, res_n, lim_n
        qj = np.minimum(np.maximum(np.asarray(seed, dtype=float)[:7], lo), hi)
        px, py, pz = (float(v) for v in pos)
        tx, ty, tz, tw = (float(v) for v in quat)
        tn = math.sqrt(tx * tx + ty * ty + tz * tz + tw * tw)
        tx, ty, tz, tw = tx / tn, ty / tn, tz / tn, tw / tn
        rest = rest0 if rest is None else np.asarray(rest, dtype=float)
        w_rot = 0.1  # m per rad
        tol_p, tol_a, stall = prm.ik_residual_m, 10.0 * prm.ik_residual_m, prm.ik_stall_ratio
        rb, twin = arm.base_rot, arm.twin
        at_limit = False
        resid = math.inf
        for it in range(iterations or prm.ik_iterations):
            ql = qj.tolist()
            st_p, st_q = self._twin_ee(twin, qj)
            cx, cy, cz = st_p
            ex, ey, ez = px - cx, py - cy, pz - cz
            # Orientation error: the rotation q_t * conj(q_c) from the current orientation to the
            # target's, as an axis times its angle (the shorter way round).
            bx, by, bz, bw = st_q
            ew = tw * bw + tx * bx + ty * by + tz * bz
            wx = -tw * bx + tx * bw - ty * bz + tz * by
            wy = -tw * by + tx * bz + ty * bw - tz * bx
            wz = -tw * bz - tx * by + ty * bx + tz * bw
            if ew < 0.0:
                ew, wx, wy, wz = -ew, -wx, -wy, -wz
            sn = math.sqrt(wx * wx + wy * wy + wz * wz)
            ang = 2.0 * math.atan2(sn, ew)
            if sn > 1e-12:
                k = ang / sn
                wx, wy, wz = wx * k, wy * k, wz * k
            ep = math.sqrt(ex * ex + ey * ey + ez * ez)
            prev, resid = resid, ep + w_rot * ang
            if ep < tol_p and ang < tol_a:
                break
            if it >= 3 and resid > stall * prev:
                break  # no more progress (a joint at its limit, a target out of reach)
            lin, angj = p.calculateJacobian(twin, EE_LINK, _ZERO3, [*ql, *fingers], _ZEROS9, _ZEROS9,
                                            physicsClientId=kc)
            jac = (rb @ np.array((lin, angj))[:, :, :7]).reshape(6, 7)  # base frame -> world
            jac[3:] *= w_rot
            err = np.array((ex, ey, ez, w_rot * wx, w_rot * wy, w_rot * wz))
            pull = gain * (rest - qj)  # toward the rest posture in the null space (keeps the elbow up)
            free: np.ndarray | None = None
            dq = np.zeros(7)
            for _ in range(3):
                jf, nf = (jac, pull) if free is None else (jac[:, free], pull[free])
                rhs = np.empty((6, 2))
                rhs[:, 0] = err
                rhs[:, 1] = jf @ nf
                y = _solve(jf @ jf.T + damp, rhs)
                d = jf.T @ (y[:, 0] - y[:, 1]) + nf
                if free is None:
                    dq = d
                else:
                    dq = np.zeros(7)
                    dq[free] = d
                qn, dl = (qj + dq).tolist(), dq.tolist()
                blocked = [(qn[i] < lo_l[i] and dl[i] < 0.0 and ql[i] <= lo_l[i] + 1e-6)
                           or (qn[i] > hi_l[i] and dl[i] > 0.0 and ql[i] >= hi_l[i] - 1e-6) for i in range(7)]
                if not any(blocked):
                    break
                at_limit = True
                free = np.ones(7, dtype=bool) if free is None else free
                free &= ~np.array(blocked)
                if not free.any():
                    dq = np.zeros(7)
                    break
            big = max(map(abs, dq.tolist()))  # = float(np.abs(dq).max()), in plain floats (7 values)
            if big > 0.3:
                dq = dq * (0.3 / big)
            raw = qj + dq
            qj = np.minimum(np.maximum(raw, lo), hi)
            if not at_limit and float(np.abs(qj - raw).max()) > 1e-9:
                at_limit = True
        return qj, resid, at_limit

    def _ik(self, arm: _Arm, pos: Any, q: Any) -> np.ndarray:
        p = self._p
        lp, lq = p.multiplyTransforms(arm.base_inv_p, arm.base_inv_q, list(pos), list(q))
        sol = p.calculateInverseKinematics(
            arm.body, EE_LINK, lp, lq, lowerLimits=arm.ik_lower, upperLimits=arm.ik_upper,
            jointRanges=arm.ik_range, restPoses=arm.ik_rest, currentPositions=arm.ik_seed,
            maxNumIterations=self.params.ik_iterations, residualThreshold=self.params.ik_residual_m,
            physicsClientId=self._cid)
        return np.asarray(sol[:7], dtype=float)

    def _free_ik(self, arm: _Arm, pos: Any, q: Any) -> np.ndarray:
        """``ik_solver: native``'s stand-in for :meth:`_ik` in the wrist-flip check: the DLS on the
        Panda's own kinematics without joint limits, from the same warm start (``ik_seed``) and
        with the same null-space pull toward the rest posture, so its joints say how far past
        its limits an IK that ignores them would take the arm."""
        sol, _lim, _res = self._native_dls(arm, arm.ik_seed, pos, q, -_UNBOUNDED, _UNBOUNDED, self._ik_consts(arm)[6],
                                           self.params.ik_iterations)
        return sol

    def _native_dls(self, arm: _Arm, seed: Any, pos: Any, quat: Any, lo: np.ndarray, hi: np.ndarray,
                    rest: np.ndarray, iterations: int) -> tuple[np.ndarray, bool, float]:
        """``panda_dls`` for ``arm`` from ``seed`` toward (``pos``, ``quat``) within ``[lo, hi]``, with the
        arm's null-space gains and the session's damping, tolerance and stall ratio."""
        prm = self.params
        bp, br = arm.base_floats
        return panda_dls(np.asarray(seed, dtype=float)[:7], np.asarray(pos, dtype=float),
                         quat_to_matrix(np.asarray(quat, dtype=float)), bp, br, lo, hi, rest, self._ik_consts(arm)[4],
                         iterations, 0.03 ** 2, prm.ik_residual_m, prm.ik_stall_ratio)

    def _choose_flip(self, arm: _Arm, pose: Pose) -> Pose:
        """Drive the commanded orientation or its 180-degree twin, whichever the wrist can reach.

        Keeps the current choice unless it would push a joint past its limit and the other
        does not (hysteresis, so the wrist does not swap back and forth), and never swaps
        while the gripper is closed.
        """
        q = np.asarray(pose.quaternion, dtype=float)
        if q.shape != (4,) or not _finite(q) or not _finite(np.asarray(pose.position, dtype=float)):
            return pose
        turned = quat_multiply(q, _FLIP)
        cands = {arm.flipped: turned if arm.flipped else q, not arm.flipped: q if arm.flipped else turned}
        m = self.params.joint_limit_margin_rad

        def violation(qq: np.ndarray) -> float:
            sol = self._free_ik(arm, pose.position, qq) if self.params.ik_solver == "native" else \
                self._ik(arm, pose.position, qq)
            if not np.all(np.isfinite(sol)):
                return math.inf
            return float(np.sum(np.clip(arm.lower + m - sol, 0, None) + np.clip(sol - arm.upper + m, 0, None)))

        if arm.closed or arm.attached is not None:
            # Holding (or closing on) a block, the gripper is no longer symmetric: turning it
            # half a turn would swing a block held off-centre (an end grasp) to the other side
            # of the approach axis, away from where the reported EE says it is.
            return Pose(pose.position, tuple(float(v) for v in cands[arm.flipped]))  # type: ignore[arg-type]
        keep = violation(cands[arm.flipped])
        if keep > 1e-3 and violation(cands[not arm.flipped]) < keep * 0.5:
            if arm.released is not None:  # the open fingers are still around the block just let go
                self.safety_counts["wrist_flip_held"] = self.safety_counts.get("wrist_flip_held", 0) + 1
            else:
                arm.flipped = not arm.flipped
                self.safety_counts["wrist_flip"] = self.safety_counts.get("wrist_flip", 0) + 1
        return Pose(pose.position, tuple(float(v) for v in cands[arm.flipped]))  # type: ignore[arg-type]

    def _forget_released_when_clear(self, arm: _Arm) -> None:
        """Forget the block the gripper last opened on once the hand and fingers are all more
        than ``flip_release_clearance_m`` from it, or ``flip_release_hold_s`` after it opened."""
        if self.sim_time_s - arm.released_at <= self.params.flip_release_hold_s:
            bid = self._blocks[arm.released]
            d = self.params.flip_release_clearance_m
            for link in (HAND_LINK, *FINGER_JOINTS):
                if self._p.getClosestPoints(arm.body, bid, d, linkIndexA=link, physicsClientId=self._cid):
                    return
        arm.released = None

    def _violation(self, qs: dict[str, np.ndarray], clear_only: bool = False) -> float:
        """How far (m) joint configurations ``qs`` break the arm-arm and arm-table clearances; 0 = clear.

        The arm-arm part depends only on the two arms' joints and each arm-table part only on
        that arm's, so both are remembered per posture (the guard asks for the same postures
        several times a tick). ``clear_only``: the caller only asks whether the result is 0
        (<= 1e-9), so the cheap table parts go first and the first part over that returns at
        once (every part is >= 0, so the sum is over it too). Otherwise, and when all parts
        are clear, the parts are summed in the same order as always, so the value is the same.
        """
        memo = self._clear_memo
        if len(memo) > 4096:
            memo.clear()
        keys = {hand: np.asarray(q[:7], dtype=float).tobytes() for hand, q in qs.items()}
        prm = self.params
        if clear_only:
            for hand in qs:
                if self._table_part(hand, qs, keys) > 1e-9:
                    return 1.0
            if self._arms_part(qs, keys, first_over=True) > 1e-9:
                return 1.0
        bad = 0.0
        if prm.arm_min_distance_m > 0:
            bad += self._arms_part(qs, keys)
        for hand in qs:
            bad += self._table_part(hand, qs, keys)
        need_b = prm.arm_block_clearance_m
        if need_b > 0:  # the blocks move: not remembered
            p, kc = self._p, self._kin_cid
            for hand, q in qs.items():
                self._set_twin(self._arms[hand].twin, q)
                arm = self._arms[hand]
                for name, kb in self._kin_blocks.items():
                    if name == arm.grasped:
                        continue  # its own block (an attached block is also the grasped one)
                    pts = p.getClosestPoints(arm.twin, kb, need_b, physicsClientId=kc)
                    bad += max((need_b - c[8] for c in pts if 3 <= c[3] <= HAND_LINK), default=0.0)
        return max(bad, 0.0)

    def _table_part(self, hand: str, qs: dict[str, np.ndarray], keys: dict[str, bytes]) -> float:
        """Arm-table part of :meth:`_violation` for ``hand`` (remembered per posture)."""
        k = ("table", hand, keys[hand])
        part = self._clear_memo.get(k)
        if part is None:
            need_t = self.params.table_clearance_m
            # A link whose bounding box is above need_t cannot come within need_t of the
            # table top (z = 0; the table is below it), so when links 2 to the hand all are,
            # the query would find nothing. Box rows are links -1, 0, 1, ...
            if min(self._link_boxes(hand, qs, keys)[_TABLE_LOW_Z]) > need_t:
                self._clear_memo[k] = 0.0
                return 0.0
            twin = self._arms[hand].twin
            self._set_twin(twin, qs[hand])
            pts = self._p.getClosestPoints(twin, self._kin_table, need_t, physicsClientId=self._kin_cid)
            # Links 0-1 sit on the table by design; fingers may touch it (the EE box keeps them above).
            part = max((need_t - c[8] for c in pts if 2 <= c[3] <= HAND_LINK), default=0.0)
            self._clear_memo[k] = part
        return part

    def _arms_part(self, qs: dict[str, np.ndarray], keys: dict[str, bytes], first_over: bool = False) -> float:
        """Arm-arm part of :meth:`_violation` (remembered per pair of postures).

        pybullet's closest-point query between the two arms costs far more than a
        bounding-box read (`benchmarks/bench_guard.py`), so the links' boxes are read first:
        a link of one arm whose box is further than the clearance (plus 1 cm to spare) from a
        link's box of the other cannot come within the clearance of it, and the query would
        find nothing there. So only the pairs of links with boxes that close are queried, one
        pair at a time, and when there are none the part is 0. The points found and their
        distances are the same as those of the whole arms' query.

        ``first_over`` (the guard only asks whether the part is over 1e-9): the pairs go
        closest boxes first, with the pair that was over last time before them all, and the
        first pair over that returns its part at once; that part is not remembered (it is not
        the whole arms' value). When no pair is over it, every pair was queried, and the part
        (a max, whatever the order) is the usual one.
        """
        need = self.params.arm_min_distance_m
        if need <= 0:
            return 0.0
        k = ("arms", keys["left"], keys["right"])
        part = self._clear_memo.get(k)
        if part is not None:
            return part
        pairs = box_near(self._link_boxes("left", qs, keys), self._link_boxes("right", qs, keys), need + 0.01,
                         first_over)
        part = 0.0
        if pairs:
            if first_over and len(pairs) > 1:
                last = self._arms_last_over  # the guard's postures come in runs (its bisection)
                if last in pairs:
                    pairs.remove(last)
                    pairs.insert(0, last)
            p, kc = self._p, self._kin_cid
            for hand in ("left", "right"):
                self._set_twin(self._arms[hand].twin, qs[hand])
            tl, tr = self._arms["left"].twin, self._arms["right"].twin
            for i, j in pairs:  # box rows are links -1, 0, 1, ...
                pts = p.getClosestPoints(tl, tr, need, linkIndexA=i - 1, linkIndexB=j - 1, physicsClientId=kc)
                part = max(part, max((need - c[8] for c in pts), default=0.0))
                if first_over and part > 1e-9:
                    self._arms_last_over = [i, j]
                    return part
        self._clear_memo[k] = part
        return part

    def _fit_link_boxes(self, arm: _Arm) -> bool:
        """Give the C kinematics each link's collision mesh as a box in the frame of the joint that
        carries it, so :meth:`_link_boxes` needs neither the twin's joints set nor pybullet's boxes.

        The vertices come from pybullet (``getMeshData``, in the link's inertial frame), are put
        in the world at the twin's current posture and taken back into the joint's frame by the
        same kinematics. The links after joint 7 (the hand and the fingers, which the twin never
        moves) ride on the EE frame (turned with the hand, so their boxes fit as closely as the
        hand's own). Returns False, and the guard keeps pybullet's boxes, where the extension is
        not built or a link's mesh cannot be read.
        """
        p, kc, twin = self._p, self._kin_cid, arm.twin
        q0 = [s[0] for s in p.getJointStates(twin, ARM_JOINTS, physicsClientId=kc)]
        frames = joint_frames(q0, *arm.base_floats)
        rows: list = []
        for link in range(-1, self._n_links):
            if not p.getCollisionShapeData(twin, link, physicsClientId=kc):
                rows.append(None)  # no geometry: never near anything
                continue
            try:
                n, verts = p.getMeshData(twin, link, physicsClientId=kc)
            except Exception:  # noqa: BLE001 - an old pybullet without it: keep pybullet's boxes
                return False
            if n <= 0:
                return False
            if link < 0:
                com_p, com_q = p.getBasePositionAndOrientation(twin, physicsClientId=kc)
            else:
                st = p.getLinkState(twin, link, computeForwardKinematics=True, physicsClientId=kc)
                com_p, com_q = st[0], st[1]
            world = np.asarray(verts, dtype=float) @ quat_to_matrix(np.asarray(com_q, dtype=float)).T + com_p
            j = -1 if link < 0 else (link if link <= 6 else 7)
            fp, fr = (arm.base_floats if j < 0 else frames[j])
            local = (world - np.asarray(fp)) @ np.asarray(fr).reshape(3, 3)  # R^T (w - t), row by row
            lo, hi = local.min(axis=0), local.max(axis=0)
            rows.append((float(j), *((lo + hi) / 2).tolist(), *((hi - lo) / 2).tolist()))
        return set_link_boxes(rows)

    def _link_boxes(self, hand: str, qs: dict[str, np.ndarray], keys: dict[str, bytes]) -> list[float]:
        """World bounding boxes of the kinematics twin's links at ``qs[hand]``, flat: 6 floats a
        box (lower corner, upper corner), links -1, 0, 1, ... in turn.

        From the Panda's own kinematics where :meth:`_fit_link_boxes` could set them up (boxes
        around the collision meshes grown by ``_LINK_BOX_PAD``; a link without geometry gets an empty
        box, far from every other),
        else pybullet's boxes of the twin's links. Both hold the links' geometry, and the guard
        only uses them to skip closest-point queries that could find nothing, so its answers are
        the same with either.
        """
        k = ("boxes", hand, keys[hand])
        boxes = self._clear_memo.get(k)
        if boxes is None and self._native_boxes:
            arm = self._arms[hand]
            boxes = self._clear_memo[k] = link_boxes([float(v) for v in qs[hand][:7]], *arm.base_floats,
                                                     _LINK_BOX_PAD)
        if boxes is None:
            twin = self._arms[hand].twin
            self._set_twin(twin, qs[hand])
            aabb, kc = self._p.getAABB, self._kin_cid
            boxes = []
            for link in range(-1, self._n_links):
                lo, hi = aabb(twin, link, physicsClientId=kc)
                boxes += lo
                boxes += hi
            self._clear_memo[k] = boxes
        return boxes

    def _keep_clear(self, previous: dict[str, np.ndarray]) -> None:
        """Shorten the joint moves so the arms keep clear of each other and of the table."""
        new = {h: a.q_cmd.copy() for h, a in self._arms.items()}
        # Whether the move is clear is all that is needed unless the arms are too close
        # already (then the violation's value is compared); clear_only gives the same answer.
        if self._violation(new, clear_only=True) <= 1e-9:
            return
        self.safety_counts["clearance"] += 1
        old = previous
        v_old = self._violation(old)
        if v_old > 1e-9:
            # Already too close: accept the move only if it does not make things worse; else
            # let each arm make its own move if that alone does not (so one arm can back
            # away while the other holds, instead of both freezing for good).
            if self._violation(new) <= v_old:
                return
            keep = dict(old)
            for h in self._arms:
                trial = dict(keep)
                trial[h] = new[h]
                v = self._violation(trial)
                if v <= v_old:
                    keep, v_old = trial, v
                    continue
                # Its own move makes things worse: back the hand straight up and away from
                # the table and the other arm instead (a person would lift out too), so an
                # arm that got too close is never held there for good.
                out = self._way_out(h, keep, lambda v, v_old=v_old: v < v_old)
                if out is not None:
                    keep, v_old = out
            for h, a in self._arms.items():
                a.q_cmd = keep[h].copy()
            return
        lo, hi = 0.0, 1.0
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            if self._violation({h: old[h] + mid * (new[h] - old[h]) for h in new}, clear_only=True) <= 1e-9:
                lo = mid
            else:
                hi = mid
        if lo > 1e-3:
            for h, a in self._arms.items():
                a.q_cmd = old[h] + lo * (new[h] - old[h])
            return
        # The joint move of both together is blocked right away: let each arm alone go as far
        # as it can with the other held (one of them is usually moving away).
        keep = dict(old)
        for h in self._arms:
            lo_h, hi_h = 0.0, 1.0
            for _ in range(6):
                mid = 0.5 * (lo_h + hi_h)
                trial = dict(keep)
                trial[h] = old[h] + mid * (new[h] - old[h])
                if self._violation(trial, clear_only=True) <= 1e-9:
                    lo_h = mid
                else:
                    hi_h = mid
            keep[h] = old[h] + lo_h * (new[h] - old[h])
            if lo_h < 1e-3:
                # Stuck against the table or the other arm (the way to the target leads
                # through it): back up and away instead, if that stays clear; if lifting
                # the hand does not clear it, raise the shoulder, or fold toward home.
                out = self._way_out(h, keep, lambda v: v <= 1e-9)
                if out is not None:
                    keep = out[0]
        for h, a in self._arms.items():
            a.q_cmd = keep[h].copy()

    def _way_out(self, hand: str, keep: dict[str, np.ndarray],
                 accept: Callable[[float], bool]) -> tuple[dict[str, np.ndarray], float] | None:
        """The first of the guard's ways out for ``hand`` (lift the hand, raise the shoulder,
        step toward home) whose clearance violation ``accept`` takes, with that violation."""
        for cand in (self._escape(hand, keep), self._shoulder_up(hand, keep), self._toward_rest(hand, keep)):
            trial = {**keep, hand: cand}
            v = self._violation(trial)
            if accept(v):
                self.safety_counts["clearance_escape"] = self.safety_counts.get("clearance_escape", 0) + 1
                return trial, v
        return None

    def _shoulder_up(self, hand: str, qs: dict[str, np.ndarray]) -> np.ndarray:
        """Joints with the shoulder (joint 2) one joint-speed-limited step back toward upright:
        everything in front of the shoulder rises, an elbow resting on the table first."""
        q = qs[hand].copy()
        dq_max = self.params.max_joint_speed_rad_s * self._period
        q[1] -= float(np.clip(q[1], -dq_max, dq_max))
        return q

    def _toward_rest(self, hand: str, qs: dict[str, np.ndarray]) -> np.ndarray:
        """Joints one joint-speed-limited step from ``qs[hand]`` toward the home posture (elbow up):
        the way out when lifting the hand does not lift an elbow off the table or the other arm."""
        arm = self._arms[hand]
        q = qs[hand]
        rest = np.asarray(arm.ik_rest[:7], dtype=float)
        dq_max = self.params.max_joint_speed_rad_s * self._period
        return q + np.clip(rest - q, -dq_max, dq_max)

    def _escape(self, hand: str, qs: dict[str, np.ndarray]) -> np.ndarray:
        """Joints that move ``hand``'s EE 1.5 cm up and away from the other arm, same orientation."""
        arm = self._arms[hand]
        q = qs[hand]
        pos, quat = self._twin_pose(arm, q)
        other = self._arms["right" if hand == "left" else "left"]
        away = pos - other.base_pos
        away[2] = 0.0
        n = vnorm(away)
        step = np.array([0.0, 0.0, 0.015]) + (0.01 * away / n if n > 1e-6 else 0.0)
        sol, _r, _lim = self._solve_ik(arm, pos + step, quat, q, rest=self._rest_for(arm, pos))
        return sol

    def _set_twin(self, twin: int, q: np.ndarray, key: bytes | None = None) -> None:
        """Put the kinematics twin's arm joints at ``q`` (one call for all seven joints).

        The twin's joints are only ever set here, so a call with the joints it already has
        is skipped (the clearance and speed checks ask for the same posture several times).
        ``key``: ``q``'s key (its seven joints' bytes) where the caller has it already.
        """
        qa = np.asarray(q[:7], dtype=float)
        if key is None:
            key = qa.tobytes()
        if self._twin_q.get(twin) == key:
            return
        self._p.resetJointStatesMultiDof(twin, ARM_JOINTS, [[v] for v in qa.tolist()],
                                         physicsClientId=self._kin_cid)
        self._twin_q[twin] = key

    def _twin_pose(self, arm: _Arm, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EE position and quaternion for arm joints ``q``, from the kinematics-only twin
        (the physics is untouched)."""
        pos, quat = self._twin_ee(arm.twin, q)
        return np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)

    def _twin_ee(self, twin: int, q: np.ndarray) -> tuple[tuple, tuple]:
        """pybullet's EE link position and quaternion of kinematics twin ``twin`` at arm joints ``q``.

        The twin's base never moves and its fingers are never set, so the EE pose is a function
        of the seven joints alone: it is remembered per posture. The same postures come back
        within a tick (the EE-speed check after the guard) and across ticks (the DLS IK starts
        from the last command, which the EE-speed check has just looked up), and a lookup
        saves setting the twin's joints and pybullet's forward kinematics.
        """
        key = np.asarray(q[:7], dtype=float).tobytes()
        memo = self._ee_memo
        hit = memo.get((twin, key))
        if hit is None:
            if len(memo) > 4096:
                memo.clear()
            if self.params.ik_solver == "native":  # the Panda's own forward kinematics, no twin
                arm = self._arm_of_twin[twin]
                p_n, r_n = fk_floats([float(v) for v in q[:7]], *arm.base_floats)
                hit = memo[(twin, key)] = (tuple(p_n), tuple(quat_from_matrix(np.array(r_n).reshape(3, 3)).tolist()))
                return hit
            self._set_twin(twin, q, key)
            st = self._p.getLinkState(twin, EE_LINK, computeForwardKinematics=True, physicsClientId=self._kin_cid)
            hit = memo[(twin, key)] = (st[4], st[5])
        return hit

    def _limit_joint_step_by_ee_speed(self, arm: _Arm, q_new: np.ndarray) -> np.ndarray:
        """Shorten the joint move so that the EE, from where it is now, moves at most v * period.

        The Cartesian target is already rate limited, but when the target cannot be reached
        (joint limits, out of reach, a wrist turn about a distant point) the joint motion could
        still sweep the hand fast; this exact forward-kinematics check bounds that too.
        """
        js = self._p.getJointStates(arm.body, ARM_JOINTS, physicsClientId=self._cid)
        q_act = np.array([s[0] for s in js], dtype=float)
        dmax = self.params.max_ee_speed_m_s * self._period
        if self.params.ik_solver == "native":  # the position alone, from the Panda's own kinematics
            base = arm.base_floats

            def ee_at(q: np.ndarray) -> list[float]:
                return fk_floats(q[:7].tolist(), *base)[0]
        else:
            twin_ee = self._twin_ee

            def ee_at(q: np.ndarray) -> tuple:
                return twin_ee(arm.twin, q)[0]
        x0, y0, z0 = ee_at(q_act)

        def moved(q: np.ndarray) -> float:  # EE distance from where it is now
            x, y, z = ee_at(q)
            return math.sqrt((x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2)

        if moved(q_new) <= dmax:
            return q_new
        self.safety_counts["ee_speed_joint"] += 1
        step = q_new - q_act
        lo, hi = 0.0, 1.0
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            if moved(q_act + mid * step) <= dmax:
                lo = mid
            else:
                hi = mid
        return q_act + lo * step

    # ------------------------------------------------------------------ grasping
    def _finger_blocks(self, arm: _Arm, link: int) -> set[int]:
        pts = self._p.getContactPoints(bodyA=arm.body, linkIndexA=link, physicsClientId=self._cid)
        return {c[2] for c in pts if c[2] in self._block_names}

    def _detach(self, arm: _Arm) -> None:
        if arm.constraint is not None:
            with contextlib.suppress(Exception):
                self._p.removeConstraint(arm.constraint, physicsClientId=self._cid)
        arm.constraint = None
        arm.attached = None
        arm.lost_contact_steps = 0

    def _update_grasp(self, arm: _Arm) -> None:
        p, cid, prm = self._p, self._cid, self.params
        a = self._finger_blocks(arm, FINGER_JOINTS[0])
        b = self._finger_blocks(arm, FINGER_JOINTS[1])
        both = a & b
        touching = None
        if both:
            if arm.attached is not None and self._blocks[arm.attached] in both:
                touching = arm.attached
            else:
                touching = self._block_names[min(both)]
        if arm.attached is not None:
            bid = self._blocks[arm.attached]
            if bid in a or bid in b:
                arm.lost_contact_steps = 0
            else:
                arm.lost_contact_steps += 1
                if arm.lost_contact_steps >= 3:  # the block slipped out of the fingers
                    self._detach(arm)
        if arm.closed and prm.attach_on_grasp and arm.attached is None and touching is not None:
            bid = self._blocks[touching]
            hs = p.getLinkState(arm.body, HAND_LINK, computeForwardKinematics=True, physicsClientId=cid)
            bp, bq = p.getBasePositionAndOrientation(bid, physicsClientId=cid)
            inv_p, inv_q = p.invertTransform(hs[4], hs[5])
            rel_p, rel_q = p.multiplyTransforms(inv_p, inv_q, bp, bq)
            # JOINT_FIXED: child frame (block centre) pinned at rel pose in the hand link frame.
            hand_inertial = p.getDynamicsInfo(arm.body, HAND_LINK, physicsClientId=cid)
            # Constraint frames are given relative to the link's centre of mass (inertial frame).
            ip, iq = hand_inertial[3], hand_inertial[4]
            inv_ip, inv_iq = p.invertTransform(ip, iq)
            parent_p, parent_q = p.multiplyTransforms(inv_ip, inv_iq, rel_p, rel_q)
            cons = p.createConstraint(arm.body, HAND_LINK, bid, -1, p.JOINT_FIXED, [0, 0, 0],
                                      parent_p, [0, 0, 0], parent_q, [0, 0, 0, 1], physicsClientId=cid)
            p.changeConstraint(cons, maxForce=prm.attach_max_force_n, physicsClientId=cid)
            arm.constraint = cons
            arm.attached = touching
            arm.lost_contact_steps = 0
        if arm.attached is not None:
            arm.grasped = arm.attached
        else:
            arm.grasped = touching

    def step(self, dt_s: float) -> None:
        p = self._require()
        n = int(round(float(dt_s) * self.params.physics_hz))
        for _ in range(n):
            p.stepSimulation(physicsClientId=self._cid)
        self.sim_time_s += n / self.params.physics_hz
        for arm in self._arms.values():
            self._update_grasp(arm)

    # ------------------------------------------------------------------ sensing
    def observe(self) -> RobotObservation:
        p = self._require()
        cid = self._cid
        ee, width, joints, grasped = {}, {}, {}, {}
        for hand, arm in self._arms.items():
            st = p.getLinkState(arm.body, EE_LINK, computeForwardKinematics=True, physicsClientId=cid)
            q_ee = np.asarray(st[5], dtype=float)
            if arm.flipped:  # report the representative the caller commanded
                q_ee = quat_multiply(q_ee, _FLIP)
            ee[hand] = Pose(tuple(float(v) for v in st[4]), tuple(float(v) for v in q_ee))  # type: ignore[arg-type]
            js = p.getJointStates(arm.body, [*ARM_JOINTS, *FINGER_JOINTS], physicsClientId=cid)
            joints[hand] = [float(s[0]) for s in js[:7]]
            width[hand] = float(js[7][0] + js[8][0])
            grasped[hand] = arm.grasped
        blocks = {}
        for name, bid in self._blocks.items():
            bp, bq = p.getBasePositionAndOrientation(bid, physicsClientId=cid)
            blocks[name] = Pose(bp, bq)  # pybullet gives tuples of Python floats
        return RobotObservation(ee=ee, gripper_width_m=width, joints=joints, grasped=grasped, blocks=blocks,
                                ee_choice=dict(self._ee_choice))

    def joint_limits(self, hand: str) -> tuple[np.ndarray, np.ndarray]:
        """URDF position limits of the seven arm joints of ``hand``."""
        self._require()
        arm = self._arms[hand]
        return arm.lower.copy(), arm.upper.copy()

    def render(self, width: int = 640, height: int = 480) -> Any:
        """An RGB image (height, width, 3) from the render camera. The arms have their visual
        meshes in a session that records a video or with ``draw_arms``; otherwise pybullet draws
        their collision meshes."""
        p = self._require()
        prm = self.params
        view = p.computeViewMatrix(list(prm.camera_eye_m), list(prm.camera_target_m), [0, 0, 1],
                                   physicsClientId=self._cid)
        proj = p.computeProjectionMatrixFOV(prm.camera_fov_deg, width / height, 0.05, 5.0, physicsClientId=self._cid)
        img = p.getCameraImage(int(width), int(height), view, proj, renderer=p.ER_TINY_RENDERER,
                               physicsClientId=self._cid)
        rgba = np.asarray(img[2], dtype=np.uint8).reshape(int(height), int(width), 4)
        return np.ascontiguousarray(rgba[:, :, :3])

    # ------------------------------------------------------------------ for simulated sensors
    @property
    def physics_client(self) -> int:
        """pybullet client id of the simulation (for simulated cameras rendering the same scene)."""
        self._require()
        assert self._cid is not None
        return self._cid

    @property
    def block_body_ids(self) -> dict[str, int]:
        """Block name -> pybullet body id (segmentation masks of simulated cameras use body ids)."""
        self._require()
        return dict(self._blocks)
