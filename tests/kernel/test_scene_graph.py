"""Properties of the heuristic h: invariance to a rigid motion about the vertical axis (by
less than 45 degrees, see subta.scene.graph) and to each block's box symmetries."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from subta.geometry import Pose, quat_from_matrix, rotation_z
from subta.metrics import BOX_SYMMETRIES
from subta.scene.graph import SceneGraphParams, pointed_axis, scene_graph
from subta.tasks.library import TaskLibrary

LIB = TaskLibrary()
TASKS = [(t, gi) for t in LIB.all() for gi in range(len(t.goals))]


def _labels(g):
    return ({n: (d["orientation"], d["support"]) for n, d in g.nodes(data=True)},
            {(a, b): (d["kind"], d["attr"]) for a, b, d in g.edges(data=True)})


def _moved(poses, yaw, t):
    r = rotation_z(yaw)
    return {n: Pose(tuple(r @ p.p + t), tuple(quat_from_matrix(r @ p.rotation))) for n, p in poses.items()}


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(0, len(TASKS) - 1),
    yaw=st.floats(-0.7, 0.7),
    tx=st.floats(-2, 2), ty=st.floats(-2, 2), tz=st.floats(-1, 1),
)
def test_h_invariant_to_translation_and_vertical_rotation(k, yaw, tx, ty, tz):
    task, gi = TASKS[k]
    poses = task.goals[gi].poses
    before = scene_graph(poses, task.size_m, SceneGraphParams(table_z_m=0.0))
    after = scene_graph(_moved(poses, yaw, np.array([tx, ty, tz])), task.size_m, SceneGraphParams(table_z_m=tz))
    assert _labels(before) == _labels(after)


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, len(TASKS) - 1), yaw=st.floats(-0.7, 0.7))
def test_h_of_goal_poses_is_the_goal_graph(k, yaw):
    task, gi = TASKS[k]
    goal = task.goals[gi]
    again = scene_graph(_moved(goal.poses, yaw, np.zeros(3)), task.size_m, SceneGraphParams(table_z_m=0.0))
    assert _labels(again) == _labels(goal.graph)


def test_far_apart_blocks_have_no_edges():
    size = (0.15, 0.05, 0.03)
    poses = {"a": Pose((0.0, 0.0, 0.015)), "b": Pose((0.5, 0.0, 0.015))}
    assert scene_graph(poses, size).number_of_edges() == 0


def test_lifted_block_is_in_the_air():
    size = (0.15, 0.05, 0.03)
    g = scene_graph({"a": Pose((0.0, 0.0, 0.2))}, size, SceneGraphParams(table_z_m=0.0))
    assert g.nodes["a"]["support"] == "air"


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, len(TASKS) - 1), data=st.data())
def test_h_invariant_to_each_blocks_box_symmetry(k, data):
    """A box turned by 180 degrees about any of its axes looks the same to a tracker (and
    to the person who placed it): h must not read it differently. Before the pointed axis,
    left and right flipped with the block's own axis sign (tuningfork-ly, frame, tower)."""
    task, gi = TASKS[k]
    poses = task.goals[gi].poses
    syms = {n: data.draw(st.integers(0, len(BOX_SYMMETRIES) - 1), label=n) for n in poses}
    turned = {n: Pose(tuple(p.p), tuple(quat_from_matrix(p.rotation @ BOX_SYMMETRIES[syms[n]])))
              for n, p in poses.items()}
    g0 = scene_graph(poses, task.size_m, SceneGraphParams(table_z_m=0.0))
    g1 = scene_graph(turned, task.size_m, SceneGraphParams(table_z_m=0.0))
    assert _labels(g0) == _labels(g1)


def test_pointed_axis_heads_into_one_half_turn():
    for deg in range(-180, 180, 5):
        a = math.radians(deg)
        u = pointed_axis(np.array([math.cos(a), math.sin(a), 0.0]))
        h = math.degrees(math.atan2(u[1], u[0]))
        assert -45.0 - 1e-6 <= h < 135.0, deg
        assert abs(abs(math.cos(a) * u[0] + math.sin(a) * u[1]) - 1.0) < 1e-9  # u or -u


def _random_scene(rng: np.random.Generator, n: int, spread: float) -> dict[str, Pose]:
    """``n`` blocks at random headings, some tilted, some stacked, in a square of ``spread``."""
    from subta.geometry import quat_from_rpy

    poses = {}
    for i in range(n):
        z = float(rng.choice([0.015, 0.045, 0.075, 0.075 + rng.normal(0, 0.01)]))
        tilt = rng.normal(0, 0.05, 2) if rng.random() < 0.3 else (0.0, 0.0)
        roll = float(rng.choice([0.0, math.pi / 2])) + float(tilt[0])
        q = quat_from_rpy(roll, float(tilt[1]), float(rng.uniform(-math.pi, math.pi)))
        poses[f"b{i}"] = Pose((float(rng.uniform(0, spread)), float(rng.uniform(0, spread)), z),
                              tuple(float(v) for v in q))
    return poses


def test_separation_estimate_equals_the_corner_test_to_rounding():
    """h decides a pair from this estimate unless it is within _SEP_TOL of a threshold, so it
    must agree with the corner-by-corner separation far inside that margin, for every pair
    (tilted, standing, overlapping, far apart)."""
    from subta.scene.graph import _SEP_TOL, BlockGeometry, _footprint_separation, _separation_estimate

    rng = np.random.default_rng(0)
    size = (0.15, 0.05, 0.03)
    worst, pairs = 0.0, 0
    for _ in range(300):
        geo = [BlockGeometry(p, size) for p in _random_scene(rng, 6, 0.5).values()]
        for a in geo:
            for b in geo:
                if a is not b:
                    worst = max(worst, abs(_separation_estimate(a, b) - _footprint_separation(a, b)))
                    pairs += 1
    assert pairs == 300 * 30
    assert worst < 1e-3 * _SEP_TOL


def test_h_equals_the_plain_all_pairs_rules():
    """``scene_graph`` tests each pair's footprints only where cheap checks leave it open; the
    graph must be the one the rules give with every pair tested (written out here)."""
    from subta.scene.graph import BlockGeometry, _footprint_separation, _front

    def plain(poses, size, prm):
        geo = {k: BlockGeometry(p, size) for k, p in poses.items()}
        g = nx.DiGraph()
        for n in geo:
            g.add_node(n, orientation=geo[n].orientation, support="table")
        for a in geo:
            for b in geo:
                ga, gb = geo[a], geo[b]
                if a != b and abs(gb.bottom - ga.top) <= prm.contact_tol_m and _footprint_separation(ga, gb) < -1e-4:
                    off = float((gb.c - ga.c) @ ga.pu)
                    pos = 1 if abs(off) < prm.center_tol_m else (3 if off > 0 else 2)
                    g.add_edge(a, b, attr=(gb.orientation, _front(ga, gb), pos, 0))
                    g.nodes[b]["support"] = "block"
        parents = {frozenset(e) for e in g.edges}
        for a in geo:
            for b in geo:
                ga, gb = geo[a], geo[b]
                if (a == b or frozenset((a, b)) in parents or abs(ga.bottom - gb.bottom) > prm.same_height_tol_m
                        or _footprint_separation(ga, gb) > prm.neighbor_gap_m):
                    continue
                d = gb.c - ga.c
                along = float(d @ ga.pu)
                if abs(along) < prm.center_tol_m:
                    along = float(d @ ga.pv)
                g.add_edge(a, b, attr=(gb.orientation, _front(ga, gb), 0, 2 if along > 0 else 1))
        for n in geo:
            if g.nodes[n]["support"] == "table" and abs(geo[n].bottom - prm.table_z_m) > prm.contact_tol_m:
                g.nodes[n]["support"] = "air"
        return g

    rng = np.random.default_rng(1)
    size = (0.15, 0.05, 0.03)
    prm = SceneGraphParams(table_z_m=0.0)
    edges = 0
    for k in range(200):
        poses = _random_scene(rng, 8, 0.3 + 0.5 * (k % 3))
        got, want = scene_graph(poses, size, prm), plain(poses, size, prm)
        assert {n: (d["orientation"], d["support"]) for n, d in got.nodes(data=True)} == \
            {n: (d["orientation"], d["support"]) for n, d in want.nodes(data=True)}
        assert {(a, b): d["attr"] for a, b, d in got.edges(data=True)} == \
            {(a, b): d["attr"] for a, b, d in want.edges(data=True)}
        edges += want.number_of_edges()
    assert edges > 200  # the scenes are crowded enough to have relations
