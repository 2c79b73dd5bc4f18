"""The ground-truth tracker: noise, latency, dropout."""

from __future__ import annotations

import numpy as np
import pytest

from subta.contracts import RobotObservation, SessionContext, WorldState
from subta.geometry import Pose, quat_from_rpy, quat_multiply, vnorm
from subta_trackers.groundtruth import GroundTruthParams, GroundTruthTracker


def _world(blocks: dict[str, Pose]) -> WorldState:
    obs = RobotObservation(ee={}, gripper_width_m={}, joints={}, grasped={}, blocks=blocks)
    return WorldState(tick=0, t_s=0.0, robot=obs)


def _ctx(seed: int) -> SessionContext:
    return SessionContext(task=None, mode="m1", seed=seed, rate_hz=20.0, retarget=None)


def _reference(params: GroundTruthParams, seed: int, frames: list[dict[str, Pose]]) -> list[dict[str, Pose]]:
    """The tracker as it was written first: one block at a time, two draws each."""
    rng = np.random.default_rng([seed, 7001])
    queue: list[dict[str, Pose]] = []
    out_all = []
    for truth in frames:
        queue.append(dict(truth))
        queue = queue[-(params.latency_ticks + 1):]
        seen = queue[0]
        out = {}
        for name in sorted(seen):
            pose = seen[name]
            pos = pose.p + rng.normal(0.0, params.pos_noise_m, 3)
            rpy = np.radians(rng.normal(0.0, params.ori_noise_deg, 3))
            q = quat_multiply(quat_from_rpy(*rpy), pose.q)
            out[name] = Pose(tuple(pos), tuple(q / vnorm(q)))
        out_all.append(out)
    return out_all


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_batched_noise_equals_the_per_block_draws_bit_for_bit(latency):
    params = GroundTruthParams(pos_noise_m=0.002, ori_noise_deg=0.5, latency_ticks=latency)
    rng = np.random.default_rng(0)
    frames = []
    for t in range(12):
        n = 2 + t % 4  # blocks come and go: the batch follows the count
        frames.append({f"b{i}": Pose(tuple(rng.uniform(-0.3, 0.3, 3)), tuple(quat_from_rpy(*rng.uniform(-3, 3, 3))))
                       for i in range(n)})
    tr = GroundTruthTracker(params)
    tr.reset(_ctx(4))
    ref = _reference(params, 4, frames)
    for truth, want in zip(frames, ref, strict=True):
        got = tr.update(_world(truth))
        assert sorted(got) == sorted(want)
        for name, tb in got.items():
            assert tb.pose.position == want[name].position and tb.pose.quaternion == want[name].quaternion
            assert tb.confidence == 1.0 and not tb.stale


def test_noise_has_the_configured_spread_and_latency_delays_poses():
    params = GroundTruthParams(pos_noise_m=0.01, ori_noise_deg=0.0, latency_ticks=2)
    tr = GroundTruthTracker(params)
    tr.reset(_ctx(1))
    errs = []
    for t in range(400):
        truth = {"a": Pose((0.1 * (t % 2), 0.0, 0.0))}
        got = tr.update(_world(truth))
        if t >= 2:  # the pose reported now is the one of two ticks ago
            errs.append(got["a"].pose.p - np.array([0.1 * ((t - 2) % 2), 0.0, 0.0]))
    errs = np.array(errs)
    assert np.abs(errs.mean(axis=0)).max() < 0.003
    assert errs.std(axis=0) == pytest.approx([0.01] * 3, rel=0.15)


def test_dropout_keeps_the_last_pose_marked_stale():
    tr = GroundTruthTracker(GroundTruthParams(dropout=0.5))
    tr.reset(_ctx(2))
    stale = 0
    for _ in range(200):
        got = tr.update(_world({"a": Pose((0.0, 0.0, 0.0))}))
        stale += got["a"].stale
    assert 60 < stale < 140


def test_each_pose_says_when_it_was_measured():
    tr = GroundTruthTracker(GroundTruthParams(latency_ticks=2, dropout=0.3))
    tr.reset(_ctx(3))
    for tick in range(30):
        w = _world({"a": Pose((0.0, 0.0, 0.0)), "b": Pose((0.1, 0.0, 0.0))})
        w.tick, w.t_s = tick, tick * 0.05
        got = tr.update(w)
        for tb in got.values():
            if tb.stale:  # a dropped reading keeps the time of the pose it keeps
                assert tb.t_s is not None and tb.t_s <= max(0.0, (tick - 3) * 0.05) + 1e-9
            else:
                assert tb.t_s == max(0, tick - 2) * 0.05
