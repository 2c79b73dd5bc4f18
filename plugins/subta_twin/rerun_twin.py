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
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/table", rr.Boxes3D(centers=[[0.0, 0.45, -0.025]], half_sizes=[[0.8, 0.6, 0.025]],
                                          colors=[[150, 150, 150, 255]], fill_mode="solid"), static=True)
        rec.log("info", rr.TextDocument(f"task {ctx.task.name}, mode {ctx.mode}, seed {ctx.seed}"), static=True)
        self.on_tick(world)

    def _blocks(self, world: WorldState) -> None:
        rr, rec = self.rr, self.rec
        names = sorted(world.blocks)
        if not names:
            return
        centers = [world.blocks[n].pose.position for n in names]
        quats = [rr.Quaternion(xyzw=world.blocks[n].pose.quaternion) for n in names]
        colors = []
        highlight = {b.get("highlight_block") for b in (world.behaviors.get(h) or {} for h in HANDS)
                     if isinstance(b, dict)}
        for n in names:
            c = world.blocks[n].confidence
            if n in highlight:
                colors.append([80, 160, 255, 255])  # object highlight (Snap to Object)
            else:
                colors.append([int(205 * c + 50), int(158 * c + 50), int(102 * c + 50), 255])
        rec.log("world/blocks", rr.Boxes3D(centers=centers, half_sizes=[self.size / 2] * len(names),
                                           quaternions=quats, colors=colors, labels=names, fill_mode="solid"))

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
                rec.log(f"world/ee/{h}", rr.Transform3D(translation=ee.position,
                                                        quaternion=rr.Quaternion(xyzw=ee.quaternion)),
                        rr.TransformAxes3D(0.05))
                w = world.robot.gripper_width_m.get(h, 0.0)
                rec.log(f"world/ee/{h}/fingers", rr.Points3D([[0, -w / 2, 0], [0, w / 2, 0]], radii=0.006,
                                                             colors=[[40, 40, 40]]))
                rec.log(f"gripper/{h}/width_m", rr.Scalars(w))
        plan = world.plan if isinstance(world.plan, dict) else None
        if plan and plan.get("next_target_pose"):
            v = plan["next_target_pose"]
            rec.log("world/target", rr.Boxes3D(centers=[v[:3]], half_sizes=[self.size / 2],
                                               quaternions=[rr.Quaternion(xyzw=v[3:])],
                                               colors=[[230, 30, 30, 110]], labels=[str(plan.get("next_goal_node", ""))],
                                               fill_mode="solid"))
        else:
            rec.log("world/target", rr.Clear(recursive=False))
        surfaces = []
        for h in HANDS:
            b = world.behaviors.get(h)
            if not isinstance(b, dict):
                continue
            state = b.get("state", "")
            rec.log(f"behavior/{h}", rr.Scalars(float(_STATES.index(state)) if state in _STATES else -1.0))
            plane = b.get("highlight_plane")
            if isinstance(plane, dict) and world.robot is not None:
                ee = world.robot.ee[h]
                surfaces.append([ee.position[0], ee.position[1], float(plane.get("z_m", 0.0)) + 0.001])
        if surfaces:
            rec.log("world/surface", rr.Boxes3D(centers=surfaces, half_sizes=[[0.1, 0.1, 0.001]] * len(surfaces),
                                                colors=[[60, 220, 120, 120]] * len(surfaces), fill_mode="solid"))
        else:
            rec.log("world/surface", rr.Clear(recursive=False))
        intent = world.intention if isinstance(world.intention, dict) else None
        if intent:
            for task, prob in (intent.get("task") or {}).items():
                rec.log(f"intention/task/{task}", rr.Scalars(float(prob)))
            for h in HANDS:
                a = intent.get(h) or {}
                if a.get("action"):
                    rec.log(f"intention/{h}", rr.TextLog(str(a["action"])))
        if plan and plan.get("distance") is not None:
            rec.log("plan/ged", rr.Scalars(float(plan["distance"])))
        if self.n % self.params.graph_every_n_ticks == 0 and world.blocks:
            g = scene_graph({n: b.pose for n, b in world.blocks.items()}, tuple(self.size),
                            SceneGraphParams(table_z_m=0.0))
            nodes = list(g.nodes)
            rec.log("scene_graph", rr.GraphNodes(node_ids=nodes, labels=nodes),
                    rr.GraphEdges([(a, b) for a, b in g.edges], graph_type="directed"))
        self.n += 1

    def on_event(self, world: WorldState, event: dict) -> None:
        if self.rec is None:
            return
        self.rec.set_time("tick", sequence=world.tick)
        text = ", ".join(f"{k}={v}" for k, v in event.items() if k not in ("tick", "t_s"))
        self.rec.log("events", self.rr.TextLog(text))

    def on_end(self, world: WorldState, summary: dict) -> None:
        if self.rec is None:
            return
        keys = ("success", "progress", "time_s", "pos_err_m", "ori_err_deg", "end_reason")
        self.rec.log("summary", self.rr.TextDocument("\n".join(f"{k}: {summary.get(k)}" for k in keys)), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.rec = None
