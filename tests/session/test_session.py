"""Closed-loop sessions: determinism, Ctrl-C, safety under random input, replay, outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from subta.config.loader import load_config  # noqa: E402
from subta.contracts import HANDS, HandInput, Operator, OperatorOutput  # noqa: E402
from subta.geometry import Pose, quat_from_rpy  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.recorder import read_events, read_log  # noqa: E402
from subta.session.runner import run_session  # noqa: E402


def _rc(tmp_path, *sets, task="arch", timeout=6.0):
    return load_config(None, list(sets), {"task": task, "timeout_s": timeout, "output": str(tmp_path / "out")})


class RandomOperator(Operator):
    """Wild input: jumps of up to a metre, random orientations and grips, every tick."""

    def __init__(self, seed, stop_at=None):
        self.rng = np.random.default_rng(seed)
        self.stop_at = stop_at
        self.n = 0

    def reset(self, ctx, first):
        pass

    def act(self, world):
        self.n += 1
        if self.stop_at is not None and self.n >= self.stop_at:
            raise KeyboardInterrupt
        hands = {}
        for h in HANDS:
            p = self.rng.uniform([-1.2, -0.5, -0.3], [1.2, 1.5, 1.2])
            q = quat_from_rpy(*self.rng.uniform(-np.pi, np.pi, 3))
            hands[h] = HandInput(Pose(tuple(p), tuple(q)), float(self.rng.random()))
        return OperatorOutput(hands, {h: "idle" for h in HANDS}, "arch")


def _ee_speeds(table, rate_hz):
    df = table.to_pandas()
    out = []
    for h in HANDS:
        p = df[[f"{h}.ee.x", f"{h}.ee.y", f"{h}.ee.z"]].to_numpy()
        out.append(np.linalg.norm(np.diff(p, axis=0), axis=1) * rate_hz)
    return np.concatenate(out)


def test_session_writes_every_output(tmp_path):
    res = run_session(_rc(tmp_path, timeout=4.0), get_manager())
    out = res.output_dir
    for f in ("config.json", "events.jsonl", "metrics.json"):
        assert (out / f).exists()
    m = json.loads((out / "metrics.json").read_text())
    for k in ("success", "progress", "time_s", "pos_err_m", "ori_err_deg"):
        assert k in m
    table = read_log(out)
    assert table.num_rows == res.ticks
    cols = set(table.column_names)
    for c in ("left.hand.x", "right.grip", "left.ee_cmd.qw", "right.ee.z", "left.label", "task_label",
              "block.b0.x", "tracked.b2.qw", "left.gripper_width_m"):
        assert c in cols
    assert read_events(out)[0]["type"] == "session_start"


def test_same_config_and_seed_give_identical_logs(tmp_path):
    a = run_session(_rc(tmp_path / "a", timeout=5.0), get_manager())
    b = run_session(_rc(tmp_path / "b", timeout=5.0), get_manager())
    ta, tb = read_log(a.output_dir), read_log(b.output_dir)
    assert ta.equals(tb)
    c = run_session(_rc(tmp_path / "c", "seed=1", timeout=5.0), get_manager())
    assert not read_log(c.output_dir).equals(ta)
    # the earlier IK too (robot.ik_solver=dls, on pybullet's kinematics; native is the default):
    # its own session, the same on a second run
    n1 = run_session(_rc(tmp_path / "n1", "robot.ik_solver=dls", timeout=5.0), get_manager())
    n2 = run_session(_rc(tmp_path / "n2", "robot.ik_solver=dls", timeout=5.0), get_manager())
    assert read_log(n1.output_dir).equals(read_log(n2.output_dir))


@pytest.mark.parametrize("mode_sets", [("mode=m1",), ("mode=m2", "behaviors.type=snap"),
                                       ("mode=m1", "robot.ik_solver=dls")])
def test_speed_limit_holds_under_random_operator_input(tmp_path, mode_sets):
    rc = _rc(tmp_path, *mode_sets, "robot.max_ee_speed_m_s=0.4", timeout=8.0)
    res = run_session(rc, get_manager(), operator_override=RandomOperator(3))
    speeds = _ee_speeds(read_log(res.output_dir), rc.config.rate_hz)
    assert speeds.max() <= 0.4 * 1.05 + 0.02
    df = read_log(res.output_dir).to_pandas()
    lo, hi = np.array(rc.config.robot.params().get("workspace_min_m", (-0.70, 0.05, 0.01))), \
        np.array(rc.config.robot.params().get("workspace_max_m", (0.70, 0.90, 0.70)))
    for h in HANDS:
        cmd = df[[f"{h}.ee_cmd.x", f"{h}.ee_cmd.y", f"{h}.ee_cmd.z"]].to_numpy()
        ee = df[[f"{h}.ee.x", f"{h}.ee.y", f"{h}.ee.z"]].to_numpy()
        assert ((cmd < lo) | (cmd > hi)).any()  # the operator asked for places outside the workspace...
        assert (ee >= lo - 0.01).all() and (ee <= hi + 0.01).all()  # ... and the EE stayed inside it
    assert res.safety["workspace"] > 0


def test_ctrl_c_still_writes_everything(tmp_path):
    rc = _rc(tmp_path, timeout=30.0)
    res = run_session(rc, get_manager(), operator_override=RandomOperator(0, stop_at=45))
    assert res.reason == "interrupted"
    m = json.loads((res.output_dir / "metrics.json").read_text())
    assert m["end_reason"] == "interrupted" and m["success"] is False
    assert read_log(res.output_dir).num_rows == 44
    assert read_events(res.output_dir)[-1]["type"] == "session_end"


def test_replay_reproduces_the_session(tmp_path):
    from subta.cli.main import main

    first = run_session(_rc(tmp_path, timeout=5.0), get_manager())
    assert main(["replay", str(first.output_dir), "--output", str(tmp_path / "re")]) == 0
    a, b = read_log(first.output_dir).to_pandas(), read_log(tmp_path / "re").to_pandas()
    n = min(len(a), len(b))
    cols = [c for c in a.columns if c.startswith(("block.", "left.ee.", "right.ee."))]
    assert np.allclose(a[cols].iloc[:n].to_numpy(), b[cols].iloc[:n].to_numpy(), atol=1e-9)


def test_replay_of_a_corrupt_recording(tmp_path, cli):
    first = run_session(_rc(tmp_path, timeout=2.0), get_manager())
    part = sorted((first.output_dir / "log").glob("part-*.parquet"))[0]
    part.write_bytes(b"not parquet")
    code, _, err = cli("replay", str(first.output_dir), "--output", str(tmp_path / "re"))
    assert code == 2 and "corrupt log part" in err and str(part) in err


def test_lifecycle_hooks_reach_a_plugin(tmp_path):
    """subta_session_start / tick / event / end are called on a registered plugin."""
    import types

    from subta.plugins import hookimpl
    from subta.plugins.manager import PluginManager

    calls = {"start": 0, "tick": 0, "event": [], "end": None}
    mod = types.ModuleType("counting_plugin")
    mod.subta_session_start = hookimpl(lambda ctx, world: calls.__setitem__("start", calls["start"] + 1))
    mod.subta_session_tick = hookimpl(lambda world: calls.__setitem__("tick", calls["tick"] + 1))
    mod.subta_session_event = hookimpl(lambda world, event: calls["event"].append(event["type"]))
    mod.subta_session_end = hookimpl(lambda world, summary: calls.__setitem__("end", summary))
    pm = PluginManager()
    pm.add(mod, name="counting", distribution="(test)")
    res = run_session(_rc(tmp_path, "mode=m1", timeout=1.0), pm)
    assert calls["start"] == 1 and calls["tick"] == res.ticks
    assert calls["event"][0] == "session_start" and calls["event"][-1] == "session_end"
    assert calls["end"]["end_reason"] == "timeout"


def test_operator_sees_last_ticks_support_state(tmp_path):
    """The operator acts on the twin of the previous tick: behavior states and the plan reach it."""
    seen = []

    class Watching(RandomOperator):
        def act(self, world):
            seen.append((world.tick, dict(world.behaviors)))
            return super().act(world)

    rc = _rc(tmp_path, "mode=m2", "behaviors.type=snap", timeout=1.0)
    run_session(rc, get_manager(), operator_override=Watching(1))
    assert seen[0][1] == {}  # nothing before the first tick
    assert all(set(b) == {"left", "right"} and "state" in b["left"] for _, b in seen[1:])


def test_a_session_removes_an_earlier_runs_metrics_when_it_starts(tmp_path):
    """A folder never shows an earlier run's metrics beside a later run's log (a run killed
    before its end leaves no metrics.json, which `subta study --resume` relies on)."""
    rc = _rc(tmp_path, timeout=30.0)
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text('{"end_reason": "operator_done", "stale": true}')
    seen = []

    class Looks(RandomOperator):
        def reset(self, ctx, first):
            seen.append((out / "metrics.json").exists())

    run_session(rc, get_manager(), operator_override=Looks(0, stop_at=5))
    assert seen == [False]
    assert "stale" not in json.loads((out / "metrics.json").read_text())
