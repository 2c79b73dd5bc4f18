"""``subta plan TASK --state STATE.yaml [--json]``: plan the next step for a given scene.

STATE.yaml is a list of block poses::

    - {name: b0, xyz_m: [0.0, 0.58, 0.075], quat_xyzw: [-0.5, -0.5, -0.5, 0.5]}
    - {name: b1, xyz_m: [0.3, 0.35, 0.015], rpy_deg: [0, 0, 30]}

``xyz_m`` is the block centre in metres; the orientation is ``quat_xyzw`` or ``rpy_deg``
(fixed-axis roll, pitch, yaw; default upright). Poses are in the world frame (table top at
z = 0) by default; ``--frame task`` reads them in the task frame (table z = 0, the empty
scene's anchor at the origin instead of the assembly spot). The scene graph does not
depend on the frame, only the target pose and the empty-scene spot do.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from subta.errors import UserError

__all__ = ["add_parser", "cmd_plan", "load_state"]


def load_state(path: str | Path) -> dict:
    """Block name -> Pose from a state file; UserError with file, line and field otherwise."""
    from subta.geometry import Pose, quat_from_rpy
    from subta.yamlio import load_yaml

    doc = load_yaml(path)
    data = doc.data
    if data == {}:
        data = []
    if not isinstance(data, list):
        raise UserError("a state file is a list of blocks: - {name: b0, xyz_m: [x, y, z], quat_xyzw: [...]}",
                        file=doc.file, line=1)
    out = {}
    for i, item in enumerate(data):
        where = (i,)
        if not isinstance(item, dict):
            raise UserError("each block is a mapping with name, xyz_m and quat_xyzw or rpy_deg", file=doc.file,
                            line=doc.line_of(where), field=str(i))
        unknown = sorted(set(item) - {"name", "xyz_m", "quat_xyzw", "rpy_deg"})
        if unknown:
            raise UserError("unknown field", file=doc.file, line=doc.line_of((i, unknown[0])),
                            field=f"{i}.{unknown[0]}", hint="allowed: name, xyz_m, quat_xyzw, rpy_deg")
        name = item.get("name")
        if not isinstance(name, (str, int)) or isinstance(name, bool) or name == "":
            raise UserError("required field is missing or not a name", file=doc.file,
                            line=doc.line_of((i, "name")), field=f"{i}.name")
        name = str(name)
        if name in out:
            raise UserError(f"block name '{name}' is used twice", file=doc.file, line=doc.line_of((i, "name")),
                            field=f"{i}.name")

        def vec(key: str, n: int, item=item, i=i):
            v = item[key]
            if (not isinstance(v, list) or len(v) != n
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                               for x in v)):
                raise UserError(f"expected a list of {n} numbers (got {v!r})", file=doc.file,
                                line=doc.line_of((i, key)), field=f"{i}.{key}")
            return [float(x) for x in v]

        if "xyz_m" not in item:
            raise UserError("required field is missing", file=doc.file, line=doc.line_of(where), field=f"{i}.xyz_m")
        xyz = vec("xyz_m", 3)
        if "quat_xyzw" in item and "rpy_deg" in item:
            raise UserError("give only one of quat_xyzw, rpy_deg", file=doc.file, line=doc.line_of((i, "rpy_deg")),
                            field=f"{i}.rpy_deg")
        if "quat_xyzw" in item:
            q = vec("quat_xyzw", 4)
            nrm = math.sqrt(sum(x * x for x in q))
            if nrm < 1e-9:
                raise UserError("zero quaternion", file=doc.file, line=doc.line_of((i, "quat_xyzw")),
                                field=f"{i}.quat_xyzw")
            q = [x / nrm for x in q]
        elif "rpy_deg" in item:
            q = list(quat_from_rpy(*[math.radians(a) for a in vec("rpy_deg", 3)]))
        else:
            q = [0.0, 0.0, 0.0, 1.0]
        out[name] = Pose(tuple(xyz), tuple(float(x) for x in q))  # type: ignore[arg-type]
    return out


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("plan", help="graph edit distance to a task's goal and the next block to place")
    p.add_argument("task", help="task name (see `subta tasks list`) or a task YAML file")
    p.add_argument("--state", required=True, metavar="STATE.yaml", help="block poses: a list of {name, xyz_m, "
                   "quat_xyzw | rpy_deg}")
    p.add_argument("--frame", choices=["world", "task"], default="world",
                   help="frame of the state poses (default world; task: empty-scene anchor at the origin)")
    p.add_argument("--json", action="store_true", help="print the plan and both graphs as JSON")
    p.add_argument("--max-expansions", type=int, default=None, metavar="N",
                   help="stop the search after N expansions per goal (the distance is then an upper bound, "
                        "marked as such); default: exact, however long it takes (sessions of large tasks cap "
                        "it, see planner.large_task_max_expansions)")
    p.set_defaults(fn=cmd_plan)


def _task(args):
    from subta.tasks.library import TaskLibrary, load_task

    if args.task.endswith((".yaml", ".yml")) or Path(args.task).is_file():
        return load_task(args.task)
    dirs = [Path(d) for d in (getattr(args, "tasks_dir", None) or [])]
    try:
        from subta.plugins.manager import get_manager

        dirs += get_manager().task_dirs()
    except Exception:  # noqa: BLE001 - plugin problems do not stop planning with built-in tasks
        pass
    return TaskLibrary(dirs=dirs).get(args.task)


def cmd_plan(args) -> int:
    from subta.geometry import Pose
    from subta.scene.ged import fast_path, prepare
    from subta_planning.planner import GedPlannerParams, _sg_params, current_graph, graph_to_json, plan_scene

    task = _task(args)
    poses = load_state(args.state)
    if args.max_expansions is not None and args.max_expansions < 1:
        raise UserError("must be at least 1", field="--max-expansions", hint="leave it out for the exact distance")
    # exact unless asked: one state is worth the wait (a session's planning calls are not)
    params = GedPlannerParams(max_expansions=args.max_expansions, large_task_max_expansions=None)
    g, placed_poses = current_graph(poses, task.size_m, _sg_params(params))
    origin = Pose((0.0, 0.0, 0.0)) if args.frame == "task" else None
    goals = [(task.name, v, prepare(v.graph)) for v in task.goals]
    plan = plan_scene(g, placed_poses, poses, goals, params, task.size_m, origin=origin)
    if args.json:
        variant = next(v for v in task.goals if v.name == plan["goal"])
        out = dict(plan)
        out["frame"] = args.frame
        out["current_graph"] = graph_to_json(g)
        out["goal_graph"] = graph_to_json(variant.graph)
        out["kernel"] = "c" if fast_path() else "python"  # the GED kernel's C path (docs/planner.md)
        print(json.dumps(out, indent=2))
        return 0
    print(f"task {task.name}, goal '{plan['goal']}': graph edit distance {plan['distance']:g}"
          + ("" if plan["exact"] else " (search budget hit: upper bound)"))
    print(f"  {g.number_of_nodes()} blocks in the scene graph, placed: {', '.join(plan['placed']) or 'none'}")
    if plan["done"]:
        print("  the goal is complete")
    elif plan["next_goal_node"] is not None:
        pose = plan["next_target_pose"]
        kind = "corrective: move misplaced block" if plan["corrective"] else "next"
        print(f"  {kind} {plan['next_target_block'] or '(no free block)'} -> goal node '{plan['next_goal_node']}'")
        print(f"  target ({args.frame} frame): xyz_m [{pose[0]:.4f}, {pose[1]:.4f}, {pose[2]:.4f}]  "
              f"quat_xyzw [{pose[3]:.4f}, {pose[4]:.4f}, {pose[5]:.4f}, {pose[6]:.4f}]")
    print(f"  edit path ({len(plan['edit_path'])} operations with a cost):")
    for op in plan["edit_path"]:
        desc = ", ".join(f"{k} {v}" for k, v in op.items() if k not in ("op", "cost"))
        print(f"    {op['op']:<16} {desc}  (cost {op['cost']:g})")
    print("  GED kernel: " + ("C path (subta.scene._gedfast)" if fast_path() else
                              "pure Python (the C extension is not built or SUBTA_GED_PURE is set; docs/planner.md)"))
    return 0
