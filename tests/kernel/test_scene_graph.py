"""Properties of the heuristic h: invariance to a rigid motion about the vertical axis."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from subta.geometry import Pose, quat_from_matrix, rotation_z
from subta.scene.graph import SceneGraphParams, scene_graph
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
    yaw=st.floats(-math.pi, math.pi),
    tx=st.floats(-2, 2), ty=st.floats(-2, 2), tz=st.floats(-1, 1),
)
def test_h_invariant_to_translation_and_vertical_rotation(k, yaw, tx, ty, tz):
    task, gi = TASKS[k]
    poses = task.goals[gi].poses
    before = scene_graph(poses, task.size_m, SceneGraphParams(table_z_m=0.0))
    after = scene_graph(_moved(poses, yaw, np.array([tx, ty, tz])), task.size_m, SceneGraphParams(table_z_m=tz))
    assert _labels(before) == _labels(after)


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, len(TASKS) - 1), yaw=st.floats(-math.pi, math.pi))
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
