"""Loading task files into goal scene graphs, and the task library.

A :class:`Task` is a validated task file plus, per goal variant, the solved
anchor-relative block poses and the goal graph ``h(poses)``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
from pydantic import ValidationError

from subta.errors import Problem, UserError
from subta.geometry import Pose
from subta.scene.graph import SceneGraphParams, scene_graph
from subta.tasks.schema import TaskSpec
from subta.tasks.solve import relation_problems, solve_goal
from subta.yamlio import YamlDoc, load_yaml, pydantic_problems

__all__ = ["Task", "GoalVariant", "load_task", "TaskLibrary", "builtin_tasks_dir", "task_overlap",
           "goal_node_match", "goal_edge_match"]

GOAL_GRAPH_PARAMS = SceneGraphParams(table_z_m=0.0)


def builtin_tasks_dir() -> Path:
    """``tasks/`` of the source tree, or its copy installed as package data."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent.parent / "tasks", here / "builtin"):
        if candidate.is_dir():
            return candidate
    return here.parent.parent / "tasks"


@dataclass
class GoalVariant:
    name: str
    poses: dict[str, Pose]
    graph: nx.DiGraph


@dataclass
class Task:
    spec: TaskSpec
    file: str
    goals: list[GoalVariant] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def size_m(self) -> tuple[float, float, float]:
        return self.spec.block.size_m

    @property
    def n_blocks(self) -> int:
        return max(len(g.poses) for g in self.goals)


def load_task(path: str | Path, text: str | None = None) -> Task:
    """Read, validate and solve one task file. Every problem found is reported at once."""
    doc = load_yaml(path, text)
    if not isinstance(doc.data, dict):
        raise UserError("a task file must be a mapping (schema_version, name, block, goals)",
                        file=doc.file, line=1)
    try:
        spec = TaskSpec.model_validate(doc.data)
    except ValidationError as exc:
        raise UserError(pydantic_problems(exc, doc)) from None
    if not spec.goals:
        raise UserError("the task has no goals", file=doc.file, line=doc.line_of(("goals",)), field="goals",
                        hint="add at least one goal with a list of blocks")
    task = Task(spec, doc.file)
    problems: list[Problem] = []
    names = set()
    for i, goal in enumerate(spec.goals):
        if goal.name in names:
            problems.append(Problem(f"goal name '{goal.name}' is used twice", field=f"goals.{i}.name"))
        names.add(goal.name)
        poses, found = solve_goal(goal, spec.block.size_m)
        if not found:
            found = relation_problems(goal, poses, spec.block.size_m, GOAL_GRAPH_PARAMS)
        if not found:
            found = _ambiguity(poses, spec.block.size_m)
        for p in found:
            p.field = f"goals.{i}." + (p.field or "")
            problems.append(p)
        if not found:
            task.goals.append(GoalVariant(goal.name, poses, scene_graph(poses, spec.block.size_m, GOAL_GRAPH_PARAMS)))
    if problems:
        _locate(problems, doc)
        raise UserError(problems)
    return task


def _ambiguity(poses: dict[str, Pose], size_m: tuple[float, float, float]) -> list[Problem]:
    """A goal whose graph changes when h's tolerances change by 10% sits on a tolerance edge:
    tracker noise would flip its relations, so it is rejected."""
    import dataclasses

    def labels(g: nx.DiGraph) -> tuple:
        return (sorted((n, d["orientation"], d["support"]) for n, d in g.nodes(data=True)),
                sorted((a, b, d["attr"]) for a, b, d in g.edges(data=True)))

    ref = labels(scene_graph(poses, size_m, GOAL_GRAPH_PARAMS))
    for f in (0.9, 1.1):
        p = dataclasses.replace(GOAL_GRAPH_PARAMS, **{k: getattr(GOAL_GRAPH_PARAMS, k) * f for k in
                                                      ("contact_tol_m", "same_height_tol_m", "neighbor_gap_m",
                                                       "center_tol_m")})
        if labels(scene_graph(poses, size_m, p)) != ref:
            return [Problem("the goal sits on the edge of a scene-graph tolerance: its relations change when "
                            "the tolerances change by 20%", field="blocks",
                            hint="move blocks clearly apart (gap_m) or clearly together")]
    return []


def _locate(problems: list[Problem], doc: YamlDoc) -> None:
    for p in problems:
        p.file = doc.file
        if p.field:
            path = tuple(int(s) if s.isdigit() else s for s in p.field.split("."))
            p.line = doc.line_of(path)


def goal_node_match(a: dict, b: dict) -> bool:
    return a["orientation"] == b["orientation"] and a["support"] == b["support"]


def goal_edge_match(a: dict, b: dict) -> bool:
    return a["attr"] == b["attr"]


def _contains(big: nx.DiGraph, small: nx.DiGraph) -> bool:
    """Whether ``small`` appears in ``big`` as a subgraph with equal labels."""
    if small.number_of_nodes() > big.number_of_nodes():
        return False
    matcher = nx.algorithms.isomorphism.DiGraphMatcher(
        big, small, node_match=goal_node_match, edge_match=goal_edge_match)
    return matcher.subgraph_is_monomorphic()


def task_overlap(tasks: Iterable[Task]) -> dict[str, list[str]]:
    """For each task, the tasks whose goal is contained in one of its goals (itself first).

    This is the paper's multi-label overlap (Arch lies inside Bridge and Horse), derived
    from the goal graphs: while building a Horse one is also building an Arch.
    """
    tasks = list(tasks)
    out: dict[str, list[str]] = {}
    for t in tasks:
        labels = [t.name]
        for other in tasks:
            if other.name == t.name:
                continue
            if any(_contains(g.graph, og.graph) for g in t.goals for og in other.goals):
                labels.append(other.name)
        out[t.name] = labels
    return out


# Tasks already loaded in this process: resolved path -> (the file's bytes, the task). A study or
# benchmark runs many sessions in one process, and each session builds its own library; parsing,
# validating and solving a task file is about 45 ms, a few per cent of a short session. A file
# whose bytes changed is loaded again. Tasks are never changed after loading.
_LOADED: dict[str, tuple[bytes, Task]] = {}
_LOADED_MAX = 64


def _load_cached(path: Path) -> Task:
    try:
        key = str(path.resolve())
        data = path.read_bytes()
        # as Path.read_text reads it (UTF-8, universal newlines), so the file is read once
        text = data.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")
    except (OSError, UnicodeDecodeError):
        return load_task(path)  # load_task reports the file that cannot be read, as before
    hit = _LOADED.get(key)
    if hit is not None and hit[0] == data:
        return hit[1]
    task = load_task(path, text)
    if len(_LOADED) >= _LOADED_MAX:
        _LOADED.clear()
    _LOADED[key] = (data, task)
    return task


class TaskLibrary:
    """Tasks by name, from the built-in folder, user folders and plugins."""

    def __init__(self, dirs: Iterable[Path] = (), extra_files: Iterable[Path] = ()):
        self._files: dict[str, Path] = {}
        self._cache: dict[str, Task] = {}
        for d in [builtin_tasks_dir(), *[Path(x) for x in dirs]]:
            if not d.is_dir():
                if d != builtin_tasks_dir():
                    raise UserError("tasks folder not found", file=str(d))
                continue
            for f in sorted(d.glob("*.yaml")):
                self._files[f.stem] = f
        for f in extra_files:
            self._files[Path(f).stem] = Path(f)

    def names(self) -> list[str]:
        return sorted(self._files)

    def path(self, name: str) -> Path:
        if name not in self._files:
            raise UserError(f"unknown task '{name}' (available: {', '.join(self.names())})",
                            hint="see `subta tasks list`, or add --tasks-dir DIR")
        return self._files[name]

    def get(self, name: str) -> Task:
        if name not in self._cache:
            self._cache[name] = _load_cached(self.path(name))
        return self._cache[name]

    def all(self) -> list[Task]:
        return [self.get(n) for n in self.names()]

    def overlap(self) -> dict[str, list[str]]:
        return task_overlap(self.all())
