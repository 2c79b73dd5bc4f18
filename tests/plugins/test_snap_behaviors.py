"""The nine behaviors of Table II, driven tick by tick with hand-made world states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from subta.contracts import HANDS, RobotCommand, RobotObservation, SessionContext, TrackedBlock, WorldState
from subta.geometry import Pose, quat_angle_deg, quat_from_matrix, quat_from_rpy, quat_multiply, rotation_z
from subta.tasks.library import TaskLibrary
from subta_support.behaviors import SnapBehaviors, SnapParams

DOWN = tuple(quat_from_matrix(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])))  # z down, y along +x
TASK = TaskLibrary().get("arch")


class Rig:
    """A world with one block on the table and a perfect robot: the EE goes where commanded."""

    def __init__(self, mode="m2", plan=None, extra=None, **params):
        # The rig moves its tracked block by hand (it jumps between ticks), which a held block in a
        # real gripper does not: the held block's pose in the gripper is the grasp's reading here
        # unless a test asks for the carry's mean (offset_average_ticks, the default since session 28).
        params.setdefault("offset_average_ticks", 0)
        self.b = SnapBehaviors(SnapParams(**params))
        self.b.reset(SessionContext(task=TASK, mode=mode, seed=0, rate_hz=20.0, retarget=None))
        self.block = Pose((0.0, 0.5, 0.015))
        self.ee = {h: Pose((0.3 * (1 if h == "right" else -1), 0.3, 0.25), DOWN) for h in HANDS}
        self.grasped = {h: None for h in HANDS}
        self.plan = plan
        self.extra = dict(extra or {})  # more blocks, by name
        self.t = 0.0
        self.events = []
        self.choice: dict = {}  # the robot's ee_choice (which offered equivalent it drove to)
        self.tracked: dict | None = None  # what the tracker reports, when not the blocks themselves

    def tick(self, right_pose, grip=False):
        self.t += 0.05
        blocks = {"b0": self.block, **self.extra}
        obs = RobotObservation(ee=dict(self.ee), gripper_width_m={h: 0.0 if self.grasped[h] else 0.08 for h in HANDS},
                               joints={}, grasped=dict(self.grasped), blocks=blocks, ee_choice=dict(self.choice))
        world = WorldState(tick=int(self.t * 20), t_s=self.t, robot=obs,
                           blocks=self.tracked if self.tracked is not None else
                           {n: TrackedBlock(p) for n, p in blocks.items()}, plan=self.plan)
        cmd = RobotCommand(ee_target={"left": self.ee["left"], "right": right_pose},
                           gripper_closed={"left": False, "right": grip})
        out = self.b.adjust(world, cmd)
        self.events += world.behaviors.get("events", [])
        self.ee["right"] = out.ee_target["right"]
        return out, world.behaviors["right"]

    def states(self):
        return [e["to"] for e in self.events if e["type"] == "behavior"]


def test_approach_then_snap_to_object_drives_to_the_grasp_pose():
    rig = Rig()
    _, st = rig.tick(Pose((0.0, 0.5, 0.20), DOWN))
    assert st["state"] == "approach_object"
    out, st = rig.tick(Pose((0.02, 0.51, 0.05), DOWN))  # 3.6 cm from the grasp point < delta1
    assert st["state"] == "snap_to_object" and st["highlight_block"] == "b0"
    target = rig.b.hands["right"].grasp_pose
    # The EE (at the hand's last pose, 2 cm off to the side) is first driven over the grasp
    # pose at its own height, then down (object_snap_over_m).
    assert np.allclose(out.ee_target["right"].p, [target.p[0], target.p[1], 0.2], atol=1e-9)
    # Centred across the block's width; along its length it stays where the hand aims (2 cm).
    assert np.allclose(target.p[:2], [0.02, 0.5], atol=1e-9)
    assert target.p[2] == np.float64(0.03 - 0.012)
    assert target.rotation[2, 2] < -0.999  # approach axis down
    assert abs(target.rotation[:, 1] @ np.array([0.0, 1.0, 0.0])) > 0.999  # fingers close across the width
    out, st = rig.tick(Pose((0.02, 0.51, 0.05), DOWN))  # over it (the perfect robot): down
    assert st["state"] == "snap_to_object" and np.allclose(out.ee_target["right"].p, target.p, atol=1e-12)
    out, st = rig.tick(Pose((0.02, 0.51, 0.05), DOWN))
    assert st["state"] == "align_with_object"
    assert "snap" in rig.events[1]["cause"] or "delta1" in rig.events[1]["cause"]


def test_lifting_past_delta2_overrides_a_snap():
    rig = Rig()
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig.tick(Pose((0.0, 0.5, 0.05), DOWN))
    _, st = rig.tick(Pose((0.0, 0.5, 0.05 + 0.06), DOWN))
    assert st["state"] == "free"
    assert rig.events[-1]["cause"].startswith("controller lifted past delta2")


def test_grasp_align_surface_unsnap_approach_snap_release():
    rig = Rig()
    hand = Pose((0.0, 0.5, 0.05), DOWN)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig.tick(hand)
    rig.tick(hand)  # align_with_object
    _, st = rig.tick(hand, grip=True)
    assert st["state"] == "grasp_object"
    assert any(e.get("feedback") == "haptic_click" for e in rig.events)
    rig.grasped["right"] = "b0"
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "align_with_surface"
    # On-plane: the hand dips and moves sideways; the EE keeps its height and follows x, y.
    out, st = rig.tick(Pose((0.03, 0.52, 0.02), DOWN), grip=True)
    assert st["state"] == "align_with_surface" and st["highlight_plane"]
    assert out.ee_target["right"].p[2] == np.float64(0.018) and out.ee_target["right"].p[0] == 0.03
    # Lift past delta2: safe lift, then free approach.
    out, st = rig.tick(Pose((0.03, 0.52, 0.05 + 0.06), DOWN), grip=True)
    assert st["state"] == "unsnap_surface"
    rig.ee["right"] = Pose((0.03, 0.52, 0.08), DOWN)
    out, st = rig.tick(Pose((0.03, 0.52, 0.2), DOWN), grip=True)
    assert st["state"] == "approach_surface"
    # Carry the block (it hangs from the EE) high, then bring it near the table again.
    rig.block = Pose((0.2, 0.5, 0.1))
    out, st = rig.tick(Pose((0.2, 0.5, 0.3), DOWN), grip=True)
    assert st["state"] == "approach_surface"
    out, st = rig.tick(Pose((0.2, 0.5, 0.018 + 0.03), DOWN), grip=True)  # block bottom 3 cm above the table
    assert st["state"] == "snap_to_surface"
    # The EE is driven so that the held block rests level on the table (slight press).
    snapped = out.ee_target["right"]
    off = rig.b.hands["right"].grasp_offset
    block_at = snapped.compose(off)
    assert abs(block_at.p[2] - (0.015 - 0.002)) < 1e-6
    out, st = rig.tick(Pose((0.2, 0.5, 0.05), DOWN), grip=False)
    assert st["state"] == "release_object" and out.gripper_closed["right"] is False
    rig.grasped["right"] = None
    out, st = rig.tick(Pose((0.2, 0.5, 0.05), DOWN))
    assert st["state"] == "free"
    assert rig.states() == ["approach_object", "snap_to_object", "align_with_object", "grasp_object",
                            "align_with_surface", "unsnap_surface", "approach_surface", "snap_to_surface",
                            "release_object", "free"]


def _m3_carrying(target, ee_z=0.2, offset=(0.0, 0.0, 0.018), **params):
    """An M3 rig whose right hand carries b0 (held ``offset`` along the EE, in Approach Surface)
    toward the planned ``target`` (x, y, z, quaternion), the EE ``ee_z`` up beside it, and the
    hand pose that brings the block within target_snap_m of it: (rig, hand state, hand)."""
    rig = Rig(mode="m3", plan={"next_target_pose": target, "next_target_block": "b0", "anchor_block": "b1"},
              **params)
    b = rig.b.hands["right"]
    b.state, b.block = "approach_surface", "b0"
    b.grasp_offset = Pose(offset)
    rig.grasped["right"] = "b0"
    rig.ee["right"] = Pose((target[0] - 0.01, target[1] + 0.01, ee_z), DOWN)
    return rig, b, Pose((target[0] + 0.02, target[1] + 0.01, target[2] + 0.018 + 0.01), DOWN)


def test_m3_snaps_to_the_planned_target_pose():
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(95))]  # held block's yaw is 90
    # The block 1.8 cm along the EE approach axis; the hand so that it would be 3 cm from the
    # target: within target_snap_m.
    rig, b, hand = _m3_carrying(target)
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface" and st["highlight_target"] == target
    # First over the target at the EE's current (higher) height, not diagonally down to it.
    over = out.ee_target["right"]
    assert np.allclose(over.p[:2], b.hold_pose.p[:2], atol=1e-9) and abs(over.p[2] - 0.2) < 1e-9
    # Once the EE is over the target, straight down to the target pose (slight press).
    rig.ee["right"] = Pose(tuple(over.p), over.quaternion)
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"
    block_at = out.ee_target["right"].compose(b.grasp_offset)
    assert np.allclose(block_at.p, [0.25, 0.55, 0.013], atol=1e-6)


def test_m3_without_pick_intention_offers_no_help():
    rig = Rig(mode="m3")
    rig.b.hands["right"].state = "free"
    world_intent = {"right": {"action": "withdraw"}, "left": {"action": "idle"}}
    obs = RobotObservation(ee=dict(rig.ee), gripper_width_m={h: 0.08 for h in HANDS}, joints={},
                           grasped={h: None for h in HANDS}, blocks={"b0": rig.block})
    w = WorldState(tick=1, t_s=0.05, robot=obs, blocks={"b0": TrackedBlock(rig.block)}, intention=world_intent)
    rig.b.adjust(w, RobotCommand({"left": rig.ee["left"], "right": Pose((0, 0.5, 0.05), DOWN)},
                                 {"left": False, "right": False}))
    assert w.behaviors["right"]["state"] == "free"
    w.intention = {"right": {"action": "pick-up"}, "left": {"action": "idle"}}
    rig.b.adjust(w, RobotCommand({"left": rig.ee["left"], "right": Pose((0, 0.5, 0.15), DOWN)},
                                 {"left": False, "right": False}))
    assert w.behaviors["right"]["state"] == "approach_object"


def test_moving_away_sideways_or_an_unreachable_grasp_releases_the_snap():
    rig = Rig()
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    out, st = rig.tick(Pose((0.0, 0.5, 0.05), DOWN))
    assert st["state"] == "snap_to_object"
    _, st = rig.tick(Pose((0.15, 0.5, 0.02), DOWN))  # the person reaches for something else
    assert st["state"] == "free" and rig.events[-1]["cause"] == "controller moved away sideways (override)"
    # A grasp pose the arm never reaches: the snap gives up instead of freezing the hand.
    rig2 = Rig(snap_timeout_s=0.5)
    rig2.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig2.tick(Pose((0.0, 0.5, 0.05), DOWN))
    stuck = Pose((0.0, 0.5, 0.14), DOWN)
    for _ in range(12):
        rig2.ee["right"] = stuck  # the robot does not get there
        _, st = rig2.tick(Pose((0.0, 0.5, 0.05), DOWN))
        if st["state"] != "snap_to_object":
            break
    assert st["state"] == "free"
    assert rig2.events[-1]["cause"] == "grasp pose not reached in time"


def test_snap_keeps_an_end_grasp_inside_the_block():
    rig = Rig()
    rig.tick(Pose((0.07, 0.5, 0.2), DOWN))
    out, st = rig.tick(Pose((0.09, 0.51, 0.05), DOWN))  # aiming past the end of the 15 cm block
    assert st["state"] == "snap_to_object"
    assert np.allclose(out.ee_target["right"].p[:2], [0.075 - 0.02, 0.5], atol=1e-9)


def test_a_block_just_let_go_is_not_snapped_to_again_until_the_hand_moved_away():
    """The withdrawal after a release must not drive the gripper back onto the block."""

    def run(**params):
        rig = Rig(**params)
        rig.grasped["right"] = "b0"
        near = Pose((0.0, 0.5, 0.04), DOWN)
        rig.tick(near, grip=True)
        rig.grasped["right"] = None  # the fingers opened: the block is down
        states = [rig.tick(near)[1]["state"] for _ in range(5)]  # hovering right above it
        later = [rig.tick(Pose((0.0, 0.5, 0.04 + 0.01 * k), DOWN))[1]["state"] for k in range(40)]
        return states, later, rig

    states, later, _ = run()
    assert "approach_object" not in states and "snap_to_object" not in states
    assert "approach_object" in later  # after released_clear_s (1.5 s) help is offered again
    states0, _, _ = run(released_clear_m=0.0, released_clear_s=0.0)
    assert "snap_to_object" in states0  # without the rule it snaps straight back onto it


def test_no_snap_onto_the_block_under_one_just_let_go_nor_onto_any_block_that_carries_one():
    """tower M2 seed 0: the right hand let go of level 3 on level 2; on the next tick Snap to
    Object drove the open gripper onto level 2 under it and knocked the tower apart."""
    top = Pose((0.0, 0.5, 0.045), tuple(quat_from_rpy(0, 0, math.pi / 2)))  # crosswise on b0
    rig = Rig(extra={"b1": top})
    rig.grasped["right"] = "b1"
    near = Pose((0.0, 0.5, 0.07), DOWN)
    rig.tick(near, grip=True)
    rig.grasped["right"] = None  # let go of b1 on b0
    for _ in range(5):
        rig.tick(near)
    assert "approach_object" not in rig.states()
    # later, with the hand well away and back: b0 (it carries b1) is never offered, b1 is
    for k in range(40):
        rig.tick(Pose((0.0, 0.5, 0.07 + 0.01 * k), DOWN))
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    blocks = [e["block"] for e in rig.events if e["type"] == "behavior" and e["to"] == "approach_object"]
    assert blocks and set(blocks) == {"b1"}


def test_a_block_grasped_by_hand_still_gets_placement_support():
    """M3 without a pick intention offers no Snap to Object; once the person grasps the block
    themselves, the placement behaviors take over as after a snapped grasp."""

    def run(**params):
        rig = Rig(mode="m2", **params)
        rig.grasped["right"] = "b0"  # fingers closed on the block by hand
        rig.tick(Pose((0.0, 0.5, 0.02), DOWN), grip=True)
        for k in range(1, 12):  # then the person lifts it
            rig.tick(Pose((0.0, 0.5, 0.02 + 0.01 * k), DOWN), grip=True)
        return rig

    rig = run()
    assert rig.states()[:3] == ["align_with_surface", "unsnap_surface", "approach_surface"]
    assert rig.events[0]["cause"] == "block grasped by hand (no Snap to Object)"
    assert run(support_manual_grasps=False).states() == []


def _m3_tick(rig, t, action, hand_pose):
    obs = RobotObservation(ee=dict(rig.ee), gripper_width_m={h: 0.08 for h in HANDS}, joints={},
                           grasped={h: None for h in HANDS}, blocks={"b0": rig.block})
    w = WorldState(tick=int(round(t * 20)), t_s=t, robot=obs, blocks={"b0": TrackedBlock(rig.block)},
                   intention={"right": {"action": action}, "left": {"action": "idle"}})
    rig.b.adjust(w, RobotCommand({"left": rig.ee["left"], "right": hand_pose}, {"left": False, "right": False}))
    return w.behaviors["right"]["state"]


def test_m3_approach_outlasts_a_flickering_pick_estimate():
    far = Pose((0, 0.5, 0.15), DOWN)  # within the approach radius, beyond delta1
    for hold, expect in ((0.5, ["approach_object"] * 6 + ["free"]), (0.0, ["approach_object", "free"])):
        rig = Rig(mode="m3", pick_hold_s=hold)
        seen = [_m3_tick(rig, 0.05, "pick-up", far)]
        # The estimate drops to withdraw and stays there: with a 0.5 s hold the approach
        # survives the first 0.5 s of it (calls 0.1 s apart here), then ends.
        for k in range(1, len(expect)):
            seen.append(_m3_tick(rig, 0.05 + 0.1 * k, "withdraw", far))
        assert seen == expect, (hold, seen)
    # A flicker shorter than the hold changes nothing.
    rig = Rig(mode="m3")
    states = [_m3_tick(rig, 0.05 * (k + 1), a, far) for k, a in enumerate(
        ["pick-up", "withdraw", "withdraw", "pick-up", "withdraw", "pick-up", "pick-up"])]
    assert states == ["approach_object"] * 7


def _carry_to_snap(rig, hand_z=0.018 + 0.03):
    """Grasp b0 with the right hand, lift it out and bring it down to ``hand_z`` (by default its
    bottom 3 cm above the table): Snap to Surface."""
    hand = Pose((0.0, 0.5, 0.05), DOWN)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig.tick(hand)
    rig.tick(hand)
    rig.tick(hand, grip=True)
    rig.grasped["right"] = "b0"
    rig.tick(hand, grip=True)
    rig.tick(Pose((0.0, 0.5, 0.05 + 0.06), DOWN), grip=True)
    rig.ee["right"] = Pose((0.0, 0.5, 0.08), DOWN)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN), grip=True)
    rig.block = Pose((0.2, 0.5, 0.1))
    rig.tick(Pose((0.2, 0.5, 0.3), DOWN), grip=True)
    out, st = rig.tick(Pose((0.2, 0.5, hand_z), DOWN), grip=True)
    assert st["state"] == "snap_to_surface"
    return out


def test_a_surface_snap_the_arm_cannot_finish_gives_the_hand_back_when_asked_to():
    """surface_stall_s > 0: an EE held 2.6 cm above the snap pose (a wrist at its limit) makes no
    progress, and after surface_stall_s the snap leaves the hand free; with 0 it holds on."""
    for stall in (0.0, 0.5):
        rig = Rig(surface_stall_s=stall)
        out = _carry_to_snap(rig)
        hold = out.ee_target["right"]
        stuck = Pose((hold.p[0], hold.p[1], hold.p[2] + 0.026), DOWN)
        states = []
        for _ in range(30):  # 1.5 s
            rig.ee["right"] = stuck
            _, st = rig.tick(Pose((0.2, 0.5, 0.048), DOWN), grip=True)
            states.append(st["state"])
        if stall == 0.0:
            assert set(states) == {"snap_to_surface"}
        else:
            left = states.index("approach_surface")
            assert 0.45 <= left * 0.05 <= 0.65, left
            assert rig.events[-1]["cause"].startswith("surface pose not reached (2.6 cm off")
            assert set(states[left:]) == {"approach_surface"}  # no new snap until the block is let go
    # An EE that keeps coming closer is not given up on.
    rig = Rig(surface_stall_s=0.5)
    out = _carry_to_snap(rig)
    hold = out.ee_target["right"]
    for k in range(20):
        rig.ee["right"] = Pose((hold.p[0], hold.p[1], hold.p[2] + 0.04 - 0.003 * k), DOWN)
        _, st = rig.tick(Pose((0.2, 0.5, 0.048), DOWN), grip=True)
        assert st["state"] == "snap_to_surface", k


def test_snap_to_object_tilts_the_grasp_with_a_leaning_block():
    """tower M2 seed 17: a block left leaning 23 deg on the one below; the straight-down grasp
    closed over its highest edge, on air, 33 times. The grasp now follows the block's tilt:
    the fingers come down along its upward axis and close across its faces."""
    tilt = math.radians(20.0)
    r_b = np.array([[1.0, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    for follow, tilted in ((45.0, True), (0.0, False)):
        rig = Rig(grasp_follow_tilt_deg=follow)
        rig.block = Pose((0.0, 0.5, 0.03), tuple(quat_from_matrix(r_b)))
        rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
        out, st = rig.tick(Pose((0.01, 0.51, 0.06), DOWN))
        assert st["state"] == "snap_to_object"
        g = rig.b.hands["right"].grasp_pose
        up = r_b[:, 2]
        z = g.rotation[:, 2]
        if tilted:
            assert float(z @ -up) > 1 - 1e-9
            assert abs(float(g.rotation[:, 1] @ r_b[:, 1])) > 1 - 1e-9  # closing across the narrow faces
            local = r_b.T @ (np.asarray(g.p) - np.asarray(rig.block.p))
            half = rig.b.size / 2
            assert np.all(np.abs(local[:2]) <= half[:2] + 1e-9)
            assert math.isclose(local[2], half[2] - rig.b.params.grasp_depth_m, abs_tol=1e-9)
        else:
            assert float(z @ np.array([0.0, 0, -1])) > 1 - 1e-9  # straight down when switched off


def test_target_servo_moves_the_held_block_onto_its_target():
    """Opt-in target_servo_gain: the block sits 4 mm off in the gripper from the offset measured
    at the grasp; the snap, closing the loop on the tracked block, puts it on its target
    (within a tenth of a millimetre); with the gain at 0 it stays 4 mm off."""
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(90))]
    true_offset = Pose((0.004, 0.0, 0.018))  # where the block really is in the EE frame
    for gain, want_mm in ((0.3, 0.1), (0.0, None)):
        rig = Rig(mode="m3", plan={"next_target_pose": target, "next_target_block": "b0", "anchor_block": "b1"},
                  target_servo_gain=gain)
        b = rig.b.hands["right"]
        b.state, b.block = "approach_surface", "b0"
        b.grasp_offset = Pose((0.0, 0.0, 0.018))  # what the grasp measured
        rig.grasped["right"] = "b0"
        hand = Pose((0.26, 0.56, 0.015 + 0.018 + 0.01), DOWN)
        rig.ee["right"] = Pose((0.25, 0.55, 0.05), DOWN)
        for _ in range(40):
            rig.block = rig.ee["right"].compose(true_offset)  # the tracker sees the block where it is
            out, st = rig.tick(hand, grip=True)
            assert st["state"] == "snap_to_surface"
        rig.block = rig.ee["right"].compose(true_offset)
        off_mm = 1000 * float(np.linalg.norm(np.asarray(rig.block.p[:2]) - np.asarray(target[:2])))
        if want_mm is None:
            assert abs(off_mm - 4.0) < 0.1, off_mm
        else:
            assert off_mm < want_mm, off_mm


def _snapped_grasp(rig):
    """A snapped grasp with the hand 1 cm beside and 3.2 cm above the grasp pose (so the
    re-index offset is not zero), into align_with_surface. Returns the hand and the state."""
    hand = Pose((0.02, 0.51, 0.05), DOWN)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig.tick(hand)
    rig.tick(hand)  # align_with_object
    rig.tick(hand, grip=True)
    rig.grasped["right"] = "b0"
    _, st = rig.tick(hand, grip=True)  # align_with_surface, re-indexed
    return hand, st


def _snapped_grasp_then_carry(rig):
    """The snapped grasp above, then the safe lift into approach_surface. Returns the hand."""
    _snapped_grasp(rig)
    up = Pose((0.02, 0.51, 0.05 + 0.06), DOWN)
    rig.tick(up, grip=True)  # unsnap_surface
    rig.ee["right"] = Pose((0.02, 0.50, 0.08), DOWN)
    _, st = rig.tick(Pose((0.02, 0.51, 0.2), DOWN), grip=True)
    assert st["state"] == "approach_surface"
    return Pose((0.22, 0.51, 0.2), DOWN)


def test_after_a_release_the_ee_keeps_the_grasp_offset_until_clear_then_fades_it_out():
    rig = Rig()
    hand = _snapped_grasp_then_carry(rig)
    offset = rig.b.hands["right"].reindex
    assert offset is not None and np.linalg.norm(offset.p) > 0.03
    rig.tick(hand, grip=True)
    _, st = rig.tick(hand, grip=False)  # let go where the hand is (no snap)
    assert st["state"] == "release_object"
    held = hand.compose(offset)  # where the EE holds the block: 1 cm beside and 3.2 cm below the hand
    assert abs(held.p[1] - (hand.p[1] - 0.01)) < 1e-9 and abs(held.p[2] - (hand.p[2] - 0.032)) < 1e-9
    rig.grasped["right"] = None
    out, st = rig.tick(hand)
    assert st["state"] == "free" and rig.events[-1]["cause"] == "block released"
    # The open fingers stay where they let go sideways; below the hand the offset is not kept:
    # the EE goes straight up to the hand's height.
    up = np.array([held.p[0], held.p[1], hand.p[2]])
    out, _ = rig.tick(hand)
    assert np.allclose(out.ee_target["right"].p, up, atol=1e-9)
    # The EE is 3.7 cm up (< release_hold_offset_m = 4 cm): still beside the hand.
    raised = Pose((hand.p[0], hand.p[1], hand.p[2] + 0.005), DOWN)
    out, _ = rig.tick(raised)
    assert np.allclose(out.ee_target["right"].p, up + [0, 0, 0.005], atol=1e-9)
    # 5 cm up (the EE gets there a tick later): the fade begins then and takes release_fade_s
    # (0.5 s = 10 ticks).
    clear = Pose((hand.p[0], hand.p[1], hand.p[2] + 0.02), DOWN)
    out, _ = rig.tick(clear)
    full = 0.01
    assert np.allclose(out.ee_target["right"].p, np.array(clear.p) + [0, -full, 0], atol=1e-9)
    gaps = []
    for _ in range(11):
        out, st = rig.tick(clear)
        gaps.append(float(np.linalg.norm(out.ee_target["right"].p - clear.p)))
    assert abs(gaps[0] - full) < 1e-9  # the first tick with the EE 4 cm up: the fade starts
    assert all(b < a for a, b in zip(gaps, gaps[1:], strict=False))  # then it shrinks every tick ...
    assert max(a - b for a, b in zip(gaps, gaps[1:], strict=False)) < 0.11 * full  # ... by a tenth: no jump
    assert gaps[-1] < 1e-9
    out, _ = rig.tick(clear)
    assert np.allclose(out.ee_target["right"].p, clear.p, atol=1e-12)
    # The (here zero) rotation part waits for release_roll_clear_m (10 cm) before it fades; then
    # the offset is dropped.
    assert rig.b.hands["right"].withdraw_offset is not None
    high = Pose((hand.p[0], hand.p[1], hand.p[2] + 0.08), DOWN)
    for _ in range(12):
        out, _ = rig.tick(high)
    assert rig.b.hands["right"].withdraw_offset is None
    assert np.allclose(out.ee_target["right"].p, high.p, atol=1e-12)
    assert abs(float(out.ee_target["right"].rotation[:, 2] @ clear.rotation[:, 2]) - 1.0) < 1e-9


def test_with_release_hold_off_the_ee_jumps_back_to_the_hand_at_the_release():
    rig = Rig(release_hold_offset_m=0.0)
    hand = _snapped_grasp_then_carry(rig)
    rig.tick(hand, grip=True)
    rig.tick(hand, grip=False)
    rig.grasped["right"] = None
    out, st = rig.tick(hand)
    assert st["state"] == "free"  # the EE is still held where it let go on this tick ...
    assert np.linalg.norm(out.ee_target["right"].p - hand.p) > 0.03
    out, st = rig.tick(hand)
    assert np.allclose(out.ee_target["right"].p, hand.p, atol=1e-12)  # ... and jumps 3 cm on the next


def test_m3_target_snap_waits_while_the_hand_rises():
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(95))]
    for not_rising, expect in ((True, "approach_surface"), (False, "snap_to_surface")):
        rig, b, hand = _m3_carrying(target, target_snap_not_rising=not_rising)
        b.last_user = Pose((0.27, 0.56, hand.p[2] - 0.01), DOWN)  # 1 cm lower a tick ago: rising 0.2 m/s
        _, st = rig.tick(hand, grip=True)
        assert st["state"] == expect
    # Once the hand stops rising (here: the next tick at the same height), the snap engages.
    rig = Rig(mode="m3", plan={"next_target_pose": target, "next_target_block": "b0", "anchor_block": "b1"})
    b = rig.b.hands["right"]
    b.state, b.block = "approach_surface", "b0"
    b.grasp_offset = Pose((0.0, 0.0, 0.018))
    rig.grasped["right"] = "b0"
    rig.ee["right"] = Pose((0.24, 0.56, 0.2), DOWN)
    hand = Pose((0.27, 0.56, 0.043), DOWN)
    b.last_user = Pose((0.27, 0.56, 0.033), DOWN)
    _, st = rig.tick(hand, grip=True)
    assert st["state"] == "approach_surface"
    _, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"


def test_after_a_surface_snap_the_open_fingers_stay_where_the_snap_held_them():
    # A block grasped by hand (no re-index) and snapped onto the table: the snap holds the EE
    # while the hand drifts 3 cm sideways and 3 cm up. Letting go must not jump the EE to the hand.
    rig = Rig()
    b = rig.b.hands["right"]
    b.state, b.block = "approach_surface", "b0"
    b.grasp_offset = Pose((0.0, 0.0, 0.018))
    rig.grasped["right"] = "b0"
    rig.ee["right"] = Pose((0.2, 0.5, 0.06), DOWN)
    hand = Pose((0.2, 0.5, 0.018 + 0.03), DOWN)
    rig.tick(hand, grip=True)
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"
    held = out.ee_target["right"]
    rig.ee["right"] = held
    drifted = Pose((0.23, 0.5, hand.p[2] + 0.03), DOWN)
    out, st = rig.tick(drifted, grip=False)
    assert st["state"] == "release_object"
    rig.grasped["right"] = None
    for _ in range(2):  # straight up to the hand's height, not sideways to the hand
        out, st = rig.tick(drifted)
        assert st["state"] == "free"
        assert np.allclose(out.ee_target["right"].p, [held.p[0], held.p[1], drifted.p[2]], atol=1e-9)
    # The (perfect) EE is now 4.7 cm up: the sideways offset fades, a tenth per tick.
    out, st = rig.tick(drifted)
    assert abs(out.ee_target["right"].p[0] - (held.p[0] + 0.003)) < 1e-9


def test_release_roll_clear_keeps_the_gripper_turned_until_higher():
    from subta.geometry import quat_angle_deg

    turned = tuple(quat_from_matrix(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
                                    @ np.array([[math.cos(0.5), -math.sin(0.5), 0], [math.sin(0.5), math.cos(0.5), 0],
                                                [0, 0, 1]])))  # DOWN turned 28.6 deg about the tool axis
    angles = {}
    for clear in (0.0, 0.10):
        rig = Rig(release_roll_clear_m=clear)
        b = rig.b.hands["right"]
        hand = Pose((0.2, 0.5, 0.05), DOWN)
        b.state, b.block, b.hold_pose = "release_object", "b0", Pose((0.21, 0.5, 0.05), turned)
        rig.ee["right"] = b.hold_pose
        rig.tick(hand)  # fingers open, nothing held: free, the offset kept
        assert b.state == "free" and b.withdraw_offset is not None
        up = Pose((0.2, 0.5, 0.05 + 0.06), DOWN)
        for _ in range(12):  # 6 cm up: the sideways part fades out in 0.5 s
            out, _ = rig.tick(up)
        assert abs(out.ee_target["right"].p[0] - 0.2) < 1e-9
        angles[clear] = quat_angle_deg(out.ee_target["right"].q, np.array(DOWN))
    assert angles[0.0] < 1e-6  # the roll faded with it ...
    assert abs(angles[0.10] - math.degrees(0.5)) < 1e-6  # ... or waits for 10 cm


def test_a_release_from_align_with_surface_lets_go_where_the_block_was_slid_to():
    rig = Rig()
    _, st = _snapped_grasp(rig)
    assert st["state"] == "align_with_surface"
    grasp = rig.b.hands["right"].hold_pose
    slid = Pose((0.08, 0.47, 0.05), DOWN)  # on-plane: 6 cm along x, 4 cm back along y
    out, _ = rig.tick(slid, grip=True)
    on_plane = out.ee_target["right"]
    assert abs(on_plane.p[0] - grasp.p[0] - 0.06) < 1e-9 and abs(on_plane.p[2] - grasp.p[2]) < 1e-12
    out, st = rig.tick(slid, grip=False)
    assert st["state"] == "release_object"
    # The fingers open where the block is now, not back at the grasp pose 7 cm away (which
    # would drag the block back along the table).
    assert np.allclose(out.ee_target["right"].p, on_plane.p, atol=1e-12)
    assert np.linalg.norm(out.ee_target["right"].p - grasp.p) > 0.07


STAND = (-0.5, -0.5, -0.5, 0.5)  # the block's long axis up (arch's legs)


def test_snap_to_a_standing_block_from_beside_goes_over_it_first_then_down():
    rig = Rig()
    rig.block = Pose((0.0, 0.5, 0.075), STAND)  # top face at 0.15 m
    top = 0.15
    beside = Pose((0.0, 0.46, 0.125), DOWN)  # beside it, the fingertips below its top
    rig.ee["right"] = beside
    out, st = rig.tick(beside)  # approach and, 2.5 cm from the grasp pose, the snap at once
    assert st["state"] == "snap_to_object"
    grasp = rig.b.hands["right"].grasp_pose
    assert abs(grasp.p[2] - (top - 0.012)) < 1e-9
    # Straight up first, to 2 cm above the top face ...
    cmd = out.ee_target["right"]
    assert np.allclose(cmd.p, [0.0, 0.46, top + 0.02], atol=1e-9)
    lows = []
    ee = np.array(beside.p)
    for _ in range(40):  # a robot that moves at most 1 cm a tick toward the command
        step = np.array(cmd.p) - ee
        n = float(np.linalg.norm(step))
        ee = ee + step * min(1.0, 0.01 / max(n, 1e-12))
        rig.ee["right"] = Pose(tuple(ee), cmd.quaternion)
        if float(np.linalg.norm(ee[:2] - [0.0, 0.5])) < 0.035:
            lows.append(float(ee[2]))  # over the block's footprint
        out, st = rig.tick(beside)
        cmd = out.ee_target["right"]
        if st["state"] != "snap_to_object":
            break
    assert st["state"] == "align_with_object"
    # ... then over it, and only lowered once within 1 cm of the grasp pose horizontally: no
    # fingertip below the top face while it is more than 1 cm off to the side.
    assert lows and min(lows[:3]) > top
    assert np.allclose(rig.ee["right"].p, grasp.p, atol=0.006)


def test_snap_to_object_ends_when_the_block_is_knocked_away():
    rig = Rig()
    hand = Pose((0.02, 0.51, 0.05), DOWN)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    _, st = rig.tick(hand)
    assert st["state"] == "snap_to_object"
    rig.block = Pose((0.05, 0.5, 0.015))  # pushed 5 cm
    _, st = rig.tick(hand)
    assert st["state"] == "free" and rig.events[-1]["cause"] == "block moved since the snap engaged"
    # With the check off, the snap drives on to the stale grasp pose.
    rig = Rig(snap_block_moved_m=0.0)
    rig.tick(Pose((0.0, 0.5, 0.2), DOWN))
    rig.tick(hand)
    rig.block = Pose((0.05, 0.5, 0.015))
    out, st = rig.tick(hand)
    assert st["state"] == "snap_to_object" and abs(out.ee_target["right"].p[0] - 0.02) < 0.03


def test_side_grasp_snap_takes_a_standing_block_from_the_side_it_is_approached():
    side_q = tuple(quat_from_matrix(np.column_stack([(0.0, 0, 1), (1.0, 0, 0), (0.0, 1, 0)])))  # tool z along +y
    block = Pose((0.0, 0.5, 0.075), STAND)
    r_b = block.rotation
    for on in (True, False):
        rig = Rig(side_grasp_snap=on)
        rig.block = block
        hand = Pose((0.0, 0.455, 0.11), side_q)  # 3 cm in front of it, level with its upper part
        rig.ee["right"] = hand
        out, st = rig.tick(hand)
        if not on:
            # Top-down only, 5.3 cm from the hand (more than delta1): no snap.
            assert st["state"] == "approach_object"
            assert rig.b._grasp_pose(block, hand, hand).rotation[2, 2] < -0.999
            continue
        g = rig.b.hands["right"].grasp_pose
        z = g.rotation[:, 2]
        assert st["state"] == "snap_to_object"
        assert np.allclose(z, [0.0, 1.0, 0.0], atol=1e-9)  # straight into the face the hand points at
        # The fingers close across the block's other horizontal side (which is narrower than the open gripper).
        k_face = int(np.argmax(np.abs(r_b.T @ z)))
        k_close = int(np.argmax(np.abs(r_b.T @ g.rotation[:, 1])))
        vertical = int(np.argmax(np.abs(r_b[2, :])))
        assert len({k_face, k_close, vertical}) == 3 and rig.b.size[k_close] < 0.075
        # On that face, 1.2 cm in, centred across it, at the height the hand aims.
        face_y = 0.5 - rig.b.size[k_face] / 2
        assert abs(g.p[1] - (face_y + 0.012)) < 1e-9 and abs(g.p[0]) < 1e-9 and abs(g.p[2] - 0.11) < 1e-9
        # The hand is on the approach line: the command goes straight in (no detour over the top).
        assert np.allclose(out.ee_target["right"].p, g.p, atol=1e-9)
        # From 2 cm off that line, back along the approach first: 3.2 cm outside the face, level with it.
        rig = Rig(side_grasp_snap=True)
        rig.block = block
        off = Pose((0.02, 0.455, 0.11), side_q)
        rig.ee["right"] = off
        out, st = rig.tick(off)
        assert st["state"] == "snap_to_object"
        g = rig.b.hands["right"].grasp_pose
        assert np.allclose(out.ee_target["right"].p, np.array(g.p) - [0.0, 0.032, 0.0], atol=1e-9)


def test_plane_snap_min_overlap_ignores_a_neighbour_the_held_block_only_grazes():
    def world_with(blocks):
        obs = RobotObservation(ee={}, gripper_width_m={}, joints={}, grasped={}, blocks=blocks)
        return WorldState(tick=0, t_s=0.0, robot=obs, blocks={n: TrackedBlock(p) for n, p in blocks.items()})

    neighbour = Pose((0.0, 0.5, 0.015))  # lying, top face at 0.03 m
    # Carried 4 cm beside it (a 1 cm strip of its 5 cm width over the neighbour), 2.5 cm up.
    held = Pose((0.0, 0.54, 0.07))
    leg = Pose((0.0, 0.5, 0.075), STAND)  # a standing leg, top face at 0.15 m
    lintel = Pose((0.05, 0.5, 0.18))  # lying across it: the leg's whole top is under it
    for share in (0.0, 0.5):
        b = Rig(plane_snap_min_overlap=share).b
        z, name, _ = b._support_plane(world_with({"b1": neighbour}), "b0", held)
        assert name == "b1"
        if share > 0:
            assert z is None  # grazed (a fifth of the footprint): no plane to snap to, not the table under it
        else:
            assert abs(z - 0.03) < 1e-9  # the old rule: snapped onto the neighbour's top
        z, name, _ = b._support_plane(world_with({"b1": Pose((0.0, 0.6, 0.015))}), "b0", held)
        if share > 0:
            assert name is None and z == 0.0  # 1 cm clear of it: the table
        else:
            assert name == "b1"  # the old rule: its centre is within 8.5 cm
        z, name, _ = b._support_plane(world_with({"b1": leg}), "b0", lintel)
        if share > 0:
            assert name == "b1" and abs(z - 0.15) < 1e-9
        else:  # the old rule: the leg's centre is 5 cm from the lintel's, more than 3.5 cm
            assert name is None


def _target_snap_block_z(target, **params):
    """Where an M3 target snap puts the held block (its centre's height), once over the target."""
    rig, b, hand = _m3_carrying(target, ee_z=0.3, **params)
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"
    rig.ee["right"] = Pose(tuple(out.ee_target["right"].p), out.ee_target["right"].quaternion)
    out, st = rig.tick(hand, grip=True)
    return float(out.ee_target["right"].compose(b.grasp_offset).p[2])


def test_block_press_sets_a_block_onto_a_block_without_pressing_it_into_the_structure():
    yaw = quat_from_rpy(0, 0, math.radians(95))
    on_table = [0.25, 0.55, 0.015, *yaw]
    on_block = [0.25, 0.55, 0.045, *yaw]  # lying on a lying block (its bottom 3 cm up)
    # As before (block_press_m unset): 2 mm into the plane, the table or a block's top.
    assert abs(_target_snap_block_z(on_table) - 0.013) < 1e-6
    assert abs(_target_snap_block_z(on_block) - 0.043) < 1e-6
    # block_press_m = 0: onto a block exactly at the target; onto the table still pressed.
    assert abs(_target_snap_block_z(on_table, block_press_m=0.0) - 0.013) < 1e-6
    assert abs(_target_snap_block_z(on_block, block_press_m=0.0) - 0.045) < 1e-6


def test_block_press_applies_to_a_plane_snap_onto_a_block_and_not_onto_the_table():
    below = Pose((0.2, 0.5, 0.015))  # a lying block; its top face at 0.03 m
    for press, on_block_z in ((None, 0.045 - 0.002), (0.0, 0.045)):
        rig = Rig(extra={"b1": below}, block_press_m=press)
        out = _carry_to_snap(rig, hand_z=0.018 + 0.06)  # 2.5 cm above b1's top
        assert "above block b1" in rig.events[-1]["cause"]
        block_at = out.ee_target["right"].compose(rig.b.hands["right"].grasp_offset)
        assert abs(block_at.p[2] - on_block_z) < 1e-6
    rig = Rig(block_press_m=0.0)
    out = _carry_to_snap(rig)  # onto the table: still pressed
    assert abs(out.ee_target["right"].compose(rig.b.hands["right"].grasp_offset).p[2] - 0.013) < 1e-6


def test_target_seat_lets_off_the_press_once_the_block_has_been_held_down():
    target = [0.25, 0.55, 0.045, *quat_from_rpy(0, 0, math.radians(95))]  # on a lying block
    # None: the defaults (since session 28: pressed for one tick, then held 3 mm clear)
    for seat, clear, final_z in ((0.0, 0.0, 0.043), (0.25, 0.0, 0.045), (0.25, 0.003, 0.048), (None, None, 0.048)):
        given = {} if seat is None else {"target_seat_s": seat, "seat_clearance_m": clear}
        rig, b, hand = _m3_carrying(target, ee_z=0.3, **given)
        heights = []
        for _ in range(12):  # the perfect robot: the EE is where it was commanded
            out, st = rig.tick(hand, grip=True)
            assert st["state"] == "snap_to_surface"
            heights.append(round(float(out.ee_target["right"].compose(b.grasp_offset).p[2]), 6))
        assert heights[1] == 0.043  # pressed 2 mm into the block below at first
        assert heights[-1] == final_z
        if seat is None:
            assert heights.index(final_z) == 2 + 1  # 0.05 s: one tick pressed at its hold pose
        elif seat:
            # the EE is at its hold pose from the third tick on (it was commanded there on the
            # second); 0.25 s (5 ticks) after that, at the target's own height (with
            # seat_clearance_m, that much above it: clear of the block it will rest on)
            assert heights.index(final_z) == 2 + 5
            assert heights[2:7] == [0.043] * 5


@pytest.mark.parametrize("on_table", [True, False])
def test_seat_clearance_table_off_keeps_a_block_set_on_the_table_on_contact(on_table):
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(95))]  # on the table
    rig, b, hand = _m3_carrying(target, ee_z=0.3, target_seat_s=0.25, seat_clearance_m=0.003,
                                seat_clearance_table=on_table)
    for _ in range(12):
        out, st = rig.tick(hand, grip=True)
        assert st["state"] == "snap_to_surface"
    z = round(float(out.ee_target["right"].compose(b.grasp_offset).p[2]), 6)
    assert z == (0.018 if on_table else 0.015)


def test_seat_plane_snaps_lets_off_a_plane_snaps_press_too():
    # with seat_clearance_m (3 mm by default) a seated plane snap waits that much above the table
    for seat_plane, clear, final_z in ((False, 0.003, 0.013), (True, 0.0, 0.015), (True, 0.003, 0.018)):
        rig = Rig(seat_plane_snaps=seat_plane, seat_clearance_m=clear)
        out = _carry_to_snap(rig)  # onto the table
        off = rig.b.hands["right"].grasp_offset
        assert abs(out.ee_target["right"].compose(off).p[2] - 0.013) < 1e-6  # pressed 2 mm at first
        for _ in range(10):  # the perfect robot: the EE is at its hold from the next tick on
            rig.ee["right"] = out.ee_target["right"]
            out, st = rig.tick(Pose((0.2, 0.5, 0.018 + 0.03), DOWN), grip=True)
            assert st["state"] == "snap_to_surface"
        assert abs(out.ee_target["right"].compose(off).p[2] - final_z) < 1e-6


def _m3_target_snap(**params):
    """test_m3_snaps_to_the_planned_target_pose's snap (the target turned 5 deg about the vertical
    from the held block, which is held 1 cm off-centre): the rig, the hand and the first tick's
    command."""
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(95))]
    rig, _, hand = _m3_carrying(target, offset=(0.01, 0.0, 0.018), **params)
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"
    return rig, hand, out


def test_a_snap_offers_the_robot_the_blocks_equivalents_and_holds_the_one_it_drove_to():
    from subta.metrics import box_angle_deg

    target = Pose((0.25, 0.55, 0.015), tuple(quat_from_rpy(0, 0, math.radians(95))))
    rig, hand, out = _m3_target_snap()
    b = rig.b.hands["right"]
    near = b.hold_pose
    offered = out.ee_equivalents["right"]
    # The EE's z points down: of the box's three other equivalents only the half turn about
    # the vertical keeps it pointing down (the other two would grasp from below).
    assert len(offered) == 1
    alt_block = offered[0].compose(b.grasp_offset)
    alt_block = Pose((alt_block.p[0], alt_block.p[1], 0.015), alt_block.quaternion)
    assert box_angle_deg(alt_block, target) < 1e-6  # the same box on the same target ...
    assert np.allclose(offered[0].rotation, rotation_z(math.pi) @ near.rotation, atol=1e-9)  # ... half a turn
    assert not np.allclose(offered[0].p, near.p, atol=1e-3)  # held off-centre: another EE position
    # Over the target first for the equivalent too (the EE is 20 cm up).
    assert abs(offered[0].p[2] - out.ee_target["right"].p[2]) < 1e-12
    # The robot drove to the equivalent: from the next tick the snap holds it.
    rig.choice = {"right": 1}
    rig.ee["right"] = offered[0]
    out2, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface" and "right" not in out2.ee_equivalents
    assert np.allclose(b.hold_pose.rotation, offered[0].rotation, atol=1e-9)
    assert np.allclose(out2.ee_target["right"].p[:2], offered[0].p[:2], atol=1e-9)
    ev = [e for e in rig.events if e["type"] == "snap_equivalent"]
    assert len(ev) == 1 and ev[0]["equivalent"] == 1 and ev[0]["block"] == "b0"
    # A robot that took the commanded pose (0) or ignores the offer ({}): the nearest stays.
    for choice in ({"right": 0}, {}):
        rig, hand, out = _m3_target_snap()
        rig.choice = choice
        kept = rig.b.hands["right"].hold_pose
        rig.tick(hand, grip=True)
        assert rig.b.hands["right"].hold_pose is kept
        assert not [e for e in rig.events if e["type"] == "snap_equivalent"]
    # Off: nothing offered.
    _, _, out = _m3_target_snap(snap_equivalents=False)
    assert out.ee_equivalents == {}


def test_a_plane_snap_offers_the_block_half_a_turn_round():
    rig = Rig()
    out = _carry_to_snap(rig)
    hold = out.ee_target["right"]
    (alt,) = out.ee_equivalents["right"]
    assert np.allclose(alt.p, hold.p, atol=1e-9)  # the grasp is centred: the same EE position
    assert np.allclose(alt.rotation, rotation_z(math.pi) @ hold.rotation, atol=1e-9)


def test_carry_equivalents_offers_the_carried_blocks_equivalents_and_the_re_index_follows_the_robots_choice():
    from subta.metrics import box_angle_deg

    rig = Rig(carry_equivalents=True)
    hand = _snapped_grasp_then_carry(rig)
    b = rig.b.hands["right"]
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "approach_surface"
    (alt,) = out.ee_equivalents["right"]  # only the half turn about the approach axis keeps it
    target = out.ee_target["right"]
    # The block would be the same box, in the same place, at either EE pose.
    at_target, at_alt = target.compose(b.grasp_offset), alt.compose(b.grasp_offset)
    assert np.allclose(at_alt.p, at_target.p, atol=1e-9) and box_angle_deg(at_alt, at_target) < 1e-6
    assert abs(float(target.rotation[:, 2] @ alt.rotation[:, 2]) - 1) < 1e-9  # the same approach axis
    # The robot took it: from the next tick the EE follows the hand through it.
    rig.choice = {"right": 1}
    out2, _ = rig.tick(hand, grip=True)
    assert np.allclose(out2.ee_target["right"].p, alt.p, atol=1e-9)
    assert np.allclose(out2.ee_target["right"].rotation, alt.rotation, atol=1e-9)
    assert [e["equivalent"] for e in rig.events if e["type"] == "carry_equivalent"] == [1]
    # Off (the default): nothing offered while carrying.
    rig = Rig()
    hand = _snapped_grasp_then_carry(rig)
    out, _ = rig.tick(hand, grip=True)
    assert out.ee_equivalents == {}


def test_offset_average_ticks_averages_the_held_block_in_the_gripper_from_latency_matched_readings():
    """The grasp measured the block 2 mm and 1 deg off where it sits in the gripper. Carried
    for 2 s while the hand moves 1 cm a tick, the tracker reports it one tick late with its
    noise (1 mm, 0.3 deg per axis) and says when it measured it: the averaged offset ends
    within 0.4 mm and 0.25 deg of the truth. Without averaging it stays the grasp's reading;
    pairing each reading with the EE of the tick it arrives (ignoring t_s) is centimetres off."""
    true_offset = Pose((0.003, -0.001, 0.018), tuple(quat_from_rpy(0.0, 0.0, math.radians(2.0))))
    measured = Pose((0.005, -0.001, 0.018), tuple(quat_from_rpy(0.0, 0.0, math.radians(3.0))))
    results = {}
    for name, ticks, stamped in (("avg", 40, True), ("off", 0, True), ("unstamped", 40, False)):
        rng = np.random.default_rng(3)
        rig = Rig(offset_average_ticks=ticks)
        b = rig.b.hands["right"]
        b.state, b.block, b.grasp_offset, b.hold_pose = "approach_surface", "b0", measured, rig.ee["right"]
        b.offset_since = 0.0
        rig.grasped["right"] = "b0"
        prev = None  # (time, true block pose) one tick back: the tracker's latency
        for k in range(40):
            hand = Pose((-0.2 + 0.01 * k, 0.5, 0.25), DOWN)
            rig.ee["right"] = hand  # the perfect robot follows the hand (no snap this high)
            truth = hand.compose(true_offset)
            if prev is not None:
                t_meas, seen = prev
                noisy = Pose(tuple(seen.p + rng.normal(0.0, 0.001, 3)),
                             tuple(quat_multiply(quat_from_rpy(*np.radians(rng.normal(0.0, 0.3, 3))), seen.q)))
                rig.tracked = {"b0": TrackedBlock(noisy, t_s=t_meas if stamped else None)}
            _, st = rig.tick(hand, grip=True)
            assert st["state"] == "approach_surface"
            prev = (rig.t, truth)
        off = b.grasp_offset
        results[name] = (1000 * float(np.linalg.norm(off.p - true_offset.p)), quat_angle_deg(off.q, true_offset.q))
    assert results["avg"][0] < 0.4 and results["avg"][1] < 0.25, results
    assert results["off"] == pytest.approx((2.0, 1.0), abs=1e-6), results
    assert results["unstamped"][0] > 5.0, results


@pytest.mark.parametrize(("back_m", "grasp"), [(0.0, "side"), (0.03, "side"), (0.03, "top")])
def test_release_back_backs_the_open_fingers_out_along_the_approach_before_they_rise(back_m, grasp):
    """horse M3 seeds 11, 12 and 17 of session 28: the tail was set on the body with a side grasp
    at its overhanging end, a finger under it. Once the fingers had opened, the EE rose at once
    to the hand, 5 cm above, and the finger lifted the tail's end: it turned 7-9 deg. With
    release_back_m the EE first backs out along its approach axis at the height it let go; a
    grasp from above rises at once as before."""
    side = tuple(quat_from_matrix(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])))  # approach along +x
    rig = Rig(release_back_m=back_m)
    b = rig.b.hands["right"]
    hand = Pose((0.2, 0.5, 0.10), DOWN)
    b.state, b.block, b.hold_pose = "release_object", "b0", Pose((0.21, 0.5, 0.05), side if grasp == "side" else DOWN)
    rig.ee["right"] = b.hold_pose
    out, st = rig.tick(hand)  # the fingers are open, nothing held: free
    assert st["state"] == "free"
    path = []
    for _ in range(8):
        out, _ = rig.tick(hand)
        path.append(np.array(out.ee_target["right"].p))
        rig.ee["right"] = out.ee_target["right"]
    if back_m == 0.0 or grasp == "top":
        assert abs(path[0][2] - hand.p[2]) < 1e-9 and abs(path[0][0] - 0.21) < 1e-9  # straight up at once
        return
    backing = path[:5]  # release_back_s = 0.3 s: six ticks, the first of them the tick it opened
    assert all(abs(p[2] - 0.05) < 1e-9 for p in backing), "no rise while backing out"
    assert all(abs(p[1] - 0.5) < 1e-9 for p in backing)
    xs = [0.21] + [float(p[0]) for p in backing]
    assert all(b2 < a for a, b2 in zip(xs, xs[1:], strict=False)), "back along -x, every tick"
    assert abs(float(path[5][0]) - 0.18) < 1e-9 and abs(float(path[5][2]) - hand.p[2]) < 1e-9, \
        "then straight up from 3 cm back"


@pytest.mark.parametrize("clear_m", [0.0, 0.01])
def test_target_snap_over_clear_carries_the_block_over_the_blocks_beside_its_target(clear_m):
    """horse M3 seeds 7 and 19 of session 28's study: the target snap of the neck carried it over
    the body 3 cm above its place, which is the height of the tail's top beside it, and swept the
    tail off. With target_snap_over_clear_m the block's bottom passes that far above the highest
    block within 20 cm of the target."""
    target = [0.25, 0.55, 0.015, *quat_from_rpy(0, 0, math.radians(95))]
    rig, b, hand = _m3_carrying(target, ee_z=0.05, target_snap_over_clear_m=clear_m)
    rig.extra["b2"] = Pose((0.25, 0.65, 0.045))  # a lying block 10 cm beside the target: top 6 cm up
    out, st = rig.tick(hand, grip=True)
    assert st["state"] == "snap_to_surface"
    over = out.ee_target["right"]
    assert np.allclose(over.p[:2], b.hold_pose.p[:2], atol=1e-9)
    bottom = float(over.compose(b.grasp_offset).p[2]) - 0.015  # the carried block lies: 1.5 cm half height
    if clear_m == 0.0:
        assert abs(over.p[2] - (b.hold_pose.p[2] + 0.03)) < 1e-9  # target_snap_over_m above its hold only
        assert bottom < 0.06
    else:
        assert abs(bottom - (0.06 + clear_m)) < 1e-9


def _grasp_with(mode="m2", plan=None, extra=None, **params):
    """The grasp pose Snap to Object drives to when the hand aims 2 cm along b0 (lying at
    (0, 0.5), its length along x)."""
    rig = Rig(mode=mode, plan=plan, extra=extra, **params)
    rig.tick(Pose((0.0, 0.5, 0.20), DOWN))
    _, st = rig.tick(Pose((0.02, 0.51, 0.05), DOWN))
    assert st["state"] == "snap_to_object"
    return rig, rig.b.hands["right"].grasp_pose


@pytest.mark.parametrize("clear", [False, True])
def test_grasp_clear_fingers_slides_the_grasp_off_a_neighbour_where_the_block_lies(clear):
    # A block standing on its end against b0's far long face, at b0's middle (x -2.5..2.5 cm):
    # a finger closing there would come down on it.
    up = quat_from_rpy(0, math.pi / 2, 0)
    extra = {"b1": Pose((0.0, 0.5 + 0.025 + 0.025, 0.075), tuple(quat_multiply(quat_from_rpy(0, 0, math.pi / 2), up)))}
    rig, grasp = _grasp_with(extra=extra, grasp_clear_fingers=clear)
    s = float(grasp.p[0])
    world = WorldState(tick=0, t_s=0.0, robot=None,
                       blocks={n: TrackedBlock(p) for n, p in {"b0": rig.block, **extra}.items()})
    if not clear:
        assert s == pytest.approx(0.02)  # where the hand aims
        assert rig.b._finger_overlap(rig.b._obstacles(world, "b0"), rig.block, s) > 0  # a finger on b1
    else:
        assert rig.b._finger_overlap(rig.b._obstacles(world, "b0"), rig.block, s) == 0
        # the nearest slide (on a 2.5 mm grid) that keeps both fingers off b1: its face is 2.5 cm
        # from b0's middle, the finger's half length 1.6 cm
        assert 0.041 <= s <= 0.0435 and abs(grasp.p[1] - 0.5) < 1e-9  # slid along the block only
        assert grasp.rotation[2, 2] < -0.999 and abs(grasp.rotation[1, 1]) > 0.999  # still down, across the width


@pytest.mark.parametrize("clear", [False, True])
def test_grasp_clear_fingers_in_m3_keeps_the_fingers_off_the_neighbour_at_the_target(clear):
    # The next target: lying across the end of a set-down block b1 (as a tuning fork's crossbar
    # meets its handle), the two touching at the target's middle.
    target = [0.3, 0.6, 0.015, *quat_from_rpy(0, 0, 0.0)]
    extra = {"b1": Pose((0.3, 0.6 + 0.025 + 0.075, 0.015), tuple(quat_from_rpy(0, 0, math.pi / 2)))}
    plan = {"next_target_pose": target, "next_target_block": "b0", "anchor_block": "b1"}
    rig, grasp = _grasp_with(mode="m3", plan=plan, extra=extra, grasp_clear_fingers=clear, use_intention=False)
    s = float(grasp.p[0])
    at = Pose(tuple(target[:3]), tuple(target[3:]))

    def world():
        return WorldState(tick=0, t_s=0.0, robot=None,
                          blocks={n: TrackedBlock(p) for n, p in {"b0": rig.block, **extra}.items()})

    b = rig.b
    if not clear:
        assert s == pytest.approx(0.02)
        assert b._finger_overlap(b._obstacles(world(), "b0"), at, s) > 0  # a finger on b1 at the target
    else:
        assert 0.041 <= s <= 0.0435
        others = b._obstacles(world(), "b0")
        assert b._finger_overlap(others, at, s) == 0 and b._finger_overlap(others, at, -s) == 0


def test_grasp_clear_fingers_leaves_the_grasp_where_no_slide_clears_it():
    # A block lying against b0's whole far long face (a pyramid's base): a finger lands on it
    # wherever along b0 the grasp is, so the grasp stays where the hand aims.
    extra = {"b1": Pose((0.0, 0.55, 0.015))}
    rig, grasp = _grasp_with(extra=extra, grasp_clear_fingers=True)
    world = WorldState(tick=0, t_s=0.0, robot=None,
                       blocks={n: TrackedBlock(p) for n, p in {"b0": rig.block, **extra}.items()})
    assert float(grasp.p[0]) == pytest.approx(0.02)
    others = rig.b._obstacles(world, "b0")
    assert all(rig.b._finger_overlap(others, rig.block, s) > 0 for s in np.linspace(-0.055, 0.055, 23))
