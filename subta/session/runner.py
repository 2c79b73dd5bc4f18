"""The session loop: a fixed-rate loop on a simulated clock.

Order within a tick (the kernel owns it, components never call each other):
operator -> retarget -> tracker -> intention -> planner -> behaviors -> robot -> observers.
The operator sees the blocks tracked at the end of the previous tick, as a person
sees the digital twin a frame late.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from subta.config.loader import ResolvedConfig, resolve_components
from subta.contracts import HANDS, RobotCommand, SessionContext, WorldState
from subta.geometry import Pose, quat_angle_deg, vnorm
from subta.metrics import box_angle_deg, placement_metrics
from subta.session.recorder import Recorder
from subta.session.retarget import Retarget
from subta.tasks.library import TaskLibrary

__all__ = ["Session", "SessionResult", "run_session"]

SETTLE_S = 1.0  # after the operator says done, let blocks come to rest before scoring
MOVED_M = 0.02  # a released block counts as placed once it is this far from where it started
OFF_TABLE_Z_M = -0.02  # a block whose centre ends below the table top (z = 0) fell off: lost, not placed
KNOCK_SETTLE_S = 0.75  # a released block is "at rest" this long after the hand let go


@dataclass
class SessionResult:
    output_dir: Path
    metrics: dict
    reason: str
    ticks: int
    wall_s: float
    events: int
    safety: dict = field(default_factory=dict)


class Session:
    def __init__(self, rc: ResolvedConfig, manager: Any, output_dir: Path | None = None,
                 operator_override: Any = None):
        self.rc = rc
        self.cfg = rc.config
        self.manager = manager
        self.comps = resolve_components(rc, manager)
        lib = TaskLibrary(dirs=[Path(d) for d in self.cfg.tasks_dirs] + manager.task_dirs())
        self.task = lib.get(self.cfg.task)
        out = output_dir or Path(self.cfg.output.format(task=self.cfg.task, mode=self.cfg.mode, seed=self.cfg.seed))
        self.out = Path(out)
        self.retarget = Retarget(self.cfg.retarget)
        self.ctx = SessionContext(task=self.task, mode=self.cfg.mode, seed=self.cfg.seed, rate_hz=self.cfg.rate_hz,
                                  retarget=self.retarget, output_dir=self.out, config=self.cfg)
        self.built = {k: comp.build(params) for k, (comp, params) in self.comps.items()}
        if operator_override is not None:
            self.built["operator"] = operator_override

    def run(self, progress: Callable[[float, float, dict], None] | None = None) -> SessionResult:
        cfg, ctx = self.cfg, self.ctx
        self.out.mkdir(parents=True, exist_ok=True)
        # A folder shows the metrics of the run its log is from: an earlier run's go (a run cut
        # off now leaves none, which is how `subta study --resume` knows to run it again).
        (self.out / "metrics.json").unlink(missing_ok=True)
        (self.out / "config.json").write_text(json.dumps(self.cfg.model_dump(mode="json"), indent=2))
        robot = self.built["robot"]
        operator = self.built["operator"]
        tracker = self.built["tracker"]
        intention = self.built.get("intention")
        planner = self.built.get("planner")
        behaviors = self.built.get("behaviors")
        observers = [v for k, v in self.built.items() if k.startswith("observers.")]
        hook = self.manager.hook
        dt = 1.0 / cfg.rate_hz
        obs = robot.connect(ctx)
        ctx.robot = robot
        block_names = sorted(obs.blocks)
        initial = dict(obs.blocks)
        rec = Recorder(self.out, block_names, rows_per_part=max(1, int(round(cfg.rate_hz))))
        video = _VideoWriter(self.out / "session.mp4", cfg.rate_hz) if cfg.video else None
        world = WorldState(tick=0, t_s=0.0, robot=obs)
        for comp in (intention, planner, behaviors):
            if comp is not None and hasattr(comp, "reset"):
                comp.reset(ctx)
        tracker.reset(ctx)
        world.blocks = tracker.update(world)
        operator.reset(ctx, world)

        def emit(event: dict) -> None:
            event = {"tick": world.tick, "t_s": round(world.t_s, 4), **event}
            rec.event(event)
            notify("on_event", world, event)
            hook.subta_session_event(world=world, event=event)

        def notify(method: str, *args: Any) -> None:
            # A failing observer is reported and switched off; the session and its log go on.
            for o in list(observers):
                try:
                    getattr(o, method)(*args)
                except Exception as exc:  # noqa: BLE001 - third-party observers must not end a session
                    observers.remove(o)
                    emit({"type": "observer_error", "observer": type(o).__name__, "during": method,
                          "error": f"{type(exc).__name__}: {exc}"})

        notify("on_start", ctx, world)
        hook.subta_session_start(ctx=ctx, world=world)

        emit({"type": "session_start", "task": self.task.name, "mode": cfg.mode, "seed": cfg.seed})
        first_release: dict[str, float] = {}
        held = {h: None for h in HANDS}
        # Knocked blocks: a block at rest that moves while no hand holds it.
        rest: dict[str, Pose | None] = dict(initial)
        free_since: dict[str, float] = {b: 0.0 for b in block_names}
        knocked: list[dict] = []
        plan_not_exact = 0  # ticks whose plan a search budget stopped (not exact)
        reason = "timeout"
        done_at: float | None = None
        n_ticks = int(math.ceil(cfg.timeout_s * cfg.rate_hz))
        wall0 = time.perf_counter()
        tick = 0
        n_op_events = 0
        try:
            for tick in range(1, n_ticks + 1):
                t = tick * dt
                prev = world
                # The operator sees what the twin showed at the end of the last tick: blocks,
                # robot, intention, plan and each hand's support state and highlights.
                world = WorldState(tick=tick, t_s=t, robot=prev.robot, blocks=prev.blocks,
                                   intention=prev.intention, plan=prev.plan,
                                   behaviors={h: prev.behaviors[h] for h in HANDS if h in prev.behaviors})
                op = operator.act(world)
                world.operator = op
                # What the simulated person noticed and decided (retries, repairs, ...), if the
                # operator reports it, goes into the event log beside the world's events.
                op_events = getattr(operator, "events", None)
                if isinstance(op_events, list) and len(op_events) > n_op_events:
                    for ev in op_events[n_op_events:]:
                        emit({"type": "operator", **{k: v for k, v in ev.items() if k not in ("type", "t_s")}})
                    n_op_events = len(op_events)
                cmd = RobotCommand(
                    ee_target={h: self.retarget.hand_to_ee(op.hands[h].pose) for h in HANDS},
                    gripper_closed={h: op.hands[h].grip >= 0.5 for h in HANDS},
                )
                world.blocks = tracker.update(world)
                if intention is not None:
                    world.intention = intention.estimate(world)
                if planner is not None:
                    world.plan = planner.plan(world)
                    if isinstance(world.plan, dict) and world.plan.get("exact") is False:
                        plan_not_exact += 1
                if behaviors is not None:
                    cmd = behaviors.adjust(world, cmd)
                    for ev in world.behaviors.pop("events", []):
                        emit(ev)
                world.command = cmd
                robot.command(cmd)
                robot.step(dt)
                world.robot = robot.observe()
                for h in HANDS:
                    now = world.robot.grasped.get(h)
                    if now != held[h]:
                        if held[h] is not None:
                            emit({"type": "release" if not cmd.gripper_closed[h] else "slip", "hand": h,
                                  "block": held[h]})
                            first_release.setdefault(held[h], t)
                        if now is not None:
                            emit({"type": "grasp", "hand": h, "block": now})
                        held[h] = now
                holding = {b for b in world.robot.grasped.values() if b}
                for b, pose in world.robot.blocks.items():
                    if b in holding:
                        rest[b] = None
                        free_since[b] = t
                    elif rest.get(b) is None:
                        if t - free_since.get(b, 0.0) >= KNOCK_SETTLE_S:
                            rest[b] = pose
                    else:
                        ref = rest[b]
                        moved = vnorm(pose.p - ref.p)  # np.linalg.norm, bit for bit
                        # box_angle_deg <= the plain quaternion angle (the identity is one
                        # of the box's symmetries), so the cheap test settles most ticks.
                        if moved > MOVED_M or (quat_angle_deg(pose.q, ref.q) > 10.0
                                               and box_angle_deg(pose, ref) > 10.0):
                            knocked.append({"block": b, "t_s": round(t, 3)})
                            emit({"type": "knocked", "block": b, "moved_m": round(moved, 4)})
                            rest[b] = None
                            free_since[b] = t
                rec.tick(world)
                notify("on_tick", world)
                hook.subta_session_tick(world=world)
                if video is not None and tick % max(1, int(round(cfg.rate_hz / video.fps))) == 0:
                    video.add(robot.render())
                if op.done and done_at is None:
                    done_at = t
                    emit({"type": "operator_done"})
                if done_at is not None and t - done_at >= SETTLE_S:
                    reason = "operator_done"
                    break
                if progress is not None:
                    progress(t, cfg.timeout_s, {"placed": len(first_release)})
                if cfg.realtime:
                    lag = wall0 + t - time.perf_counter()
                    if lag > 0:
                        time.sleep(lag)
        except KeyboardInterrupt:
            reason = "interrupted"
        finally:
            final = world.robot.blocks if world.robot else {}
            placed = _placed_blocks(final, initial, first_release, world.robot)
            goals = [(g.name, g.poses) for g in self.task.goals]
            m = placement_metrics(placed, goals, cfg.metrics.pos_tol_m, cfg.metrics.ori_tol_deg, self.task.size_m)
            metrics = {"task": self.task.name, "mode": cfg.mode, "seed": cfg.seed, "end_reason": reason,
                       "time_s": round(world.t_s, 4), **m.as_dict()}
            if reason != "operator_done":
                metrics["success"] = False
            metrics["knocked"] = knocked
            metrics["lost_blocks"] = sorted(n for n, bp in final.items() if float(bp.p[2]) < OFF_TABLE_Z_M)
            safety = dict(getattr(robot, "safety_counts", {}) or {})
            metrics["safety_clips"] = safety
            if plan_not_exact:  # a search budget stopped the planner (large tasks; docs/planner.md)
                metrics["plan_not_exact_ticks"] = plan_not_exact
            emit({"type": "session_end", "reason": reason, "success": metrics["success"]})
            rec.close()
            (self.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
            notify("on_end", world, metrics)
            hook.subta_session_end(world=world, summary=metrics)
            if video is not None:
                video.close()
                if video.frames == 0:
                    print(f"warning: --video: the robot backend '{cfg.robot.type}' has no camera (render() gave no "
                          "image), so no session.mp4 was written", file=sys.stderr)
            for comp in (tracker, intention, planner, behaviors, operator):
                close = getattr(comp, "close", None)
                if callable(close):
                    close()
            robot.close()
        return SessionResult(self.out, metrics, reason, tick, time.perf_counter() - wall0, rec.n_events, safety)


def _placed_blocks(final: dict[str, Pose], initial: dict[str, Pose], first_release: dict[str, float],
                   robot_obs: Any) -> list[tuple[str, Pose]]:
    held = set((robot_obs.grasped or {}).values()) if robot_obs is not None else set()
    out = []
    for name, _t in sorted(first_release.items(), key=lambda kv: kv[1]):
        if name in held or name not in final or float(final[name].p[2]) < OFF_TABLE_Z_M:
            continue  # still held, or fell off the table (counted in `lost_blocks`, not placed)
        moved = np.linalg.norm(final[name].p - initial[name].p) > MOVED_M or \
            box_angle_deg(final[name], initial[name]) > 10.0
        if moved:
            out.append((name, final[name]))
    return out


class _VideoWriter:
    fps = 10.0

    def __init__(self, path: Path, rate_hz: float):
        self.path = path
        self.fps = min(10.0, rate_hz)
        self._w = None
        self.frames = 0

    def add(self, frame: Any) -> None:
        if frame is None:
            return
        import cv2

        if self._w is None:
            h, w = frame.shape[:2]
            self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
        self._w.write(cv2.cvtColor(np.asarray(frame, dtype=np.uint8), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.release()


def run_session(rc: ResolvedConfig, manager: Any, output_dir: Path | None = None, progress=None,
                operator_override: Any = None) -> SessionResult:
    return Session(rc, manager, output_dir, operator_override).run(progress)
