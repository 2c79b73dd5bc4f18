"""Properties of the heuristic h: invariance to a rigid motion about the vertical axis (by
less than 45 degrees, see subta.scene.graph) and to each block's box symmetries."""

from __future__ import annotations

import math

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
