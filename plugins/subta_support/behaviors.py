"""Behaviors ``snap``: the paper's nine motion-support behaviors (Table II), per hand.

A state machine per hand sits between the retargeted operator command and the robot.
It changes *what* is commanded (auto-drive to a grasp pose, hold the end effector,
keep a held block on its plane, snap it onto a surface or the planner's target), never
*how fast*: the robot's safety limits still apply to whatever comes out of here.

| # | behavior | trigger | user control | autonomy | feedback |
|---|---|---|---|---|---|
| 1 | approach_object | pick intention & block near | 6-DoF free | (robot limits) | - |
| 2 | snap_to_object | hand-block dist < delta1 | frozen | drive EE to grasp pose | object highlight |
| 3 | align_with_object | snap done | null space (EE held) | hold grasp pose | - |
| 4 | grasp_object | grip pressed | EE locked | close gripper | haptic click |
| 5 | align_with_surface | grasped, block on its plane | on-plane (x, y, yaw) | keep contact, no lift/tilt | plane highlight |
| 6 | unsnap_surface | controller lifted > delta2 | - | safe lift | - |
| 7 | approach_surface | unsnap done | 6-DoF free | (robot limits) | - |
| 8 | snap_to_surface | block-plane dist < delta3 | frozen | drive to plane / target, keep contact | plane highlight |
| 9 | release_object | grip opened | EE locked | open fingers | - |

The operator can always override: lifting the controller more than delta2 above where a
snap engaged leaves it, and opening the grip disengages. Every transition is reported
as an event with its cause.

M2 uses no task knowledge: any loose block can be snapped to, any plane (the table or a
block's top face) snaps the held block level onto it. M3 adds the task: the pick
intention gates behavior 1, the planner's next target is highlighted and placement snaps
to the planner's target pose when the held block comes near it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import ACTIONS, HANDS, RobotCommand, SessionContext, WorldState
from subta.geometry import Pose, quat_angle_deg, quat_from_matrix, quat_slerp, rotation_z
from subta.metrics import BOX_SYMMETRIES, box_angle_deg
from subta.scene.graph import BlockGeometry

STATES = (
    "free",
    "approach_object",
    "snap_to_object",
    "align_with_object",
    "grasp_object",
    "align_with_surface",
    "unsnap_surface",
    "approach_surface",
    "snap_to_surface",
    "release_object",
)

# Actions of the intention model that mean "about to pick" (gate of behavior 1 in M3).
PICK_ACTIONS = ("pick-up",)


class SnapParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    delta1_m: float = Field(0.05, gt=0, description="delta1: hand-to-object distance that engages Snap to Object.")
    delta2_m: float = Field(0.05, gt=0, description="delta2: lifting the controller this far above a snap leaves it "
                            "(Unsnap Surface, and the operator's override).")
    delta3_m: float = Field(0.04, gt=0, description="delta3: held block to plane distance that engages Snap to Surface.")
    place_speed_m_s: float = Field(0.08, gt=0, description="Snap to Surface (plane) engages only while the hand moves "
                                   "slower than this horizontally (placing, not carrying past).")
    level_tol_deg: float = Field(15.0, gt=0, le=45, description="Snap to Surface (plane) engages only when the held "
                                 "block is within this of a resting orientation (not while it is being turned over).")
    target_snap_m: float = Field(0.06, gt=0, description="M3: the held block snaps to the planner's target pose "
                                 "when its centre comes this close.")
    target_snap_deg: float = Field(35.0, gt=0, description="M3: ... and its orientation is this close (symmetry removed).")
    target_snap_over_m: float = Field(
        0.03, ge=0, description="M3: a target snap first carries the block this far above the target (or keeps it "
        "higher) until it is over it, then lowers it straight down (0: straight line).")
    target_snap_over_clear_m: float = Field(
        0.0, ge=0, description="M3 (opt-in, off): ... and, on its way over, carries the block's bottom at least this "
        "far above the top of every block within 20 cm of the target (a neck carried over the tail beside its "
        "place: docs/support.md), but never more than 10 cm above the target (0: only target_snap_over_m), m.")
    target_servo_gain: float = Field(
        0.0, ge=0, le=1, description="M3 (opt-in, session 9): while a target snap holds the block down (the EE within "
        "snap_done_m of its hold pose), each tick the hold pose moves by this share of the tracked block's horizontal "
        "offset from its target, closing the loop on the block instead of trusting the grasp-time offset (0: off).")
    target_seat_s: float = Field(
        0.05, ge=0, description="M3 (session 15; 0.25 in sessions up to 27): a target snap presses the block into its "
        "surface (contact_press_m, block_press_m) only until the EE has been within snap_done_m of its hold pose this "
        "long; then it holds the block at the target's own height (plus seat_clearance_m) instead of pushing (an arm "
        "pushing a held block into the structure turns the blocks under it, the anchor too: two standing legs turned "
        "1-2 deg in the 0.25 s press of a lintel, docs/support.md). 0: presses until let go, s.")
    seat_clearance_m: float = Field(
        0.003, ge=0, le=0.01, description="(session 17; the default since session 28) once seated (target_seat_s), the "
        "hold rises this much more than the press: the held block waits just clear of what it will rest on instead of "
        "on contact, and drops that far when let go. On contact, a held lintel tapping the tops of two standing legs "
        "turned them for as long as the person held it (docs/support.md). 0: on contact (sessions up to 27), m.")
    seat_clearance_table: bool = Field(
        True, description="(session 17) seat_clearance_m also where the block is set onto the table (off: only "
        "onto other blocks, which the held block turns; the table does not turn).")
    seat_plane_snaps: bool = Field(
        False, description="(opt-in, session 15) target_seat_s also for the plane snaps (M2, and M3 where there is "
        "no target): the press is let off once the block is seated.")
    snap_equivalents: bool = Field(
        True, description="M2/M3 (session 16): a snap offers the robot the held block's symmetric equivalents at its "
        "pose (a target: the box's four; a plane: a half turn about the vertical), nearest first, and holds the one "
        "the robot drives to (RobotCommand.ee_equivalents, RobotObservation.ee_choice). Where the nearest is past "
        "the wrist's joint limit, the arm would otherwise unwind its wrist nearly a full turn the other way with the "
        "block in hand and swing it through the structure (docs/support.md). False: the nearest only (sessions up "
        "to 15).")
    snap_equivalent_swing_deg: float = Field(
        60.0, gt=0, le=180, description="... an equivalent that would tilt the EE's approach axis by more than this "
        "from the nearest one's (a grasp from the other side) is not offered, deg.")
    carry_equivalents: bool = Field(
        False, description="(opt-in, session 16) while the person carries a block (Approach Surface, re-indexed), "
        "the EE target's symmetric equivalents are offered to the robot on every tick too; when the robot takes one "
        "(its wrist cannot follow the hand the short way), the hand-to-EE re-index follows it, so the block goes on "
        "where the hand puts it without the wrist unwinding (docs/support.md).")
    target_servo_max_m: float = Field(
        0.01, gt=0, description="... only while that offset is below this, m.")
    neighbour_gap_m: float = Field(
        0.002, ge=0, description="M3: a target that would overlap a block resting beside it is shifted sideways to "
        "leave this gap between the faces (0: off).")
    target_snap_xy_tol_m: float = Field(
        0.004, gt=0, description="M3: horizontal distance from the target below which the target snap lowers.")
    target_snap_height_m: float = Field(0.08, gt=0, description="M3: ... and it is at most this far above the target.")
    target_snap_not_rising: bool = Field(
        True, description="M3: the target snap engages only while the hand is not rising (as the plane snap): a block "
        "lifted up past its target on the way there is not snapped (lifting on would leave the snap at once, and then "
        "no snap is offered for the rest of that carry). Off: height and distance alone decide (session 12).")
    approach_radius_m: float = Field(0.25, gt=0, description="Behavior 1 considers blocks this close to the hand.")
    support_manual_grasps: bool = Field(
        True, description="A block grasped without Snap to Object (by hand) still gets the placement behaviors "
        "(Approach / Snap to Surface, Release); off: only snapped grasps do.")
    released_clear_m: float = Field(
        0.08, ge=0, description="After a hand lets go of a block it is offered no block for Approach/Snap to Object "
        "until it is this far from where it let go (the withdrawal must not snap back onto that block, nor onto the "
        "one under or beside it, and knock them) ...")
    released_clear_s: float = Field(1.5, ge=0, description="... or this long after the release, s.")
    snap_done_m: float = Field(0.006, gt=0, description="Snap to Object is done when the EE is this close to the grasp pose.")
    unsnap_dist_m: float = Field(0.10, gt=0, description="Moving the controller this far sideways from a snap "
                                 "leaves it (the operator's override, like lifting past delta2).")
    snap_timeout_s: float = Field(2.5, gt=0, description="A Snap to Object that has not reached the grasp pose by then "
                                  "gives up (the pose is out of reach or blocked).")
    surface_stall_s: float = Field(
        0.0, ge=0, description="A Snap to Surface whose EE has come no closer (by 2 mm) to where the snap drives it "
        "for this long, and is not there, gives up and leaves the hand free (the pose is out of the arm's reach: a "
        "wrist joint at its limit, the clearance guard holding the arm); 0: it holds until the operator lifts out. "
        "Opt-in; an M2 A/B with 0.5 s lowered success (docs/results.md, session 7).")
    grasp_timeout_s: float = Field(1.5, gt=0, description="Grasp Object gives up if the fingers have no block by then.")
    object_snap_over_m: float = Field(
        0.02, ge=0, description="Snap to Object drives the open fingers to this far above the block's top face first "
        "(straight up if they are lower) and lowers them onto the grasp pose only once they are over it; a straight "
        "line from beside a standing block swept the fingers through it and knocked it over (session 14). 0: straight "
        "line, m.")
    object_snap_xy_tol_m: float = Field(
        0.01, gt=0, description="... the horizontal distance from the grasp pose below which the fingers are lowered, m.")
    plane_snap_min_overlap: float = Field(
        0.0, ge=0, le=1, description="Opt-in (session 14, piloted, not in a study): the plane under the held block is "
        "the top face of the highest block whose footprint overlaps its own (or the table), and a plane snap is "
        "offered only if that overlap is at least this share of the smaller footprint (a lintel over a leg's whole "
        "top: 1; a block carried over the edge of its neighbour: a sliver, no snap). 0: a block whose centre lies "
        "within half its long side (+1 cm) of the held block's is the plane (session 13).")
    side_grasp_snap: bool = Field(
        False, description="Opt-in (session 14, piloted, not in a study): a hand that comes with its approach axis more "
        "than 60 degrees from straight down (a person taking a block from the side) is snapped to a side grasp: "
        "along the block's horizontal face it points at, closing across its other horizontal side, at the height "
        "it aims; the fingers are driven back along that approach first, level with the grasp, then in. Off: every "
        "snapped grasp is top-down, and a side approach is turned to it.")
    snap_block_moved_m: float = Field(
        0.01, ge=0, description="Snap to Object and Align with Object end (the hand is free) when the block has moved "
        "this far from where it was when the snap engaged, or turned by more than 10 degrees: the grasp pose is stale "
        "(0: never), m.")
    release_hold_offset_m: float = Field(
        0.04, ge=0, description="After letting go of a block, the EE keeps the sideways offset from the hand it had "
        "when the fingers opened (a re-indexed grasp, a surface snap that drove the EE away from the hand; below the "
        "hand it rises straight up to the hand's height at once) and follows the hand through it until it has risen "
        "this far above where it let go (or release_hold_max_s has passed); then the "
        "offset fades out over release_fade_s, so the open fingers do not jump sideways through the block just set "
        "down. 0: the EE jumps back to the hand at once (session 12), m.")
    release_hold_max_s: float = Field(1.5, ge=0, description="... the fade begins at the latest this long after the "
                                      "release, s.")
    release_roll_clear_m: float = Field(
        0.10, ge=0, description="The rotation part of that offset starts to "
        "fade only once the EE is this far above where it let go (or release_hold_max_s has passed); 0: with the "
        "sideways part (session 13). For a side grasp the rotation's fade is a roll about the approach axis that swings an open "
        "finger down by up to about 4 cm (docs/support.md), m.")
    release_fade_s: float = Field(0.5, ge=0, description="... and the offset is gone this long after it began to "
                                  "fade (a half turn of the gripper about its approach axis is kept, not turned "
                                  "back: the gripper is symmetric), s.")
    release_back_m: float = Field(
        0.0, ge=0, description="Opt-in, off: once the fingers have opened on a block, the EE first backs out "
        "along its approach axis this far, over release_back_s, before it rises to the hand's height (a side "
        "grasp at the overhanging end of a block has a finger under it, and rising at once lifts the block "
        "with it: docs/support.md). 0: it rises at once, m.")
    release_back_s: float = Field(0.3, gt=0, description="... how long that back-out takes (minimum jerk), s.")
    release_back_min_tilt_deg: float = Field(
        30.0, ge=0, le=180, description="... only for a grasp whose approach axis is more than this far from "
        "straight down (a side grasp; from above, backing out is the rise itself, and a slower one left the opening "
        "fingers longer against the blocks beside it; 0: every grasp backs out, as in session 30's first pilot), deg.")
    lift_m: float = Field(0.05, gt=0, description="Safe lift height of Unsnap Surface.")
    contact_press_m: float = Field(0.002, ge=0, description="Snap to Surface aims this far into the plane to keep contact.")
    block_press_m: float | None = Field(
        None, ge=0, description="... and this far when the plane is a block's top face (a target whose bottom is "
        "over 5 mm above the table, or a plane snap onto a block): the arm pressing a held block into the structure "
        "under it turns and shifts that structure, the anchor included (docs/support.md). None: contact_press_m "
        "(sessions up to 14), m.")
    grasp_depth_m: float = Field(0.012, description="Grasp point below the block's top face (fingertip depth).")
    grasp_follow_tilt_deg: float = Field(
        45.0, ge=0, le=90, description="Snap to Object tilts the grasp with a block whose top face is tilted by more "
        "than 2 deg and at most this much (a block leaning on another one): the fingers come down along the block's "
        "own upward axis and close across its faces, instead of straight down onto its highest edge (0: always "
        "straight down).")
    grasp_end_margin_m: float = Field(0.02, ge=0, description="Snap to Object keeps the grasp at least this far "
                                      "inside the block's ends (where along the block the operator aims is kept).")
    grasp_clear_fingers: bool = Field(
        True, description="Align with Object's collision avoidance in the grasp manifold (Table II): Snap to "
        "Object slides a top-down grasp along the block's long axis, from where the operator aims by the least that "
        "does it, so that neither finger comes down on another block where the block lies and, in M3, at the "
        "planner's next target (either way round). Off: the grasp stays where the operator aims.")
    grasp_finger_half_length_m: float = Field(
        0.016, gt=0, description="With grasp_clear_fingers: half the finger's footprint along the block's long "
        "axis, with a margin (the Panda finger is about 2.9 cm wide there).")
    grasp_finger_thickness_m: float = Field(
        0.015, gt=0, description="With grasp_clear_fingers: how far the finger's footprint reaches out from the "
        "block face it closes on, with a margin.")
    use_intention: bool = Field(True, description="M3: gate behavior 1 by the intention estimate when there is one.")
    pick_threshold: float = Field(0.25, ge=0, le=1, description="M3: a hand intends to pick when the estimator's "
                                  "top action is pick-up or its pick-up probability is at least this.")
    pick_hold_s: float = Field(0.5, ge=0, description="M3: Approach Object ends for want of a pick intention only "
                               "once the estimate has shown none for this long (the estimate flickers from tick "
                               "to tick; 0: it ends on the first tick without one).")
    use_plan: bool = Field(True, description="M3: snap placement to the planner's target pose when there is one.")
    reindex_on_grasp: bool = Field(
        True, description="After a snapped grasp, the EE follows the hand by the hand-to-EE offset it had at the grasp "
        "(like a clutch) instead of jumping back to the hand, so the held block moves with the hand as it was "
        "grasped and does not turn or shift when the snap lets go.")
    offset_average_ticks: int = Field(
        40, ge=0, description="(session 20; the default since session 28) The held block's pose in the gripper, which "
        "every surface and target snap relies on, is the mean of up to this many tracked readings while the block is "
        "carried (each paired with the EE pose at the time the tracker measured it, TrackedBlock.t_s), instead of the "
        "one reading at the grasp (0: the grasp reading only, sessions up to 27).")
    offset_settle_ticks: int = Field(
        3, ge=0, description="... readings from the first this many ticks after the grasp are not used (the fingers "
        "are still squaring the block up).")
    offset_average_in_air: bool = Field(
        False, description="... only while the block is carried in the air (Approach Surface), not while it still "
        "rests on or drags over its surface (Align with Surface, Unsnap Surface).")


@dataclass
class HandState:
    state: str = "free"
    block: str | None = None  # block this hand is working on
    grasp_pose: Pose | None = None
    hold_pose: Pose | None = None  # EE pose held by frozen / locked behaviors
    snap_hand_z: float = 0.0  # controller (EE-mapped) height when the current snap engaged
    grasp_offset: Pose | None = None  # the held block's pose in the EE frame
    plane_z: float | None = None
    last_user: Pose | None = None  # the operator's EE-mapped hand pose on the previous tick
    hand_vel: np.ndarray | None = None  # its velocity, m/s
    no_resnap: bool = False  # the operator left a surface snap: no new one until the block is let go
    no_pick_since: float | None = None  # since when the intention estimate has shown no pick (M3)
    # Re-indexed hand-to-EE mapping while a block is held: the snap moved the EE to its grasp
    # pose, away from where the hand is, so from the grasp on the EE follows the hand by the
    # offset it had then (EE = hand * reindex), as a clutch does, instead of jumping back.
    reindex: Pose | None = None
    # After a release: the hand-to-EE offset kept while the fingers withdraw (its position part a
    # world-frame displacement from the hand, never downward; its rotation in the hand's frame),
    # the EE height at the release and its time, and when the offset began to fade (see
    # SnapParams.release_hold_offset_m).
    withdraw_offset: Pose | None = None
    withdraw_z: float = 0.0
    withdraw_t: float = 0.0
    withdraw_fade_t: float | None = None
    withdraw_roll_t: float | None = None  # when the rotation part began to fade (release_roll_clear_m)
    back_from: Pose | None = None  # where the EE let go, while it backs out (release_back_m)
    back_t: float = 0.0
    snap_to_target: bool = False  # the current Snap to Surface drives to the planner's target (M3)
    snap_over_top: float | None = None  # the highest top near that target (target_snap_over_clear_m)
    snap_node: str | None = None  # the goal node (slot) of that target
    snap_block_target: Pose | None = None  # where the current Snap to Surface puts the block
    snap_alts: list = field(default_factory=list)  # its symmetric equivalents, offered to the robot
    alts_offered: bool = False  # ... in the last command (the robot's ee_choice says which it took)
    carry_alts: list = field(default_factory=list)  # carry_equivalents: the EE-frame turns offered last tick
    snap_block_pose: Pose | None = None  # the block's tracked pose when Snap to Object engaged
    released: tuple[str, np.ndarray, float] | None = None  # (block, hand position, time) of the last release
    prev_held: str | None = None  # the block held on the previous tick
    since_s: float = 0.0
    snap_on_block: bool = False  # whether the current Snap to Surface's surface is a block's top face (not the table)
    seat_since: float | None = None  # a target snap's EE within snap_done_m of its hold pose since (target_seat_s)
    seated: bool = False  # ... and the press has been let off
    stall_best_m: float | None = None  # Snap to Surface: the EE's closest approach to its hold pose so far ...
    stall_since_s: float = 0.0  # ... and when it got there
    feedback: dict = field(default_factory=dict)
    ee_hist: deque = field(default_factory=lambda: deque(maxlen=12))  # (t_s, EE pose), last ticks (offset_average_ticks)
    offset_since: float = 0.0  # when grasp_offset was taken at the grasp
    offset_sum: tuple | None = None  # (n, position sum, sign-aligned quaternion sum) of the readings averaged

    def public(self) -> dict:
        return {"state": self.state, "block": self.block, **self.feedback}

    def __str__(self) -> str:
        return self.state


_Z = np.array([0.0, 0.0, 1.0])
_RISING_M_S = 0.02  # a hand rising faster than this is lifting, not setting a block down (no snap)
_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])
_HALF_TURN_Q = np.array([0.0, 0.0, 1.0, 0.0])  # 180 degrees about the EE's approach (z) axis


def _through_offset(user: Pose, d: np.ndarray, q: np.ndarray) -> Pose:
    """The EE pose for hand pose ``user`` through a kept release offset: world displacement
    ``d``, rotation ``q`` in the hand's frame (see HandState.withdraw_offset)."""
    r = user.compose(Pose((0.0, 0.0, 0.0), tuple(float(v) for v in q)))  # type: ignore[arg-type]
    return Pose(tuple(float(v) for v in np.asarray(user.p, dtype=float) + d), r.quaternion)


def _withdraw_offset(user: Pose, held_at: Pose) -> Pose:
    """The offset the EE keeps from the hand after a release (release_hold_offset_m): where it is
    held, relative to the hand, sideways and above; below the hand it is dropped, so the EE rises
    straight up to the hand's height."""
    d = np.asarray(held_at.p, dtype=float) - np.asarray(user.p, dtype=float)
    d[2] = max(0.0, float(d[2]))
    return Pose(tuple(float(v) for v in d), user.inverse().compose(held_at).quaternion)


def _pose(p: np.ndarray, r: np.ndarray) -> Pose:
    return Pose(tuple(float(v) for v in p), tuple(float(v) for v in quat_from_matrix(r)))  # type: ignore[arg-type]


def _rectangle(c: np.ndarray, u: np.ndarray, v: np.ndarray, hu: float, hv: float) -> np.ndarray:
    """The rectangle of half sizes ``hu`` along ``u`` and ``hv`` along ``v`` (v = u turned +90 deg)
    around ``c``, counter-clockwise (4 x 2)."""
    return np.array([c - hu * u - hv * v, c + hu * u - hv * v, c + hu * u + hv * v, c - hu * u + hv * v])


def _footprint(g: BlockGeometry) -> np.ndarray:
    """The block's footprint on the table: the rectangle along its horizontal axes u and v."""
    return _rectangle(g.c[:2], g.u[:2], g.v[:2], 0.5 * g.extent_along(g.u), 0.5 * g.extent_along(g.v))


def _polygon_area(pts: np.ndarray) -> float:
    if len(pts) < 3:
        return 0.0
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def _clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """The intersection of two convex polygons (counter-clockwise), by clipping ``subject``
    against each edge of ``clip`` in turn (Sutherland-Hodgman)."""
    out = [p for p in subject]
    n = len(clip)
    for i in range(n):
        a, b = clip[i], clip[(i + 1) % n]
        edge = b - a

        def inside(p, a=a, edge=edge) -> bool:
            return float(edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0])) >= -1e-12

        pts, out = out, []
        for j in range(len(pts)):
            cur, prev = pts[j], pts[j - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(_cross_point(prev, cur, a, b))
                out.append(cur)
            elif inside(prev):
                out.append(_cross_point(prev, cur, a, b))
        if not out:
            break
    return np.array(out).reshape(-1, 2)


def _cross_point(p1: np.ndarray, p2: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where the segment p1-p2 crosses the line through a and b."""
    d, e = p2 - p1, b - a
    den = float(d[0] * e[1] - d[1] * e[0])
    if abs(den) < 1e-15:
        return p1
    t = float((a[0] - p1[0]) * e[1] - (a[1] - p1[1]) * e[0]) / den
    return p1 + t * d


def _level_rotation(r: np.ndarray) -> np.ndarray:
    """The axis-aligned resting orientation closest to ``r``, keeping its heading."""
    k = int(np.argmax(np.abs(r[2, :])))  # block axis closest to vertical
    out = np.zeros((3, 3))
    up = np.sign(r[2, k]) or 1.0
    out[:, k] = (0.0, 0.0, up)
    others = [i for i in range(3) if i != k]
    a = r[:, others[0]].copy()
    a[2] = 0.0
    n = np.linalg.norm(a)
    a = a / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    out[:, others[0]] = a
    out[:, others[1]] = np.cross(out[:, (others[1] + 1) % 3], out[:, (others[1] + 2) % 3])
    return out


class SnapBehaviors:
    """Component ``behaviors:snap``."""

    def __init__(self, params: SnapParams):
        self.params = params

    def reset(self, ctx: SessionContext) -> None:
        self.ctx = ctx
        self.mode = ctx.mode
        self.size = np.asarray(ctx.task.size_m, dtype=float)
        self.hands = {h: HandState() for h in HANDS}
        self.events: list[dict] = []

    # ------------------------------------------------------------------ helpers
    def _go(self, hs: HandState, hand: str, new: str, cause: str, t: float) -> None:
        self.events.append({"type": "behavior", "hand": hand, "from": hs.state, "to": new, "cause": cause,
                            "block": hs.block})
        hs.state = new
        hs.since_s = t
        hs.no_pick_since = None
        if new == "free":
            hs.reindex = None

    def _side_grasp_pose(self, block: Pose, ee_now: Pose, aim: Pose) -> Pose | None:
        """A grasp from the side (``side_grasp_snap``): the tool axis into the horizontal face of
        the block that the hand's approach points at most directly, the fingers closing across
        its other horizontal side (None if that is wider than the open gripper), centred on the
        face, and along the block's vertical axis where the hand aims (clamped inside it)."""
        r = block.rotation
        vertical = int(np.argmax(np.abs(r[2, :])))
        horiz = [k for k in range(3) if k != vertical]
        z_hand = aim.rotation[:, 2]
        best = None
        for k in horiz:
            for sgn in (1.0, -1.0):
                n = sgn * r[:, k].copy()
                n[2] = 0.0
                n /= np.linalg.norm(n)
                score = float(-n @ z_hand)  # the approach points into this face
                if best is None or score > best[0]:
                    best = (score, k, n)
        assert best is not None
        _, k, n = best
        c = horiz[0] if horiz[1] == k else horiz[1]
        if self.size[c] > 0.075:
            return None
        half = self.size / 2
        up = r[:, vertical] * (1.0 if r[2, vertical] > 0 else -1.0)
        reach = max(0.0, half[vertical] - self.params.grasp_end_margin_m)
        shift = float(np.clip((aim.p - block.p) @ up, -reach, reach))
        pos = block.p + n * max(0.0, half[k] - self.params.grasp_depth_m) + up * shift
        z = -n
        y = r[:, c].copy()
        y[2] = 0.0
        y /= np.linalg.norm(y)
        if float(y @ ee_now.rotation[:, 1]) < 0:
            y = -y
        return _pose(pos, np.column_stack([np.cross(y, z), y, z]))

    def _grasp_pose(self, block: Pose, ee_now: Pose, aim: Pose | None = None) -> Pose:
        """Top-down grasp closing across the block's narrowest horizontal side (for a block
        leaning by 2 to ``grasp_follow_tilt_deg``, tilted with it).

        Along the block's other horizontal axis the grasp stays where the operator aims
        (``aim``, clamped inside the block), so the snap corrects the fine error but keeps
        the person's intent: an end grasp for standing a block up stays an end grasp.
        """
        if self.params.side_grasp_snap and aim is not None and float(aim.rotation[2, 2]) > -0.5:
            side = self._side_grasp_pose(block, ee_now, aim)
            if side is not None:
                return side
        r = block.rotation
        vertical = int(np.argmax(np.abs(r[2, :])))
        horiz = [k for k in range(3) if k != vertical]
        close_axis = min(horiz, key=lambda k: self.size[k])
        along_axis = max(horiz, key=lambda k: self.size[k])
        up = r[:, vertical] * (1.0 if r[2, vertical] > 0 else -1.0)
        # A block leaning on another: the grasp in the block's own frame, the fingers down along
        # its upward axis and closing across its faces (straight down, they would close over its
        # highest edge, on air). Otherwise straight down, the axes levelled.
        tilted = 2.0 < math.degrees(math.acos(min(1.0, float(up[2])))) <= self.params.grasp_follow_tilt_deg
        y = r[:, close_axis].copy()
        a = r[:, along_axis].copy()
        if not tilted:
            y[2] = a[2] = 0.0
            y /= np.linalg.norm(y)
            a /= np.linalg.norm(a)
        # Of the two equivalent finger directions, take the one nearer the current wrist.
        if float(y @ ee_now.rotation[:, 1]) < 0:
            y = -y
        shift = 0.0
        if aim is not None:
            reach = max(0.0, self.size[along_axis] / 2 - self.params.grasp_end_margin_m)
            shift = float(np.clip((aim.p - block.p) @ a, -reach, reach))
        if tilted:
            z = -up
            pos = block.p + a * shift + up * max(0.0, self.size[vertical] / 2 - self.params.grasp_depth_m)
            pos[2] = max(float(pos[2]), 0.008)
        else:
            z = np.array([0.0, 0.0, -1.0])
            top = block.p[2] + float(np.abs(r[2, :]) @ (self.size / 2))
            pos = np.array([block.p[0] + a[0] * shift, block.p[1] + a[1] * shift,
                            max(top - self.params.grasp_depth_m, 0.008)])
        return _pose(pos, np.column_stack([np.cross(y, z), y, z]))

    def _finger_overlap(self, others: list[tuple[np.ndarray, float, float, np.ndarray]], at: Pose,
                        shift: float) -> float:
        """Footprint area (m^2) of the two fingers of a top-down grasp ``shift`` along the long
        horizontal axis of a block at ``at`` that lies over ``others`` (``_obstacles``) reaching above
        the fingertips (the fingers close across the block's other horizontal side)."""
        p = self.params
        g = BlockGeometry(at, tuple(self.size))
        u, v = g.u[:2], g.v[:2]
        half_w = 0.5 * g.extent_along(g.v)
        tips = g.top - p.grasp_depth_m
        hl, ht = p.grasp_finger_half_length_m, 0.5 * p.grasp_finger_thickness_m
        area = 0.0
        for sgn in (-1.0, 1.0):
            c = g.c[:2] + u * shift + v * sgn * (half_w + ht)
            finger = _rectangle(c, u, v, hl, ht)
            for oc, top, bottom, foot in others:
                if float(np.linalg.norm(oc - c)) > 0.2 or top <= tips or bottom >= g.top + 0.05:
                    continue
                area += _polygon_area(_clip_convex(finger, foot))
        return area

    def _obstacles(self, world: WorldState, skip: str | None) -> list[tuple[np.ndarray, float, float, np.ndarray]]:
        """Every block but ``skip``: its centre (x, y), top, bottom and footprint, for ``_finger_overlap``."""
        out = []
        for name, tb in world.blocks.items():
            if name != skip:
                og = BlockGeometry(tb.pose, tuple(self.size))
                out.append((np.asarray(tb.pose.p[:2], dtype=float), float(og.top), float(og.bottom), _footprint(og)))
        return out

    def _clear_fingers(self, world: WorldState, name: str, block: Pose, grasp: Pose, plan: dict | None) -> Pose:
        """``grasp`` slid along the block's long axis so that its fingers come down on no other block
        (``grasp_clear_fingers``): where the block lies, and at the plan's next target with the
        block set down either way round. The nearest slide that clears them all; the grasp
        unchanged where it is clear already or no slide clears it."""
        if float(grasp.rotation[2, 2]) > -0.999:
            return grasp  # a side or tilted grasp: not this
        g = BlockGeometry(block, tuple(self.size))
        target = None
        if plan and plan.get("next_target_pose") and plan.get("anchor_block") is not None:
            v = plan["next_target_pose"]
            target = Pose(tuple(v[:3]), tuple(v[3:]))  # type: ignore[arg-type]

        others = self._obstacles(world, name)

        def overlap(s: float) -> float:
            o = self._finger_overlap(others, block, s)
            if target is not None:
                o += self._finger_overlap(others, target, s) + self._finger_overlap(others, target, -s)
            return o

        s0 = float((np.asarray(grasp.p) - block.p)[:2] @ g.u[:2])
        o0 = overlap(s0)
        if o0 <= 0.0:
            return grasp
        reach = max(0.0, 0.5 * g.extent_along(g.u) - self.params.grasp_end_margin_m)
        cands = sorted(np.linspace(-reach, reach, int(round(2 * reach / 0.0025)) + 1), key=lambda s: abs(s - s0))
        # Only a slide that clears the fingers altogether: one that merely lessens the overlap (two
        # blocks side by side along their long faces, a pyramid's base) still puts a finger on the
        # neighbour, and off the middle (the first pilot, commit a379cc5, did that: pyramid 15
        # against 19 successes).
        for s in cands:
            if overlap(float(s)) <= 0.0:
                pos = np.asarray(grasp.p, dtype=float).copy()
                pos[:2] += g.u[:2] * (float(s) - s0)
                return Pose(tuple(float(x) for x in pos), grasp.quaternion)
        return grasp

    def _intends_pick(self, world: WorldState, hand: str) -> bool:
        if self.mode != "m3" or not self.params.use_intention or not world.intention:
            return True  # M2 has no intention model: any open hand near a block may be helped
        est = world.intention.get(hand) if isinstance(world.intention, dict) else None
        if not est:
            return True
        if est.get("action") in PICK_ACTIONS:
            return True
        probs = est.get("probs")
        if probs and len(probs) == len(ACTIONS):
            return sum(probs[ACTIONS.index(a)] for a in PICK_ACTIONS) >= self.params.pick_threshold
        return False

    def _support_plane(self, world: WorldState, held: str, block_pose: Pose) -> tuple[float | None, str | None, Any]:
        """Highest plane under the held block: the table (z = 0) or a block's top face (None:
        with ``plane_snap_min_overlap``, the highest block under it is under only a sliver)."""
        g = BlockGeometry(block_pose, tuple(self.size))
        best_z, best_name, best_geo = 0.0, None, None
        best_share = 1.0
        for name, tb in world.blocks.items():
            if name == held:
                continue
            o = BlockGeometry(tb.pose, tuple(self.size))
            if o.top > g.bottom + 0.01:
                continue
            if self.params.plane_snap_min_overlap > 0:
                # Any block under part of the held one is in the way down; the highest of them is
                # the plane, and if it is under only a sliver there is no plane to snap to.
                a_g, a_o = _footprint(g), _footprint(o)
                share = _polygon_area(_clip_convex(a_g, a_o)) / max(1e-12, min(_polygon_area(a_g), _polygon_area(a_o)))
                under = share > 0.02
            else:
                share = 1.0
                under = bool(np.linalg.norm(o.c[:2] - g.c[:2]) < 0.5 * (o.extent_along(o.u) + 0.02))
            if under and o.top > best_z:
                best_z, best_name, best_geo, best_share = o.top, name, o, share
        if best_share < self.params.plane_snap_min_overlap:
            return None, best_name, best_geo
        return best_z, best_name, best_geo

    def _supporting(self, world: WorldState) -> set[str]:
        """Blocks with another block resting on their top face."""
        geo = {n: BlockGeometry(tb.pose, tuple(self.size)) for n, tb in world.blocks.items()}
        out = set()
        for a, ga in geo.items():
            for b, gb in geo.items():
                if a == b or abs(gb.bottom - ga.top) > 0.015:
                    continue
                # b's centre over a's footprint (a's own axes)
                d = gb.c[:2] - ga.c[:2]
                if abs(float(d @ ga.u[:2])) <= 0.5 * ga.extent_along(ga.u) and \
                        abs(float(d @ ga.v[:2])) <= 0.5 * ga.extent_along(ga.v):
                    out.add(a)
                    break
        return out

    def _ee_for_block(self, hs: HandState, block_pose: Pose) -> Pose:
        assert hs.grasp_offset is not None
        return block_pose.compose(hs.grasp_offset.inverse())

    def _equivalents(self, hs: HandState, cands: list[Pose], block_now: Pose) -> list[Pose]:
        """Equivalent block poses, nearest ``block_now`` first; with ``snap_equivalents``, the
        others are kept in ``hs.snap_alts`` (those whose EE pose keeps the approach axis within
        ``snap_equivalent_swing_deg`` of the nearest one's), to be offered to the robot."""
        cands = sorted(cands, key=lambda c: -float(np.trace(c.rotation.T @ block_now.rotation)))
        hs.snap_alts, hs.alts_offered = [], False
        if self.params.snap_equivalents and hs.grasp_offset is not None:
            z0 = self._ee_for_block(hs, cands[0]).rotation[:, 2]
            hs.snap_alts = [c for c in cands[1:] if self._keeps_approach(z0, self._ee_for_block(hs, c).rotation[:, 2])]
        return cands

    def _keeps_approach(self, z_a: np.ndarray, z_b: np.ndarray) -> bool:
        """Whether two EE approach axes are within ``snap_equivalent_swing_deg`` of each other."""
        return float(z_a @ z_b) >= math.cos(math.radians(self.params.snap_equivalent_swing_deg)) - 1e-12

    def _snap_out(self, hs: HandState, hold: Pose, ee_now: Pose) -> Pose:
        """Where Snap to Surface drives the EE this tick for the hold pose ``hold``."""
        p = self.params
        if hs.snap_to_target and p.target_snap_over_m > 0:
            # Over the target first, then straight down: driving the held block
            # diagonally to a target beside built blocks would sweep it through them.
            off = float(np.linalg.norm(ee_now.p[:2] - hold.p[:2]))
            if off > p.target_snap_xy_tol_m:
                z = max(float(hold.p[2]) + p.target_snap_over_m, float(ee_now.p[2]))
                if hs.snap_over_top is not None and hs.grasp_offset is not None:
                    hang = float(hold.p[2]) - BlockGeometry(hold.compose(hs.grasp_offset), tuple(self.size)).bottom
                    z = max(z, min(hs.snap_over_top + p.target_snap_over_clear_m + hang, float(hold.p[2]) + 0.10))
                return Pose((hold.p[0], hold.p[1], z), hold.quaternion)
        return hold

    # ------------------------------------------------------------------ the tick
    def adjust(self, world: WorldState, cmd: RobotCommand) -> RobotCommand:
        obs = world.robot
        if obs is None:
            return cmd
        t = world.t_s
        ee_out = dict(cmd.ee_target)
        eq_out: dict[str, list[Pose]] = {}
        grip_out = dict(cmd.gripper_closed)
        taken = {hs.block for hs in self.hands.values() if hs.block}
        plan = world.plan if (self.mode == "m3" and self.params.use_plan and isinstance(world.plan, dict)) else None
        supports: set[str] | None = None  # blocks another block rests on (computed when needed)
        for hand in HANDS:
            hs = self.hands[hand]
            user = cmd.ee_target[hand]
            grip = cmd.gripper_closed[hand]
            if hs.last_user is not None:
                hs.hand_vel = (user.p - hs.last_user.p) * float(self.ctx.rate_hz)
            hs.last_user = user
            held = obs.grasped.get(hand)
            ee_now = obs.ee[hand]
            hs.feedback = {}
            p = self.params
            if p.offset_average_ticks > 0:
                hs.ee_hist.append((t, ee_now))
                states = ("approach_surface",) if p.offset_average_in_air else \
                    ("align_with_surface", "unsnap_surface", "approach_surface")
                if held is not None and held == hs.block and hs.grasp_offset is not None and hs.state in states:
                    self._refine_offset(world, hs, held, t)
            if plan and plan.get("next_target_block"):
                hs.feedback["target_block"] = plan["next_target_block"]
            # Held block and its relation to the EE, from the tracker.
            if hs.prev_held is not None and held is None:
                hs.released = (hs.prev_held, np.array(user.p, dtype=float), t)
            hs.prev_held = held
            if hs.released is not None and (
                    t - hs.released[2] > p.released_clear_s
                    or float(np.linalg.norm(user.p - hs.released[1])) > p.released_clear_m):
                hs.released = None
            skip = hs.released[0] if hs.released is not None else None
            if hs.state == "free" and held is not None and grip and p.support_manual_grasps:
                # Grasped by hand, without Snap to Object (no pick intention was seen, or the
                # snap gave up): the placement is still supported, from where the block is.
                tb = world.blocks.get(held)
                bp = tb.pose if tb else obs.blocks.get(held)
                if bp is not None:
                    # As after a snapped grasp: on-plane until the controller is lifted past
                    # delta2, then the safe lift, then placement support.
                    hs.block = held
                    hs.grasp_offset = ee_now.inverse().compose(bp)
                    hs.offset_since, hs.offset_sum = t, None
                    hs.hold_pose = ee_now
                    hs.snap_hand_z = float(user.p[2])
                    # Right after a release the EE may still follow the hand through the kept
                    # offset: the new grasp keeps it (no jump), else the EE is the hand.
                    hs.reindex = user.inverse().compose(_through_offset(user, *self._withdraw_faded(hs, t))) \
                        if hs.withdraw_offset is not None else None
                    hs.withdraw_offset = hs.back_from = None
                    hs.no_resnap = False
                    self._go(hs, hand, "align_with_surface", "block grasped by hand (no Snap to Object)", t)
            if hs.state == "free":
                # Not while the hand withdraws from a block it has just let go (it would snap onto
                # that block or the one under or beside it), and never onto a block that carries
                # another one (it is part of the structure, not a block to pick up).
                if held is None and not grip and hs.released is None and self._intends_pick(world, hand):
                    if supports is None:
                        supports = self._supporting(world)
                    cands = [(float(np.linalg.norm(tb.pose.p - user.p)), n) for n, tb in world.blocks.items()
                             if n not in taken and n not in supports and tb.pose.p[2] < 0.25]
                    cands = [c for c in cands if c[0] < p.approach_radius_m]
                    if cands:
                        hs.block = min(cands)[1]
                        taken.add(hs.block)
                        self._go(hs, hand, "approach_object", "pick intention and block detected", t)
            if hs.state == "approach_object":
                tb = world.blocks.get(hs.block or "")
                intends = self._intends_pick(world, hand)
                if intends:
                    hs.no_pick_since = None
                elif hs.no_pick_since is None:
                    hs.no_pick_since = t
                if held is not None or grip or tb is None or (
                        hs.no_pick_since is not None and t - hs.no_pick_since >= p.pick_hold_s - 1e-9):
                    self._go(hs, hand, "free", "intention to pick ended", t)
                    hs.block = None
                else:
                    # Re-aim at the nearest loose block while approaching.
                    if supports is None:
                        supports = self._supporting(world)
                    cands = [(float(np.linalg.norm(b.pose.p - user.p)), n) for n, b in world.blocks.items()
                             if (n not in taken or n == hs.block) and n != skip and n not in supports
                             and b.pose.p[2] < 0.25]
                    if cands:
                        hs.block = min(cands)[1]
                        tb = world.blocks[hs.block]
                    grasp = self._grasp_pose(tb.pose, ee_now, user)
                    d = float(np.linalg.norm(user.p - grasp.p))
                    if d > p.approach_radius_m * 1.2:
                        self._go(hs, hand, "free", "hand moved away", t)
                        hs.block = None
                    elif d < p.delta1_m:
                        if p.grasp_clear_fingers:
                            # Where the operator aims decides the snap; the grasp it drives to is
                            # slid clear of other blocks (Align with Object's grasp manifold).
                            grasp = self._clear_fingers(world, hs.block, tb.pose, grasp, plan)
                        hs.grasp_pose = grasp
                        hs.hold_pose = grasp
                        hs.snap_hand_z = float(user.p[2])
                        hs.snap_block_pose = tb.pose
                        self._go(hs, hand, "snap_to_object", f"hand {d * 100:.1f} cm from block < delta1", t)
            if hs.state in ("snap_to_object", "align_with_object"):
                assert hs.grasp_pose is not None
                tb = world.blocks.get(hs.block or "")
                moved = p.snap_block_moved_m > 0 and tb is not None and hs.snap_block_pose is not None and (
                    float(np.linalg.norm(tb.pose.p - hs.snap_block_pose.p)) > p.snap_block_moved_m
                    or quat_angle_deg(tb.pose.q, hs.snap_block_pose.q) > 10.0)
                if moved:
                    # Knocked or pushed (by the other arm, by these fingers): the grasp pose is stale.
                    self._go(hs, hand, "free", "block moved since the snap engaged", t)
                    hs.block = None
                elif float(user.p[2]) - hs.snap_hand_z > p.delta2_m:
                    self._go(hs, hand, "free", "controller lifted past delta2 (override)", t)
                    hs.block = None
                elif float(np.linalg.norm(user.p[:2] - hs.grasp_pose.p[:2])) > p.unsnap_dist_m:
                    self._go(hs, hand, "free", "controller moved away sideways (override)", t)
                    hs.block = None
                elif hs.state == "snap_to_object" and t - hs.since_s > p.snap_timeout_s:
                    self._go(hs, hand, "free", "grasp pose not reached in time", t)
                    hs.block = None
                elif grip and hs.state == "align_with_object":
                    self._go(hs, hand, "grasp_object", "grip pressed", t)
                    self.events.append({"type": "feedback", "hand": hand, "feedback": "haptic_click"})
                else:
                    ee_out[hand] = hs.grasp_pose
                    grip_out[hand] = False
                    g = hs.grasp_pose
                    gz = g.rotation[:, 2]
                    if hs.state == "snap_to_object" and p.object_snap_over_m > 0 and float(gz[2]) > -0.5:
                        # A side grasp: back along the approach first, level with the grasp
                        # (the fingertips that far outside the face), then straight in.
                        rel = np.asarray(ee_now.p, dtype=float) - np.asarray(g.p, dtype=float)
                        if float(np.linalg.norm(rel - (rel @ gz) * gz)) > p.object_snap_xy_tol_m:
                            pre = np.asarray(g.p, dtype=float) - gz * (p.grasp_depth_m + p.object_snap_over_m)
                            ee_out[hand] = Pose(tuple(pre), g.quaternion)
                    elif hs.state == "snap_to_object" and p.object_snap_over_m > 0 and \
                            float(np.linalg.norm(ee_now.p[:2] - g.p[:2])) > p.object_snap_xy_tol_m:
                        # Over the grasp pose first, then down: from beside the block (a standing
                        # one), a straight line sweeps the open fingers through it.
                        clear_z = float(g.p[2]) + p.grasp_depth_m + p.object_snap_over_m
                        if float(ee_now.p[2]) < clear_z - 0.005:
                            ee_out[hand] = Pose((ee_now.p[0], ee_now.p[1], clear_z), g.quaternion)
                        else:
                            ee_out[hand] = Pose((g.p[0], g.p[1], max(clear_z, float(ee_now.p[2]))), g.quaternion)
                    if hs.state == "snap_to_object":
                        hs.feedback["highlight_block"] = hs.block
                        err = float(np.linalg.norm(ee_now.p - hs.grasp_pose.p))
                        if err < p.snap_done_m:
                            self._go(hs, hand, "align_with_object", "EE at grasp pose", t)
            if hs.state == "grasp_object":
                assert hs.grasp_pose is not None
                ee_out[hand] = hs.grasp_pose
                grip_out[hand] = True
                if not grip:
                    self._go(hs, hand, "free", "grip released before grasp", t)
                    hs.block = None
                elif held is not None:
                    tb = world.blocks.get(held)
                    bp = tb.pose if tb else obs.blocks.get(held)
                    hs.block = held
                    if bp is not None:
                        hs.grasp_offset = ee_now.inverse().compose(bp)  # the block in the EE frame
                        hs.offset_since, hs.offset_sum = t, None
                    hs.hold_pose = hs.grasp_pose
                    hs.snap_hand_z = float(user.p[2])
                    hs.reindex = user.inverse().compose(hs.grasp_pose) if p.reindex_on_grasp else None
                    hs.withdraw_offset = hs.back_from = None
                    self._go(hs, hand, "align_with_surface", "block grasped on its plane", t)
                elif t - hs.since_s > p.grasp_timeout_s:
                    self._go(hs, hand, "free", "fingers closed on nothing", t)
                    hs.block = None
            # The operator's hand mapped through the grasp-time offset (see HandState.reindex).
            mapped = user.compose(hs.reindex) if hs.reindex is not None else user
            if hs.state in ("align_with_surface", "unsnap_surface", "approach_surface", "snap_to_surface") \
                    and held is None and grip:
                self._go(hs, hand, "free", "block lost from the fingers", t)
                hs.block = None
                hs.no_resnap = False
            if hs.state == "align_with_surface":
                assert hs.hold_pose is not None
                # On-plane: x, y and yaw from the operator, height and tilt held.
                yaw_user = math.atan2(mapped.rotation[1, 0], mapped.rotation[0, 0])
                yaw_hold = math.atan2(hs.hold_pose.rotation[1, 0], hs.hold_pose.rotation[0, 0])
                r = rotation_z(yaw_user - yaw_hold) @ hs.hold_pose.rotation
                on_plane = _pose(np.array([mapped.p[0], mapped.p[1], hs.hold_pose.p[2]]), r)
                if not grip:
                    # Let go where the block was slid to, not back at the grasp pose (session 14).
                    hs.hold_pose = on_plane
                    self._go(hs, hand, "release_object", "grip opened", t)
                elif float(user.p[2]) - hs.snap_hand_z > p.delta2_m:
                    self._go(hs, hand, "unsnap_surface", "controller lifted past delta2", t)
                else:
                    ee_out[hand] = on_plane
                    hs.feedback["highlight_plane"] = {"z_m": 0.0}
            if hs.state == "unsnap_surface":
                assert hs.hold_pose is not None
                lift_z = hs.hold_pose.p[2] + p.lift_m
                ee_out[hand] = _pose(np.array([ee_now.p[0], ee_now.p[1], lift_z]), hs.hold_pose.rotation)
                if not grip:
                    hs.hold_pose = _pose(np.array(ee_now.p, dtype=float), hs.hold_pose.rotation)  # where it is now
                    self._go(hs, hand, "release_object", "grip opened", t)
                elif ee_now.p[2] > lift_z - 0.01:
                    self._go(hs, hand, "approach_surface", "safe lift done", t)
            if hs.state == "approach_surface":
                if hs.carry_alts and hs.reindex is not None:
                    # carry_equivalents: the robot drove to an equivalent offered last tick;
                    # the re-index follows it (the block goes where the hand puts it).
                    k = obs.ee_choice.get(hand, 0)
                    if 0 < k <= len(hs.carry_alts):
                        hs.reindex = hs.reindex.compose(hs.carry_alts[k - 1])
                        mapped = user.compose(hs.reindex)
                        self.events.append({"type": "carry_equivalent", "hand": hand, "block": hs.block,
                                            "equivalent": k, "cause": "the wrist cannot follow the hand the "
                                            "short way"})
                hs.carry_alts = []
                if hs.reindex is not None:
                    ee_out[hand] = mapped  # 6-DoF free, through the grasp-time offset
                    if p.carry_equivalents and grip and hs.grasp_offset is not None:
                        g = hs.grasp_offset
                        turns = (g.compose(Pose.from_matrix(sym, np.zeros(3))).compose(g.inverse())
                                 for sym in BOX_SYMMETRIES[1:])  # the EE moves that turn the block into itself
                        hs.carry_alts = [a for a in turns if self._keeps_approach(_Z, a.rotation[:, 2])]
                        if hs.carry_alts:
                            eq_out[hand] = [mapped.compose(a) for a in hs.carry_alts]
                if not grip:
                    hs.hold_pose = mapped  # let go where the hand is, not at an earlier hold
                    self._go(hs, hand, "release_object", "grip opened", t)
                elif hs.block is not None and hs.grasp_offset is not None and not hs.no_resnap:
                    block_now = mapped.compose(hs.grasp_offset)  # where the block goes if the EE goes to `mapped`
                    snap = self._surface_snap(world, hand, hs, block_now, plan)
                    if snap is not None:
                        target_block, why, feedback = snap
                        hs.hold_pose = self._ee_for_block(hs, target_block)
                        hs.snap_block_target = target_block
                        hs.snap_to_target = "highlight_target" in feedback
                        hs.snap_over_top = None
                        if hs.snap_to_target and p.target_snap_over_clear_m > 0:
                            tops = [float(BlockGeometry(tb.pose, tuple(self.size)).top)
                                    for name, tb in world.blocks.items() if name != hs.block
                                    and float(np.linalg.norm(tb.pose.p[:2] - np.asarray(target_block.p[:2]))) < 0.20]
                            hs.snap_over_top = max(tops) if tops else None
                        hs.snap_hand_z = float(user.p[2])
                        hs.feedback.update(feedback)
                        hs.stall_best_m = None
                        hs.seat_since, hs.seated = None, False
                        hs.carry_alts = []
                        eq_out.pop(hand, None)  # the carry's equivalents, not the snap's
                        self._go(hs, hand, "snap_to_surface", why, t)
            if hs.state == "snap_to_surface":
                assert hs.hold_pose is not None
                if not grip:
                    self._go(hs, hand, "release_object", "grip opened", t)
                elif float(user.p[2]) - hs.snap_hand_z > p.delta2_m:
                    hs.no_resnap = True
                    self._go(hs, hand, "approach_surface", "controller lifted past delta2 (override)", t)
                elif float(np.linalg.norm(mapped.p[:2] - hs.hold_pose.p[:2])) > p.unsnap_dist_m:
                    hs.no_resnap = True
                    self._go(hs, hand, "approach_surface", "controller moved away sideways (override)", t)
                else:
                    if hs.alts_offered:
                        # The robot drove to one of the equivalents offered last tick: hold that one.
                        k = obs.ee_choice.get(hand, 0)
                        if 0 < k <= len(hs.snap_alts):
                            hs.snap_block_target = hs.snap_alts[k - 1]
                            hs.hold_pose = self._ee_for_block(hs, hs.snap_block_target)
                            self.events.append({"type": "snap_equivalent", "hand": hand, "block": hs.block,
                                                "equivalent": k, "cause": "the nearest is not reachable from "
                                                "where the arm is (its wrist at a joint limit)"})
                        hs.snap_alts, hs.alts_offered = [], False
                    # The block is down once the EE got where the snap drives it (what the
                    # operator sees in the twin: the block resting on its surface or target).
                    err = float(np.linalg.norm(ee_now.p - hs.hold_pose.p))
                    if hs.snap_to_target and p.target_servo_gain > 0 and hs.snap_block_target is not None \
                            and hs.block in world.blocks and err < p.snap_done_m:
                        # Closed loop on the block: shift the hold by a share of the tracked
                        # block's horizontal offset from its target.
                        off = np.asarray(hs.snap_block_target.p, dtype=float) - world.blocks[hs.block].pose.p
                        off[2] = 0.0
                        if float(np.linalg.norm(off)) < p.target_servo_max_m:
                            hs.hold_pose = _pose(hs.hold_pose.p + p.target_servo_gain * off, hs.hold_pose.rotation)
                    if (hs.snap_to_target or p.seat_plane_snaps) and p.target_seat_s > 0 and not hs.seated \
                            and err < p.snap_done_m:
                        # Seated: hold the block at the target's height, on contact, not pressing.
                        if hs.seat_since is None:
                            hs.seat_since = t
                        elif t - hs.seat_since >= p.target_seat_s - 1e-9:
                            clear = p.seat_clearance_m if (hs.snap_on_block or p.seat_clearance_table) else 0.0
                            hs.hold_pose = _pose(hs.hold_pose.p + np.array([0.0, 0.0, self._press(hs.snap_on_block) + clear]),
                                                 hs.hold_pose.rotation)
                            hs.seated = True
                    ee_out[hand] = self._snap_out(hs, hs.hold_pose, ee_now)
                    if hs.snap_alts and not hs.alts_offered:
                        eq_out[hand] = [self._snap_out(hs, self._ee_for_block(hs, a), ee_now) for a in hs.snap_alts]
                        hs.alts_offered = True
                    hs.feedback["highlight_plane"] = True
                    hs.feedback["snap_done"] = err < p.snap_done_m
                    if p.surface_stall_s > 0 and err >= p.snap_done_m:
                        if hs.stall_best_m is None or err < hs.stall_best_m - 0.002:
                            hs.stall_best_m, hs.stall_since_s = err, t
                        elif t - hs.stall_since_s >= p.surface_stall_s:
                            # The arm cannot get the block there: hand control back at once
                            # instead of freezing the hand until the person lifts out.
                            hs.no_resnap = True
                            hs.feedback.pop("snap_done", None)
                            self._go(hs, hand, "approach_surface",
                                     f"surface pose not reached ({err * 100:.1f} cm off, no progress)", t)
            if hs.state == "release_object":
                if hs.hold_pose is not None:
                    ee_out[hand] = hs.hold_pose
                grip_out[hand] = False
                opened = held is None and obs.gripper_width_m.get(hand, 0.0) > 0.07  # let go of the block
                if (grip or opened) and p.release_hold_offset_m > 0:
                    # Where the EE is held now, relative to the hand (a re-indexed grasp, a snap that
                    # drove the EE away from the hand): kept sideways while the fingers withdraw. Below
                    # the hand it is not kept: the EE rises straight up to the hand's height at once
                    # (so the person, who waits for a gripper that trails the hand, is not held up).
                    held_at = ee_out[hand]
                    hs.withdraw_offset = _withdraw_offset(user, held_at)
                    hs.withdraw_z, hs.withdraw_t, hs.withdraw_fade_t = float(ee_now.p[2]), t, None
                    hs.withdraw_roll_t = None
                    # Only a side grasp backs out: from above, backing out is rising, at once as before.
                    hs.back_from = held_at if (
                        opened and not grip and p.release_back_m > 0 and float(held_at.rotation[2, 2])
                        >= -math.cos(math.radians(p.release_back_min_tilt_deg))) else None
                    hs.back_t = t
                if grip:
                    self._go(hs, hand, "free", "grip pressed again", t)
                    hs.block = None
                elif opened:
                    self._go(hs, hand, "free", "block released", t)
                    hs.block = None
                    hs.grasp_offset = None
                    hs.no_resnap = False
            if hs.withdraw_offset is not None and hs.state in ("free", "approach_object"):
                # The fingers withdraw from the block just let go through the kept offset; once
                # they are clear above it, the offset fades out (a pure half turn stays).
                if hs.back_from is not None:
                    # Back out along the approach axis first (Release Object: EE locked, then the
                    # fingers leave the way they came), then take up the offset from there.
                    f = min(1.0, (t - hs.back_t) / p.release_back_s)
                    r_b = hs.back_from.rotation
                    # Minimum jerk, written out: the operator's min_jerk (another plugin) rounds
                    # differently, and session 30's pilots ran with this form.
                    back = r_b[:, 2] * (p.release_back_m * (10 * f ** 3 - 15 * f ** 4 + 6 * f ** 5))
                    ee_out[hand] = _pose(np.asarray(hs.back_from.p, dtype=float) - back, r_b)
                    if f < 1.0:
                        world.behaviors[hand] = hs.public()
                        continue
                    hs.back_from = None
                    hs.withdraw_offset = _withdraw_offset(user, ee_out[hand])
                rise = float(ee_now.p[2]) - hs.withdraw_z
                late = t - hs.withdraw_t >= p.release_hold_max_s
                if hs.withdraw_fade_t is None and (rise >= p.release_hold_offset_m or late):
                    hs.withdraw_fade_t = t
                if hs.withdraw_roll_t is None and (rise >= max(p.release_hold_offset_m, p.release_roll_clear_m) or late):
                    hs.withdraw_roll_t = t
                d, q = self._withdraw_faded(hs, t)
                ee_out[hand] = _through_offset(user, d, q)
                if hs.withdraw_fade_t is not None and t - hs.withdraw_fade_t >= p.release_fade_s \
                        and hs.withdraw_roll_t is not None and t - hs.withdraw_roll_t >= p.release_fade_s \
                        and float(np.linalg.norm(d)) < 1e-9 and quat_angle_deg(q, _IDENTITY_Q) < 1e-6:
                    hs.withdraw_offset = None
            world.behaviors[hand] = hs.public()
        events, self.events = self.events, []
        world.behaviors["events"] = events
        return RobotCommand(ee_target=ee_out, gripper_closed=grip_out, ee_equivalents=eq_out)

    def _refine_offset(self, world: WorldState, hs: HandState, held: str, t: float) -> None:
        """Average the held block's pose in the gripper over the carry (offset_average_ticks).

        Each reading pairs the tracked block with the EE pose at the time the tracker measured
        it (its latency), so a moving hand does not skew it. The grasp-time reading is one noisy,
        stale sample (the tracker's 1 mm and 0.3 deg per axis: 1.5 mm and 0.7 deg in the gripper,
        the median in the main job); the mean of many is much closer. A reading far from the mean
        (the block slipped in the fingers) starts the mean again from it.
        """
        p = self.params
        tb = world.blocks.get(held)
        if tb is None or tb.stale or t - hs.offset_since < p.offset_settle_ticks / float(self.ctx.rate_hz) - 1e-9:
            return
        ts = t if tb.t_s is None else tb.t_s
        ee_then = next((e for tt, e in reversed(hs.ee_hist) if abs(tt - ts) < 1e-6), None)
        if ee_then is None:
            return
        reading = ee_then.inverse().compose(tb.pose)
        rp, rq = np.asarray(reading.p, dtype=float), np.asarray(reading.q, dtype=float)
        if hs.offset_sum is not None:
            n, ps, qs = hs.offset_sum
            mq = qs / np.linalg.norm(qs)
            if float(mq @ rq) < 0.0:
                rq = -rq
            if float(np.linalg.norm(rp - ps / n)) > 0.005 or quat_angle_deg(mq, rq) > 3.0:
                hs.offset_sum = None  # slipped: start again
            elif n >= p.offset_average_ticks:
                hs.offset_sum = (n, ps - ps / n + rp, qs - qs / n + rq)  # a running window of about that many
            else:
                hs.offset_sum = (n + 1, ps + rp, qs + rq)
        if hs.offset_sum is None:
            hs.offset_sum = (1, rp, rq)
        n, ps, qs = hs.offset_sum
        hs.grasp_offset = Pose(tuple(float(v) for v in ps / n), tuple(float(v) for v in qs / np.linalg.norm(qs)))

    def _withdraw_faded(self, hs: HandState, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The offset kept after a release, faded by the time since its fade began: the world
        displacement shrinks linearly to 0 and the rotation turns to the nearer of no turn and a
        half turn about the approach axis (the open gripper looks the same either way)."""
        off = hs.withdraw_offset
        assert off is not None
        fade = self.params.release_fade_s

        def share(since: float | None) -> float:  # what is left of the offset: 1 -> 0
            if since is None:
                return 1.0
            if fade <= 0:
                return 0.0
            return max(0.0, 1.0 - (t - since) / fade)

        s = share(hs.withdraw_fade_t)
        # The rotation fades with the sideways part unless release_roll_clear_m asks for more
        # clearance first (the roll of a side grasp swings a finger down).
        s_rot = s if self.params.release_roll_clear_m <= 0 else share(hs.withdraw_roll_t)
        if s_rot >= 1.0:
            q = off.q
        else:
            end = min((_IDENTITY_Q, _HALF_TURN_Q), key=lambda e: quat_angle_deg(off.q, e))
            q = quat_slerp(end, off.q, s_rot) if s_rot > 0 else end
        return off.p * s, q

    def _clear_of_neighbours(self, world: WorldState, moving: str | None, target: Pose) -> Pose:
        """Shift a target pose sideways out of blocks resting beside it (tracking noise and
        a 0 mm gap in the goal would otherwise press the block into its neighbour and push
        or tip it over), keeping `neighbour_gap_m` between the faces."""
        gap = self.params.neighbour_gap_m
        if gap <= 0:
            return target
        half = np.asarray(self.size, dtype=float) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        pos = np.asarray(target.p, dtype=float).copy()
        r_t = target.rotation
        for _ in range(2):
            for name, tb in world.blocks.items():
                if name == moving:
                    continue
                nb = tb.pose
                if float(np.linalg.norm(nb.p[:2] - pos[:2])) > 0.25:
                    continue
                r_n = nb.rotation
                corners = (signs * half) @ r_t.T + pos  # target corners, world
                local = (corners - nb.p) @ r_n  # in the neighbour's frame
                lo, hi = local.min(axis=0), local.max(axis=0)
                # only side neighbours: the two boxes overlap in height by more than 5 mm
                k_up = int(np.argmax(np.abs(r_n[2, :])))
                if min(hi[k_up], half[k_up]) - max(lo[k_up], -half[k_up]) < 0.005:
                    continue
                pen = []
                for k in range(3):
                    if k == k_up:
                        continue
                    a, b = hi[k] + half[k] + gap, half[k] + gap - lo[k]  # push toward -k, toward +k
                    pen.append((min(a, b), k, -1.0 if a < b else 1.0))
                if all(pv > 0 for pv, _k, _s in pen):
                    pv, k, sgn = min(pen)
                    pos = pos + r_n[:, k] * sgn * pv
        return Pose(tuple(float(v) for v in pos), target.quaternion)

    def _press(self, on_block: bool) -> float:
        """How far Snap to Surface aims into the plane: ``block_press_m`` on a block's top face
        (when set), else ``contact_press_m``."""
        p = self.params
        return p.block_press_m if on_block and p.block_press_m is not None else p.contact_press_m

    def _surface_snap(self, world: WorldState, hand: str, hs: HandState, block_now: Pose,
                      plan: dict | None) -> tuple[Pose, str, dict] | None:
        p = self.params
        hs.snap_node = None
        targets: list[tuple[str | None, list]] = []
        if plan:
            targets = [(f.get("node"), f["pose"]) for f in plan.get("frontier") or [] if f.get("pose")]
            if not targets and plan.get("next_target_pose") and plan.get("anchor_block") is not None:
                targets = [(plan.get("next_goal_node"), plan["next_target_pose"])]
        # A slot the other hand is already setting a block into is not offered again.
        other = self.hands.get("right" if hand == "left" else "left")
        if other is not None and other.state in ("snap_to_surface", "release_object") and other.snap_node:
            targets = [tg for tg in targets if tg[0] != other.snap_node]
        if targets:
            node, v = min(targets, key=lambda tg: float(np.linalg.norm(block_now.p[:2] - np.asarray(tg[1][:2]))))
            target = Pose(tuple(v[:3]), tuple(v[3:]))  # type: ignore[arg-type]
            # Horizontal distance decides: a block carried above its target (the person is
            # still descending) snaps onto it; height only has to be plausible.
            d = float(np.linalg.norm(block_now.p[:2] - target.p[:2]))
            dz = float(block_now.p[2] - target.p[2])
            rising = p.target_snap_not_rising and hs.hand_vel is not None and float(hs.hand_vel[2]) > _RISING_M_S
            if d < p.target_snap_m and -0.02 < dz < p.target_snap_height_m and not rising and \
                    box_angle_deg(block_now, target) < p.target_snap_deg:
                # Of the box's symmetric equivalents, the one nearest the held block (least wrist
                # turn); the others are offered to the robot (snap_equivalents).
                eqs = self._equivalents(
                    hs, [target.compose(Pose.from_matrix(s, np.zeros(3))) for s in BOX_SYMMETRIES], block_now)
                best = self._clear_of_neighbours(world, hs.block, eqs[0])
                hs.snap_on_block = BlockGeometry(best, tuple(self.size)).bottom > 0.005
                press = self._press(hs.snap_on_block)
                lowered = Pose(tuple(best.p - np.array([0, 0, press])), best.quaternion)
                hs.snap_alts = [Pose(tuple(c.p - np.array([0, 0, press])), c.quaternion)
                                for c in (self._clear_of_neighbours(world, hs.block, a) for a in hs.snap_alts)]
                hs.snap_node = node
                return lowered, f"held block {d * 100:.1f} cm (horizontally) from the planned target", \
                    {"highlight_target": v, "highlight_plane": True}
            if d < 2 * p.target_snap_m:
                return None  # near the planned target: wait for the target snap, not any plane
        # A plane snap is for putting a block down, not for a block carried past low:
        # the hand must be nearly still horizontally and not rising.
        vel = hs.hand_vel if hs.hand_vel is not None else np.zeros(3)
        if float(np.linalg.norm(vel[:2])) > p.place_speed_m_s or vel[2] > _RISING_M_S:
            return None
        # Only a block held (nearly) level snaps onto a plane: one still being turned over
        # (lie -> stand) would be set down on the wrong face.
        r_now = block_now.rotation
        tilt = math.degrees(math.acos(min(1.0, float(np.max(np.abs(r_now[2, :]))))))
        if tilt > p.level_tol_deg:
            return None
        plane_z, support, geo = self._support_plane(world, hs.block or "", block_now)
        if plane_z is None:
            return None  # over the edge of a block it cannot rest on: no plane to snap to
        g = BlockGeometry(block_now, tuple(self.size))
        gap = g.bottom - plane_z
        if gap < p.delta3_m:
            r = _level_rotation(block_now.rotation)
            if geo is not None:
                # On a block: square the heading to the supporting block's axes.
                yaw = math.atan2(r[1, 0], r[0, 0]) if abs(r[2, 0]) < 0.5 else math.atan2(r[1, 1], r[0, 1])
                ref = math.atan2(geo.u[1], geo.u[0])
                q = round((yaw - ref) / (math.pi / 2)) * (math.pi / 2)
                r = rotation_z(ref + q - yaw) @ r
            half = float(np.abs(r[2, :]) @ (self.size / 2))
            hs.snap_on_block = support is not None
            pos = np.array([block_now.p[0], block_now.p[1], plane_z + half - self._press(hs.snap_on_block)])
            # A level box turned half a turn about the vertical is the same box (snap_equivalents).
            held = self._equivalents(hs, [_pose(pos, r), _pose(pos, rotation_z(math.pi) @ r)], block_now)[0]
            return held, f"held block {gap * 100:.1f} cm above {'block ' + support if support else 'the table'} " \
                "< delta3", {"highlight_plane": {"z_m": plane_z, "block": support}}
        return None
