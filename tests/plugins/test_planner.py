"""The planner plugin ``ged`` and the ``subta plan`` command."""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import random
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from subta.contracts import SessionContext, TrackedBlock, WorldState
from subta.errors import EXIT_USER_ERROR, UserError
from subta.geometry import Pose, quat_angle_deg, quat_from_rpy, quat_multiply
from subta.scene.ged import GedCosts, networkx_costs
from subta.tasks.library import TaskLibrary

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "plugins"))
from subta_planning.planner import GedPlanner, GedPlannerParams  # noqa: E402
from subta_planning.states import loose_band, transform  # noqa: E402

LIB = TaskLibrary()
YAW, AT = 0.4, (0.12, 0.61, 0.0)


def world(poses: dict[str, Pose], intention=None) -> WorldState:
    return WorldState(tick=0, t_s=0.0, blocks={k: TrackedBlock(p) for k, p in poses.items()}, intention=intention)


def planner(task_name: str) -> GedPlanner:
    p = GedPlanner(GedPlannerParams())
    p.reset(SessionContext(task=LIB.get(task_name), mode="m3", seed=0, rate_hz=20.0, retarget=None))
    return p


def close(pose_list, pose: Pose, tol_m=1e-3, tol_deg=0.5):
    assert np.linalg.norm(np.asarray(pose_list[:3]) - pose.p) < tol_m
    assert quat_angle_deg(np.asarray(pose_list[3:]), pose.q) < tol_deg


def test_registers_as_planner_ged():
    spec = importlib.util.spec_from_file_location("_subta_planning_init", ROOT / "plugins/subta_planning/__init__.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    got = []
    mod.subta_register_components(register=lambda kind, name, factory, params=None, description="":
                                  got.append((kind, name, factory, params)))
    assert [(k, n) for k, n, _f, _p in got] == [("planner", "ged")]
    _k, _n, factory, params = got[0]
    assert isinstance(factory(params()), GedPlanner)


def test_empty_scene_targets_the_anchor_at_the_assembly_spot():
    p = planner("arch")
    loose = loose_band(["b0", "b1", "b2"], random.Random(1))
    plan = p.plan(world(loose))
    goal = LIB.get("arch").goals[0]
    assert plan["next_goal_node"] == "leg_left" and not plan["corrective"]
    assert plan["next_target_block"] in loose
    close(plan["next_target_pose"], Pose((0.0, 0.58, 0.0)).compose(goal.poses["leg_left"]))
    json.dumps(plan)  # JSON-able


def test_two_legs_placed_target_the_lintel():
    goal = LIB.get("arch").goals[0]
    built = transform({"b0": goal.poses["leg_left"], "b1": goal.poses["leg_right"]}, YAW, AT)
    scene = {**built, **loose_band(["b2", "b3"], random.Random(2))}
    plan = planner("arch").plan(world(scene))
    assert plan["next_goal_node"] == "lintel" and not plan["corrective"]
    assert plan["next_target_block"] in ("b2", "b3")
    assert plan["distance"] > 0 and plan["exact"]
    close(plan["next_target_pose"], transform({"x": goal.poses["lintel"]}, YAW, AT)["x"])


def test_a_first_block_at_the_spot_anchors_though_the_search_gave_its_node_to_a_loose_block():
    """tower M3 seed 0: the first block lay at the assembly spot, among loose blocks just like
    it; the search read another loose block (the first by name) as level_1 and the placed one
    as level_2, so no anchor was found and the second block got no target. Loose blocks of one
    label are interchangeable: the one at the spot is now read as level_1 and anchors."""
    goal = LIB.get("tower").goals[0]
    spot = Pose((0.0, 0.58, 0.0))
    loose = {"b0": Pose((0.11, 0.33, 0.015)), "b1": Pose((-0.05, 0.40, 0.015)),
             "b2": Pose((0.20, 0.40, 0.015)), "b3": Pose((-0.16, 0.35, 0.015))}
    p = planner("tower")
    first = p.plan(world(loose))
    assert first["mapping"]["b1"] != "level_1"
    # b1 set down at the spot; b2 in a gripper above it (the search starts from the last mapping)
    scene = {**loose, "b1": spot.compose(goal.poses["level_1"]), "b2": Pose((0.01, 0.60, 0.10))}
    plan = p.plan(world(scene))
    assert plan["mapping"]["b1"] != "level_1"  # the tie the search broke as before
    assert plan["anchor_block"] == "b1" and plan["reading"] == {"b1": "level_1"} and not plan["corrective"]
    assert plan["next_goal_node"] == "level_2"
    assert [f["node"] for f in plan["frontier"]] == ["level_2"]
    close(plan["next_target_pose"], spot.compose(goal.poses["level_2"]))


def test_misplaced_leg_is_corrected():
    goal = LIB.get("arch").goals[0]
    built = transform({"b0": goal.poses["leg_left"], "b1": goal.poses["leg_right"]}, YAW, AT)
    p = built["b1"]
    built["b1"] = Pose(p.position, tuple(quat_multiply(quat_from_rpy(0, 0, math.pi / 2), p.q)))  # turned 90 deg
    plan = planner("arch").plan(world(built))
    assert plan["corrective"] is True
    assert plan["next_target_block"] == "b1" and plan["next_goal_node"] == "leg_right"
    close(plan["next_target_pose"], transform({"x": goal.poses["leg_right"]}, YAW, AT)["x"])


def test_held_blocks_are_left_out_and_plans_are_cached():
    goal = LIB.get("arch").goals[0]
    scene = transform({"b0": goal.poses["leg_left"], "b1": goal.poses["leg_right"]}, YAW, AT)
    scene["b2"] = Pose((0.3, 0.4, 0.25))  # in the gripper
    p = planner("arch")
    plan = p.plan(world(scene))
    assert "b2" not in plan["mapping"] and plan["next_target_block"] == "b2"
    again = p.plan(world(scene))
    assert again is plan and p.recomputed == 1
    # a task estimate only changes the score
    est = p.plan(world(scene, intention={"task": {"arch": 0.25, "horse": 0.75}}))
    assert est["score"] == pytest.approx(est["distance"] + 2.0 * 0.75)


def test_complete_structure_is_done():
    goal = LIB.get("horse").goals[1]
    plan = planner("horse").plan(world(transform(goal.poses, -0.3, AT)))
    assert plan["distance"] == 0.0 and plan["done"] and plan["goal"] == "tail-side-lie"


def _run_plan(argv: list[str], capsys):
    from subta.cli.plan import add_parser

    parser = argparse.ArgumentParser(prog="subta")
    parser.add_argument("--tasks-dir", action="append")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        code = args.fn(args)
    except UserError as exc:  # what subta.cli.main does with it
        print(exc.render(), file=sys.stderr)
        code = EXIT_USER_ERROR
    out, err = capsys.readouterr()
    return code, out, err


def _graph(data: dict) -> nx.DiGraph:
    g = nx.node_link_graph(data, directed=True, edges="edges")
    for _a, _b, d in g.edges(data=True):
        d["attr"] = tuple(d["attr"])
    return g


def test_plan_cli_json_recomputes_with_networkx(tmp_path, capsys):
    goal = LIB.get("arch").goals[0]
    scene = transform({"b0": goal.poses["leg_left"], "b1": goal.poses["leg_right"]}, YAW, AT)
    state = tmp_path / "state.yaml"
    lines = [f"- {{name: {n}, xyz_m: {list(p.position)}, quat_xyzw: {list(p.quaternion)}}}\n" for n, p in scene.items()]
    state.write_text("".join(lines) + "- {name: b2, xyz_m: [0.4, 0.3, 0.015], rpy_deg: [0, 0, 30]}\n")
    code, out, err = _run_plan(["plan", "arch", "--state", str(state), "--json"], capsys)
    assert code == 0, err
    data = json.loads(out)
    assert data["next_goal_node"] == "lintel" and data["next_target_block"] == "b2"
    costs = GedCosts(**data["costs"])
    ref = nx.graph_edit_distance(_graph(data["current_graph"]), _graph(data["goal_graph"]), **networkx_costs(costs))
    assert ref == data["distance"]
    import subta.scene.ged as kernel

    assert data["kernel"] == ("c" if kernel.fast_path() else "python")
    code, out, _ = _run_plan(["plan", "arch", "--state", str(state)], capsys)
    assert code == 0 and "lintel" in out and "graph edit distance" in out
    assert ("GED kernel: C path" if kernel.fast_path() else "GED kernel: pure Python") in out
    was = kernel.fast_path()
    kernel.fast_path(False)
    try:
        code, out2, _ = _run_plan(["plan", "arch", "--state", str(state), "--json"], capsys)
    finally:
        kernel.fast_path(was)
    plain = json.loads(out2)
    assert plain["kernel"] == "python" and plain["distance"] == data["distance"]
    assert plain["mapping"] == data["mapping"]  # 3 blocks: the same mapping on both paths


@pytest.mark.parametrize("text, line, field", [
    ("- {name: b0, xyz_m: [0.0, 0.58, 0.015]}\n- {name: b1, xyz_m: [0.1, 0.5]}\n", 2, "1.xyz_m"),
    ("- {name: b0, xyz_m: [0, 0, 0.015]}\n- {name: b1, xyz_m: [0, 1, 0.015], colour: red}\n", 2, "1.colour"),
    ("- name: b0\n  xyz_m: [0, 0, 0.015]\n  rpy_deg: [0, 0]\n", 3, "0.rpy_deg"),
    ("- {name: b0, xyz_m: [0, 0, 0.015]\n", None, None),
])
def test_bad_state_file_exits_2_with_location(tmp_path, capsys, text, line, field):
    state = tmp_path / "bad.yaml"
    state.write_text(text)
    code, _out, err = _run_plan(["plan", "arch", "--state", str(state)], capsys)
    assert code == EXIT_USER_ERROR
    assert str(state) in err
    if line is not None:
        assert f"{state}:{line}" in err and f"field '{field}'" in err


def _turned(p: Pose, yaw: float) -> Pose:
    """``p`` turned about its own vertical axis (by pi: the same box, a symmetric copy)."""
    return Pose(p.position, tuple(quat_multiply(p.q, quat_from_rpy(0, 0, yaw))))


def test_a_prong_set_down_the_other_way_round_is_still_a_prong():
    """tuningfork-ly M3 seed 2: the person laid prong_b turned by 180 degrees (the same box)
    and then the crossbar. h read left and right along each block's own axis, so the planner
    took the prong for the crossbar and showed a prong slot turned by 90 degrees. Two blocks
    at right angles are also, at the same edit cost, a handle and its crossbar: the reading
    whose goal poses fit the blocks is the one kept."""
    goal = LIB.get("tuningfork-ly").goals[0]
    built = transform({"b3": _turned(goal.poses["prong_b"], math.pi), "b2": goal.poses["crossbar"]}, YAW, AT)
    scene = {**built, **loose_band(["b0", "b1"], random.Random(3), spacing_m=0.3)}
    plan = planner("tuningfork-ly").plan(world(scene))
    assert plan["reading"] == {"b2": "crossbar", "b3": "prong_b"}
    slots = {f["node"]: f["pose"] for f in plan["frontier"]}
    assert set(slots) == {"handle", "prong_a"}
    for node, pose in slots.items():
        close(pose, transform({"x": goal.poses[node]}, YAW, AT)["x"])


def test_the_first_block_set_down_anchors_the_frame():
    """snake M3 seed 7: the tail, placed last of three and turned by 9 degrees, anchored the
    frame (it is first in build order), which swung the head's target 7 cm sideways. The
    block set down first anchors it, as in the paper and in subta.metrics."""
    goal = LIB.get("snake").goals[0]
    exact = transform(goal.poses, YAW, AT)
    p = planner("snake")
    order = [("b0", "body_2"), ("b1", "body_1"), ("b2", "tail")]
    scene = dict(loose_band(["b0", "b1", "b2", "b3"], random.Random(4)))
    for name, node in order:
        scene[name] = Pose((0.3, 0.3, 0.2))  # carried
        p.plan(world(scene))
        scene[name] = _turned(exact[node], math.radians(9.0)) if node == "tail" else exact[node]
        plan = p.plan(world(scene))
    assert p.placed_order == ["b0", "b1", "b2"]
    assert plan["anchor_block"] == "b0"
    assert plan["next_goal_node"] == "head"
    close(plan["next_target_pose"], exact["head"], tol_m=2e-3, tol_deg=1.0)
    # without the memory (a single state, as `subta plan` sees it) the tail anchors
    single = planner("snake").plan(world(scene))
    assert single["anchor_block"] == "b2"
    assert np.linalg.norm(np.asarray(single["next_target_pose"][:3]) - exact["head"].p) > 0.03


def test_a_first_block_set_down_away_from_the_spot_anchors_with_anchor_first_set_down():
    """snake M3 seed 2: the person set the tail down 23 cm from the assembly spot (the snake is
    60 cm long). Only a lone block within 12 cm of the spot anchored the frame, so the plan had
    no frame and no targets, and body_2 went down with a plane snap, 16 mm off. With
    ``anchor_first_set_down`` the first block set down anchors it wherever it lies."""
    goal = LIB.get("snake").goals[0]
    exact = transform(goal.poses, YAW, (0.25, 0.55, 0.0))
    assert np.linalg.norm(exact["tail"].p[:2] - np.array([0.0, 0.58])) > 0.15
    loose = dict(loose_band(["b0", "b1", "b2", "b3"], random.Random(4)))
    plans = {}
    for on in (False, True):
        p = GedPlanner(GedPlannerParams(anchor_first_set_down=on))
        p.reset(SessionContext(task=LIB.get("snake"), mode="m3", seed=0, rate_hz=20.0, retarget=None))
        scene = dict(loose)
        scene["b0"] = Pose((0.3, 0.3, 0.2))  # carried
        p.plan(world(scene))
        scene["b0"] = exact["tail"]
        scene["b1"] = Pose(tuple(exact["body_1"].p + np.array([0.0, 0.0, 0.1])), exact["body_1"].quaternion)  # brought
        plans[on] = p.plan(world(scene))
        assert p.placed_order == ["b0"]
    assert plans[False]["anchor_block"] is None and plans[False]["frontier"] == []
    plan = plans[True]
    assert plan["anchor_block"] == "b0" and plan["reading"] == {"b0": "tail"}
    assert plan["frontier"][0]["node"] == "body_1"  # the next target first (then the other free slots)
    close(plan["frontier"][0]["pose"], exact["body_1"], tol_m=2e-3, tol_deg=1.0)


def test_two_blocks_that_read_two_ways_are_read_by_the_block_a_hand_brings():
    """snake M3 seed 1: the person laid the head and then body_2. Two blocks side by side with
    the 3 cm shift are as well the tail and body_1 (same edit cost, same fit), and the planner
    read them so: its next slot lay 45 cm from the block the person brought, beyond the head,
    and the block went down without a target snap. With ``disambiguate_reading`` the reading
    whose next slot lies nearest the carried block is taken, on either side."""
    goal = LIB.get("snake").goals[0]
    exact = transform(goal.poses, YAW, AT)

    def run(option: bool, carried_at: Pose) -> dict:
        p = GedPlanner(GedPlannerParams(disambiguate_reading=option))
        p.reset(SessionContext(task=LIB.get("snake"), mode="m3", seed=0, rate_hz=20.0, retarget=None))
        scene = dict(loose_band(["b0", "b1", "b2", "b3"], random.Random(4)))
        for name, node in (("b0", "head"), ("b1", "body_2")):
            scene[name] = Pose((0.3, 0.3, 0.2))  # carried
            p.plan(world(scene))
            scene[name] = exact[node]
            p.plan(world(scene))
        scene["b2"] = Pose((float(carried_at.p[0]), float(carried_at.p[1]), 0.12))  # brought, above its slot
        return p.plan(world(scene))

    def nearest_slot(plan: dict, at: Pose) -> float:
        return min(float(np.linalg.norm(np.asarray(f["pose"][:2]) - at.p[:2])) for f in plan["frontier"])

    # the pair read as (head, body_2): body_1 comes next, beside body_2
    on = run(True, exact["body_1"])
    assert on["reading"] == {"b0": "head", "b1": "body_2"}
    assert nearest_slot(on, exact["body_1"]) < 0.005
    # read as (body_1, tail): body_2 comes next, beyond the head (the frame that puts the
    # goal's tail and body_1 on the two blocks)
    f = exact["head"].compose(goal.poses["body_1"].inverse())
    beyond = f.compose(goal.poses["body_2"])
    assert np.linalg.norm(f.compose(goal.poses["tail"]).p - exact["body_2"].p) < 1e-9  # the same pair
    other = run(True, beyond)
    assert other["reading"] == {"b0": "body_1", "b1": "tail"}
    assert nearest_slot(other, beyond) < 0.005
    # off, the reading does not follow the carried block: one of the two sides has no slot near it
    off = [run(False, at) for at in (exact["body_1"], beyond)]
    assert off[0]["reading"] == off[1]["reading"]
    assert max(nearest_slot(pl, at) for pl, at in zip(off, (exact["body_1"], beyond), strict=True)) > 0.2


def test_a_task_whose_scenes_reach_the_search_imports_the_assignment_solver_at_reset():
    """The kernel's search imports scipy's assignment solver on first use (0.5-0.8 s); the planner
    does that at reset for tasks of SEARCH_MIN_NODES or more blocks, so no planning call pays it,
    and not for smaller tasks, whose scenes never reach the search."""
    import subprocess

    pytest.importorskip("scipy")
    code = (
        "import sys; sys.path.insert(0, {plugins!r})\n"
        "from subta.contracts import SessionContext\n"
        "from subta.tasks.library import TaskLibrary\n"
        "from subta_planning.planner import GedPlanner\n"
        "lib = TaskLibrary()\n"
        "p = GedPlanner()\n"
        "p.reset(SessionContext(task=lib.get('horse'), mode='m3', seed=0, rate_hz=20.0, retarget=None))\n"
        "print('scipy.optimize' in sys.modules)\n"
        "p.reset(SessionContext(task=lib.get('wall-12'), mode='m3', seed=0, rate_hz=20.0, retarget=None))\n"
        "print('scipy.optimize' in sys.modules)\n"
    ).format(plugins=str(ROOT / "plugins"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert r.stdout.split() == ["False", "True"], r.stdout + r.stderr


def test_a_large_task_gets_the_search_budget_and_says_its_plan_is_not_exact():
    """20 blocks lying loose close together: the exact search would take minutes (it froze a
    stack-20 M3 session), so a large task's planning call stops at large_task_max_expansions
    and says so; the 5-block study tasks and an explicit None stay exact."""
    from subta.scene.ged import clear_cache

    goal = LIB.get("stack-20").goals[0]
    names = list(goal.poses)
    scene = loose_band(names, random.Random(3), spacing_m=0.17)  # 15 cm blocks 17 cm apart: neighbours
    p = planner("stack-20")
    assert p.params.max_expansions is None and p.params.large_task_max_expansions == 500
    clear_cache()
    plan = p.plan(world(scene))
    assert plan["exact"] is False and len(plan["mapping"]) == 20
    # the budget only applies from large_task_blocks on (arch has 3 blocks), and an explicit
    # max_expansions applies to every task
    import subta_planning.planner as mod

    seen = []

    def spy(*a, **k):
        seen.append((k.get("max_expansions"), k.get("enumeration_visits")))
        return ged0(*a, **k)

    ged0 = mod.ged
    arch = LIB.get("arch").goals[0].poses
    loose = loose_band(list(arch), random.Random(0), spacing_m=0.17)
    try:
        mod.ged = spy
        for prm in (GedPlannerParams(), GedPlannerParams(large_task_blocks=3, large_task_max_expansions=7),
                    GedPlannerParams(max_expansions=9),
                    GedPlannerParams(large_task_blocks=3, large_task_max_expansions=7, large_task_enumeration_visits=0),
                    GedPlannerParams(large_task_enumeration_visits=0)):
            q = GedPlanner(prm)
            q.reset(SessionContext(task=LIB.get("arch"), mode="m3", seed=0, rate_hz=20.0, retarget=None))
            q.plan(world(loose))
    finally:
        mod.ged = ged0
    # the enumeration's visit budget too goes only to large goals (None: the kernel's default)
    assert seen == [(None, None), (7, None), (9, None), (7, 0), (None, None)]


def test_the_large_task_config_runs_a_12_block_session(tmp_path):
    """configs/m3-large.yaml: the oracle intention and a band that holds 12 and 20 blocks (the
    default config stops at the band with a user error, and the gnn model at 5 blocks)."""
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    rc = load_config(ROOT / "configs" / "m3-large.yaml", ["timeout_s=3", "observers=[]"],
                     {"seed": 2, "output": str(tmp_path / "s")})
    assert rc.config.task == "wall-12"
    res = run_session(rc, get_manager())
    assert res.metrics["task"] == "wall-12" and res.metrics["n_goal"] == 12
    assert (tmp_path / "s" / "metrics.json").exists()


def test_plan_cli_is_exact_for_a_large_task_unless_given_a_budget(tmp_path, capsys):
    """Sessions cap a large task's search (large_task_max_expansions); `subta plan` on one
    state does not, unless --max-expansions says so (then the output says it is a bound)."""
    from subta_planning.states import CASE_TYPES, make_case

    goal = LIB.get("wall-12").goals[0]
    rng = random.Random(0)  # bench_ged.py's draw: its wall-12 partial+loose state 15 (some 5 000 expansions)
    states = [make_case(kind, goal.poses, rng) for kind in CASE_TYPES for _ in range(20)]
    scene = states[20 + 15]
    state = tmp_path / "state.yaml"
    state.write_text("".join(f"- {{name: {n}, xyz_m: {[float(v) for v in p.position]}, "
                             f"quat_xyzw: {[float(v) for v in p.quaternion]}}}\n" for n, p in scene.items()))
    import subta.scene.ged as kernel
    from subta.scene.ged import clear_cache

    clear_cache()  # (exact results are remembered; the capped one first)
    was = kernel.fast_path()
    kernel.fast_path(False)  # the Python search alone (the C path's enumeration finishes this state, below)
    try:
        code, out, err = _run_plan(["plan", "wall-12", "--state", str(state), "--max-expansions", "500"], capsys)
    finally:
        kernel.fast_path(was)
    assert code == 0, err
    assert "search budget hit" in out
    if kernel.fast_path():
        # the plain enumeration in C, before the search, has a budget of its own (visits, not
        # expansions) and proves this state's optimum within it
        clear_cache()
        code, out, err = _run_plan(["plan", "wall-12", "--state", str(state), "--max-expansions", "500"], capsys)
        assert code == 0, err
        assert "search budget hit" not in out and "graph edit distance 32" in out
    code, out, err = _run_plan(["plan", "wall-12", "--state", str(state), "--json"], capsys)
    assert code == 0, err
    plan = json.loads(out)
    assert plan["exact"] is True and plan["distance"] == 32.0
    code, _out, err = _run_plan(["plan", "wall-12", "--state", str(state), "--max-expansions", "0"], capsys)
    assert code == EXIT_USER_ERROR and "--max-expansions" in err


def test_the_rereads_cost_table_gives_the_induced_cost_to_the_last_bit():
    """_reread scores every reading through _InducedCost (its lookups done once); each value must
    be the plain sum written out here, in the same order, to the last bit (sessions stay the
    same), also with costs that do not add up exactly in floating point."""
    import itertools

    from subta.scene.ged import edge_subst_cost, node_subst_cost
    from subta_planning.planner import _InducedCost, _sg_params, current_graph
    from subta_planning.states import CASE_TYPES, make_case

    def _induced_cost(sig, placed, g, gg, costs):
        c = 0.0
        for b in placed:
            c += node_subst_cost(g.nodes[b], gg.nodes[sig[b]], costs)
        for a in placed:
            for b in placed:
                if a == b:
                    continue
                e1, e2 = g.has_edge(a, b), gg.has_edge(sig[a], sig[b])
                if e1 and e2:
                    c += min(edge_subst_cost(g.edges[a, b]["attr"], gg.edges[sig[a], sig[b]]["attr"], costs),
                             costs.edge_del + costs.edge_ins)
                elif e1:
                    c += costs.edge_del
                elif e2:
                    c += costs.edge_ins
        return c

    checked = 0
    for name in ("horse", "pyramid", "tuningfork-ly"):
        task = LIB.get(name)
        goal = task.goals[0]
        rng = random.Random(5)
        for kind in CASE_TYPES:
            for _ in range(3):
                g, _ = current_graph(make_case(kind, goal.poses, rng), task.size_m, _sg_params(GedPlannerParams()))
                placed = list(g.nodes)[:3]
                for costs in (GedCosts(), GedCosts(edge_subst=0.3, node_subst_support=0.7, edge_subst_mode="flat")):
                    fast = _InducedCost(placed, g, goal.graph, costs)
                    for perm in itertools.permutations(list(goal.graph.nodes), len(placed)):
                        sig = dict(zip(placed, perm, strict=True))
                        assert fast(sig) == _induced_cost(sig, placed, g, goal.graph, costs)
                        checked += 1
    assert checked > 1000
