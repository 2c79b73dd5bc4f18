"""Tests of the synthetic operator in a tiny kinematic fake world (no physics engine)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from subta.contracts import ACTIONS, HANDS, RobotObservation, SessionContext, TrackedBlock, WorldState
from subta.geometry import Pose, quat_from_matrix, quat_from_rpy
from subta.scene.graph import BlockGeometry
from subta.session.retarget import Retarget
from subta.tasks.library import TaskLibrary
from subta_operators.population import PopulationParams, sample_subject
from subta_operators.synthetic import SyntheticOperator, SyntheticParams, support_order

SIZE = np.array([0.15, 0.05, 0.03])
HALF = SIZE / 2
LIB = TaskLibrary()
SYMS = (np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]))


def _rot_angle(a, b):
    return math.acos(min(1.0, max(-1.0, (np.trace(a.T @ b) - 1) / 2)))


def _sym_angle_deg(a, b):
    return math.degrees(min(_rot_angle(a @ s, b) for s in SYMS))


def _rot_x_matrix(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class FakeWorld:
    """EE follows the target exactly; closing the gripper grasps a block whose (inflated)
    box contains the fingertip centre when the fingers close across a face pair that fits
    the 8 cm gripper; a grasped block moves rigidly with the EE; a released block drops
    straight down onto the table or the highest block under its footprint."""

    def __init__(self, n_blocks: int, seed: int = 0, rate_hz: float = 20.0, refuse_grasps: int = 0,
                 slip_after_ticks: int | None = None, held_tilt_deg: float = 0.0, held_lift_m: float = 0.0,
                 lag_ticks: int = 0, seen_lag_ticks: int = 0, reach_x: dict[str, float] | None = None,
                 held_floor_m: float = 0.0, held_floor_ticks: tuple[int, int] = (0, 0)):
        rng = np.random.default_rng(seed)
        # While holding a block the EE cannot go below held_floor_m during the ticks
        # [held_floor_ticks) (an arm held up by the other arm).
        self.held_floor = held_floor_m
        self.held_floor_ticks = held_floor_ticks
        # An arm that cannot reach across: the right EE stops where it was when sent left of
        # reach_x["right"] (the left one right of reach_x["left"]), as a real arm at full stretch.
        self.reach_x = reach_x or {}
        # While holding a block the EE stays this far above the command (a robot that does
        # not follow the hand all the way down); drops records how far released blocks fell.
        self.held_lift = held_lift_m
        # The EE goes where the hand was this many ticks ago (a robot that lags the hand).
        self.lag_ticks = lag_ticks
        self._cmd_hist: dict[str, list] = {h: [] for h in HANDS}
        # The blocks are reported as they were this many ticks ago (a tracker's latency).
        self.seen_lag_ticks = seen_lag_ticks
        self._seen_hist: list[dict[str, Pose]] = []
        self.drops: list[float] = []
        # While holding a block the EE is turned this far about world x from the command (a
        # robot that does not follow the hand's orientation exactly).
        self.held_tilt = _rot_x_matrix(math.radians(held_tilt_deg))
        self.refuse_grasps = refuse_grasps  # the first N closings find nothing (fingers slide off)
        self.slip_after_ticks = slip_after_ticks  # the first held block slips out after N ticks
        self.held_ticks = 0
        self.shove_m: float = 0.0  # the first released block slides this far along +x
        self.dt = 1.0 / rate_hz
        self.tick = 0
        self.blocks: dict[str, Pose] = {}
        xs = np.linspace(-0.33, 0.33, 4)
        ys = (0.31, 0.42)
        slots = [(x, y) for y in ys for x in xs]
        order = rng.permutation(len(slots))
        for i in range(n_blocks):
            x, y = slots[order[i]]
            x += rng.uniform(-0.01, 0.01)
            y += rng.uniform(-0.01, 0.01)
            yaw = rng.uniform(-0.5, 0.5)
            self.blocks[f"b{i}"] = Pose((x, y, 0.015), tuple(quat_from_rpy(0.0, 0.0, yaw)))
        self.ee = {h: Pose((s * 0.3, 0.3, 0.25), (1.0, 0.0, 0.0, 0.0)) for h, s in (("left", -1), ("right", 1))}
        self.closed = {h: False for h in HANDS}
        self.grasped: dict[str, str | None] = {h: None for h in HANDS}
        self.offset: dict[str, Pose] = {}

    def state(self) -> WorldState:
        robot = RobotObservation(
            ee=dict(self.ee),
            gripper_width_m={h: (0.0 if self.closed[h] else 0.08) for h in HANDS},
            joints={h: [] for h in HANDS},
            grasped=dict(self.grasped),
        )
        self._seen_hist = [*self._seen_hist, dict(self.blocks)][-(self.seen_lag_ticks + 1):]
        return WorldState(tick=self.tick, t_s=self.tick * self.dt, robot=robot,
                          blocks={k: TrackedBlock(v) for k, v in self._seen_hist[0].items()})

    def _try_grasp(self, hand: str) -> None:
        if self.refuse_grasps > 0:
            self.refuse_grasps -= 1
            return
        ee = self.ee[hand]
        best, best_d = None, math.inf
        for name, bp in self.blocks.items():
            if name in self.grasped.values():
                continue
            local = bp.inverse().compose(ee)
            if np.any(np.abs(local.p) > HALF + 0.015):
                continue
            closing = local.rotation[:, 1]
            axis = int(np.argmax(np.abs(closing)))
            if abs(closing[axis]) < 0.9 or SIZE[axis] > 0.08:
                continue
            d = float(np.linalg.norm(local.p))
            if d < best_d:
                best, best_d = name, d
        if best is not None:
            self.grasped[hand] = best
            self.offset[hand] = ee.inverse().compose(self.blocks[best])

    def _drop(self, name: str) -> None:
        bp = self.blocks[name]
        g = BlockGeometry(bp, tuple(SIZE))
        support = 0.0
        for other, op in self.blocks.items():
            if other == name:
                continue
            go = BlockGeometry(op, tuple(SIZE))
            overlap = True
            for axis in (g.u, g.v, go.u, go.v):
                pa, pb = g.corners_xy @ axis[:2], go.corners_xy @ axis[:2]
                if min(pa.max(), pb.max()) - max(pa.min(), pb.min()) < 1e-3:
                    overlap = False
                    break
            if overlap and go.top <= g.bottom + 0.02:
                support = max(support, go.top)
        p = bp.p.copy()
        p[2] = support + g.half_world[2]
        self.drops.append(float(bp.p[2] - p[2]))
        if self.shove_m:
            p[0] += self.shove_m
            self.shove_m = 0.0
        self.blocks[name] = Pose(tuple(p), bp.quaternion)

    def step(self, out, retarget: Retarget) -> None:
        for h in HANDS:
            self._cmd_hist[h].append(retarget.hand_to_ee(out.hands[h].pose))
            self._cmd_hist[h] = self._cmd_hist[h][-(self.lag_ticks + 1):]
            lim = self.reach_x.get(h)
            want = self._cmd_hist[h][0]
            if lim is None or (want.p[0] >= lim if h == "right" else want.p[0] <= lim):
                self.ee[h] = want
            t0, t1 = self.held_floor_ticks
            if self.grasped[h] is not None and t0 <= self.tick < t1 and self.ee[h].p[2] < self.held_floor:
                e = self.ee[h]
                self.ee[h] = Pose((e.p[0], e.p[1], self.held_floor), e.quaternion)
            if self.grasped[h] is not None:
                e = self.ee[h]
                self.ee[h] = Pose((e.p[0], e.p[1], e.p[2] + self.held_lift),
                                  tuple(quat_from_matrix(self.held_tilt @ e.rotation)))
            close = out.hands[h].grip > 0.5
            if close and not self.closed[h]:
                self._try_grasp(h)
            if not close and self.closed[h] and self.grasped[h] is not None:
                name = self.grasped[h]
                self.grasped[h] = None
                self._drop(name)
            self.closed[h] = close
            if self.grasped[h] is not None:
                self.blocks[self.grasped[h]] = self.ee[h].compose(self.offset[h])
                self.held_ticks += 1
                if self.slip_after_ticks is not None and self.held_ticks >= self.slip_after_ticks:
                    self.slip_after_ticks = None
                    name = self.grasped[h]
                    self.grasped[h] = None
                    self._drop(name)
        self.tick += 1


def _ctx(task: str, seed: int = 0) -> SessionContext:
    return SessionContext(task=LIB.get(task), mode="m1", seed=seed, rate_hz=20.0, retarget=Retarget())


def _run(task: str, params: SyntheticParams, seed: int = 0, max_ticks: int = 20 * 240, world_seed: int = 0,
         stop_when_done: bool = True, shove_m: float = 0.0, world_cls: type | None = None, **world_kw):
    ctx = _ctx(task, seed)
    world = (world_cls or FakeWorld)(ctx.task.n_blocks + 2, seed=world_seed, **world_kw)
    world.shove_m = shove_m
    op = SyntheticOperator(params)
    op.reset(ctx, world.state())
    outs = []
    for _ in range(max_ticks):
        out = op.act(world.state())
        outs.append(out)
        world.step(out, ctx.retarget)
        if out.done and stop_when_done:
            break
    return op, world, outs


def _errors(op: SyntheticOperator, world: FakeWorld, task: str):
    """Per goal block: position error (m) and orientation error (deg) relative to the anchor."""
    goal = next(g for g in LIB.get(task).goals if g.name == op.goal_name)
    spec = next(g for g in LIB.get(task).spec.goals if g.name == op.goal_name)
    anchor = spec.blocks[0].id
    names = op.assignment
    assert names[anchor] is not None
    r = op.frame.rotation
    pa = world.blocks[names[anchor]].p
    out = {}
    for gid, name in names.items():
        assert name is not None, f"{gid} was not placed"
        bp = world.blocks[name]
        rel = bp.p - pa
        want = r @ (goal.poses[gid].p - goal.poses[anchor].p)
        out[gid] = (float(np.linalg.norm(rel - want)), _sym_angle_deg(bp.rotation, r @ goal.poses[gid].rotation))
    return out


EXACT = SyntheticParams(noise_scale=0.0, tremor_scale=0.0)


@pytest.mark.parametrize("task", ["arch", "tower"])
def test_zero_noise_builds_task_exactly(task):
    op, world, outs = _run(task, EXACT)
    assert outs[-1].done
    errs = _errors(op, world, task)
    for gid, (e_m, e_deg) in errs.items():
        assert e_m < 0.005, (gid, e_m)
        assert e_deg < 2.0, (gid, e_deg)
    assert not [e for e in op.events if e["event"] in ("give_up_step", "lost_block")]


@pytest.mark.parametrize("task", ["bridge", "horse"])
def test_zero_noise_reorients_side_lie(task):
    """Side-lie blocks are stood up first, then regrasped across their height."""
    found = False
    for seed in range(4):
        op, world, outs = _run(task, EXACT, seed=seed, max_ticks=20 * 400)
        if task == "horse" and op.goal_name != "tail-side-lie":
            continue
        found = True
        assert outs[-1].done
        staged = [e for e in op.events if e["event"] == "grasp" and e["staging"]]
        assert staged, "a side-lie block lying flat must be stood up before the final grasp"
        for gid, (e_m, e_deg) in _errors(op, world, task).items():
            assert e_m < 0.005 and e_deg < 2.0, (gid, e_m, e_deg)
        break
    assert found


def test_recovers_from_failed_grasp_and_drop():
    """Failures come from the world; the person notices them and tries again."""
    op, world, outs = _run("arch", EXACT, refuse_grasps=2, slip_after_ticks=30)
    kinds = [e["event"] for e in op.events]
    assert kinds.count("grasp_failed") >= 2
    assert "lost_block" in kinds
    assert outs[-1].done
    for gid, (e_m, e_deg) in _errors(op, world, "arch").items():
        assert e_m < 0.005 and e_deg < 2.0, (gid, e_m, e_deg)


def test_corrects_a_block_noticed_as_misplaced():
    params = SyntheticParams(noise_scale=0.0, tremor_scale=0.0, correction_p=1.0)
    op, world, outs = _run("tower", params, shove_m=0.07)
    kinds = [e["event"] for e in op.events]
    assert "correct" in kinds
    placed = [e for e in op.events if e["event"] == "placed"]
    assert placed[0]["noticed"] and placed[0]["error_m"] > 0.05
    assert outs[-1].done
    for gid, (e_m, _) in _errors(op, world, "tower").items():
        assert e_m < 0.005, (gid, e_m)


def test_gives_up_when_nothing_can_be_grasped():
    op, _, outs = _run("arch", EXACT, refuse_grasps=10**6, max_ticks=20 * 600)
    assert outs[-1].done
    assert all(v is None for v in op.assignment.values())
    assert "give_up_step" in [e["event"] for e in op.events]


def test_determinism():
    def stream(params, seed=0):
        _, _, outs = _run("arch", params, seed=seed, max_ticks=300, stop_when_done=False)
        return [tuple(o.hands[h].pose.as_list() + [o.hands[h].grip]) for o in outs for h in HANDS]

    a = stream(SyntheticParams(subject=3))
    b = stream(SyntheticParams(subject=3))
    assert a == b
    c = stream(SyntheticParams(subject=4))
    assert a != c
    d = stream(SyntheticParams(subject=3), seed=1)
    assert a != d
    assert all(np.all(np.isfinite(x)) for x in a)


def _collapse(seq):
    out = []
    for s in seq:
        if not out or out[-1] != s:
            out.append(s)
    return out


def test_labels():
    op, _, outs = _run("arch", SyntheticParams(subject=1))
    placement = set(ACTIONS) - {"idle", "pick-up", "withdraw"}
    for o in outs:
        assert set(o.labels) == set(HANDS)
        assert all(v in ACTIONS for v in o.labels.values())
        assert o.task_label == "arch"
    used = set(op.step_hands.values())
    assert used == {"left", "right"}
    for h in used:
        seq = _collapse([o.labels[h] for o in outs])
        i = seq.index("pick-up")
        j = next(k for k in range(i, len(seq)) if seq[k] in placement)
        assert "withdraw" in seq[j:]
    # The lintel is labelled as placed on blocks, the legs as standing on the table.
    all_labels = {o.labels[h] for o in outs for h in HANDS}
    assert {"stand", "lie-on-block"} <= all_labels


def test_population():
    subs = [sample_subject(i, 0) for i in range(2000)]
    left = sum(s.handedness == "left" for s in subs) / len(subs)
    assert abs(left - 0.10) < 0.025
    for attr in ("peak_speed_mps", "reaction_s", "tremor_mm", "pos_sd_m", "yaw_sd_deg", "depth_bias_m",
                 "depth_noise_m", "hesitation_p"):
        vals = np.array([getattr(s, attr) for s in subs])
        assert np.all(np.isfinite(vals))
        assert vals.std() > 0, attr
        assert len(set(vals.round(9))) > 1500, attr
    pop = PopulationParams()
    speeds = np.array([s.peak_speed_mps for s in subs])
    assert abs(speeds.mean() - pop.speed_mean_mps) < 0.02
    assert np.all([s.hesitation_p >= 0 and s.hesitation_p <= 1 for s in subs])
    assert sample_subject(7, 0) == sample_subject(7, 0)
    assert sample_subject(7, 0) != sample_subject(7, 1)


def test_support_order_horse():
    task = LIB.get("horse")
    orders = set()
    for seed in range(50):
        for g in task.goals:
            order = support_order(g.graph, np.random.default_rng(seed))
            orders.add(tuple(order))
            assert order.index("body") > order.index("leg_front")
            assert order.index("body") > order.index("leg_back")
            assert order.index("neck") > order.index("body")
            assert order.index("tail") > order.index("body")
    assert len(orders) > 2  # free choice among the ready blocks


def test_default_noise_still_finishes_arch():
    worst = 0.0
    for subject in (0, 2):
        op, world, outs = _run("arch", SyntheticParams(subject=subject))
        assert outs[-1].done
        placed = [v for v in op.assignment.values() if v is not None]
        assert len(placed) == 3
        errs = _errors(op, world, "arch")
        worst = max(worst, max(e for e, _ in errs.values()))
        # Noise is there but it is a person, not chaos.
        assert max(e for e, _ in errs.values()) < 0.08
    assert worst > 0.001


def test_params_are_strict():
    with pytest.raises(ValidationError):
        SyntheticParams(bogus=1)
    for name, f in SyntheticParams.model_fields.items():
        assert f.description, name
    for name, f in PopulationParams.model_fields.items():
        assert f.description, name


def test_puts_back_a_finished_block_that_was_knocked_away():
    """A block accepted earlier and pushed away later is noticed and placed again."""
    ctx = _ctx("tower")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(EXACT)
    op.reset(ctx, world.state())
    knocked = None
    out = None
    for _ in range(20 * 300):
        out = op.act(world.state())
        world.step(out, ctx.retarget)
        accepted = [e for e in op.events if e["event"] == "placed" and not e["noticed"]]
        if knocked is None and accepted:
            knocked = accepted[0]["block"]
            bp = world.blocks[knocked]
            world.blocks[knocked] = Pose((bp.p[0] + 0.09, bp.p[1] - 0.05, bp.p[2]), bp.quaternion)
        if out.done:
            break
    assert knocked is not None and out is not None and out.done
    repairs = [e for e in op.events if e["event"] == "repair"]
    assert repairs and repairs[0]["block"] == knocked and repairs[0]["moved_m"] > 0.09
    for gid, (e_m, _) in _errors(op, world, "tower").items():
        assert e_m < 0.005, (gid, e_m)


def test_no_repairs_when_switched_off():
    ctx = _ctx("tower")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(SyntheticParams(noise_scale=0.0, tremor_scale=0.0, max_repairs=0))
    op.reset(ctx, world.state())
    moved = False
    for _ in range(20 * 300):
        out = op.act(world.state())
        world.step(out, ctx.retarget)
        accepted = [e for e in op.events if e["event"] == "placed" and not e["noticed"]]
        if not moved and accepted:
            moved = True
            bp = world.blocks[accepted[0]["block"]]
            world.blocks[accepted[0]["block"]] = Pose((bp.p[0] + 0.09, bp.p[1], bp.p[2]), bp.quaternion)
        if out.done:
            break
    assert moved and not [e for e in op.events if e["event"] == "repair"]


def test_turns_the_hand_when_the_held_block_is_seen_tilted():
    """The robot turns a held block 8 deg off the hand: the person sees it before letting go
    and turns the hand back, so the block still lands square."""
    op, world, outs = _run("tower", EXACT, held_tilt_deg=8.0)
    assert outs[-1].done
    adjusts = [e for e in op.events if e["event"] == "adjust"]
    assert adjusts and all(e["off_deg"] > 5.0 for e in adjusts)
    for gid, (_e_m, e_deg) in _errors(op, world, "tower").items():
        assert e_deg < 3.0, (gid, e_deg)
    op0, world0, _ = _run("tower", SyntheticParams(noise_scale=0.0, tremor_scale=0.0, max_release_adjustments=0),
                          held_tilt_deg=8.0)
    assert not [e for e in op0.events if e["event"] == "adjust"]
    assert max(d for _, d in _errors(op0, world0, "tower").values()) > 5.0


def test_lowers_the_hand_when_the_held_block_is_seen_above_its_spot():
    """The robot keeps a held block 3 cm above the hand's command: the person sees the gap
    under it before letting go and moves the hand down, so the block is not dropped."""
    op, world, outs = _run("tower", EXACT, held_lift_m=0.03)
    assert outs[-1].done
    gaps = [e["gap_m"] for e in op.events if e["event"] == "adjust"]
    assert gaps and all(g > 0.015 for g in gaps)
    assert max(world.drops) < 0.01, world.drops
    op0, world0, _ = _run("tower", SyntheticParams(noise_scale=0.0, tremor_scale=0.0, release_gap_m=0.0),
                          held_lift_m=0.03)
    assert not [e for e in op0.events if e["event"] == "adjust"]
    assert min(world0.drops) > 0.02, world0.drops  # without the look, every block falls the 3 cm


def test_does_not_press_down_a_block_seen_late_while_it_still_comes_down():
    """The arm lags the hand by 4 ticks and the person sees the blocks 4 ticks late: at the
    end of the place move the held block is seen above its spot while it is still coming
    down. A gap is only judged on a block at rest, so the hand is not pushed down after it
    (judged on the stale view it went 2-4 cm too low and pressed the block into its support)."""
    op, world, outs = _run("tower", EXACT, lag_ticks=4, seen_lag_ticks=4)
    assert outs[-1].done
    assert not [e for e in op.events if e["event"] == "adjust" and e.get("gap_m", 0.0) > 0.015]
    assert min(world.drops) > -0.005, world.drops  # no block let go pressed below its rest


def test_hands_a_block_the_arm_cannot_reach_to_the_other_hand():
    """tuningfork-ly M1/M3 seed 2: the right arm could not reach a prong lying far on the
    left; the person tried four times, gave the step up and left the fork unfinished. They
    now see the gripper stay far from their hand and give the block to the left hand."""
    kw = dict(world_seed=1, reach_x={"right": 0.0}, max_ticks=20 * 300)
    op, world, outs = _run("tuningfork-ly", EXACT, **kw)
    kinds = [e["event"] for e in op.events]
    over = [e for e in op.events if e["event"] == "hand_over"]
    assert len(over) == 1 and over[0]["hand"] == "right" and over[0]["to"] == "left"
    assert over[0]["gap_m"] >= EXACT.handover_gap_m
    assert "give_up_step" not in kinds and outs[-1].done
    for gid, (e_m, e_deg) in _errors(op, world, "tuningfork-ly").items():
        assert e_m < 0.005 and e_deg < 2.0, (gid, e_m, e_deg)
    # the same person who never hands over gives the step up
    op, _, outs = _run("tuningfork-ly", SyntheticParams(noise_scale=0.0, tremor_scale=0.0, handover_gap_m=0.0), **kw)
    kinds = [e["event"] for e in op.events]
    assert "hand_over" not in kinds and "give_up_step" in kinds
    assert sum(v is not None for v in op.assignment.values()) < 4


def test_does_not_drop_a_block_the_arm_holds_up_far_above_its_spot():
    """arch M1 seed 6: the right arm, holding the lintel while it waited, reached across the
    midline; the left arm was held 30 cm above the leg's spot and the person, after their two
    corrections, let go there: the leg fell and lay flat. They now lift the block, have the
    other hand move aside and place it again."""
    kw = dict(held_floor_m=0.20, held_floor_ticks=(100, 400))
    op, world, outs = _run("tower", EXACT, **kw)
    held = [e for e in op.events if e["event"] == "held_up"]
    assert held and held[0]["gap_m"] > EXACT.release_max_gap_m
    assert outs[-1].done and max(world.drops) < 0.01, world.drops
    # the same person who lets go after the corrections drops the block from the floor height
    op0, world0, _ = _run("tower", SyntheticParams(noise_scale=0.0, tremor_scale=0.0, max_place_tries=0), **kw)
    assert not [e for e in op0.events if e["event"] == "held_up"]
    assert max(world0.drops) > 0.05, world0.drops


def test_a_waiting_hand_across_the_midline_is_in_the_way():
    """A hand that waits with its block on the other arm's half of the table keeps that arm
    from its work (arch M1 seed 6), as one near the assembly does."""
    ctx = _ctx("arch")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(EXACT)
    op.reset(ctx, world.state())
    right = op._hands["right"]
    right.p = np.array([0.30, 0.30, 0.25])
    assert not op._in_the_way(right)
    right.p = np.array([-0.36, 0.43, 0.12])
    assert op._in_the_way(right)
    left = op._hands["left"]
    left.p = np.array([-0.30, 0.30, 0.25])
    assert not op._in_the_way(left)


class SurfaceHoldWorld(FakeWorld):
    """Align with Surface, as the snap behaviors do it: after a grasp the EE keeps the block on
    its plane until the hand is lifted ``unsnap_m`` above where it grasped, then it follows
    again. ``report`` False hides the support state (a robot that just lags behind)."""

    def __init__(self, *args, unsnap_m: float = 0.07, report: bool = True, **kwargs):
        super().__init__(*args, **kwargs)
        self.unsnap_m = unsnap_m
        self.report = report
        self.hold_z: dict[str, float | None] = {h: None for h in HANDS}
        self.grasp_tick: dict[str, int] = {}
        self.unsnap_tick: dict[str, int] = {}

    def state(self) -> WorldState:
        ws = super().state()
        if self.report:
            ws.behaviors = {h: {"state": "align_with_surface" if self.hold_z[h] is not None else "free"}
                            for h in HANDS}
        return ws

    def step(self, out, retarget: Retarget) -> None:
        was = dict(self.grasped)
        super().step(out, retarget)
        for h in HANDS:
            if self.grasped[h] is not None and was[h] is None and h not in self.grasp_tick:
                self.hold_z[h] = float(self.ee[h].p[2])
                self.grasp_tick[h] = self.tick
            z0 = self.hold_z[h]
            if z0 is None:
                continue
            if self.grasped[h] is None or float(retarget.hand_to_ee(out.hands[h].pose).p[2]) - z0 > self.unsnap_m:
                self.hold_z[h] = None
                self.unsnap_tick[h] = self.tick
                continue
            e = self.ee[h]
            self.ee[h] = Pose((e.p[0], e.p[1], z0), e.quaternion)
            self.blocks[self.grasped[h]] = self.ee[h].compose(self.offset[h])


def test_person_lifts_out_of_align_with_surface_without_waiting():
    """A gripper the support holds on the plane (Align with Surface) is not a lagging robot: the
    person lifts on past delta2 at once. The same hold without the support state is waited for
    (up to max_lag_wait_s), so the test tells the two apart."""
    params = SyntheticParams(noise_scale=0.0, tremor_scale=0.0, lag_tol_m=0.05, max_lag_wait_s=2.0)
    out = {}
    for report in (True, False):
        _op, world, _outs = _run("tower", params, max_ticks=20 * 30, stop_when_done=False,
                                 world_cls=SurfaceHoldWorld, report=report)
        hand = min(world.grasp_tick, key=world.grasp_tick.get)
        assert hand in world.unsnap_tick, report
        out[report] = (world.unsnap_tick[hand] - world.grasp_tick[hand]) * world.dt
    assert out[True] < 1.5, out
    assert out[False] > out[True] + 1.0, out


_CLASS_POSES = {  # orientation class -> (block rotation, centre height) on the table
    "lie": (np.eye(3), HALF[2]),
    "stand": (np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), HALF[0]),
    "side-lie": (np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), HALF[1]),
}
_K_PLACE = {"stand": 0, "side-lie": 1, "lie": 2}


def _palm_low(r: np.ndarray, p: np.ndarray) -> float:
    """Lowest point of a gripper hand 6 cm behind the fingertip centre, 3 cm half-thick across
    the fingers' plane (EE x), at EE pose (r, p)."""
    palm = p - r[:, 2] * 0.06
    return float(palm[2]) - abs(float(r[2, 0])) * 0.03


@pytest.mark.parametrize("now", ["lie", "stand", "side-lie"])
@pytest.mark.parametrize("goal", ["lie", "stand", "side-lie"])
def test_grasps_keep_the_hand_out_of_the_table(now, goal):
    """frame M1 seeds 10 and 15: a block knocked onto its side was stood up and then taken at
    its upper end, top-down, to be laid flat again: at the place the hand would have been on
    its side at the end of the lying block, 1.5 cm above the table. The arm could not get
    there (held 5-8 cm up, the block 15-25 deg off); the person adjusted, lifted, retried for
    ~90 s and knocked the frame apart. A person takes a standing block from the side and lays
    it down with the hand pointing down; no planned grasp puts the hand into the table."""
    ctx = _ctx("frame")
    world = FakeWorld(ctx.task.n_blocks)
    op = SyntheticOperator(EXACT)
    op.reset(ctx, world.state())
    r_now, z_now = _CLASS_POSES[now]
    r_goal, z_goal = _CLASS_POSES[goal]
    block = Pose.from_matrix(r_now, np.array([0.10, 0.45, z_now]))
    target = Pose.from_matrix(r_goal, np.array([-0.05, 0.60, z_goal]))
    plan = op._plan_grasp("right", block, _K_PLACE[goal], target)
    assert plan is not None
    grasp, tgt = plan
    ee_pick = block.compose(grasp.offset)
    ee_place = Pose.from_matrix(tgt.rotation @ grasp.sym, tgt.p).compose(grasp.offset)
    assert _palm_low(ee_pick.rotation, ee_pick.p) >= -1e-9, "hand in the table at the pick"
    assert _palm_low(ee_place.rotation, ee_place.p) >= -1e-9, "hand in the table at the place"
    if now == "stand" and goal in ("lie", "side-lie"):
        assert ee_place.rotation[2, 2] < -0.9, "a standing block is laid down with the hand pointing down"
        assert abs(ee_pick.rotation[2, 2]) < 0.1, "... so it is taken from the side"
        pre = op._pre_grasp(ee_pick)
        assert abs(pre[2] - ee_pick.p[2]) < 1e-6, "... and the fingers come in level, not down along the block"
    elif now == goal:
        assert ee_pick.rotation[2, 2] < -0.9, "a block that keeps its orientation is taken from above"


def test_pick_clearance_cost_takes_a_block_at_the_end_away_from_its_neighbour():
    """horse M3 seed 0 (the main job): the right hand came down on the tail, knocked a little
    out of place beside the standing neck, to put it back; its hand struck the neck (26 N) and
    threw it 24 cm. With ``pick_clearance_cost`` (opt-in) the grasp is chosen with the blocks
    beside the pick in view too, as ``finger_clearance_cost`` does at the place: of the two
    end grasps of a block to be stood up, the one away from the neighbour."""
    ctx = _ctx("frame")
    world = FakeWorld(ctx.task.n_blocks)
    r_lie, z_lie = _CLASS_POSES["lie"]
    r_stand, z_stand = _CLASS_POSES["stand"]
    block = Pose.from_matrix(r_lie, np.array([0.10, 0.45, z_lie]))
    target = Pose.from_matrix(r_stand, np.array([-0.30, 0.90, z_stand]))  # far: nothing crowds the place

    def plan(weight: float, neighbours: dict) -> tuple[float, float]:
        op = SyntheticOperator(SyntheticParams(noise_scale=0.0, tremor_scale=0.0, pick_clearance_cost=weight))
        op.reset(ctx, world.state())
        op._blocks = {"moving": block, **neighbours}
        grasp, _tgt = op._plan_grasp("right", block, _K_PLACE["stand"], target, moving="moving")
        ee = block.compose(grasp.offset)
        return float(grasp.offset.p[0]), op._crowding(ee.rotation, ee.p, list(neighbours.values()))

    end0, _ = plan(0.0, {})
    assert abs(end0) > 0.02, "an end grasp (to stand the block up)"
    # a block lying alongside, 1 cm off, beside the end the grasp takes (where a finger comes down)
    side = math.copysign(1.0, end0)
    beside = {"n": Pose.from_matrix(r_lie, np.array([0.10 + side * (HALF[0] + 0.02), 0.45 + 2 * HALF[1] + 0.01, z_lie]))}
    end_off, crowd_off = plan(0.0, beside)
    end_on, crowd_on = plan(1.0, beside)
    assert end_off == end0 and crowd_off > 0.3, "off (the default): the same end, crowded"
    assert math.copysign(1.0, end_on) == -side and crowd_on < crowd_off, "on: the other end, clear of it"


def test_a_waiting_hand_near_where_the_other_hand_reaches_is_in_the_way():
    """pyramid M1 seed 10: the right hand waited holding the cross at the front of the table,
    on the midline, while the left reached for a base block just behind it; the arms met, the
    left gripper never got down, and after four tries the block was abandoned. A waiting hand
    near where the other hand works now moves aside, as one near the assembly does."""
    ctx = _ctx("pyramid")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(EXACT)
    op.reset(ctx, world.state())
    right, left = op._hands["right"], op._hands["left"]
    right.p = np.array([0.015, 0.333, 0.115])
    left.grasp_pose = Pose((-0.013, 0.474, 0.017))
    left.phase = "home"
    assert not op._in_the_way(right)  # nothing else makes it in the way here
    for phase in ("reach", "descend", "close"):
        left.phase = phase
        assert op._in_the_way(right), phase
    left.grasp_pose = Pose((-0.30, 0.45, 0.017))  # reaching far from it: not in the way
    assert not op._in_the_way(right)


def test_a_failed_grasp_far_from_the_gripper_moves_the_waiting_hand_aside():
    """After a grasp that failed with the gripper still far from the hand (clear_way_gap_m),
    the person has the other hand, which waits holding a block, move out of the way."""
    ctx = _ctx("pyramid")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(EXACT)
    op.reset(ctx, world.state())
    left, right = op._hands["left"], op._hands["right"]
    left.step = op._steps[0]
    left.step.block = sorted(op._blocks)[0]
    right.phase, right.aside = "hover", False
    right.p = np.array([0.015, 0.333, 0.115])
    left.p = np.array([-0.013, 0.474, 0.017])
    op._ee["left"] = Pose((-0.03, 0.50, 0.08))  # the gripper stayed 7 cm off (no hand-over: under 10 cm)
    op._retry(left, 10.0, "grasp_failed")
    assert right.aside and [e for e in op.events if e["event"] == "clear_way"]
    assert np.allclose(right.seg.p1[:2], right.home[:2])
    # with the gripper where the hand is, the other hand stays
    right.aside = False
    op._ee["left"] = Pose(tuple(left.p))
    n = len([e for e in op.events if e["event"] == "clear_way"])
    op._retry(left, 12.0, "grasp_failed")
    assert not right.aside and len([e for e in op.events if e["event"] == "clear_way"]) == n


class PlaneSnapWorld(FakeWorld):
    """A plane snap as the snap behaviors give it, but one that sets every block after the first
    down ``shift_m`` off along +y: once a held block's bottom is within 4 cm of the table the EE
    is driven there (the block resting on the table) and the support reports the snap done,
    until the hand is lifted 5 cm above where it engaged (the override; no new snap for that
    carry)."""

    def __init__(self, *args, shift_m: float = 0.03, **kwargs):
        super().__init__(*args, **kwargs)
        self.shift_m = shift_m
        self.snap: dict[str, tuple[Pose, float] | None] = {h: None for h in HANDS}
        self.overridden: dict[str, bool] = {h: False for h in HANDS}
        self.placed = 0

    def state(self) -> WorldState:
        ws = super().state()
        ws.behaviors = {h: ({"state": "snap_to_surface", "snap_done": True, "highlight_plane": True}
                            if self.snap[h] is not None else {"state": "approach_surface"
                                                               if self.grasped[h] else "free"}) for h in HANDS}
        return ws

    def step(self, out, retarget: Retarget) -> None:
        held = dict(self.grasped)
        super().step(out, retarget)
        for h in HANDS:
            if held[h] is not None and self.grasped[h] is None:  # let go
                self.snap[h], self.overridden[h] = None, False
                self.placed += 1
                continue
            name = self.grasped[h]
            if name is None:
                continue
            hand_z = float(retarget.hand_to_ee(out.hands[h].pose).p[2])
            if self.snap[h] is not None:
                ee, z0 = self.snap[h]
                if hand_z - z0 > 0.05:
                    self.snap[h], self.overridden[h] = None, True
                else:
                    self.ee[h] = ee
                    self.blocks[name] = ee.compose(self.offset[h])
                continue
            block = self.blocks[name]
            if self.placed >= 1 and not self.overridden[h] and block.p[2] - HALF[2] < 0.04:
                rest = Pose((block.p[0], block.p[1] + self.shift_m, HALF[2]), block.quaternion)
                ee = rest.compose(self.offset[h].inverse())
                self.snap[h] = (ee, hand_z)
                self.ee[h] = ee
                self.blocks[name] = rest


def test_with_snap_check_the_person_lifts_out_of_a_plane_snap_that_set_the_block_down_off():
    """snap_check: a plane snap sets blocks down 3 cm beside where the person means them. The
    person sees it before letting go, lifts out of the snap and places the block themselves.
    Without the check they let go where the snap put it."""
    errs = {}
    for check in (True, False):
        op, world, outs = _run("snake", SyntheticParams(noise_scale=0.0, tremor_scale=0.0, snap_check=check),
                               world_cls=PlaneSnapWorld)
        assert outs[-1].done
        rejected = [e for e in op.events if e["event"] == "snap_rejected"]
        assert bool(rejected) == check
        assert all(abs(e["off_m"] - 0.03) < 0.005 for e in rejected)
        errs[check] = max(e_m for e_m, _ in _errors(op, world, "snake").values())
    assert errs[True] < 0.01 and errs[False] > 0.025, errs


def test_sym_angle_is_the_smallest_angle_over_the_box_symmetries_bit_for_bit():
    # _sym_angle takes one 3x3 product instead of one per symmetry; it must give the very same
    # float as the plain definition (sessions are compared byte for byte).
    from subta_operators.synthetic import _SYMS, _rot_angle, _sym_angle

    rng = np.random.default_rng(5)
    for i in range(3000):
        q1 = rng.normal(size=4)
        q2 = q1 + rng.normal(size=4) * 10.0 ** rng.uniform(-8, 0) if i % 3 else rng.normal(size=4)
        a = Pose((0.0, 0.0, 0.0), tuple(q1 / np.linalg.norm(q1))).rotation
        b = Pose((0.0, 0.0, 0.0), tuple(q2 / np.linalg.norm(q2))).rotation
        assert _sym_angle(a, b) == min(_rot_angle(a @ s, b) for s in _SYMS)
    # a half turn about z is one of the symmetries: no angle left
    r = Pose((0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0)).rotation
    assert _sym_angle(np.eye(3), r) == pytest.approx(0.0, abs=1e-7)
    assert math.degrees(_sym_angle(np.eye(3), Pose((0, 0, 0), tuple(quat_from_rpy(0, 0, 0.3))).rotation)) \
        == pytest.approx(math.degrees(0.3))


def _boxes_overlap(a: Pose, b: Pose, shrink_m: float) -> bool:
    """Whether two blocks' boxes, each shrunk by ``shrink_m`` on every side, intersect
    (separating-axis test over the 15 axes of two boxes)."""
    ha, hb = HALF - shrink_m, HALF - shrink_m
    ra, rb = a.rotation, b.rotation
    d = b.p - a.p
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    for ax in axes:
        n = float(np.linalg.norm(ax))
        if n < 1e-9:
            continue
        ax = ax / n
        reach = float(np.abs(ra.T @ ax) @ ha + np.abs(rb.T @ ax) @ hb)
        if abs(float(d @ ax)) > reach:
            return False
    return True


@pytest.mark.parametrize("rise", [True, False])
def test_a_carried_block_is_raised_before_it_crosses_to_the_structure(rise):
    """horse M3 seed 0 (the main job), 31.5-32 s: the tail was lifted 10 cm and carried on one
    straight line up to above its place on the body. Its far end swept through the body's
    upper edge and knocked the body off the legs. With `travel_rise_first` the person raises
    the block to the transport height first, then carries it across: in a world without
    collisions no carried block ever passes through another block (3 mm of give allowed). The
    straight line does, which shows the check can fail."""
    params = SyntheticParams(noise_scale=0.0, tremor_scale=0.0, travel_rise_first=rise)
    ctx = _ctx("horse")
    world = FakeWorld(ctx.task.n_blocks + 2)
    op = SyntheticOperator(params)
    op.reset(ctx, world.state())
    through = 0
    done = False
    for _ in range(20 * 240):
        out = op.act(world.state())
        world.step(out, ctx.retarget)
        for h in HANDS:
            held = world.grasped[h]
            if held is None:
                continue
            through += sum(_boxes_overlap(world.blocks[held], bp, 0.003)
                           for name, bp in world.blocks.items() if name != held)
        if out.done:
            done = True
            break
    assert done
    errs = _errors(op, world, "horse")
    assert max(e for e, _ in errs.values()) < 0.005
    if rise:
        assert through == 0
    else:
        assert through > 0
