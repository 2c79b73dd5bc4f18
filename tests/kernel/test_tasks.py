"""The task library, the relation solver and the goal graphs."""

from __future__ import annotations

from pathlib import Path

import pytest

from subta.errors import UserError
from subta.tasks.library import TaskLibrary, load_task, task_overlap
from subta.tasks.schema import FRONTS, NEIGHBOR_SIDES, ORIENTATIONS, PARENT_POSITIONS

ROOT = Path(__file__).resolve().parents[2]
TASK_FILES = sorted((ROOT / "tasks").glob("*.yaml"))


def test_eight_tasks_with_the_papers_six():
    names = TaskLibrary().names()
    assert set(STUDY_TASKS) <= set(names)
    for n in ("horse", "arch", "bridge", "snake", "frame", "tuningfork-ly"):
        assert n in names


STUDY_TASKS = ("arch", "bridge", "frame", "horse", "pyramid", "snake", "tower", "tuningfork-ly")


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_task_valid(path):
    task = load_task(path)
    # The eight study tasks use at most five identical blocks, as in the paper; the larger
    # ones (wall-12, stack-20) exist for the planner benchmark.
    assert 1 <= task.n_blocks <= (5 if task.name in STUDY_TASKS else 20)
    for g in task.goals:
        assert g.graph.number_of_nodes() == len(g.poses)
        # Every block touches the structure: the goal graph is weakly connected.
        import networkx as nx

        assert nx.is_weakly_connected(g.graph)


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.stem)
def test_h_reproduces_every_stated_relation(path):
    """h(solve(relations)) == relations, relation by relation, with Table I labels."""
    task = load_task(path)
    for spec, goal in zip(task.spec.goals, task.goals, strict=True):
        g = goal.graph
        for blk in spec.blocks:
            if blk.orientation:
                assert g.nodes[blk.id]["orientation"] == ORIENTATIONS.index(blk.orientation) + 1
            ats = blk.at if isinstance(blk.at, list) else [blk.at or "center"] * len(blk.parents)
            for parent, at in zip(blk.parents, ats, strict=False):
                attr = g.edges[parent, blk.id]["attr"]
                assert g.edges[parent, blk.id]["kind"] == "parent"
                assert attr[0] == ORIENTATIONS.index(blk.orientation) + 1
                assert attr[3] == 0
                if len(blk.parents) == 1 or isinstance(blk.at, list):
                    assert attr[2] == PARENT_POSITIONS.index(at) + 1
            if blk.parents and blk.front:
                assert g.edges[blk.parents[0], blk.id]["attr"][1] == FRONTS.index(blk.front) + 1
            if blk.beside:
                attr = g.edges[blk.beside, blk.id]["attr"]
                assert attr[2] == 0 and attr[3] == NEIGHBOR_SIDES.index(blk.side) + 1
                if blk.front:
                    assert attr[1] == FRONTS.index(blk.front) + 1


def test_horse_goal_graph_matches_the_papers_example():
    # The paper's example edge [2, 2, 1, 0]: lying, perpendicular, centred on its parent.
    g = TaskLibrary().get("tower").goals[0].graph
    assert g.edges["level_1", "level_2"]["attr"] == (2, 2, 1, 0)
    h = TaskLibrary().get("horse").goals[0].graph
    assert h.edges["leg_front", "body"]["attr"] == (2, 1, 3, 0)
    assert h.edges["body", "neck"]["attr"] == (1, 1, 2, 0)
    assert h.nodes["body"]["support"] == "block" and h.nodes["leg_front"]["support"] == "table"


def test_overlap_derived_from_graphs():
    overlap = TaskLibrary().overlap()
    assert "arch" in overlap["horse"] and "arch" in overlap["bridge"]
    assert overlap["arch"] == ["arch"]
    assert "horse" not in overlap["bridge"]


def test_overlap_is_structural_not_by_name(tmp_path):
    # A renamed copy of arch is found inside horse too.
    lib = TaskLibrary()
    text = Path(lib.path("arch")).read_text().replace("name: arch", "name: doorway")
    f = tmp_path / "doorway.yaml"
    f.write_text(text)
    out = task_overlap([load_task(f), lib.get("horse"), lib.get("snake")])
    assert "doorway" in out["horse"] and "doorway" not in out["snake"]


def test_anchor_relative_pose_block(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("schema_version: 1\nname: p\ngoals:\n  - blocks:\n"
                 "      - {id: a, orientation: lie}\n"
                 "      - {id: b, pose: {xyz_m: [0.0, 0.0, 0.03], rpy_deg: [0, 0, 90]}}\n")
    g = load_task(f).goals[0].graph
    assert g.edges["a", "b"]["attr"] == (2, 2, 1, 0)


def test_the_library_reuses_a_loaded_task_until_its_file_changes(tmp_path):
    # Every session builds its own library; a task file is parsed once per process, and again
    # only when its bytes change.
    src = Path(TaskLibrary().path("arch")).read_text()
    f = tmp_path / "gate.yaml"
    f.write_text(src.replace("name: arch", "name: gate"))
    first = TaskLibrary(dirs=[tmp_path]).get("gate")
    assert TaskLibrary(dirs=[tmp_path]).get("gate") is first
    f.write_text(src.replace("name: arch", "name: gate").replace("gap_m: 0.05", "gap_m: 0.06"))
    changed = TaskLibrary(dirs=[tmp_path]).get("gate")
    assert changed is not first
    assert changed.goals[0].poses != first.goals[0].poses
    crlf = tmp_path / "crlf" / "gate.yaml"  # read as a text file is: universal newlines
    crlf.parent.mkdir()
    crlf.write_bytes(f.read_bytes().replace(b"\n", b"\r\n"))
    assert TaskLibrary(dirs=[crlf.parent]).get("gate").goals[0].poses == changed.goals[0].poses
    f.write_text("schema_version: 1\nname: gate\ngoals: []\n")
    with pytest.raises(UserError):
        TaskLibrary(dirs=[tmp_path]).get("gate")  # a broken file is reported, not the old task
