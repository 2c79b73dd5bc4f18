"""The rerun digital twin: what it sends to the recording, and that a session's recording loads."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from subta.contracts import RobotObservation, SessionContext, TrackedBlock, WorldState
from subta.geometry import Pose
from subta.tasks.library import TaskLibrary

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "plugins"))
rr = pytest.importorskip("rerun")
from subta_twin.rerun_twin import RerunParams, RerunTwin  # noqa: E402


class FakeRecording:
    """Records what the twin sends instead of writing a file."""

    def __init__(self, *args, **kwargs):
        self.logs: list[tuple[int, str, tuple]] = []  # (tick, path, archetypes)
        self.columns: list[tuple[str, list, object]] = []  # (path, ticks, columns)
        self.tick = None

    def save(self, path):
        pass

    def set_time(self, timeline, **kw):
        if timeline == "tick":
            self.tick = kw["sequence"]

    def log(self, path, *archetypes, static=False):
        self.logs.append((self.tick, path, archetypes))

    def send_columns(self, path, indexes, columns):
        ticks = indexes[0].as_arrow_array().to_pylist()
        self.columns.append((path, ticks, columns))

    def flush(self):
        pass

    def disconnect(self):
        pass


def _world(tick: int, blocks: dict[str, Pose], width: float, plan=None) -> WorldState:
    ee = {h: Pose((0.1 * tick, 0.4, 0.2), (1.0, 0.0, 0.0, 0.0)) for h in ("left", "right")}
    robot = RobotObservation(ee=ee, gripper_width_m={"left": width, "right": 0.08}, joints={}, grasped={})
    return WorldState(tick=tick, t_s=0.05 * tick, robot=robot, blocks={n: TrackedBlock(p) for n, p in blocks.items()},
                      plan=plan, behaviors={"left": {"state": "free"}, "right": {"state": "grasp_object"}})


def test_the_twin_sends_every_value_and_logs_whole_boxes_only_when_they_may_have_changed(monkeypatch, tmp_path):
    monkeypatch.setattr(rr, "RecordingStream", FakeRecording)
    task = TaskLibrary().get("arch")
    twin = RerunTwin(RerunParams(series_batch_ticks=4))
    blocks = {"b0": Pose((0.0, 0.3, 0.015)), "b1": Pose((0.2, 0.3, 0.015))}
    target = {"next_target_pose": [0.0, 0.6, 0.075, 0.0, 0.0, 0.0, 1.0], "next_goal_node": "leg_left", "distance": 6.0}
    worlds = [_world(0, blocks, 0.08, target)]
    worlds += [_world(k, blocks, 0.08 - 0.0001 * k, target) for k in range(1, 5)]  # fingers closing 0.1 mm a tick
    worlds += [_world(5, {**blocks, "b2": Pose((0.4, 0.3, 0.015))}, 0.06, None)]  # a block more; no target
    worlds += [_world(6, {**blocks, "b2": Pose((0.4, 0.3, 0.015))}, 0.06, {**target, "next_goal_node": "leg_left"})]
    ctx = SessionContext(task=task, mode="m3", seed=0, rate_hz=20.0, retarget=None, output_dir=tmp_path)
    twin.on_start(ctx, worlds[0])
    rec = twin.rec
    for w in worlds[1:]:
        twin.on_tick(w)
    twin.on_end(worlds[-1], {"success": False})

    def at(path):
        return [(t, a) for t, p, a in rec.logs if p == path]

    # blocks: whole at the start and when a block was added, moving parts only otherwise
    whole = [t for t, a in at("world/blocks") if a[0].half_sizes is not None]
    assert whole == [0, 5] and len(at("world/blocks")) == 7
    # the target: whole when first shown, cleared when there is none, whole again after the clear
    kinds = [("clear" if type(a[0]).__name__ == "Clear" else "whole" if a[0].half_sizes is not None else "part")
             for _t, a in at("world/target")]
    assert kinds == ["whole", "part", "part", "part", "part", "clear", "whole"]
    # fingers: only when the width moved by more than 0.5 mm (0.4 mm by tick 4; 20 mm at tick 5)
    assert [t for t, _a in at("world/ee/left/fingers")] == [0, 5]
    # every tick's value of every series reached the recording, in order, in batches
    sent: dict[str, list] = {}
    for path, ticks, _cols in rec.columns:
        sent.setdefault(path, []).extend(ticks)
    assert sent["gripper/left/width_m"] == list(range(7))
    assert sent["behavior/right"] == list(range(7))
    assert sent["plan/ged"] == [0, 1, 2, 3, 4, 6]
    assert len([c for c in rec.columns if c[0] == "gripper/left/width_m"]) == 2  # ticks 0-3, then 4-6 at the end


@pytest.mark.skipif(shutil.which("rerun") is None and not (Path(sys.executable).parent / "rerun").exists(),
                    reason="the rerun CLI is not installed")
def test_a_sessions_recording_loads(tmp_path):
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    rc = load_config(ROOT / "configs" / "default.yaml", ["timeout_s=3"], {"output": str(tmp_path / "s")})
    run_session(rc, get_manager())
    rrd = tmp_path / "s" / "twin.rrd"
    assert rrd.stat().st_size > 10_000
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    r = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
