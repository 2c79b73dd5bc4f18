"""The synthetic operator: a simulated person who builds the task with two hands.

The person is a model, not a script: it sees the tracked block poses and the robot's
report each tick, and drives the two hands through reach, grasp, transport, place and
withdraw movements with minimum-jerk profiles. Failures are never decided by a coin:
a block is dropped when the physics lets it slip, a placement is off because the
person's hand is imprecise and their depth perception biased, a grasp times out when
the fingers did not close on the block. The person notices such events (after a
reaction delay) and reacts: they pick a dropped block up again, retry a failed grasp,
and sometimes correct a misplaced block. See docs/operator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import ACTIONS, HANDS, HandInput, Operator, OperatorOutput, SessionContext, WorldState
from subta.geometry import Pose, quat_slerp, rotation_z, vnorm

from .population import PopulationParams, Subject, sample_subject

__all__ = ["SyntheticParams", "SyntheticOperator", "support_order", "placement_label", "min_jerk"]

_ORI_NAMES = {1: "stand", 2: "lie", 3: "side-lie"}
# Orientation class (1 stand, 2 lie, 3 side-lie) -> block axis that is vertical.
_VERTICAL_AXIS = {1: 0, 2: 2, 3: 1}
# The four rotations that map a box onto itself.
_SYMS = (
    np.eye(3),
    np.diag([1.0, -1.0, -1.0]),
    np.diag([-1.0, 1.0, -1.0]),
    np.diag([-1.0, -1.0, 1.0]),
)
_NEUTRAL_EE = np.diag([1.0, -1.0, -1.0])  # top-down gripper, fingers closing along world y
_UP = np.array([0.0, 0.0, 1.0])
_RISE_MIN_M = 0.01  # a transport starting less than this below its height goes straight across
# What the person knows of the gripper's hand when choosing a grasp: its body is about this far
# behind the fingertip centre (along the approach) and this thick either side of the fingers'
# plane (EE x); a grasp that would put it into the table is not chosen.
_HAND_BACK_M = 0.06
_HAND_HALF_THICKNESS_M = 0.03


class SyntheticParams(BaseModel):
    """Configuration of the simulated person (operator ``synthetic``)."""

    model_config = ConfigDict(extra="forbid")

    subject: int | None = Field(
        None, ge=0, description="Which subject of the population plays the operator; None: the session seed "
        "picks the subject, so N seeds are N people (and the same seed in M1, M2, M3 is the same person).")
    population_seed: int = Field(
        0, ge=0, description="Seed of the population: the same (subject, population_seed) is the same person.")
    population: PopulationParams = Field(
        default_factory=PopulationParams, description="Means and spreads of the subjects' traits.")
    noise_scale: float = Field(
        1.0, ge=0, description="Multiplier on placement noise (position, yaw, tilt, depth bias and noise, "
        "release height); calibrated against the paper's M1 errors.")
    tremor_scale: float = Field(1.0, ge=0, description="Multiplier on the subject's hand tremor.")
    tremor_rot_deg_per_mm: float = Field(
        0.2, ge=0, description="Rotational tremor of the hand per mm of positional tremor, deg.")
    tilt_sd_deg: float = Field(1.0, ge=0, description="Placement roll/pitch sd (before noise_scale), deg.")
    release_clearance_m: float = Field(
        0.002, ge=0, description="Height above the intended rest pose at which the block is released, m.")
    release_height_sd_m: float = Field(
        0.004, ge=0, description="Sd of the extra release height (half-normal, before noise_scale), m.")
    fatigue_per_min: float = Field(
        0.02, ge=0, description="Relative growth of the placement sds per minute of session time.")
    movement_time_cv: float = Field(
        0.10, ge=0, description="Coefficient of variation of movement durations between movements.")
    fine_speed_factor: float = Field(
        0.35, gt=0, le=1, description="Speed of the final approach to a grasp or place relative to the peak speed.")
    min_move_s: float = Field(0.25, gt=0, description="Shortest duration of one movement, s.")
    assembly_center_m: tuple[float, float] = Field(
        (0.0, 0.58), description="World xy where the person centres the assembly.")
    assembly_jitter_m: float = Field(0.02, ge=0, description="Sd of the chosen assembly centre around it, m.")
    assembly_yaw_sd_deg: float = Field(4.0, ge=0, description="Sd of the yaw of the whole assembly, deg.")
    middle_band_m: float = Field(
        0.03, ge=0, description="Targets with |world x| below this count as 'in the middle' (handedness decides).")
    cross_reach_cost: float = Field(
        1.5, ge=0, description="Extra cost per metre a block lies across the midline on the other arm's side, when "
        "the person chooses which block a hand fetches (blocks on its own side are taken first).")
    dominant_hand_p: float = Field(
        0.75, ge=0, le=1, description="Probability that a middle target is done with the dominant hand.")
    home_left_m: tuple[float, float, float] = Field(
        (-0.30, 0.30, 0.25), description="EE rest position of the idle left hand (gripper pointing down).")
    home_right_m: tuple[float, float, float] = Field(
        (0.30, 0.30, 0.25), description="EE rest position of the idle right hand (gripper pointing down).")
    approach_height_m: float = Field(
        0.08, gt=0, description="Height of the pre-grasp pose above the grasp pose, m.")
    preplace_height_m: float = Field(
        0.05, gt=0, description="Height above the place pose where the slow final descent starts, m.")
    lift_height_m: float = Field(0.10, gt=0, description="How far a grasped block is lifted before transport, m.")
    travel_clearance_m: float = Field(
        0.04, ge=0, description="Clearance of a carried block over blocks near the target during transport, m.")
    travel_rise_first: bool = Field(
        False, description="A carried block that starts its transport lower than that clearance over the blocks "
        "near the target is first raised straight up to it, then carried across (false: one straight line, "
        "which can sweep the block through the side of the structure).")
    withdraw_back_m: float = Field(0.05, ge=0, description="Retreat along the approach axis after release, m.")
    withdraw_up_m: float = Field(0.06, ge=0, description="Rise after release, m.")
    grasp_depth_m: float = Field(
        0.013, gt=0, description="Depth of the fingertip centre below the block face the gripper approaches, m.")
    finger_open_width_m: float = Field(
        0.08, gt=0, description="How wide the person expects the open gripper to be (for keeping it clear of blocks), m.")
    finger_clearance_cost: float = Field(
        1.0, ge=0, description="Weight of keeping the open fingers and the hand clear of blocks near the place pose "
        "when choosing a grasp (0: ignore them).")
    pick_clearance_cost: float = Field(
        0.0, ge=0, description="Opt-in, off: the same weight for the blocks near the block where it is picked up "
        "(a block taken back from the structure for a repair lies beside others, and the hand coming down on it "
        "can knock them; docs/operator.md). 0: the pick pose is not checked.")
    end_inset_m: float = Field(
        0.03, gt=0, description="Distance of an end grasp (for standing a block up) from the block's end, m.")
    side_grasp_rise: float = Field(
        1.0, ge=0, le=1, description="Where a standing block taken from the side (to be laid down) is held: 0 at "
        "mid-height, 1 at its upper end less end_inset_m (a hand held level low over the table brings the robot's "
        "wrist into it).")
    grasp_timeout_s: float = Field(
        1.5, gt=0, description="How long the person waits for the fingers to hold the block after closing, s.")
    release_s: float = Field(0.35, gt=0, description="Time the person keeps still after opening the grip, s.")
    max_grasp_retries: int = Field(
        3, ge=0, description="Failed grasps (or drops) of one block before the person takes another block.")
    max_blocks_per_step: int = Field(3, ge=1, description="Blocks tried for one step before the step is given up.")
    clear_way_gap_m: float = Field(
        0.04, ge=0, description="A grasp that failed with the robot's gripper still this far from the hand, while "
        "the other hand waits holding a block, makes the person move that hand out of the way (to its home) before "
        "trying again (0: never), m.")
    handover_gap_m: float = Field(
        0.10, ge=0, description="A grasp that failed because the robot's gripper never came this close to the hand "
        "(the arm could not reach the block), on a block across the midline, is handed over to the other hand "
        "once per step; it sets down a block it holds for a later step first (0: never hand over).")
    tolerance_m: float = Field(
        0.04, gt=0, description="Position error of a placed block the person notices as wrong, m.")
    tolerance_deg: float = Field(15.0, gt=0, description="Orientation error the person notices as wrong, deg.")
    fallen_deg: float = Field(
        45.0, gt=0, description="A placed block turned this far from its goal has toppled: the person sees it "
        "lying the wrong way and picks it up again (like a dropped block), rather than accepting it.")
    on_block_noise_factor: float = Field(
        0.6, ge=0, description="Horizontal placement noise when setting a block down on blocks already built, "
        "relative to placing it on the table: the support's edges are a direct visual reference.")
    correction_p: float = Field(
        0.6, ge=0, le=1, description="Probability that the person corrects a block noticed as wrong.")
    correction_p_gross: float = Field(
        0.9, ge=0, le=1, description="... and one off by more than twice the tolerance (position or orientation): "
        "a block clearly out of place is rarely let be.")
    max_corrections: int = Field(2, ge=0, description="Corrections of one block at most.")
    release_check_deg: float = Field(
        5.0, ge=0, description="Before letting go, a block in the gripper turned more than this from where the person "
        "means to put it (the robot did not follow the hand) makes them turn the hand by what they see, deg.")
    release_check_m: float = Field(
        0.02, ge=0, description="Likewise for a block held this far beside the spot (horizontally), m.")
    release_gap_m: float = Field(
        0.015, ge=0, description="Likewise for a block still held this far above where it should rest (a visible "
        "gap under it: the robot did not follow the hand down); the person moves the hand down by the gap seen "
        "(0: height is not checked), m.")
    max_release_adjustments: int = Field(
        2, ge=0, description="Such corrections before one release at most (0: the person lets go without looking).")
    release_max_gap_m: float = Field(
        0.04, ge=0, description="After those corrections, a block still held this far above its spot (the arm is "
        "held up: the other arm or the table is in the way) is not dropped: the person lifts it, waves the other "
        "hand out of the way and places it again (0: they let go wherever it is), m.")
    release_max_off_m: float = Field(
        0.06, ge=0, description="Likewise for a block still held this far beside its spot (horizontally), m.")
    max_place_tries: int = Field(
        2, ge=0, description="Such second tries of one placement at most; after them the person lets go.")
    aside_radius_m: float = Field(
        0.20, ge=0, description="A hand that holds a block and waits for its turn while it is within this distance "
        "of the assembly's centre, or of where the other hand reaches for a block or puts one down, first moves out "
        "of the way, to its own side (0: it waits where it is), m.")
    max_repairs: int = Field(
        2, ge=0, description="How often the person re-places one finished block that was disturbed later (knocked "
        "over or pushed away by the other hand, a carried block or the arm); 0: finished blocks are never looked "
        "at again.")
    settle_tol_m: float = Field(
        0.01, gt=0, description="Before closing or opening, the person waits until the gripper is this close "
        "to where they put the hand (the robot lags the hand), m.")
    settle_timeout_s: float = Field(1.0, ge=0, description="Longest such wait, s.")
    lag_tol_m: float = Field(
        0.05, gt=0, description="While the gripper trails the hand by more than this, the person holds the "
        "movement (waits for the robot), m.")
    max_lag_wait_s: float = Field(2.0, ge=0, description="Longest hold of one movement for a lagging robot, s.")
    moved_block_m: float = Field(
        0.02, gt=0, description="A block that moved this far since the reach began is reached for again, m.")
    hesitation_s: tuple[float, float] = Field(
        (0.4, 1.5), description="Range of the duration of a hesitation pause, s.")
    give_up_s: float = Field(600.0, gt=0, description="Session time after which the person stops (done), s.")
    relative_bias_factor: float = Field(
        0.3, ge=0, le=1, description="Share of the constant depth bias left when a block is placed next to or on "
        "blocks already built: judging depth relative to visible blocks cancels most of it.")
    follow_target_p: float = Field(
        0.8, ge=0, le=1, description="M3: probability that the person places a block where the digital twin "
        "shows the planner's target rather than where they think it goes.")
    follow_max_dist_m: float = Field(
        0.10, gt=0, description="M3: a shown target farther than this from where the person thinks the block goes is "
        "taken for another block's slot and not followed, m.")
    follow_noise_factor: float = Field(
        0.5, ge=0, description="M3: placement noise when following the shown target, relative to their own "
        "(the target is visible, so depth misjudgement is smaller).")
    snap_wait_s: float = Field(
        3.0, ge=0, description="M2/M3: longest wait for a surface snap to set the block down; then the person "
        "lifts out of the snap and places the block themselves, s.")
    snap_lift_out_m: float = Field(
        0.10, gt=0, description="M2/M3: how far the person lifts the hand to get out of a snap that does not "
        "finish, m.")
    snap_check: bool = Field(
        False, description="M2/M3, opt-in (session 14, piloted, not in a study): once a plane snap (not a planned "
        "target's) has set the block down, the person looks at it before letting go, as without support: a block "
        "more than release_check_m beside or release_check_deg turned from where they mean it makes them lift out "
        "of the snap and place it themselves. Off: they let go once the snap is done.")
    snap_release_s: float = Field(
        0.35, ge=0, description="M2/M3: after a surface snap engages, the person lets go this long after "
        "noticing it (they relax instead of fine-positioning), s.")


# ---------------------------------------------------------------------------------------
# Small geometry helpers
# ---------------------------------------------------------------------------------------


def min_jerk(tau: float) -> float:
    """Minimum-jerk profile 10t^3 - 15t^4 + 6t^5 on [0, 1]."""
    t = min(1.0, max(0.0, tau))
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _rot_angle(a: np.ndarray, b: np.ndarray) -> float:
    c = (float(np.trace(a.T @ b)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


def _seen_error(target: Pose, block: Pose) -> tuple[np.ndarray, float, np.ndarray]:
    """How a block is off where the person means it: the box symmetry that brings the target
    nearest the block, the angle left (deg), and the target's position minus the block's."""
    r_t = target.rotation
    s = min(_SYMS, key=lambda m: _rot_angle(r_t @ m, block.rotation))
    return s, math.degrees(_rot_angle(r_t @ s, block.rotation)), target.p - block.p

_SYM_SIGNS = tuple(tuple(float(v) for v in np.diag(s)) for s in _SYMS)  # each symmetry flips two axes (or none)


def _sym_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest rotation between two block orientations, over the box symmetries.

    The same value, bit for bit, as ``min(_rot_angle(a @ s, b) for s in _SYMS)``: each
    symmetry only flips the signs of two of ``a``'s columns, so the diagonal of
    ``(a @ s).T @ b`` is that of ``a.T @ b`` with those signs (a product with a negated factor
    rounds to the negated product), summed in the same order as ``np.trace``. One 3x3 product
    instead of eight (checked on 200 000 random pairs; the operator runs this for every
    finished block on every tick).
    """
    m = a.T @ b
    d0, d1, d2 = float(m[0, 0]), float(m[1, 1]), float(m[2, 2])
    best = math.inf
    for s0, s1, s2 in _SYM_SIGNS:
        c = (((s0 * d0) + (s1 * d1)) + (s2 * d2) - 1.0) / 2.0
        ang = math.acos(min(1.0, max(-1.0, c)))
        if ang < best:
            best = ang
    return best


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    n = vnorm(axis)
    if n < 1e-12 or abs(angle) < 1e-12:
        return np.eye(3)
    k = axis / n
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


_slerp = quat_slerp  # shared implementation in subta.geometry


def _pose(r: np.ndarray, p: np.ndarray) -> Pose:
    return Pose.from_matrix(r, p)


def _vertical_axis(r: np.ndarray) -> tuple[int, float]:
    k = int(np.argmax(np.abs(r[2, :])))
    return k, (1.0 if r[2, k] >= 0 else -1.0)


def placement_label(graph, node: str) -> str:
    """The ACTIONS label of placing ``node`` of a goal graph."""
    attrs = graph.nodes[node]
    name = _ORI_NAMES[int(attrs["orientation"])]
    return name + "-on-block" if attrs.get("support") == "block" else name


def _parents(graph, node: str) -> list[str]:
    return [u for u, _, d in graph.in_edges(node, data=True) if d.get("kind") == "parent"]


def support_order(graph, rng: np.random.Generator, nodes: list[str] | None = None) -> list[str]:
    """A random assembly order in which every block comes after all of its parents."""
    todo = list(nodes if nodes is not None else graph.nodes)
    done: list[str] = []
    while todo:
        ready = [n for n in todo if all(p in done or p not in todo + done for p in _parents(graph, n))]
        if not ready:  # a cycle cannot happen in a goal graph; fall back to the given order
            ready = todo[:1]
        pick = ready[int(rng.integers(len(ready)))]
        todo.remove(pick)
        done.append(pick)
    return done


# ---------------------------------------------------------------------------------------
# State
# ---------------------------------------------------------------------------------------


@dataclass
class _Segment:
    p0: np.ndarray
    q0: np.ndarray
    p1: np.ndarray
    q1: np.ndarray
    t0: float
    dur: float

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = min_jerk((t - self.t0) / self.dur if self.dur > 0 else 1.0)
        return self.p0 + s * (self.p1 - self.p0), _slerp(self.q0, self.q1, s)

    def finished(self, t: float) -> bool:
        return t >= self.t0 + self.dur - 1e-9


@dataclass
class _Step:
    index: int
    goal_id: str
    label: str
    k_place: int  # vertical block axis at the goal
    hand: str = "right"
    status: str = "pending"  # pending, active, done, given_up
    block: str | None = None
    blocks_tried: list[str] = field(default_factory=list)
    corrections: int = 0
    done_pose: Pose | None = None  # where the block was when the person accepted it
    repairs: int = 0
    disturbed_seen_t: float | None = None  # when the person will notice that it was disturbed
    repair: bool = False  # re-placing its own block (not choosing another)
    handed_over: bool = False  # the other hand took this step after this hand's arm could not reach


@dataclass
class _Grasp:
    offset: Pose  # block -> EE
    sym: np.ndarray  # goal symmetry used
    staging: bool
    place_rot: np.ndarray | None  # planned EE orientation at the place (world)


@dataclass
class _Hand:
    name: str
    home: np.ndarray
    p: np.ndarray
    q: np.ndarray
    grip: float = 0.0
    label: str = "idle"
    phase: str = "idle"
    wait_until: float = 0.0
    after_wait: str = ""
    seg: _Segment | None = None
    lag_wait_s: float = 0.0
    queue: list[int] = field(default_factory=list)
    step: _Step | None = None
    grasp: _Grasp | None = None
    grasp_pose: Pose | None = None  # planned EE grasp pose
    grasp_block_pose: Pose | None = None  # block pose the grasp was planned on
    offset_actual: Pose | None = None
    place_ee: Pose | None = None
    target: Pose | None = None
    staging_target: Pose | None = None
    retries: int = 0
    phase_t0: float = 0.0
    hesitate_at: float | None = None
    hesitate_frac: float | None = None  # where in the cross move of a risen transport the pause comes
    transport_then: tuple[np.ndarray, np.ndarray] | None = None  # the cross move after the rise
    tremor_f: np.ndarray | None = None
    tremor_ph: np.ndarray | None = None
    tremor_a: np.ndarray | None = None
    followed: bool = False  # this placement aims at the target the twin shows (M3)
    snap_seen_t: float | None = None  # when the person noticed the current snap
    adjustments: int = 0  # corrections of the hand before this release
    aside: bool = False  # holding the block out of the other hand's way while waiting
    place_tries: int = 0  # placements begun again because the block was held up far from its spot


# Behavior states (plugins/subta_support) in which the system, not the hand, drives the gripper.
_SYSTEM_DRIVEN = ("snap_to_object", "align_with_object", "grasp_object", "unsnap_surface", "snap_to_surface",
                  "release_object")
# States in which the support holds the gripper back on purpose, shown in the twin (the plane
# highlight of Align with Surface keeps a grasped block on its plane until the controller is
# lifted past delta2): the gripper is not lagging, and the person does not wait for it.
_HELD_BY_SUPPORT = ("align_with_surface",)


class SyntheticOperator(Operator):
    """A simulated person (see module doc and docs/operator.md)."""

    Params = SyntheticParams

    def __init__(self, params: SyntheticParams | dict | None = None):
        if params is None:
            params = SyntheticParams()
        elif isinstance(params, dict):
            params = SyntheticParams.model_validate(params)
        self.params = params
        self.subject_id = params.subject
        self.subject: Subject | None = None
        if params.subject is not None:
            self.subject = sample_subject(params.subject, params.population_seed, params.population)
        self._ctx: SessionContext | None = None

    # -- public facts (for tests, logging, the calibration) --------------------------------
    @property
    def goal_name(self) -> str:
        return self._goal.name

    @property
    def order(self) -> list[str]:
        return [s.goal_id for s in self._steps]

    @property
    def assignment(self) -> dict[str, str | None]:
        """Goal block id -> world block name used for it (None if not (yet) placed)."""
        return {s.goal_id: s.block for s in self._steps}

    @property
    def step_hands(self) -> dict[str, str]:
        return {s.goal_id: s.hand for s in self._steps}

    @property
    def frame(self) -> Pose:
        """World pose of the task frame the person builds in (corrected after the first block)."""
        return self._frame

    @property
    def events(self) -> list[dict]:
        return self._events

    # -- reset ------------------------------------------------------------------------------
    def reset(self, ctx: SessionContext, first: WorldState) -> None:
        p = self.params
        self._ctx = ctx
        self._blocks: dict[str, Pose] = {}
        self._prev_blocks: dict[str, Pose] = {}
        if p.subject is None:
            self.subject_id = int(ctx.seed) & 0xFFFFFFFF
            self.subject = sample_subject(self.subject_id, p.population_seed, p.population)
        base = [int(ctx.seed) & 0xFFFFFFFF, int(self.subject_id), int(p.population_seed)]
        self._rng_plan = np.random.default_rng([*base, 1])
        self._rng_move = np.random.default_rng([*base, 2])
        self._rng_noise = np.random.default_rng([*base, 3])
        self._rng_tremor = np.random.default_rng([*base, 4])
        self._dt = 1.0 / float(ctx.rate_hz)
        self._t0 = float(first.t_s)
        self._size = np.asarray(ctx.task.size_m, dtype=float)
        self._half = 0.5 * self._size
        self._events: list[dict] = []
        self._zone: str | None = None
        self._frame_corrected = False
        self._gave_up = False
        self._done = False
        self._support: dict[str, dict] = {h: {} for h in HANDS}
        self._shown_target = None
        self._shown_targets: list = []
        self._hands_following: dict[str, bool] = {}

        task = ctx.task
        gi = int(self._rng_plan.integers(len(task.goals)))
        self._goal = task.goals[gi]
        spec_goal = next((g for g in task.spec.goals if g.name == self._goal.name), None)
        build = [b.id for b in spec_goal.blocks] if spec_goal is not None else list(self._goal.poses)

        # Where to build: centre the assembly's footprint near the assembly centre.
        yaw = math.radians(float(self._rng_plan.normal(0.0, p.assembly_yaw_sd_deg)))
        rz = rotation_z(yaw)
        xy = np.array([self._goal.poses[b].p[:2] for b in build])
        centroid = np.array([*xy.mean(axis=0), 0.0])
        centre = np.array([*p.assembly_center_m, 0.0])
        centre[:2] += self._rng_plan.normal(0.0, p.assembly_jitter_m, 2)
        anchor = centre - rz @ centroid
        anchor[2] = 0.0
        self._frame = _pose(rz, anchor)

        order = support_order(self._goal.graph, self._rng_plan, build)
        self._steps: list[_Step] = []
        for i, gid in enumerate(order):
            ori = int(self._goal.graph.nodes[gid]["orientation"])
            self._steps.append(_Step(i, gid, placement_label(self._goal.graph, gid), _VERTICAL_AXIS[ori]))
        self._assign_hands()

        self._hands: dict[str, _Hand] = {}
        for h in HANDS:
            home = np.asarray(p.home_left_m if h == "left" else p.home_right_m, dtype=float)
            ee = None
            if first.robot is not None and h in first.robot.ee:
                ee = first.robot.ee[h]
            start_p = ee.p if ee is not None else home.copy()
            start_q = ee.q if ee is not None else _pose(_NEUTRAL_EE, home).q
            hs = _Hand(h, home, np.array(start_p, dtype=float), np.array(start_q, dtype=float))
            hs.queue = [s.index for s in self._steps if s.hand == h]
            k = 6
            hs.tremor_f = self._rng_tremor.uniform(0.5, 9.0, (2, 3, k))
            hs.tremor_ph = self._rng_tremor.uniform(0.0, 2 * math.pi, (2, 3, k))
            w = self._rng_tremor.uniform(0.3, 1.0, (2, 3, k))
            # RMS of sum a_i sin(.) is sqrt(sum a_i^2 / 2): normalise to 1 per axis.
            hs.tremor_a = w / np.sqrt((w ** 2).sum(axis=2, keepdims=True) / 2.0)
            self._hands[h] = hs
            self._begin_next_step(hs, self._t0)
        self._world = first
        self._observe(first)

    def _assign_hands(self) -> None:
        p = self.params
        dom = self.subject.handedness
        other = "left" if dom == "right" else "right"
        xs = {}
        for s in self._steps:
            x = float(self._frame.compose(self._goal.poses[s.goal_id]).p[0])
            xs[s.index] = x
            if x < -p.middle_band_m:
                s.hand = "left"
            elif x > p.middle_band_m:
                s.hand = "right"
            else:
                s.hand = dom if self._rng_plan.random() < p.dominant_hand_p else other
        if len(self._steps) >= 2:
            for h, sign in (("left", -1.0), ("right", 1.0)):
                if not any(s.hand == h for s in self._steps):
                    best = max(self._steps, key=lambda s, sg=sign: (sg * xs[s.index], -s.index))
                    best.hand = h

    # -- helpers ----------------------------------------------------------------------------
    def _observe(self, world: WorldState) -> None:
        self._prev_blocks = self._blocks  # what the person saw a tick ago
        self._blocks = {k: v.pose for k, v in world.blocks.items()}
        # What the digital twin shows: behavior states and highlights, the planner's target.
        self._support = {h: (world.behaviors.get(h) or {}) for h in HANDS}
        plan = world.plan if isinstance(world.plan, dict) else None
        self._shown_target = plan.get("next_target_pose") if plan else None
        # Every slot the twin shows (the planner's frontier), so each hand can follow its own.
        self._shown_targets = [f["pose"] for f in (plan.get("frontier") or []) if f.get("pose")] if plan else []
        if not self._shown_targets and self._shown_target is not None and plan.get("anchor_block") is not None:
            self._shown_targets = [self._shown_target]
        if world.robot is not None:
            self._grasped = dict(world.robot.grasped)
            self._ee = dict(world.robot.ee)
        else:
            self._grasped = {}
            self._ee = {}

    def _event(self, t: float, kind: str, **kw) -> None:
        self._events.append({"t_s": round(t, 4), "event": kind, **kw})

    def _reaction(self) -> float:
        return self.subject.reaction_s * math.exp(float(self._rng_move.normal(0.0, 0.2)))

    def _move(self, hs: _Hand, t: float, p1: np.ndarray, q1: np.ndarray, fine: bool = False) -> None:
        v = self.subject.peak_speed_mps * (self.params.fine_speed_factor if fine else 1.0)
        w = math.radians(self.subject.peak_ang_speed_dps)
        dist = vnorm(p1 - hs.p)
        q0 = hs.q / vnorm(hs.q)
        ang = 2 * math.acos(min(1.0, abs(float(np.dot(q0, q1 / vnorm(q1))))))
        dur = max(self.params.min_move_s, 1.875 * dist / v, 1.875 * ang / w)
        dur *= math.exp(float(self._rng_move.normal(0.0, self.params.movement_time_cv)))
        hs.seg = _Segment(hs.p.copy(), q0.copy(), np.asarray(p1, float).copy(), np.asarray(q1, float).copy(), t, dur)
        hs.lag_wait_s = 0.0

    def _wait(self, hs: _Hand, t: float, dur: float, then: str) -> None:
        hs.phase = "wait"
        hs.wait_until = t + dur
        hs.after_wait = then

    def _holds(self, hs: _Hand) -> bool:
        return hs.step is not None and self._grasped.get(hs.name) == hs.step.block

    def _actual_ee(self, hs: _Hand) -> Pose:
        ee = self._ee.get(hs.name)
        return ee if ee is not None else Pose(tuple(hs.p), tuple(hs.q))

    def _gripper_gap(self, hs: _Hand) -> float:
        """How far the robot's gripper is from where the person's hand puts it, m."""
        return vnorm(self._actual_ee(hs).p - hs.p)

    def _other(self, hs: _Hand) -> _Hand:
        return self._hands["right" if hs.name == "left" else "left"]

    def _support_state(self, hs: _Hand) -> str:
        return str(self._support.get(hs.name, {}).get("state", "") or "")

    def _system_drives(self, hs: _Hand) -> bool:
        return self._support_state(hs) in _SYSTEM_DRIVEN

    def _settled(self, hs: _Hand, t: float) -> bool:
        """Whether the gripper has caught up with the hand (or the person stops waiting)."""
        if self._system_drives(hs):
            return True  # the gripper is where the system put it; the person does not wait for it
        if hs.seg is None or t - (hs.seg.t0 + hs.seg.dur) >= self.params.settle_timeout_s:
            return True
        ee = self._ee.get(hs.name)
        return ee is None or vnorm(ee.p - hs.p) <= self.params.settle_tol_m

    def _earlier_steps_finished(self, step: _Step) -> bool:
        return all(s.status in ("done", "given_up") for s in self._steps[: step.index])

    def _goal_world(self, gid: str) -> Pose:
        return self._frame.compose(self._goal.poses[gid])

    def _noise_sd_factor(self, t: float) -> float:
        return self.params.noise_scale * (1.0 + self.params.fatigue_per_min * (t - self._t0) / 60.0)

    # -- planning ---------------------------------------------------------------------------
    def _perceived_goal(self, step: _Step) -> Pose:
        """Where the person means to put the block: relative to what is already built."""
        g = self._goal_world(step.goal_id)
        shift = np.zeros(3)
        placed = [s for s in self._steps if s.goal_id in _parents(self._goal.graph, step.goal_id)
                  and s.status == "done" and s.block in self._blocks]
        if placed:
            for s in placed:
                shift += self._blocks[s.block].p - self._goal_world(s.goal_id).p
            shift /= len(placed)
        return _pose(g.rotation, g.p + shift)

    def _noisy_target(self, step: _Step, t: float) -> Pose:
        p, sub = self.params, self.subject
        f = self._noise_sd_factor(t)
        rng = self._rng_noise
        g = self._perceived_goal(step)
        # The shown target nearest to where the person thinks this block goes (a person
        # does not put the block into a slot meant for another part of the structure).
        shown = None
        cands = [v for v in self._shown_targets
                 if vnorm(np.asarray(v[:2]) - g.p[:2]) < p.follow_max_dist_m]
        if cands:
            shown = min(cands, key=lambda v: vnorm(np.asarray(v[:2]) - g.p[:2]))
        step_follow = shown is not None and float(self._rng_move.random()) < p.follow_target_p
        self._hands_following[step.goal_id] = step_follow
        depth = 1.0
        if step_follow:
            g = Pose(tuple(shown[:3]), tuple(shown[3:]))
            f *= p.follow_noise_factor
            depth = p.follow_noise_factor
        d = np.zeros(3)
        on_block = bool(_parents(self._goal.graph, step.goal_id)) and \
            self._goal.graph.nodes[step.goal_id].get("support") == "block"
        fh = p.on_block_noise_factor if on_block else 1.0
        d[:2] = rng.normal(0.0, sub.pos_sd_m * f * fh, 2)
        bias = sub.depth_bias_m * (p.relative_bias_factor if self._frame_corrected else 1.0)
        d[1] += depth * p.noise_scale * (bias + fh * float(rng.normal(0.0, sub.depth_noise_m)))
        d[2] = p.release_clearance_m + abs(float(rng.normal(0.0, p.release_height_sd_m * f)))
        yaw = math.radians(float(rng.normal(0.0, sub.yaw_sd_deg * f)))
        tilt = np.radians(rng.normal(0.0, p.tilt_sd_deg * f, 2))
        r = rotation_z(yaw) @ _rot_x(float(tilt[0])) @ _rot_y(float(tilt[1])) @ g.rotation
        self._event(t, "aim", goal=step.goal_id, dx=float(d[0]), dy=float(d[1]), dz=float(d[2]),
                    yaw_deg=math.degrees(yaw), followed=bool(step_follow))
        return _pose(r, g.p + d)

    def _pref_approach(self, hand: str) -> np.ndarray:
        v = np.array([0.3 if hand == "left" else -0.3, 0.45, -1.0])
        return v / vnorm(v)

    def _plan_grasp(self, hand: str, block: Pose, k_place: int, goal: Pose | None,
                    moving: str | None = None) -> tuple[_Grasp, Pose] | None:
        """Choose a grasp of ``block`` that can put it down with axis ``k_place`` vertical.

        Returns the grasp and the pose the block will be placed at (the goal, or a staging
        pose standing on the table when the block must be turned over in two moves).
        """
        half = self._half
        depth = self.params.grasp_depth_m
        r_b = block.rotation
        k_pick, s_up = _vertical_axis(r_b)
        closing = [c for c in (1, 2) if c not in (k_pick, k_place)]
        staging = not closing
        k_eff = 0 if staging else k_place
        if staging:
            closing = [c for c in (1, 2) if c not in (k_pick, 0)]
        pref = self._pref_approach(hand)
        # Blocks near the place pose: a person keeps the fingers and the hand clear of them.
        near = [] if goal is None else [
            b for n, b in self._blocks.items() if n != moving and vnorm(b.p - goal.p) < 0.3]
        w_pick = self.params.pick_clearance_cost
        near_pick = [] if w_pick <= 0 else [
            b for n, b in self._blocks.items() if n != moving and vnorm(b.p - block.p) < 0.3]
        best: tuple[float, _Grasp, Pose] | None = None
        # Approaches: from above (the axis vertical now); only when no grasp from above can put
        # the block down (the hand would be in the table at the place: a standing block to be laid
        # flat on the table, taken at its top end), from the side along the axis that is vertical
        # at the goal, so the block is laid down with the hand pointing down, as a person does.
        approaches = [(k_pick, s_up, closing)]
        if not staging and k_place != k_pick:
            side_closing = [c for c in (1, 2) if c not in (k_pick, k_place)]
            if side_closing:
                approaches += [(k_place, sa, side_closing) for sa in (1.0, -1.0)]
        for i, (k_app, s_app, closes) in enumerate(approaches):
            if i == 1 and best is not None:
                break  # a grasp from above (approaches[0]) will do
            side = k_app != k_pick
            for c in closes:
                third = 3 - k_app - c
                ends = (1.0, -1.0) if (not side and third == 0 and k_eff == 0) else (0.0,)
                for sc in (1.0, -1.0):
                    for e in ends:
                        pos = np.zeros(3)
                        pos[k_app] = s_app * max(0.0, half[k_app] - depth)
                        if e != 0.0:
                            pos[0] = e * (half[0] - self.params.end_inset_m)
                        if side:  # up along the axis that is vertical now (third == k_pick)
                            pos[third] = s_up * self.params.side_grasp_rise * \
                                max(0.0, half[third] - self.params.end_inset_m)
                        z_l = np.zeros(3)
                        z_l[k_app] = -s_app
                        y_l = np.zeros(3)
                        y_l[c] = sc
                        r_g = np.column_stack([np.cross(y_l, z_l), y_l, z_l])
                        r_pick = r_b @ r_g
                        p_pick = block.p + r_b @ pos
                        if r_pick[2, 2] > 0.3 or not self._hand_above_table(r_pick, p_pick):
                            continue
                        if staging:
                            xb = e * r_b[:, 0]
                            ang = math.acos(min(1.0, max(-1.0, float(xb @ _UP))))
                            r_t = _rodrigues(np.cross(xb, _UP), ang) @ r_b
                            tgt = _pose(r_t, np.array([p_pick[0], p_pick[1], half[0]]))
                            syms = (np.eye(3),)
                        else:
                            tgt = goal
                            syms = _SYMS
                        for s in syms:
                            r_tgt = tgt.rotation @ s
                            r_place = r_tgt @ r_g
                            p_place = tgt.p + r_tgt @ pos
                            if r_place[2, 2] > 0.3 or p_place[2] < 0.012 or p_place[2] < tgt.p[2] - 0.005 or \
                                    not self._hand_above_table(r_place, p_place):
                                continue
                            cost = (_rot_angle(r_pick, r_place)
                                    + 0.5 * (_rot_angle(_NEUTRAL_EE, r_pick) + _rot_angle(_NEUTRAL_EE, r_place))
                                    + (1.0 - float(r_place[:, 2] @ pref))
                                    + (1.0 - float(r_pick[:, 2] @ pref))
                                    + self.params.finger_clearance_cost * self._crowding(r_place, p_place, near))
                            if near_pick:
                                cost += w_pick * self._crowding(r_pick, p_pick, near_pick)
                            if best is None or cost < best[0] - 1e-9:
                                best = (cost, _Grasp(_pose(r_g, pos), s, staging, r_place), tgt)
        if best is None:
            return None
        return best[1], best[2]

    def _hand_above_table(self, r_ee: np.ndarray, p_ee: np.ndarray) -> bool:
        """Whether the gripper's hand (``_HAND_BACK_M`` behind the fingertip centre, with half-thickness
        ``_HAND_HALF_THICKNESS_M`` across the fingers' plane) stays above the table at EE pose
        (r_ee, p_ee): a hand on its side at the end of a lying block would be in the table."""
        palm = p_ee - r_ee[:, 2] * _HAND_BACK_M
        return float(palm[2]) - abs(float(r_ee[2, 0])) * _HAND_HALF_THICKNESS_M >= 0.0

    def _crowding(self, r_ee: np.ndarray, p_ee: np.ndarray, near: list[Pose]) -> float:
        """How much the open fingers and the hand at EE pose (r_ee, p_ee) crowd blocks ``near``:
        sum over the two finger pads and the palm of (1 - d / 3 cm) for distances d < 3 cm."""
        if not near:
            return 0.0
        w = 0.5 * self.params.finger_open_width_m + 0.01
        pts = (p_ee + r_ee[:, 1] * w, p_ee - r_ee[:, 1] * w, p_ee - r_ee[:, 2] * 0.06)
        total = 0.0
        for b in near:
            rb = b.rotation
            for pt in pts:
                local = np.abs(rb.T @ (pt - b.p)) - self._half
                d = vnorm(np.clip(local, 0.0, None))
                total += max(0.0, 1.0 - d / 0.03)
        return total

    def _choose_block(self, hs: _Hand) -> str | None:
        step = hs.step
        assert step is not None
        busy = {s.block for s in self._steps if s.status == "done" or (s.status == "active" and s is not step)
                or (s.repair and s is not step)}
        busy |= {h.step.block for h in self._hands.values() if h is not hs and h.step is not None}
        sign = -1.0 if hs.name == "left" else 1.0
        best, best_cost = None, math.inf
        for name in sorted(self._blocks):
            if name in busy or name in step.blocks_tried:
                continue
            bp = self._blocks[name].p
            if not np.all(np.isfinite(bp)) or bp[2] < -0.02:
                continue
            # Reaching across to the other arm's side is avoided (the arms would meet).
            cost = vnorm(bp[:2] - hs.home[:2]) + \
                self.params.cross_reach_cost * max(0.0, -sign * float(bp[0]))
            cost += float(self._rng_plan.normal(0.0, 0.03))
            if cost < best_cost:
                best, best_cost = name, cost
        return best

    # -- phases -----------------------------------------------------------------------------
    def _begin_next_step(self, hs: _Hand, t: float) -> None:
        hs.step = None
        hs.grasp = None
        while hs.queue:
            step = self._steps[hs.queue.pop(0)]
            if step.status == "pending":
                hs.step = step
                step.status = "active"
                hs.retries = 0
                self._wait(hs, t, self._reaction(), "select")
                return
        hs.label = "idle"
        hs.phase = "home"
        self._move(hs, t, hs.home, _pose(_NEUTRAL_EE, hs.home).q)

    def _start_reach(self, hs: _Hand, t: float) -> None:
        """Plan a grasp on the step's block as it lies now and move above it."""
        step = hs.step
        assert step is not None and step.block is not None
        bp = self._blocks.get(step.block)
        if bp is None:
            self._abandon_block(hs, t)
            return
        goal = self._goal_world(step.goal_id)
        plan = self._plan_grasp(hs.name, bp, step.k_place, goal, moving=step.block)
        if plan is None:
            self._abandon_block(hs, t)
            return
        hs.grasp, hs.staging_target = plan
        if not hs.grasp.staging:
            hs.staging_target = None
        hs.grasp_block_pose = bp
        hs.grasp_pose = bp.compose(hs.grasp.offset)
        hs.label = "pick-up"
        hs.grip = 0.0
        hs.phase = "reach"
        self._move(hs, t, self._pre_grasp(hs.grasp_pose), hs.grasp_pose.q)

    def _pre_grasp(self, grasp: Pose) -> np.ndarray:
        """Where the reach ends before the slow final approach: above the grasp for a hand that
        points down; for a hand on its side (a standing block taken from the side) back along
        the approach, level with the grasp, so the fingers come in from the side rather than
        down along the block (where they catch its top and push it over)."""
        z = grasp.rotation[:, 2]
        if float(z[2]) < -0.5:
            return grasp.p + _UP * self.params.approach_height_m
        return grasp.p - z * self.params.approach_height_m

    def _abandon_block(self, hs: _Hand, t: float) -> None:
        step = hs.step
        assert step is not None
        self._event(t, "abandon_block", hand=hs.name, block=step.block, goal=step.goal_id)
        if step.block is not None:
            step.blocks_tried.append(step.block)
        step.block = None
        hs.grip = 0.0
        hs.retries = 0
        if len(step.blocks_tried) >= self.params.max_blocks_per_step:
            self._give_up_step(hs, t)
            return
        self._wait(hs, t, self._reaction(), "select")

    def _give_up_step(self, hs: _Hand, t: float) -> None:
        step = hs.step
        assert step is not None
        step.status = "given_up"
        step.block = None
        self._event(t, "give_up_step", hand=hs.name, goal=step.goal_id)
        if self._zone == hs.name:
            self._zone = None
        self._begin_next_step(hs, t)

    def _hand_over(self, hs: _Hand, t: float) -> bool:
        """The gripper never got near the hand (the arm cannot reach a block on the other
        side): the person gives this block to the other hand, and this hand goes on."""
        step = hs.step
        p = self.params
        assert step is not None
        if p.handover_gap_m <= 0 or step.handed_over or step.block is None:
            return False
        bp = self._blocks.get(step.block)
        gap = self._gripper_gap(hs)
        sign = -1.0 if hs.name == "left" else 1.0
        if bp is None or gap < p.handover_gap_m or sign * float(bp.p[0]) >= 0.0:
            return False
        other = self._other(hs)
        step.handed_over = True
        step.hand = other.name
        step.status = "pending"
        step.repair = True  # the other hand fetches this very block
        other.queue = sorted(set(other.queue) | {step.index})
        self._event(t, "hand_over", hand=hs.name, to=other.name, block=step.block, goal=step.goal_id,
                    gap_m=round(gap, 3))
        if self._zone == hs.name:
            self._zone = None
        hs.grip = 0.0
        self._begin_next_step(hs, t)
        if other.step is None and other.phase in ("home", "idle"):
            self._begin_next_step(other, t)
        return True

    def _retry(self, hs: _Hand, t: float, why: str) -> None:
        """A grasp failed or the block was lost: open, wait, reach for it again."""
        step = hs.step
        assert step is not None
        if why == "grasp_failed" and self._hand_over(hs, t):
            return
        hs.retries += 1
        hs.grip = 0.0
        self._event(t, why, hand=hs.name, block=step.block, goal=step.goal_id, retries=hs.retries)
        other = self._other(hs)
        if why == "grasp_failed" and self.params.clear_way_gap_m > 0 and other.phase == "hover" and not other.aside:
            gap = self._gripper_gap(hs)
            if gap >= self.params.clear_way_gap_m:
                # The gripper never got to the block, and the other arm waits nearby: the person
                # has that hand move out of the way before trying again (as after a held-up place).
                self._event(t, "clear_way", hand=other.name, for_hand=hs.name, gap_m=round(gap, 3))
                self._move_aside(other, t)
        if self._zone == hs.name and step.corrections == 0:
            self._zone = None
        if hs.retries > self.params.max_grasp_retries:
            self._abandon_block(hs, t)
            return
        self._wait(hs, t, self._reaction(), "reach")

    def _start_transport(self, hs: _Hand, t: float) -> None:
        step = hs.step
        assert step is not None and hs.grasp is not None and hs.offset_actual is not None
        if hs.grasp.staging and hs.staging_target is not None:
            target = hs.staging_target
            sym = np.eye(3)
        else:
            target = self._noisy_target(step, t)
            # Keep the planned way of turning the block, with the grasp actually obtained.
            ref = hs.grasp.place_rot if hs.grasp.place_rot is not None else target.rotation
            sym = min(_SYMS, key=lambda s: _rot_angle(target.rotation @ s @ hs.offset_actual.rotation, ref))
        hs.target = target
        hs.adjustments = 0
        hs.place_tries = 0
        r_t = target.rotation @ sym
        place = _pose(r_t, target.p).compose(hs.offset_actual)
        hs.place_ee = place
        # Lowest point of the carried block below the EE, in the place orientation.
        hang = self._hang(place, hs.offset_actual)
        tops = [0.0]
        for name, bp in self._blocks.items():
            if name == step.block:
                continue
            if vnorm(bp.p[:2] - place.p[:2]) < 0.25:
                tops.append(float(bp.p[2] + (np.abs(bp.rotation) @ self._half)[2]))
        z_tr = max(hs.p[2], max(tops) + hang + self.params.travel_clearance_m,
                   place.p[2] + self.params.preplace_height_m)
        hs.phase = "transport"
        hs.label = step.label
        above = np.array([place.p[0], place.p[1], z_tr])
        hs.hesitate_at = hs.hesitate_frac = hs.transport_then = None
        if self.params.travel_rise_first and hs.p[2] < z_tr - _RISE_MIN_M:
            # Up first, where the hand is, then across at the transport height.
            hs.transport_then = (above, np.asarray(place.q, float))
            self._move(hs, t, np.array([hs.p[0], hs.p[1], z_tr]), hs.q)
            if self._rng_move.random() < self.subject.hesitation_p:
                hs.hesitate_frac = float(self._rng_move.uniform(0.25, 0.75))
            return
        self._move(hs, t, above, place.q)
        if self._rng_move.random() < self.subject.hesitation_p:
            hs.hesitate_at = hs.seg.t0 + hs.seg.dur * float(self._rng_move.uniform(0.25, 0.75))

    def _check_placement(self, hs: _Hand, t: float) -> None:
        step = hs.step
        assert step is not None
        p = self.params
        bp = self._blocks.get(step.block) if step.block else None
        g = self._perceived_goal(step)
        # The person judges with their own (biased) depth perception ...
        bias = self.subject.depth_bias_m * (p.relative_bias_factor if self._frame_corrected else 1.0)
        gp = g.p + np.array([0.0, p.noise_scale * bias, 0.0])
        if self._hands_following.get(step.goal_id) and hs.target is not None:
            g, gp = hs.target, hs.target.p  # ... or against the target the twin showed, if they followed it
        bad = True
        err_m = err_deg = float("nan")
        if bp is not None:
            err_m = vnorm(bp.p - gp)
            err_deg = math.degrees(_sym_angle(bp.rotation, g.rotation))
            bad = err_m > p.tolerance_m or err_deg > p.tolerance_deg
        self._event(t, "placed", hand=hs.name, block=step.block, goal=step.goal_id,
                    error_m=err_m, error_deg=err_deg, noticed=bad)
        if bp is None or err_m > 2.5 * p.tolerance_m or err_deg > p.fallen_deg:
            # Not a small misplacement: the block never got there (dropped, knocked away) or
            # it toppled (a leg that fell over, a lintel that slid off its supports).
            self._retry(hs, t, "placement_failed")
            return
        gross = err_m > 2.0 * p.tolerance_m or err_deg > 2.0 * p.tolerance_deg
        if bad and step.corrections < p.max_corrections and \
                self._rng_move.random() < (p.correction_p_gross if gross else p.correction_p):
            step.corrections += 1
            hs.retries = 0
            self._event(t, "correct", hand=hs.name, block=step.block, goal=step.goal_id)
            self._wait(hs, t, self._reaction(), "reach")
            return
        step.status = "done"
        step.done_pose = bp
        step.disturbed_seen_t = None
        if self._zone == hs.name:
            self._zone = None
        if not self._frame_corrected and bp is not None:
            self._correct_frame(step, bp)
        self._begin_next_step(hs, t)

    def _hang(self, ee: Pose, offset: Pose) -> float:
        """How far the lowest corner of a block held with ``offset`` (block -> EE) is below
        the EE at pose ``ee``."""
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * self._half
        block = ee.compose(offset.inverse())
        return float(ee.p[2] - (block.p + corners @ block.rotation.T)[:, 2].min())

    def _start_setdown(self, hs: _Hand, t: float) -> None:
        step = hs.step
        assert step is not None and hs.offset_actual is not None
        self._event(t, "set_down", hand=hs.name, block=step.block, goal=step.goal_id)
        ee = Pose(tuple(hs.p), tuple(hs.q))
        hang = self._hang(ee, hs.offset_actual)
        above = hs.home.copy()
        above[2] = max(float(hs.p[2]), hang + 0.06)
        hs.place_ee = _pose(ee.rotation, np.array([above[0], above[1], hang + self.params.release_clearance_m]))
        hs.phase = "setdown_move"
        hs.aside = False
        self._move(hs, t, above, hs.q)

    def _update_setdown(self, hs: _Hand, t: float, moving_done: bool) -> None:
        step = hs.step
        assert step is not None
        if hs.phase == "setdown_move" and not self._holds(hs):
            hs.phase_t0 = t - self.params.release_s - 3.0  # it fell out on the way: done with it
            hs.phase = "setdown_release"
        elif hs.phase == "setdown_move" and moving_done:
            hs.phase = "setdown_lower"
            self._move(hs, t, hs.place_ee.p, hs.place_ee.q, fine=True)
        elif hs.phase == "setdown_lower" and (moving_done or not self._holds(hs)):
            hs.grip = 0.0
            hs.phase = "setdown_release"
            hs.phase_t0 = t
        elif hs.phase == "setdown_release" and (
                (t - hs.phase_t0 >= self.params.release_s and self._grasped.get(hs.name) is None)
                or t - hs.phase_t0 > self.params.release_s + 2.0):
            hs.phase = "setdown_withdraw"
            hs.label = "withdraw"
            self._move(hs, t, hs.p + _UP * self.params.withdraw_up_m, hs.q)
        elif hs.phase == "setdown_withdraw" and moving_done:
            # The step waits (with its block) until the repair before it is done.
            step.status = "pending"
            step.repair = True
            hs.queue = sorted(set(hs.queue) | {step.index})
            if self._zone == hs.name:
                self._zone = None
            self._begin_next_step(hs, t)

    def _snap_misplaced(self, hs: _Hand, t: float) -> bool:
        """Whether the block a plane snap has set down is, to the person, clearly off where they
        mean to put it (``snap_check``): beyond the check they make before any release. A snap
        onto a planned target (M3, highlighted) is not second-guessed here."""
        p = self.params
        if "highlight_target" in self._support.get(hs.name, {}):
            return False
        step = hs.step
        bp = self._blocks.get(step.block) if step is not None and step.block else None
        if bp is None or hs.target is None:
            return False
        _, ang, dp = _seen_error(hs.target, bp)
        off = float(np.hypot(dp[0], dp[1]))
        if ang <= p.release_check_deg and off <= p.release_check_m:
            return False
        self._event(t, "snap_rejected", hand=hs.name, block=step.block, goal=step.goal_id,
                    off_deg=round(ang, 2), off_m=round(off, 4))
        return True

    def _adjust_before_release(self, hs: _Hand, t: float) -> bool:
        """Before letting go the person looks at the block in the gripper: if it is clearly
        off where they mean to put it (tilted, or beside the spot, because the robot did not
        follow the hand exactly), they move the hand by what they see, a few times at most."""
        p = self.params
        step = hs.step
        bp = self._blocks.get(step.block) if step is not None and step.block else None
        if bp is None or hs.target is None or hs.adjustments >= p.max_release_adjustments:
            return False
        s, ang, dp = _seen_error(hs.target, bp)
        r_err = (hs.target.rotation @ s) @ bp.rotation.T
        gap = -float(dp[2])  # how far the block is still above where it should rest
        dp[2] = 0.0
        # A gap is judged on a block that has come to rest: one still coming down behind a
        # lagging arm is seen above its spot a moment before it gets there.
        prev = self._prev_blocks.get(step.block)
        still = prev is not None and abs(float(bp.p[2]) - float(prev.p[2])) <= 0.002
        low = p.release_gap_m <= 0 or gap <= p.release_gap_m or not still
        if ang <= p.release_check_deg and vnorm(dp) <= p.release_check_m and low:
            return False
        if not low:
            dp[2] = -gap  # a visible gap under the block: move the hand down by it
        hs.adjustments += 1
        self._event(t, "adjust", hand=hs.name, block=step.block, goal=step.goal_id,
                    off_deg=round(ang, 2), off_m=round(vnorm(dp[:2]), 4), gap_m=round(gap, 4))
        # Turn the hand about the block by the error seen, and shift it by the offset seen.
        r_hand = Pose((0.0, 0.0, 0.0), tuple(hs.q)).rotation
        p_new = bp.p + r_err @ (hs.p - bp.p) + dp
        self._move(hs, t, p_new, _pose(r_err @ r_hand, p_new).q, fine=True)
        return True

    def _in_the_way(self, hs: _Hand) -> bool:
        """Whether a waiting hand is near the assembly, where the other hand has to work, or
        reaches across the midline into the other arm's half of the table."""
        centre = self._frame.p[:2] + self._frame.rotation[:2, :2] @ np.mean(
            [self._goal.poses[s.goal_id].p[:2] for s in self._steps], axis=0)
        if vnorm(hs.p[:2] - centre) < self.params.aside_radius_m:
            return True
        # Near where the other hand is reaching for a block or putting one down: its arm has
        # to come past this one there.
        work = self._work_point(self._other(hs))
        if work is not None and vnorm(hs.p[:2] - work[:2]) < self.params.aside_radius_m:
            return True
        sign = -1.0 if hs.name == "left" else 1.0
        return self.params.aside_radius_m > 0 and sign * float(hs.p[0]) < -self.params.middle_band_m

    @staticmethod
    def _work_point(hs: _Hand) -> np.ndarray | None:
        """Where a hand is working: the grasp it reaches for, or the place it carries a block to."""
        if hs.phase in ("reach", "descend", "close") and hs.grasp_pose is not None:
            return hs.grasp_pose.p
        if hs.phase in ("transport", "pause", "approach", "place") and hs.place_ee is not None:
            return hs.place_ee.p
        return None

    def _move_aside(self, hs: _Hand, t: float) -> None:
        """Move a waiting hand (with whatever it holds) to its own home, no lower than it is."""
        hs.aside = True
        aside = hs.home.copy()
        aside[2] = max(float(hs.p[2]), float(hs.home[2]))
        self._move(hs, t, aside, hs.q)

    def _held_up(self, hs: _Hand, t: float) -> bool:
        """After the corrections before a release, the block is still held far above or beside
        its spot (the arm does not follow the hand there): the person does not let go but lifts
        the block, has the other hand move out of the way, and places it again."""
        p = self.params
        step = hs.step
        bp = self._blocks.get(step.block) if step is not None and step.block else None
        if bp is None or hs.target is None or hs.place_tries >= p.max_place_tries:
            return False
        dp = hs.target.p - bp.p
        gap = -float(dp[2])
        off = vnorm(dp[:2])
        if not ((p.release_max_gap_m > 0 and gap > p.release_max_gap_m)
                or (p.release_max_off_m > 0 and off > p.release_max_off_m)):
            return False
        hs.place_tries += 1
        hs.adjustments = 0
        self._event(t, "held_up", hand=hs.name, block=step.block, goal=step.goal_id,
                    gap_m=round(gap, 4), off_m=round(off, 4), tries=hs.place_tries)
        other = self._other(hs)
        if other.phase in ("hover", "idle", "home"):
            self._move_aside(other, t)
        hs.phase = "approach"
        self._move(hs, t, hs.place_ee.p + _UP * p.preplace_height_m, hs.place_ee.q)
        return True

    def _notice_disturbed(self, t: float) -> None:
        """The person keeps an eye on what is built: a finished block that was knocked over or
        pushed away since it was accepted is, after a reaction delay, put back (its step is
        done again by the hand that did it, before the steps that build on it)."""
        p = self.params
        if p.max_repairs <= 0:
            return
        held = {b for b in self._grasped.values() if b}
        for step in self._steps:
            if step.status != "done" or step.done_pose is None or step.block is None:
                continue
            bp = self._blocks.get(step.block)
            if bp is None or step.block in held:
                continue
            moved = vnorm(bp.p - step.done_pose.p)
            turned = math.degrees(_sym_angle(bp.rotation, step.done_pose.rotation))
            if moved <= p.tolerance_m and turned <= p.tolerance_deg:
                step.disturbed_seen_t = None
                continue
            if step.repairs >= p.max_repairs:
                continue
            if step.disturbed_seen_t is None:
                step.disturbed_seen_t = t + self._reaction()
                continue
            if t < step.disturbed_seen_t:
                continue
            step.disturbed_seen_t = None
            step.repairs += 1
            step.corrections = 0
            step.status = "pending"
            step.repair = True
            hs = self._hands[step.hand]
            hs.queue = sorted(set(hs.queue) | {step.index})
            self._event(t, "repair", hand=hs.name, block=step.block, goal=step.goal_id,
                        moved_m=round(moved, 4), turned_deg=round(turned, 2), repairs=step.repairs)
            if hs.step is None and hs.phase in ("home", "idle"):
                self._begin_next_step(hs, t)

    def _correct_frame(self, step: _Step, actual: Pose) -> None:
        """After the first block, the person builds relative to where it really is."""
        self._frame_corrected = True
        planned = self._goal_world(step.goal_id)
        s = min(_SYMS, key=lambda s: _rot_angle(planned.rotation @ s, actual.rotation))
        r_err = actual.rotation @ (planned.rotation @ s).T
        dyaw = math.atan2(r_err[1, 0], r_err[0, 0])
        dp = actual.p - planned.p
        dp[2] = 0.0
        if vnorm(dp) > 0.06 or abs(math.degrees(dyaw)) > 25:
            return
        rz = rotation_z(dyaw)
        c = planned.p.copy()
        c[2] = 0.0
        fr = self._frame
        new_r = rz @ fr.rotation
        new_p = c + rz @ (fr.p - c) + dp
        self._frame = _pose(new_r, new_p)

    def _update_hand(self, hs: _Hand, t: float) -> None:
        p = self.params
        step = hs.step
        # Follow the current movement.
        if hs.seg is not None and hs.phase != "pause":
            ee = self._ee.get(hs.name)
            if ee is not None and not hs.seg.finished(t) and hs.lag_wait_s < p.max_lag_wait_s and \
                    not self._system_drives(hs) and self._support_state(hs) not in _HELD_BY_SUPPORT and \
                    vnorm(ee.p - hs.p) > p.lag_tol_m:
                # The robot trails the hand: hold the movement until it catches up.
                hs.seg.t0 += self._dt
                hs.lag_wait_s += self._dt
            hs.p, hs.q = hs.seg.at(t)
        moving_done = hs.seg is None or (hs.seg.finished(t) and self._settled(hs, t))

        if hs.phase == "wait":
            if t >= hs.wait_until:
                nxt = hs.after_wait
                hs.phase = nxt
                if nxt == "select":
                    step = hs.step
                    assert step is not None
                    if step.repair and step.block in self._blocks:
                        step.repair = False
                        self._start_reach(hs, t)  # the disturbed block itself is picked up again
                        return
                    step.repair = False
                    step.block = self._choose_block(hs)
                    if step.block is None:
                        self._give_up_step(hs, t)
                        return
                    self._start_reach(hs, t)
                elif nxt == "reach":
                    self._start_reach(hs, t)
                elif nxt == "next":
                    self._begin_next_step(hs, t)
            return

        if hs.phase in ("home", "idle"):
            if moving_done:
                hs.phase = "idle"
                hs.label = "idle"
            return

        assert step is not None
        carrying = hs.phase in ("lift", "hover", "transport", "pause", "approach")
        if carrying and not self._holds(hs):
            # The block slipped out (or was knocked out) of the fingers.
            if hs.phase == "lift" and t - hs.phase_t0 < 0.2:
                pass  # contact settles right after closing; give it a moment
            else:
                hs.seg = None
                self._retry(hs, t, "lost_block")
                return

        if hs.phase in ("reach", "descend") and self._support_state(hs) == "align_with_object":
            # The gripper snapped onto the block (object highlight): press the button now.
            hs.seg = None
            hs.grip = 1.0
            hs.phase = "close"
            hs.phase_t0 = t
            return
        if hs.phase in ("reach", "descend") and self._support_state(hs) == "snap_to_object":
            return  # frozen while the system drives the gripper to the grasp pose
        if hs.phase in ("lift", "hover", "transport", "pause", "approach", "place") and \
                self._support_state(hs) == "snap_to_surface":
            # The block snapped onto its surface or target: relax and let go.
            done = bool(self._support.get(hs.name, {}).get("snap_done"))
            if hs.snap_seen_t is None:
                hs.snap_seen_t = t + self._reaction()
            elif not done and t >= hs.snap_seen_t + p.snap_wait_s:
                # The snap does not set the block down (the arm is held up): the person does not
                # drop it, they lift the controller (which leaves the snap) and place it themselves.
                hs.snap_seen_t = None
                # A clear lift from where the hand is now (well past the snap's release height).
                hs.phase = "approach" if hs.place_ee is not None else "lift"
                self._move(hs, t, hs.p + _UP * p.snap_lift_out_m, hs.q)
                return
            elif t >= hs.snap_seen_t + p.snap_release_s and done and p.snap_check and self._snap_misplaced(hs, t):
                # The plane snap set the block down clearly off where the person means it: they
                # lift out of the snap (which then leaves the placement to them) and place it.
                hs.snap_seen_t = None
                hs.phase = "approach" if hs.place_ee is not None else "lift"
                self._move(hs, t, hs.p + _UP * p.snap_lift_out_m, hs.q)
                return
            elif t >= hs.snap_seen_t + p.snap_release_s and done:
                hs.snap_seen_t = None
                hs.seg = None
                hs.grip = 0.0
                hs.phase = "release"
                hs.phase_t0 = t
            return
        hs.snap_seen_t = None
        if hs.phase == "reach":
            if moving_done:
                bp = self._blocks.get(step.block) if step.block else None
                if bp is None:
                    self._abandon_block(hs, t)
                    return
                if hs.grasp_block_pose is not None and \
                        vnorm(bp.p - hs.grasp_block_pose.p) > p.moved_block_m:
                    self._start_reach(hs, t)  # it moved; aim again
                    return
                hs.grasp_pose = bp.compose(hs.grasp.offset)
                hs.phase = "descend"
                self._move(hs, t, hs.grasp_pose.p, hs.grasp_pose.q, fine=True)
        elif hs.phase == "descend":
            if moving_done:
                hs.grip = 1.0
                hs.phase = "close"
                hs.phase_t0 = t
        elif hs.phase == "close":
            if self._grasped.get(hs.name) == step.block:
                bp = self._blocks[step.block]
                if self._support_state(hs) not in ("", "free"):
                    # The support drove the gripper to its own grasp and re-indexed the hand
                    # (docs/support.md): from now on the block moves with the person's hand
                    # as it is now, so they judge it relative to their hand, not the gripper.
                    hs.offset_actual = bp.inverse().compose(Pose(tuple(hs.p), tuple(hs.q)))
                else:
                    hs.offset_actual = bp.inverse().compose(self._actual_ee(hs))
                self._event(t, "grasp", hand=hs.name, block=step.block, goal=step.goal_id,
                            staging=bool(hs.grasp is not None and hs.grasp.staging))
                hs.phase = "lift"
                hs.phase_t0 = t
                hs.label = step.label
                self._move(hs, t, hs.p + _UP * p.lift_height_m, hs.q)
            elif t - hs.phase_t0 > p.grasp_timeout_s:
                hs.seg = None
                self._retry(hs, t, "grasp_failed")
        elif hs.phase == "lift" and moving_done:
            hs.phase = "hover"
        if hs.phase == "hover" and any(i < step.index and self._steps[i].status == "pending" for i in hs.queue):
            # A finished block this hand placed was disturbed and has to be put back first:
            # set the carried block down on this hand's side and come back for it later.
            self._start_setdown(hs, t)
            return
        if hs.phase.startswith("setdown"):
            self._update_setdown(hs, t, moving_done)
            return
        if hs.phase == "hover":
            staging = hs.grasp is not None and hs.grasp.staging
            if staging or self._zone == hs.name or (
                    self._zone is None and self._earlier_steps_finished(step)):
                if not staging:
                    self._zone = hs.name
                hs.aside = False
                self._start_transport(hs, t)
            elif not hs.aside and moving_done and self._in_the_way(hs):
                # Waiting for the other hand, which works at the assembly: hold the block
                # out of its way, on this hand's side.
                self._move_aside(hs, t)
        elif hs.phase == "transport":
            if hs.hesitate_at is not None and t >= hs.hesitate_at:
                hs.hesitate_at = None
                lo, hi = p.hesitation_s
                dur = float(self._rng_move.uniform(lo, max(lo, hi)))
                hs.phase = "pause"
                hs.wait_until = t + dur
                self._event(t, "hesitate", hand=hs.name, goal=step.goal_id, duration_s=round(dur, 3))
            elif moving_done and hs.transport_then is not None:
                above, q_place = hs.transport_then
                hs.transport_then = None
                self._move(hs, t, above, q_place)
                if hs.hesitate_frac is not None:
                    hs.hesitate_at = hs.seg.t0 + hs.seg.dur * hs.hesitate_frac
                    hs.hesitate_frac = None
            elif moving_done:
                hs.phase = "approach"
                pre = hs.place_ee.p + _UP * p.preplace_height_m
                self._move(hs, t, pre, hs.place_ee.q)
        elif hs.phase == "pause":
            if t >= hs.wait_until:
                hs.phase = "transport"
                # Continue from where the hand stopped.
                self._move(hs, t, hs.seg.p1, hs.seg.q1)
        elif hs.phase == "approach":
            if moving_done:
                hs.phase = "place"
                self._move(hs, t, hs.place_ee.p, hs.place_ee.q, fine=True)
        elif hs.phase == "place":
            if moving_done and self._holds(hs) and self._adjust_before_release(hs, t):
                return
            if moving_done and self._holds(hs) and self._held_up(hs, t):
                return
            if moving_done or not self._holds(hs):
                hs.grip = 0.0
                hs.phase = "release"
                hs.phase_t0 = t
        elif hs.phase == "release":
            if (t - hs.phase_t0 >= p.release_s and self._grasped.get(hs.name) is None) or \
                    t - hs.phase_t0 > p.release_s + 2.0:
                hs.phase = "withdraw"
                hs.label = "withdraw"
                back = hs.p - hs.place_ee.rotation[:, 2] * p.withdraw_back_m + _UP * p.withdraw_up_m
                self._move(hs, t, back, hs.q)
        elif hs.phase == "withdraw":
            if moving_done:
                if hs.grasp is not None and hs.grasp.staging:
                    # The block now stands on the table: take it again with the final grasp.
                    hs.retries = 0
                    self._wait(hs, t, self._reaction(), "reach")
                    hs.label = "idle"
                else:
                    hs.label = "idle"
                    hs.phase = "look"
                    hs.phase_t0 = t
                    hs.wait_until = t + self._reaction()
        elif hs.phase == "look" and t >= hs.wait_until:
            self._check_placement(hs, t)

    # -- act --------------------------------------------------------------------------------
    def act(self, world: WorldState) -> OperatorOutput:
        if self._ctx is None:
            raise RuntimeError("SyntheticOperator.act() called before reset()")
        t = float(world.t_s)
        self._observe(world)
        if not self._gave_up and t - self._t0 > self.params.give_up_s:
            self._gave_up = True
            self._event(t, "give_up_session")
            for hs in self._hands.values():
                if hs.step is not None and hs.step.status == "active":
                    hs.step.status = "given_up"
                hs.queue.clear()
                hs.grip = 0.0
                hs.step = None
                hs.label = "idle"
                hs.phase = "home"
                self._move(hs, t, hs.home, _pose(_NEUTRAL_EE, hs.home).q)
        if not self._gave_up:
            self._notice_disturbed(t)
        for h in HANDS:
            self._update_hand(self._hands[h], t)
        if not self._done:
            finished = all(s.status in ("done", "given_up") for s in self._steps)
            if (finished and all(h.phase in ("home", "idle") for h in self._hands.values())) or self._gave_up:
                self._done = True
                self._event(t, "done")
        hands = {}
        labels = {}
        for h in HANDS:
            hs = self._hands[h]
            hands[h] = HandInput(self._ctx.retarget.ee_to_hand(self._emit_pose(hs, t)), float(hs.grip))
            labels[h] = hs.label if hs.label in ACTIONS else "idle"
        return OperatorOutput(hands=hands, labels=labels, task_label=self._ctx.task.name, done=self._done)

    def _emit_pose(self, hs: _Hand, t: float) -> Pose:
        amp = self.subject.tremor_mm * 1e-3 * self.params.tremor_scale
        p, q = hs.p, hs.q / vnorm(hs.q)
        if amp > 0:
            s = (hs.tremor_a * np.sin(2 * math.pi * hs.tremor_f * (t - self._t0) + hs.tremor_ph)).sum(axis=2)
            p = p + amp * s[0]
            rot = s[1] * amp * 1e3 * math.radians(self.params.tremor_rot_deg_per_mm)
            r = _rodrigues(rot, vnorm(rot)) @ Pose((0.0, 0.0, 0.0), tuple(q)).rotation
            q = _pose(r, p).q
        if not (all(map(math.isfinite, p.tolist())) and all(map(math.isfinite, q.tolist()))):  # = np.all(np.isfinite(.))
            p, q = hs.home, _pose(_NEUTRAL_EE, hs.home).q
        return Pose(tuple(float(v) for v in p), tuple(float(v) for v in q))
