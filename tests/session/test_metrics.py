"""Metrics on hand-made placements with known errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from subta.geometry import Pose, quat_from_matrix, rotation_z
from subta.metrics import box_angle_deg, placement_metrics
from subta.tasks.library import TaskLibrary

ARCH = TaskLibrary().get("arch")
GOALS = [(g.name, g.poses) for g in ARCH.goals]


def _world(poses, yaw=0.4, t=(0.1, 0.5, 0.0)):
    r = rotation_z(yaw)
    return {n: Pose(tuple(r @ p.p + np.array(t)), tuple(quat_from_matrix(r @ p.rotation))) for n, p in poses.items()}


def test_perfect_placement_anywhere_on_the_table():
    w = _world(ARCH.goals[0].poses)
    placed = [(f"b{i}", w[n]) for i, n in enumerate(["leg_left", "leg_right", "lintel"])]
    m = placement_metrics(placed, GOALS, 0.04, 15)
    assert m.success and m.progress == 1.0
    assert m.pos_err_m == pytest.approx(0.0, abs=1e-9) and m.ori_err_deg == pytest.approx(0.0, abs=1e-4)


def test_known_position_and_orientation_errors():
    w = _world(ARCH.goals[0].poses, yaw=0.0, t=(0, 0, 0))
    lintel = w["lintel"]
    moved = Pose(tuple(lintel.p + np.array([0.0, 0.02, 0.0])),
                 tuple(quat_from_matrix(rotation_z(math.radians(6)) @ lintel.rotation)))
    leg = w["leg_right"]
    leg_moved = Pose(tuple(leg.p + np.array([0.01, 0.0, 0.0])), leg.quaternion)
    # The anchor is the first placed block; the order of the others does not matter.
    placed = [("a", w["leg_left"]), ("c", moved), ("b", leg_moved)]
    m = placement_metrics(placed, GOALS, 0.04, 15)
    assert m.pos_err_m == pytest.approx((0.02 + 0.01) / 2, abs=1e-9)
    assert m.ori_err_deg == pytest.approx(6.0 / 2, abs=1e-6)
    assert m.success


def test_out_of_tolerance_counts_against_progress():
    w = _world(ARCH.goals[0].poses)
    far = Pose(tuple(w["lintel"].p + np.array([0.1, 0, 0])), w["lintel"].quaternion)
    m = placement_metrics([("a", w["leg_left"]), ("b", w["leg_right"]), ("c", far)], GOALS, 0.04, 15)
    assert not m.success and m.progress == pytest.approx(2 / 3)
    assert m.pos_err_m == pytest.approx(0.05, abs=1e-9)


def test_partial_and_empty():
    w = _world(ARCH.goals[0].poses)
    m = placement_metrics([("a", w["leg_left"]), ("b", w["leg_right"])], GOALS, 0.04, 15)
    assert m.progress == pytest.approx(2 / 3) and not m.success
    empty = placement_metrics([], GOALS, 0.04, 15)
    assert empty.progress == 0.0 and empty.pos_err_m is None


def test_box_symmetry_is_not_an_error():
    p = Pose((0, 0, 0))
    flipped = Pose((0, 0, 0), tuple(quat_from_matrix(np.diag([-1.0, -1.0, 1.0]))))
    assert box_angle_deg(p, flipped) == pytest.approx(0.0, abs=1e-6)
    turned = Pose((0, 0, 0), tuple(quat_from_matrix(rotation_z(math.radians(90)))))
    assert box_angle_deg(p, turned) == pytest.approx(90.0, abs=1e-6)


def test_anchor_starting_with_another_block():
    # The operator starts with the right leg; it becomes the anchor and matches goal node leg_right.
    w = _world(ARCH.goals[0].poses)
    placed = [("x", w["leg_right"]), ("y", w["leg_left"]), ("z", w["lintel"])]
    m = placement_metrics(placed, GOALS, 0.04, 15)
    assert m.success and m.pos_err_m == pytest.approx(0.0, abs=1e-9)


def test_anchor_of_the_wrong_orientation_class_is_not_correct():
    w = _world(ARCH.goals[0].poses)
    lying = Pose(tuple(w["leg_left"].p), (0.0, 0.0, 0.0, 1.0))  # a leg lying instead of standing
    m = placement_metrics([("a", lying), ("b", w["leg_right"]), ("c", w["lintel"])], GOALS, 0.04, 15, ARCH.size_m)
    # A lying block can only stand for the lying lintel, so the legs are far off.
    assert not m.success and m.per_block[0]["goal_node"] == "lintel"
    tower = TaskLibrary().get("arch")
    standing = placement_metrics([("a", w["leg_left"])], [(g.name, {"lintel": g.poses["lintel"]}) for g in tower.goals],
                                 0.04, 15, ARCH.size_m)
    assert standing.per_block[0]["correct"] is False


def test_a_goal_variant_is_chosen_by_its_correct_blocks_not_by_position_alone():
    """Horse's tail may lie or lie on its side (two goal variants, 1 cm apart). A lying tail
    put down a little toward the side-lying tail's spot is the lying variant's tail, within
    tolerance, not a side-lying tail turned 90 deg (the main job of session 11)."""
    horse = TaskLibrary().get("horse")
    goals = [(g.name, g.poses) for g in horse.goals]
    lie = dict(goals)["default"]
    side = dict(goals)["tail-side-lie"]
    w = _world(lie)
    ws = _world(side)
    tail = Pose(tuple(w["tail"].p + 0.7 * (ws["tail"].p - w["tail"].p)), w["tail"].quaternion)
    order = ["leg_front", "leg_back", "body", "neck"]
    placed = [(f"b{i}", w[n]) for i, n in enumerate(order)] + [("b4", tail)]
    m = placement_metrics(placed, goals, 0.04, 15, horse.size_m)
    assert m.goal == "default"
    assert m.success and m.n_correct == 5
    assert m.ori_err_deg == pytest.approx(0.0, abs=1e-4)
    # position alone prefers the other variant: its tail spot is the nearer one
    d_lie = float(np.linalg.norm(tail.p - w["tail"].p))
    d_side = float(np.linalg.norm(tail.p - ws["tail"].p))
    assert d_side < d_lie


def test_block_off_the_table_is_lost_not_placed():
    from subta.session.runner import _placed_blocks

    up = (0.0, 0.0, 0.0, 1.0)
    initial = {"b0": Pose((0.0, 0.3, 0.015), up), "b1": Pose((0.2, 0.3, 0.015), up), "b2": Pose((0.3, 0.3, 0.015), up)}
    final = {"b0": Pose((0.0, 0.6, 0.015), up), "b1": Pose((0.2, 1.2, -0.74), up), "b2": Pose((0.3, 0.3, 0.015), up)}
    released = {"b0": 1.0, "b1": 2.0, "b2": 3.0}
    placed = [n for n, _p in _placed_blocks(final, initial, released, None)]
    assert placed == ["b0"]  # b1 fell to the floor, b2 never moved
