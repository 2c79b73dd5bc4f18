"""Tracker ``groundtruth``: simulator block poses with tracker-like noise, latency and dropout."""

from __future__ import annotations

from collections import deque

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import SessionContext, TrackedBlock, Tracker, WorldState
from subta.geometry import Pose, quat_from_rpy, quat_multiply, vnorm


class GroundTruthParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    pos_noise_m: float = Field(0.001, ge=0, description="Std of Gaussian position noise per axis.")
    ori_noise_deg: float = Field(0.3, ge=0, description="Std of Gaussian rotation noise per axis.")
    latency_ticks: int = Field(1, ge=0, description="Poses are this many ticks old when reported.")
    dropout: float = Field(0.0, ge=0, lt=1, description="Chance per block per tick that it is not seen "
                           "(its last pose is kept and marked stale).")


class GroundTruthTracker(Tracker):
    def __init__(self, params: GroundTruthParams):
        self.params = params

    def reset(self, ctx: SessionContext) -> None:
        self.rng = np.random.default_rng([ctx.seed, 7001])
        self.queue: deque = deque(maxlen=self.params.latency_ticks + 1)
        self.last: dict[str, TrackedBlock] = {}
        self._scales: dict[int, np.ndarray] = {}  # per block count: the noise scales of one tick's draws

    def update(self, world: WorldState) -> dict[str, TrackedBlock]:
        truth = world.robot.blocks if world.robot is not None else {}
        self.queue.append((float(world.t_s), dict(truth)))
        seen_t, seen = self.queue[0]
        out: dict[str, TrackedBlock] = {}
        p = self.params
        names = sorted(seen)
        if not p.dropout and names:
            # The same draws as the loop below makes (per block: 3 position, then 3 rotation
            # normals), in one call: the generator fills the rows in that order, and
            # 0 + scale * z is what each normal(0, scale) computes (the same bits).
            scale = self._scales.get(len(names))
            if scale is None:
                scale = self._scales[len(names)] = np.tile([p.pos_noise_m] * 3 + [p.ori_noise_deg] * 3, (len(names), 1))
            noise = self.rng.normal(0.0, scale)
            rpys = np.radians(noise[:, 3:])
            for k, name in enumerate(names):
                out[name] = _noisy(seen[name], noise[k, :3], rpys[k], seen_t)
        else:
            for name in names:
                if p.dropout and self.rng.random() < p.dropout and name in self.last:
                    prev = self.last[name]
                    out[name] = TrackedBlock(prev.pose, prev.confidence * 0.9, stale=True, t_s=prev.t_s)
                    continue
                dpos = self.rng.normal(0.0, p.pos_noise_m, 3)
                out[name] = _noisy(seen[name], dpos, np.radians(self.rng.normal(0.0, p.ori_noise_deg, 3)), seen_t)
        self.last = out
        return out


def _noisy(pose: Pose, dpos: np.ndarray, rpy: np.ndarray, t_s: float) -> TrackedBlock:
    """``pose`` moved by ``dpos`` and turned by the roll-pitch-yaw ``rpy`` (rad), measured at ``t_s``."""
    q = quat_multiply(quat_from_rpy(*rpy), pose.q)
    return TrackedBlock(Pose(tuple(pose.p + dpos), tuple(q / vnorm(q))), 1.0, t_s=t_s)
