"""What both vision trackers share: the rig, the frame source, gripper masks, stale bookkeeping."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from subta.contracts import SessionContext, TrackedBlock, Tracker, WorldState
from subta.errors import UserError
from subta.geometry import Pose
from subta_vision.cameras import CameraModel, default_rig, load_calibration
from subta_vision.markers import _natural
from subta_vision.params import VisionCommon

__all__ = ["VisionTracker", "gripper_boxes", "points_in_boxes"]


def gripper_boxes(robot_obs: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """Oriented boxes (4x4 world-from-box, half extents) around each Panda hand and its fingers.

    EE frame: z toward the fingertips, y the finger opening direction (see subta_sim.robot).
    """
    out = []
    if robot_obs is None:
        return out
    for hand, pose in robot_obs.ee.items():
        t = pose.matrix()
        w = float(robot_obs.gripper_width_m.get(hand, 0.08))
        # Fingers: outside the opening |y| >= w/2, 2 cm deep, from the tips (z=0) back to the hand.
        for sign in (-1.0, 1.0):
            b = np.eye(4)
            b[:3, 3] = [0.0, sign * (w / 2 + 0.0125), -0.025]
            out.append((t @ b, np.array([0.016, 0.0125, 0.032])))
        b = np.eye(4)
        b[:3, 3] = [0.0, 0.0, -0.10]  # the hand body and flange
        out.append((t @ b, np.array([0.045, 0.115, 0.05])))
    return out


def points_in_boxes(pts: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    inside = np.zeros(len(pts), dtype=bool)
    for t, half in boxes:
        d = pts - t[:3, 3]
        r2 = float(half @ half)
        near = np.flatnonzero(np.einsum("ni,ni->n", d, d) <= r2)  # bounding sphere first
        if len(near):
            inside[near] |= np.all(np.abs(d[near] @ t[:3, :3]) <= half, axis=1)
    return inside


class VisionTracker(Tracker):
    """Base: builds the cameras and (in simulation) the rendered source at reset."""

    params: VisionCommon

    def __init__(self, params: VisionCommon, source: Any = None):
        self.params = params
        self._source_override = source
        self.timing_s: list[float] = []  # tracker time per update with new frames (rendering excluded)
        self.cpu_s: list[float] = []  # the same in process CPU time (all threads; less hit by machine load)

    # --- setup ----------------------------------------------------------------------
    def cameras(self) -> list[CameraModel]:
        p = self.params
        if p.calibration:
            return load_calibration(p.calibration)
        if p.cameras:
            return list(p.cameras)
        return default_rig(p.width, p.height, p.fov_deg, p.camera_rate_hz)

    def reset(self, ctx: SessionContext) -> None:
        self.ctx = ctx
        self.size = tuple(float(v) for v in ctx.task.size_m)
        self.half = np.asarray(self.size) / 2
        self.cams = self.cameras()
        robot = ctx.robot
        if self._source_override is not None:
            self.source = self._source_override
        else:
            from subta_vision.sources import RenderScene, SimCameraSource

            if robot is None or not hasattr(robot, "physics_client"):
                kind = type(robot).__name__ if robot is not None else "none"
                raise UserError(f"the vision trackers render the pybullet scene, and this session's robot ({kind}) has "
                                "none", field="tracker.type",
                                hint="use robot.type=pybullet with a vision tracker, or tracker.type=groundtruth")
            color = tuple(ctx.task.spec.block.color_rgba[:3]) if hasattr(ctx.task, "spec") else (0.8, 0.62, 0.4)
            self.scene = RenderScene(robot.physics_client, robot.block_body_ids, self.size, self.params.markers,
                                     color, renderer=self.params.renderer)
            self.source = SimCameraSource(self.cams, self.scene, self.params.depth_noise, seed=int(ctx.seed))
        # Names (and, only for the first acquisition, where each named block starts) from the
        # robot's initial observation; on hardware the task's block count gives b0..b{n-1}.
        obs = robot.observe() if robot is not None else None
        names = sorted(obs.blocks, key=_natural) if obs is not None and obs.blocks else \
            [f"b{i}" for i in range(int(ctx.task.n_blocks))]
        self.names = names
        self.initial: dict[str, Pose] = dict(obs.blocks) if obs is not None else {}
        self.state: dict[str, TrackedBlock] = {}
        self.n_updates = 0
        self.prev_ee: dict[str, np.ndarray] = {}
        self.velocity: dict[str, np.ndarray] = {}  # per block, one update's motion (pointcloud keeps it)

    # --- per tick ---------------------------------------------------------------------
    def update(self, world: WorldState) -> dict[str, TrackedBlock]:
        frames = self.source.capture(world.t_s)
        if not frames:
            self._carry(world)
            return dict(self.state)
        t0, c0 = time.perf_counter(), time.process_time()
        seen = self.process(frames, world)
        self.timing_s.append(time.perf_counter() - t0)
        self.cpu_s.append(time.process_time() - c0)
        self.n_updates += 1
        return self._merge(seen)

    def _predict(self, world: WorldState) -> dict[str, np.ndarray]:
        """Where each block with a state should be now: moved with the hand that reports holding it
        (the robot's EE poses and grasp state, not block ground truth), else by its last velocity."""
        pred = {}
        ee = {h: pose.matrix() for h, pose in world.robot.ee.items()} if world.robot is not None else {}
        held = {b: h for h, b in (world.robot.grasped.items() if world.robot is not None else []) if b}
        for name, tb in self.state.items():
            t = tb.pose.matrix()
            h = held.get(name)
            if h is not None and h in self.prev_ee and h in ee:
                t = ee[h] @ np.linalg.inv(self.prev_ee[h]) @ t
            elif name in self.velocity and not tb.stale:
                t = self.velocity[name] @ t  # constant velocity (one update's motion)
            pred[name] = t
        self.prev_ee = ee
        return pred

    def _carry(self, world: WorldState) -> None:
        """Between camera frames: a block the robot reports holding moves with that hand."""
        if world.robot is None or not self.state:
            return
        ee = {h: pose.matrix() for h, pose in world.robot.ee.items()}
        for h, b in world.robot.grasped.items():
            if b and b in self.state and h in self.prev_ee and h in ee:
                tb = self.state[b]
                t = ee[h] @ np.linalg.inv(self.prev_ee[h]) @ tb.pose.matrix()
                self.state[b] = TrackedBlock(Pose.from_matrix(t[:3, :3], t[:3, 3]), tb.confidence, tb.stale)
        self.prev_ee = ee

    def process(self, frames: list, world: WorldState) -> dict[str, TrackedBlock]:
        raise NotImplementedError

    def _merge(self, seen: dict[str, TrackedBlock]) -> dict[str, TrackedBlock]:
        out = {}
        for name in self.names:
            if name in seen:
                out[name] = seen[name]
            elif name in self.state:
                prev = self.state[name]
                out[name] = TrackedBlock(prev.pose, prev.confidence * self.params.stale_decay, stale=True)
            elif name in self.initial:
                out[name] = TrackedBlock(self.initial[name], 0.0, stale=True)
        self.state = out
        return dict(out)

    def close(self) -> None:
        scene = getattr(self, "scene", None)
        if scene is not None:
            scene.close()
            self.scene = None
