"""Observer ``rerun``: the digital twin, logged with rerun.

It writes ``twin.rrd`` in the session's output folder (open it with ``rerun twin.rrd``)
or streams to a live viewer. Per frame it logs, batched (one call for all blocks):

* ``world/table`` (static), ``world/blocks`` (tracked poses, coloured by confidence),
* ``world/ee/<hand>`` end effectors with their gripper opening,
* ``world/target`` the planner's next target block as a red ghost at its target pose,
* ``world/surface`` the highlighted placement surface (M2/M3 snaps),
* ``scene_graph`` the current scene graph (rerun's graph view),
* ``behavior/<hand>``, ``intention/*``, ``plan/*`` as text and time series.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import HANDS, Observer, SessionContext, WorldState
from subta.scene.graph import SceneGraphParams, scene_graph

_STATES = ("free", "approach_object", "snap_to_object", "align_with_object", "grasp_object", "align_with_surface",
           "unsnap_surface", "approach_surface", "snap_to_surface", "release_object")


class RerunParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    file: str = Field("twin.rrd", description="Recording file, relative to the session's output folder.")
    live_url: str | None = Field(None, description="Stream to a running viewer instead (e.g. "
                                 "'rerun+http://127.0.0.1:9876/proxy'); the file is then not written.")
    every_n_ticks: int = Field(1, ge=1, description="Log every n-th tick (1: every tick).")
    graph_every_n_ticks: int = Field(10, ge=1, description="Log the scene graph every n-th logged tick.")
    series_batch_ticks: int = Field(
        20, ge=1, description="The time series (gripper widths, behavior states, intention, GED distance) are sent "
        "to the recording in one columnar call per series every this many logged ticks, and at the end (1: one "
        "call per value, as the blocks and poses are; a live viewer then shows them without the delay).")


class RerunTwin(Observer):
    def __init__(self, params: RerunParams):
        self.params = params
        self.rec: Any = None

    def on_start(self, ctx: SessionContext, world: WorldState) -> None:
        import rerun as rr

        self.rr = rr
        self.size = np.asarray(ctx.task.size_m, dtype=float)
        self.rec = rr.RecordingStream("subta", recording_id=f"{ctx.task.name}-{ctx.mode}-seed{ctx.seed}")
        if self.params.live_url:
            self.rec.connect_grpc(self.params.live_url)
        else:
            self.rec.save(str(ctx.output_dir / self.params.file))
        self.n = 0
        self._series: dict[str, tuple[str, list, list, list]] = {}  # path -> (kind, ticks, times, values)
        self._block_names: list[str] | None = None  # the blocks last logged whole
        self._fingers: dict[str, float] = {}  # hand -> the width last drawn
        self._target: str | None = None  # the target box's label as last logged whole; None: cleared / none
        self._surface = False  # whether a surface is shown (to clear when it goes)
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for h in HANDS:
            rec.log(f"world/ee/{h}", rr.TransformAxes3D(0.05), static=True)
        rec.log("world/table", rr.Boxes3D(centers=[[0.0, 0.45, -0.025]], half_sizes=[[0.8, 0.6, 0.025]],
                                          colors=[[150, 150, 150, 255]], fill_mode="solid"), static=True)
        rec.log("info", rr.TextDocument(f"task {ctx.task.name}, mode {ctx.mode}, seed {ctx.seed}"), static=True)
        self.on_tick(world)

    # Only what changes is logged each tick. A viewer shows every entity as its latest logged
    # components, so a partial update (``from_fields``) of the moving parts shows the same boxes
    # as logging them whole; the sizes, labels and fill are logged again whenever they may have
    # changed (other blocks seen, another target, after a clear). The fingers are logged when the
    # width changed by 0.5 mm (the width series has every tick's value), the axes once (static).

    def _blocks(self, world: WorldState) -> None:
        rr, rec = self.rr, self.rec
        names = sorted(world.blocks)
        if not names:
            return
        centers = np.array([world.blocks[n].pose.position for n in names], dtype=float)
        quats = np.array([world.blocks[n].pose.quaternion for n in names], dtype=float)
        colors = []
        highlight = {b.get("highlight_block") for b in (world.behaviors.get(h) or {} for h in HANDS)
                     if isinstance(b, dict)}
        for n in names:
            c = world.blocks[n].confidence
            if n in highlight:
                colors.append([80, 160, 255, 255])  # object highlight (Snap to Object)
            else:
                colors.append([int(205 * c + 50), int(158 * c + 50), int(102 * c + 50), 255])
        cols = np.array(colors, dtype=np.uint8)
        if names != self._block_names:
            rec.log("world/blocks", rr.Boxes3D(centers=centers, half_sizes=[self.size / 2] * len(names),
                                               quaternions=quats, colors=cols, labels=names, fill_mode="solid"))
            self._block_names = names
        else:
            rec.log("world/blocks", rr.Boxes3D.from_fields(centers=centers, quaternions=quats, colors=cols))

    def on_tick(self, world: WorldState) -> None:
        if self.rec is None or world.tick % self.params.every_n_ticks:
            return
        rr, rec = self.rr, self.rec
        rec.set_time("tick", sequence=world.tick)
        rec.set_time("session_time", duration=world.t_s)
        self._blocks(world)
        if world.robot is not None:
            for h in HANDS:
                ee = world.robot.ee[h]
                rec.log(f"world/ee/{h}", rr.Transform3D(translation=ee.position, quaternion=ee.quaternion))
                w = world.robot.gripper_width_m.get(h, 0.0)
                last = self._fingers.get(h)
                if last is None or abs(w - last) > 0.0005:
                    rec.log(f"world/ee/{h}/fingers", rr.Points3D([[0, -w / 2, 0], [0, w / 2, 0]], radii=0.006,
                                                                 colors=[[40, 40, 40]]))
                    self._fingers[h] = w
                self._put(world, f"gripper/{h}/width_m", "scalar", w)
        plan = world.plan if isinstance(world.plan, dict) else None
        if plan and plan.get("next_target_pose"):
            v = plan["next_target_pose"]
            label = str(plan.get("next_goal_node", ""))
            if label != self._target:
                rec.log("world/target", rr.Boxes3D(centers=[v[:3]], half_sizes=[self.size / 2], quaternions=[v[3:]],
                                                   colors=[[230, 30, 30, 110]], labels=[label], fill_mode="solid"))
                self._target = label
            else:
                rec.log("world/target", rr.Boxes3D.from_fields(centers=[v[:3]], quaternions=[v[3:]]))
        elif self._target is not None:
            rec.log("world/target", rr.Clear(recursive=False))
            self._target = None
        surfaces = []
        for h in HANDS:
            b = world.behaviors.get(h)
            if not isinstance(b, dict):
                continue
            state = b.get("state", "")
            self._put(world, f"behavior/{h}", "scalar", float(_STATES.index(state)) if state in _STATES else -1.0)
            plane = b.get("highlight_plane")
            if isinstance(plane, dict) and world.robot is not None:
                ee = world.robot.ee[h]
                surfaces.append([ee.position[0], ee.position[1], float(plane.get("z_m", 0.0)) + 0.001])
        if surfaces:
            rec.log("world/surface", rr.Boxes3D(centers=surfaces, half_sizes=[[0.1, 0.1, 0.001]] * len(surfaces),
                                                colors=[[60, 220, 120, 120]] * len(surfaces), fill_mode="solid"))
            self._surface = True
        elif self._surface:
            rec.log("world/surface", rr.Clear(recursive=False))
            self._surface = False
        intent = world.intention if isinstance(world.intention, dict) else None
        if intent:
            for task, prob in (intent.get("task") or {}).items():
                self._put(world, f"intention/task/{task}", "scalar", float(prob))
            for h in HANDS:
                a = intent.get(h) or {}
                if a.get("action"):
                    self._put(world, f"intention/{h}", "text", str(a["action"]))
        if plan and plan.get("distance") is not None:
            self._put(world, "plan/ged", "scalar", float(plan["distance"]))
        if self.n % self.params.graph_every_n_ticks == 0 and world.blocks:
            g = scene_graph({n: b.pose for n, b in world.blocks.items()}, tuple(self.size),
                            SceneGraphParams(table_z_m=0.0))
            nodes = list(g.nodes)
            rec.log("scene_graph", rr.GraphNodes(node_ids=nodes, labels=nodes),
                    rr.GraphEdges([(a, b) for a, b in g.edges], graph_type="directed"))
        self.n += 1
        if self.n % self.params.series_batch_ticks == 0:
            self._send_series()

    def _put(self, world: WorldState, path: str, kind: str, value: Any) -> None:
        """One value of a time series at this tick (sent with the others by _send_series)."""
        if self.params.series_batch_ticks <= 1:
            self.rec.log(path, self.rr.Scalars(value) if kind == "scalar" else self.rr.TextLog(value))
            return
        entry = self._series.get(path)
        if entry is None:
            entry = self._series[path] = (kind, [], [], [])
        entry[1].append(world.tick)
        entry[2].append(world.t_s)
        entry[3].append(value)

    def _send_series(self) -> None:
        """Every buffered series in one columnar call each, on the same two timelines as log()."""
        rr = self.rr
        for path, (kind, ticks, times, values) in self._series.items():
            if not ticks:
                continue
            cols = rr.Scalars.columns(scalars=values) if kind == "scalar" else rr.TextLog.columns(text=values)
            self.rec.send_columns(path, indexes=[rr.TimeColumn("tick", sequence=ticks),
                                                 rr.TimeColumn("session_time", duration=times)], columns=cols)
            ticks.clear()
            times.clear()
            values.clear()

    def on_event(self, world: WorldState, event: dict) -> None:
        if self.rec is None:
            return
        self.rec.set_time("tick", sequence=world.tick)
        text = ", ".join(f"{k}={v}" for k, v in event.items() if k not in ("tick", "t_s"))
        self.rec.log("events", self.rr.TextLog(text))

    def on_end(self, world: WorldState, summary: dict) -> None:
        if self.rec is None:
            return
        self._send_series()
        keys = ("success", "progress", "time_s", "pos_err_m", "ori_err_deg", "end_reason")
        self.rec.log("summary", self.rr.TextDocument("\n".join(f"{k}: {summary.get(k)}" for k in keys)), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.rec = None
