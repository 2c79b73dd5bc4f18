"""The pybullet robot backend: reaching, safety limits, real-contact grasping, determinism."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pybullet")

from subta.contracts import DeviceNotConnectedError, RobotCommand, SessionContext  # noqa: E402
from subta.geometry import Pose, quat_angle_deg, quat_from_matrix  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402
from subta_sim.params import PybulletParams  # noqa: E402
from subta_sim.robot import ARM_JOINTS, EE_LINK, PybulletRobot  # noqa: E402

RATE_HZ = 20.0
DT = 1.0 / RATE_HZ
TOP_DOWN = (1.0, 0.0, 0.0, 0.0)  # 180 deg about x: EE z = world -z


@pytest.fixture(scope="module")
def task():
    return TaskLibrary().get("arch")


def _ctx(task, seed=0):
    return SessionContext(task=task, mode="m1", seed=seed, rate_hz=RATE_HZ, retarget=None)


@pytest.fixture
def robot(task):
    r = PybulletRobot(PybulletParams())
    r.connect(_ctx(task))
    yield r
    r.close()


def _at_random_orientation(rng, pos) -> Pose:
    """``pos`` at a uniformly random orientation (the next four normals of ``rng``)."""
    q = rng.normal(size=4)
    return Pose(tuple(pos), tuple(q / np.linalg.norm(q)))


def _hold(robot, targets, closed, seconds):
    obs = None
    for _ in range(int(round(seconds * RATE_HZ))):
        robot.command(RobotCommand(ee_target=targets, gripper_closed=closed))
        robot.step(DT)
    obs = robot.observe()
    return obs


def _top_down_across(block: Pose, ee: Pose) -> tuple[float, float, float, float]:
    """Top-down EE orientation with its y (finger) axis across the block's width, nearest ``ee``."""
    by = block.rotation[:, 1]
    y = np.array([by[0], by[1], 0.0])
    y /= np.linalg.norm(y)
    if float(np.dot(y, ee.rotation[:, 1])) < 0:
        y = -y
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    return tuple(float(v) for v in quat_from_matrix(np.column_stack([x, y, z])))  # type: ignore[return-value]


def test_import_is_light():
    code = "import sys, subta_sim; import subta_sim.params; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_params_forbid_extra_and_describe_fields():
    with pytest.raises(ValueError):
        PybulletParams(not_a_field=1)
    assert all(f.description for f in PybulletParams.model_fields.values())


def test_not_connected_raises(task):
    r = PybulletRobot(PybulletParams())
    with pytest.raises(DeviceNotConnectedError):
        r.observe()
    with pytest.raises(DeviceNotConnectedError):
        r.step(DT)
    r.connect(_ctx(task))
    r.close()
    with pytest.raises(DeviceNotConnectedError):
        r.command(RobotCommand(ee_target={}, gripper_closed={}))


def test_ee_frame_convention(robot):
    """EE y is the finger axis, z points from the hand toward the fingertips."""
    import pybullet as p

    obs = robot.observe()
    for hand in ("left", "right"):
        arm = robot._arms[hand]
        ee = obs.ee[hand]
        lf = np.array(p.getLinkState(arm.body, 9, physicsClientId=robot._cid)[4])
        rf = np.array(p.getLinkState(arm.body, 10, physicsClientId=robot._cid)[4])
        hand_p = np.array(p.getLinkState(arm.body, 8, physicsClientId=robot._cid)[4])
        axis = (lf - rf) / np.linalg.norm(lf - rf)
        assert abs(float(np.dot(axis, ee.rotation[:, 1]))) > 0.99
        approach = (ee.p - hand_p) / np.linalg.norm(ee.p - hand_p)
        assert float(np.dot(approach, ee.rotation[:, 2])) > 0.99
        # The home posture is top-down.
        assert float(ee.rotation[2, 2]) < -0.99


def test_reaching_both_arms(robot):
    targets = {
        "left": Pose((-0.20, 0.45, 0.15), TOP_DOWN),
        "right": Pose((0.25, 0.40, 0.10), (0.9238795, 0.3826834, 0.0, 0.0)),  # top-down, rotated 45 deg
    }
    obs = _hold(robot, targets, {"left": False, "right": False}, 2.0)
    for hand, tgt in targets.items():
        err = float(np.linalg.norm(obs.ee[hand].p - tgt.p))
        ang = quat_angle_deg(obs.ee[hand].q, tgt.q)
        assert err < 0.01, (hand, err)
        assert ang < 5.0, (hand, ang)
        assert obs.gripper_width_m[hand] == pytest.approx(0.08, abs=0.003)
        assert len(obs.joints[hand]) == 7


@pytest.mark.parametrize("ik_solver", ["dls", "native"])
def test_safety_limits_hold_under_wild_targets(task, ik_solver):
    prm = PybulletParams(ik_solver=ik_solver)
    robot = PybulletRobot(prm)
    robot.connect(_ctx(task, seed=3))
    rng = np.random.default_rng(12345)
    lo_ws, hi_ws = np.array(prm.workspace_min_m), np.array(prm.workspace_max_m)
    limits = {h: robot.joint_limits(h) for h in ("left", "right")}
    prev = robot.observe()
    max_speed = 0.0
    try:
        for tick in range(300):
            targets = {}
            for hand in ("left", "right"):
                kind = rng.integers(4)
                if kind == 0:  # far outside the workspace
                    pos = rng.uniform(-5.0, 5.0, 3)
                elif kind == 1:  # a jump of metres from the current EE
                    pos = prev.ee[hand].p + rng.normal(0.0, 2.0, 3)
                else:  # somewhere in or near the workspace
                    pos = rng.uniform(lo_ws - 0.2, hi_ws + 0.2)
                targets[hand] = _at_random_orientation(rng, pos)
            closed = {h: bool(rng.integers(2)) for h in ("left", "right")}
            robot.command(RobotCommand(ee_target=targets, gripper_closed=closed))
            robot.step(DT)
            obs = robot.observe()
            for hand in ("left", "right"):
                speed = float(np.linalg.norm(obs.ee[hand].p - prev.ee[hand].p)) / DT
                max_speed = max(max_speed, speed)
                assert speed <= prm.max_ee_speed_m_s * 1.05 + 0.02, (tick, hand, speed)
                lo, hi = limits[hand]
                q = np.array(obs.joints[hand])
                assert np.all(q >= lo - 1e-3) and np.all(q <= hi + 1e-3), (tick, hand, q)
                p = obs.ee[hand].p
                assert np.all(p >= lo_ws - 0.02) and np.all(p <= hi_ws + 0.02), (tick, hand, p)
            prev = obs
        counts = robot.safety_counts
        assert counts["workspace"] > 0 and counts["ee_speed"] > 0
        assert max_speed > 0.2  # the arms really moved
    finally:
        robot.close()


@pytest.mark.parametrize(("sleeping", "rigid"), [(False, False), (True, False), (True, True)])
def test_grasp_lift_and_release(task, sleeping, rigid):
    """With ``block_sleeping`` the resting blocks fall asleep (their velocity is exactly zero)
    and the fingers' touch wakes the one they grasp. The same with the blocks, table and floor
    as rigid bodies (``rigid_blocks``) or as multibodies without links."""
    robot = PybulletRobot(PybulletParams(block_sleeping=sleeping, rigid_blocks=rigid))
    obs = robot.connect(_ctx(task, seed=0))
    try:
        # The block nearest the right arm's base.
        base = np.array(robot.params.right_base_m)
        name = min(obs.blocks, key=lambda n: float(np.linalg.norm(obs.blocks[n].p[:2] - base[:2])))
        block = obs.blocks[name]
        q = _top_down_across(block, obs.ee["right"])
        bx, by, bz = block.position
        left = {"left": obs.ee["left"]}
        def tgt(z):
            return {**left, "right": Pose((bx, by, z), q)}

        open_ = {"left": False, "right": False}
        shut = {"left": False, "right": True}
        obs = _hold(robot, tgt(0.12), open_, 2.0)
        assert float(np.linalg.norm(obs.ee["right"].p - np.array([bx, by, 0.12]))) < 0.01
        obs = _hold(robot, tgt(bz + 0.002), open_, 1.5)
        assert obs.grasped["right"] is None
        still = [robot._p.getBaseVelocity(bid, physicsClientId=robot._cid) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                 for n, bid in robot._blocks.items() if n != name]
        assert all(still) if sleeping else not any(still)
        obs = _hold(robot, tgt(bz + 0.002), shut, 1.0)
        assert obs.grasped["right"] == name
        assert 0.04 < obs.gripper_width_m["right"] < 0.06  # fingers stopped on the 5 cm width
        obs = _hold(robot, tgt(bz + 0.10), shut, 1.5)
        assert obs.grasped["right"] == name
        assert obs.blocks[name].p[2] > bz + 0.08
        assert float(np.linalg.norm(obs.blocks[name].p[:2] - np.array([bx, by]))) < 0.02
        obs = _hold(robot, tgt(bz + 0.10), open_, 1.0)
        assert obs.grasped["right"] is None
        assert obs.blocks[name].p[2] < bz + 0.01  # fell back to the table
    finally:
        robot.close()


def test_closing_in_air_attaches_nothing(robot):
    obs = robot.observe()
    targets = {h: obs.ee[h] for h in ("left", "right")}
    obs = _hold(robot, targets, {"left": True, "right": True}, 1.5)
    assert obs.grasped == {"left": None, "right": None}
    assert all(a.constraint is None for a in robot._arms.values())
    assert obs.gripper_width_m["left"] < 0.005


def test_initial_blocks_deterministic_and_valid(task):
    def blocks(seed):
        r = PybulletRobot(PybulletParams())
        try:
            return r.connect(_ctx(task, seed)).blocks
        finally:
            r.close()

    a, b, c = blocks(7), blocks(7), blocks(8)
    assert sorted(a) == [f"b{i}" for i in range(task.n_blocks)]
    for n in a:
        assert a[n].position == b[n].position and a[n].quaternion == b[n].quaternion
    assert any(float(np.linalg.norm(a[n].p - c[n].p)) > 1e-3 for n in a)
    prm = PybulletParams()
    names = list(a)
    for i, n in enumerate(names):
        pose = a[n]
        assert pose.p[2] == pytest.approx(task.size_m[2] / 2, abs=1e-6)
        assert abs(float(pose.rotation[2, 2])) > 0.9999  # lying flat
        assert prm.block_x_range_m[0] <= pose.p[0] <= prm.block_x_range_m[1]
        assert prm.block_y_range_m[0] <= pose.p[1] <= prm.block_y_range_m[1]
        for m in names[i + 1:]:
            assert float(np.linalg.norm(pose.p - a[m].p)) >= prm.block_min_center_distance_m
        assert math.hypot(pose.p[0] - prm.assembly_center_m[0], pose.p[1] - prm.assembly_center_m[1]) > 0.12


def test_two_robots_coexist_and_render(task):
    r1, r2 = PybulletRobot(PybulletParams()), PybulletRobot(PybulletParams())
    try:
        o1 = r1.connect(_ctx(task, 1))
        o2 = r2.connect(_ctx(task, 2))
        r1.step(0.1)
        assert r1._cid != r2._cid
        assert r2.observe().blocks["b0"].position == o2.blocks["b0"].position
        assert set(o1.blocks) == set(o2.blocks)
        img = r1.render(96, 64)
        assert img.shape == (64, 96, 3) and img.dtype == np.uint8
        assert img.std() > 1.0
    finally:
        r1.close()
        r2.close()


def _yawed_top_down(yaw_deg: float) -> tuple[float, float, float, float]:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return tuple(float(v) for v in quat_from_matrix(rz @ np.diag([1.0, -1.0, -1.0])))


@pytest.mark.parametrize(("closed", "ik_solver"), [(False, "dls"), (True, "dls"), (False, "native"), (True, "native")])
def test_wrist_twin_only_with_open_gripper(task, closed, ik_solver):
    """Past the last joint's limit the open gripper is driven as its 180-degree twin; a closed
    gripper is not (a held block would swing to the other side of the approach axis). With
    ``ik_solver: native`` the check runs on the Panda's own kinematics (``_free_ik``)."""
    r = PybulletRobot(PybulletParams(ik_solver=ik_solver))
    r.connect(_ctx(task))
    try:
        obs = r.observe()
        start = np.asarray(obs.ee["right"].p)
        _hold(r, {"right": Pose(tuple(start), _yawed_top_down(0.0))}, {"right": closed}, 1.0)
        for yaw in np.linspace(0.0, -170.0, 35):
            _hold(r, {"right": Pose(tuple(start), _yawed_top_down(float(yaw)))}, {"right": closed}, 0.1)
        obs = _hold(r, {"right": Pose(tuple(start), _yawed_top_down(-170.0))}, {"right": closed}, 1.5)
        arm = r._arms["right"]
        assert arm.flipped is (not closed)
        lo, hi = r.joint_limits("right")
        q = np.asarray(obs.joints["right"])
        assert np.all(q >= lo - 1e-3) and np.all(q <= hi + 1e-3)
        if not closed:  # the twin reaches the commanded pose, reported in the commanded representative
            assert quat_angle_deg(np.asarray(obs.ee["right"].q), np.asarray(_yawed_top_down(-170.0))) < 5.0
    finally:
        r.close()


def _sweep_past_the_wrist_limit(r, start):
    for yaw in np.linspace(0.0, -170.0, 35):
        _hold(r, {"right": Pose(tuple(start), _yawed_top_down(float(yaw)))}, {"right": False}, 0.1)
    _hold(r, {"right": Pose(tuple(start), _yawed_top_down(-170.0))}, {"right": False}, 1.0)


def _just_let_go_under_the_fingers(r, task):
    """Open gripper at the start pose with b0 held still just under the fingertips, as if the
    gripper had just opened on it."""
    p, cid = r._p, r._cid
    start = np.asarray(r.observe().ee["right"].p)
    _hold(r, {"right": Pose(tuple(start), _yawed_top_down(0.0))}, {"right": False}, 1.0)
    bid = r._blocks["b0"]
    p.changeDynamics(bid, -1, mass=0.0, physicsClientId=cid)  # stays where it is put
    ee = np.asarray(r.observe().ee["right"].p)
    half_z = task.size_m[2] / 2
    p.resetBasePositionAndOrientation(bid, [float(ee[0]), float(ee[1]), float(ee[2]) - 0.025 - half_z],
                                      [0, 0, 0, 1], physicsClientId=cid)
    r._arms["right"].released = "b0"
    r._arms["right"].released_at = r.sim_time_s
    return start, ee, bid


def test_wrist_does_not_turn_while_the_open_fingers_are_around_the_block_just_let_go(task):
    """The sweep past the last joint's limit with the gripper just opened on a block (held
    still just under the fingertips): the wrist keeps its orientation while the fingers are
    within flip_release_clearance_m of it, so they do not swing through the block; once the
    block is away, it turns. (The fingertips start 2 cm above the block; the clearance is set
    wide, because held at the joint limit the arm drifts a few cm off the commanded position.)"""
    r = PybulletRobot(PybulletParams(flip_release_clearance_m=0.15, flip_release_hold_s=60.0))
    r.connect(_ctx(task))
    try:
        start, ee, bid = _just_let_go_under_the_fingers(r, task)
        arm = r._arms["right"]
        _sweep_past_the_wrist_limit(r, start)
        assert arm.flipped is False
        assert r.safety_counts.get("wrist_flip_held", 0) > 0
        r._p.resetBasePositionAndOrientation(bid, [float(ee[0]), float(ee[1]) + 0.5, task.size_m[2] / 2],
                                             [0, 0, 0, 1], physicsClientId=r._cid)
        _hold(r, {"right": Pose(tuple(start), _yawed_top_down(0.0))}, {"right": False}, 1.5)
        assert arm.released is None  # the fingers are clear of it: forgotten
        _sweep_past_the_wrist_limit(r, start)
        assert arm.flipped is True
    finally:
        r.close()


def test_the_wrist_turns_after_flip_release_hold_s_though_the_fingers_are_still_near(task):
    r = PybulletRobot(PybulletParams(flip_release_clearance_m=0.15, flip_release_hold_s=0.5))
    r.connect(_ctx(task))
    try:
        start, _ee, _bid = _just_let_go_under_the_fingers(r, task)
        _sweep_past_the_wrist_limit(r, start)
        assert r._arms["right"].flipped is True
        assert r._arms["right"].released is None
    finally:
        r.close()


def test_the_floor_collides_with_blocks_but_not_with_the_arms(robot):
    """The floor under the table (for blocks pushed off it) is not collision-tested against the
    arms, which cannot reach it: raised through the arms and a block, it touches only the block."""
    p, cid = robot._p, robot._cid
    bid = robot._blocks["b0"]
    p.resetBasePositionAndOrientation(robot._floor, [0.0, 0.0, 0.3], [0, 0, 0, 1], physicsClientId=cid)
    p.resetBasePositionAndOrientation(bid, [0.0, 0.5, 0.3], [0, 0, 0, 1], physicsClientId=cid)
    p.performCollisionDetection(physicsClientId=cid)
    touching = {c[2] for c in p.getContactPoints(bodyA=robot._floor, physicsClientId=cid)}
    assert bid in touching
    assert not touching & {a.body for a in robot._arms.values()}
    # the arms do reach through it: their links are within 1 mm of the plane (closest points
    # ignore the filter)
    for arm in robot._arms.values():
        assert p.getClosestPoints(robot._floor, arm.body, 0.001, physicsClientId=cid)


def _wound_wrist_error(params: PybulletParams, task, counts: dict | None = None,
                       q7: list | None = None) -> tuple[float, int]:
    """Turn a closed gripper's yaw half a turn one way, then back past the start: the
    warm-started IK winds joint 7 into its limit. Returns the final orientation error; fills
    ``counts`` with the safety counts and ``q7`` with joint 7 after each step, when given."""
    r = PybulletRobot(params)
    r.connect(_ctx(task))
    try:
        pos = (0.25, 0.45, 0.15)
        top_down = np.diag([1.0, -1.0, -1.0])
        q = None
        for yaw_deg in [*range(0, 181, 10), *range(170, -121, -10), *([-120] * 6)]:
            a = math.radians(yaw_deg)
            rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
            q = tuple(quat_from_matrix(rz @ top_down))
            for _ in range(10):
                _hold(r, {"right": Pose(pos, q)}, {"right": True}, DT)
                if q7 is not None:
                    q7.append(r.observe().joints["right"][6])
        obs = r.observe()
        if counts is not None:
            counts.update(r.safety_counts)
        return quat_angle_deg(obs.ee["right"].q, q), int(r.safety_counts.get("ik_restart", 0))
    finally:
        r.close()


def test_ik_restart_unwinds_a_wrist_stuck_at_its_limit(task):
    stuck, n0 = _wound_wrist_error(PybulletParams(ik_restart_residual_m=0.0), task)
    freed, n1 = _wound_wrist_error(PybulletParams(), task)
    assert n0 == 0 and n1 >= 1
    assert stuck > 5.0, stuck  # the warm start alone stays at the limit
    assert freed < 2.0, freed


def test_with_ik_restart_unwinds_held_off_a_closed_gripper_stays_at_the_wrist_limit(task):
    counts: dict = {}
    q7: list = []
    stuck, _ = _wound_wrist_error(PybulletParams(ik_restart_unwinds_held=False), task, counts, q7)
    assert counts.get("ik_unwind_refused", 0) >= 1
    assert stuck > 5.0, stuck  # it stays at the limit, as the warm start alone does
    # ... and from the limit joint 7 never swings back by over half a turn, as the default's
    # restart does (the wrist unwinding with the block in hand).

    def unwound(q7: list) -> float:
        top = int(np.argmax(q7))
        return q7[top] - min(q7[top:])

    assert unwound(q7) < math.pi, q7
    q7_default: list = []
    _wound_wrist_error(PybulletParams(), task, None, q7_default)
    assert unwound(q7_default) > math.pi, q7_default


def _top_down_yaw(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return tuple(float(v) for v in quat_from_matrix(rz @ np.diag([1.0, -1.0, -1.0])))  # type: ignore[return-value]


@pytest.mark.parametrize("offer", [True, False])
def test_the_robot_drives_to_an_offered_equivalent_where_the_commanded_pose_needs_a_wrist_unwinding(task, offer):
    """A closed gripper turned (top down) until joint 7 is 0.04 rad from its lower limit, then
    asked for 30 deg more: the commanded pose is past the limit; the same pose half a turn round
    (a symmetric block looks the same there) is within reach the short way."""
    r = PybulletRobot(PybulletParams())
    r.connect(_ctx(task))
    try:
        pos = (0.25, 0.45, 0.15)
        for yaw in range(0, 321, 10):
            obs = _hold(r, {"right": Pose(pos, _top_down_yaw(yaw))}, {"right": True}, 0.5)
        lo, _ = r.joint_limits("right")
        assert obs.joints["right"][6] < lo[6] + 0.1
        want, alt = Pose(pos, _top_down_yaw(350)), Pose(pos, _top_down_yaw(170))
        cmd = RobotCommand(ee_target={"right": want}, gripper_closed={"right": True},
                           ee_equivalents={"right": [alt]} if offer else {})
        r.command(cmd)
        r.step(DT)
        obs = r.observe()
        q7 = [obs.joints["right"][6]]
        for _ in range(60):  # 3 s, holding what it chose
            obs = _hold(r, {"right": alt if offer else want}, {"right": True}, DT)
            q7.append(obs.joints["right"][6])
        if offer:
            assert r.observe().ee_choice == {}  # the last command offered nothing
            assert r.safety_counts.get("ee_equivalent") == 1 and r.safety_counts.get("ik_restart", 0) == 0
            assert quat_angle_deg(obs.ee["right"].q, alt.q) < 2.0
            assert max(q7) < 0.5  # the short way: about half a turn less than the unwinding
        else:
            assert r.safety_counts.get("ik_restart", 0) >= 1
            assert max(q7) > 1.5  # the wrist unwound the other way round, nearly a full turn
    finally:
        r.close()


def test_the_robot_says_which_equivalent_it_took(robot):
    pos = (0.25, 0.45, 0.15)
    _hold(robot, {"right": Pose(pos, TOP_DOWN)}, {"right": True}, 1.0)
    here = Pose(pos, TOP_DOWN)
    robot.command(RobotCommand(ee_target={"right": here}, gripper_closed={"right": True},
                               ee_equivalents={"right": [Pose(pos, _top_down_yaw(90))]}))
    assert robot.observe().ee_choice == {"right": 0}  # the commanded pose is within reach
    off = PybulletRobot(PybulletParams(ee_equivalents=False))
    off.connect(_ctx(TaskLibrary().get("arch")))
    try:
        off.command(RobotCommand(ee_target={"right": here}, gripper_closed={"right": True},
                                 ee_equivalents={"right": [Pose(pos, _top_down_yaw(90))]}))
        assert off.observe().ee_choice == {}
    finally:
        off.close()


# The right arm standing horse's back leg up in the main job (M3 horse seed 0, tick 569 of
# session 10's code): joint 6 at its upper limit, on an IK branch that reaches the pose only
# with the forearm 3.4 cm into the table.
_CYCLE_Q = (1.5271158132358649, 1.2581546451900518, -0.903424828596659, -2.0516730906747336,
            0.9079128141427715, 3.8023, 1.254866642671762)
_CYCLE_TARGET = Pose((0.06478986313895031, 0.5568026880327067, 0.12426841551356345),
                     (0.42871279708600957, 0.5751757409193614, 0.42123319498046985, -0.5549241390668631))


def _table_limit_cycle(params: PybulletParams, task) -> tuple[float, int, int]:
    """Hold the arm at that posture's target for 5 s; the EE's miss and the guard's counts."""
    r = PybulletRobot(params)
    r.connect(_ctx(task))
    try:
        arm = r._arms["right"]
        q0 = np.clip(np.asarray(_CYCLE_Q), arm.lower, arm.upper)
        for i, j in enumerate(ARM_JOINTS):
            r._p.resetJointState(arm.body, j, float(q0[i]), physicsClientId=r._cid)
        arm.q_cmd = q0.copy()
        arm.ik_seed = [*q0.tolist(), *arm.ik_seed[7:]]
        arm.target_p, arm.target_q = np.asarray(_CYCLE_TARGET.p), np.asarray(_CYCLE_TARGET.q)
        r._apply_arm(arm)
        escapes0 = r.safety_counts.get("clearance_escape", 0)
        obs = _hold(r, {"right": _CYCLE_TARGET}, {"right": True}, 5.0)
        miss = float(np.linalg.norm(np.asarray(obs.ee["right"].p) - np.asarray(_CYCLE_TARGET.p)))
        return (miss, r.safety_counts.get("clearance_escape", 0) - escapes0,
                r.safety_counts.get("ik_restart", 0) + r.safety_counts.get("ik_restart_blocked", 0))
    finally:
        r.close()


def test_an_arm_the_table_guard_holds_off_its_target_moves_over_to_the_wrist_turned_the_other_way(task):
    """The solve from the rest posture lands on a branch with joint 6 at its limit and the
    forearm in the table, as the stuck one does; from the rest posture with joint 7 turned
    half a turn it reaches the pose clear of the table, and the arm moves over to it."""
    miss, _escapes, restarts = _table_limit_cycle(PybulletParams(), task)
    assert restarts >= 1
    assert miss < 0.005, miss
    stuck, escapes, _restarts = _table_limit_cycle(PybulletParams(ik_restart_wrist_turn=False), task)
    assert stuck > 0.05, stuck  # held 7-8 cm off, the guard lifting it out again and again
    assert escapes >= 10


@pytest.mark.parametrize("guard", [0.0, 0.01])
def test_arm_block_clearance_keeps_the_hand_off_a_block_in_its_way(task, guard):
    """arm_block_clearance_m: joint moves that would drive the hand into a block the arm
    does not hold are shortened (the arms knocked blocks over in M1-M3 sessions); off (0)
    the same moves go into the block. The block it holds is no obstacle to it."""
    from subta.geometry import quat_from_rpy
    from subta_sim.robot import HAND_LINK

    robot = PybulletRobot(PybulletParams(arm_block_clearance_m=guard))
    obs = robot.connect(_ctx(task, seed=0))
    try:
        p, kc = robot._p, robot._kin_cid
        arm = robot._arms["right"]
        hand = p.getLinkState(arm.body, HAND_LINK, physicsClientId=robot._cid)[0]
        # A block (long axis along y) floats 14 cm beside the hand, 1.1 cm clear of it; the
        # hand is then sent 6 cm toward it (command() does not step the physics: it stays).
        spot, turned = (hand[0] - 0.14, hand[1], hand[2]), tuple(float(v) for v in quat_from_rpy(0, 0, math.pi / 2))
        name = sorted(obs.blocks)[0]
        p.resetBasePositionAndOrientation(robot._blocks[name], spot, turned, physicsClientId=robot._cid)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in task.size_m], physicsClientId=kc)
        probe = p.createMultiBody(0.0, col, -1, spot, turned, physicsClientId=kc)

        def gap() -> float:
            robot._set_twin(arm.twin, arm.q_cmd)
            return min((c[8] for c in p.getClosestPoints(arm.twin, probe, 0.2, physicsClientId=kc)
                        if 3 <= c[3] <= HAND_LINK), default=0.2)

        assert gap() > guard
        start = obs.ee["right"]
        for k in range(3):
            target = Pose((start.p[0] - 0.02 * (k + 1), start.p[1], start.p[2]), start.quaternion)
            robot.command(RobotCommand(ee_target={"left": obs.ee["left"], "right": target},
                                       gripper_closed={"left": False, "right": False}))
        if guard > 0:
            assert gap() >= guard - 1e-3
            assert robot.safety_counts["clearance"] >= 1
            qs = {h: a.q_cmd for h, a in robot._arms.items()}
            assert robot._violation(qs) <= 1e-9
            # 3 cm closer it is in the way, unless this arm holds it
            p.resetBasePositionAndOrientation(robot._kin_blocks[name], (spot[0] + 0.03, *spot[1:]), turned,
                                              physicsClientId=kc)
            arm.grasped = name
            assert robot._violation(qs) <= 1e-9
            arm.grasped = None
            assert robot._violation(qs) > 0
        else:
            assert gap() < 0.0  # into the block
            assert robot.safety_counts["clearance"] == 0
    finally:
        robot.close()


def test_arm_visual_meshes_are_loaded_only_when_something_draws_them(task):
    """Without a video (or draw_arms) the arms load without their visual meshes: pybullet then
    draws their collision meshes. With one, the visual meshes are there and the picture differs."""
    import types

    images, files = {}, {}
    for name, params, config in (("bare", PybulletParams(), None),
                                 ("video", PybulletParams(), types.SimpleNamespace(video=True)),
                                 ("draw_arms", PybulletParams(draw_arms=True), None)):
        r = PybulletRobot(params)
        r.connect(SessionContext(task=task, mode="m1", seed=0, rate_hz=RATE_HZ, retarget=None, config=config))
        files[name] = {s[4].decode() for a in r._arms.values()
                       for s in r._p.getVisualShapeData(a.body, physicsClientId=r.physics_client) if s[4]}
        images[name] = r.render(160, 120).astype(int)
        r.close()
    assert files["bare"] and all("/collision/" in f for f in files["bare"])
    assert any("/visual/" in f for f in files["video"])
    assert files["draw_arms"] == files["video"]
    assert np.count_nonzero(np.abs(images["video"] - images["bare"]).sum(axis=2) > 30) > 50
    assert np.array_equal(images["video"], images["draw_arms"])


def test_dls_ik_reaches_reachable_poses_inside_the_limits(robot):
    """The DLS IK, from a seed 0.15 rad off, finds poses that some posture inside the limits
    reaches (to 1 mm and 0.1 deg), and its joints never leave the limits less the margin."""
    rng = np.random.default_rng(3)
    arm = robot._arms["left"]
    m = robot.params.joint_limit_margin_rad
    lo, hi = arm.lower + m, arm.upper - m
    misses = []
    for _ in range(30):
        q_goal = lo + (hi - lo) * rng.uniform(0.2, 0.8, size=7)
        pos, quat = robot._twin_pose(arm, q_goal)
        seed = np.clip(q_goal + rng.uniform(-0.15, 0.15, size=7), lo, hi)
        q, resid, _at_limit = robot._solve_ik(arm, pos, quat, seed, rest=q_goal, iterations=60)
        assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
        p_ee, q_ee = robot._twin_pose(arm, q)
        misses.append((float(np.linalg.norm(p_ee - pos)), quat_angle_deg(q_ee, quat)))
        assert resid == pytest.approx(misses[-1][0] + 0.1 * math.radians(misses[-1][1]), abs=2e-3)
    worst_m, worst_deg = max(x[0] for x in misses), max(x[1] for x in misses)
    assert worst_m < 1e-3 and worst_deg < 0.1, (worst_m, worst_deg)


def test_ik_residual_stays_large_for_a_pose_out_of_reach(robot):
    arm = robot._arms["right"]
    far = arm.base_pos + np.array([0.0, 0.0, 2.0])  # 2 m above the base: out of reach
    _q, resid, _lim = robot._solve_ik(arm, far, TOP_DOWN, arm.q_cmd)
    assert resid > 0.5


def _crossing_postures(robot, seed: int, n: int = 60):
    """Random arm postures, many of them with the left arm turned across toward the right one."""
    rng = np.random.default_rng(seed)
    left, right = robot._arms["left"], robot._arms["right"]
    for _ in range(n):
        qs = {h: a.lower + (a.upper - a.lower) * rng.uniform(0.1, 0.9, size=7)
              for h, a in (("left", left), ("right", right))}
        qs["left"][0] = rng.uniform(-0.3, 1.2)  # turn the left arm toward the right one
        yield qs


def test_arm_clearance_by_link_pairs_equals_the_whole_arms_query(robot):
    """The guard's arm-arm part queries only the link pairs whose boxes are close; on random
    postures (many of them with the arms crossing) it equals pybullet's whole-arms query."""
    p, kc = robot._p, robot._kin_cid
    need = robot.params.arm_min_distance_m
    left, right = robot._arms["left"], robot._arms["right"]
    touching = 0
    for qs in _crossing_postures(robot, 5):
        keys = {h: q.tobytes() for h, q in qs.items()}
        part = robot._arms_part(qs, keys)
        robot._set_twin(left.twin, qs["left"])
        robot._set_twin(right.twin, qs["right"])
        pts = p.getClosestPoints(left.twin, right.twin, need, physicsClientId=kc)
        whole = max((need - c[8] for c in pts), default=0.0)
        assert part == whole
        touching += whole > 0
    assert touching >= 5  # the check saw arms within the clearance, not only arms far apart


def test_clear_only_answers_as_the_full_check_and_stops_at_a_pair_too_close(robot):
    """The guard's yes/no check (``clear_only``: the first link pair too close answers, and
    is not remembered) says 'clear' exactly when the full check's value is <= 1e-9, and the
    full check's value afterwards is the one a fresh robot computes (random postures, many
    with the arms crossing)."""
    over = 0
    for qs in _crossing_postures(robot, 11):
        clear = robot._violation(qs, clear_only=True) <= 1e-9
        value = robot._violation(qs)
        robot._clear_memo.clear()
        assert value == robot._violation(qs)
        assert clear == (value <= 1e-9)
        over += not clear
    assert over >= 5  # the check saw postures that break the clearance, not only clear ones


def _low_postures(robot, n, seed=2):
    """Random postures of both arms with the hand and forearm often near or under the table top."""
    rng = np.random.default_rng(seed)
    left, right = robot._arms["left"], robot._arms["right"]
    for _ in range(n):
        qs = {h: a.lower + (a.upper - a.lower) * rng.uniform(0.05, 0.95, size=7)
              for h, a in (("left", left), ("right", right))}
        for q in qs.values():
            q[1] = rng.uniform(0.8, 1.7)  # the shoulder leaned forward: the arm reaches down
        yield qs


def test_kinematics_link_boxes_hold_what_the_guards_queries_find_and_give_the_same_answers(robot):
    """Where the C kinematics is built, the guard's link boxes come from it (``_fit_link_boxes``)
    instead of pybullet's. Over random postures (arms crossing, arms reaching down to the table):
    every link that pybullet's closest-point query finds within the table clearance has its box's
    lower face at most that high, every link pair found within the arm clearance has boxes within
    the prefilter's reach, and the guard's values (table parts, arm part, the whole check and its
    yes/no form) are the same as with pybullet's own boxes."""
    if not robot._native_boxes:
        pytest.skip("subta_sim._pandakin is not built")
    from subta_sim.kinematic import box_near
    from subta_sim.robot import HAND_LINK

    p, kc = robot._p, robot._kin_cid
    need_t, need = robot.params.table_clearance_m, robot.params.arm_min_distance_m
    left, right = robot._arms["left"], robot._arms["right"]
    low = pairs = 0
    postures = [*_crossing_postures(robot, 12), *_low_postures(robot, 12)]
    for qs in postures:
        keys = {h: q.tobytes() for h, q in qs.items()}
        boxes = {h: robot._link_boxes(h, qs, keys) for h in qs}
        for hand, arm in robot._arms.items():
            robot._set_twin(arm.twin, qs[hand])
            for link in range(2, HAND_LINK + 1):
                if p.getClosestPoints(arm.twin, robot._kin_table, need_t, linkIndexA=link, physicsClientId=kc):
                    low += 1
                    assert boxes[hand][6 * (link + 1) + 2] <= need_t
        near = {tuple(ij) for ij in box_near(boxes["left"], boxes["right"], need + 0.01, False)}
        for i in range(-1, robot._n_links):
            for j in range(-1, robot._n_links):
                if p.getClosestPoints(left.twin, right.twin, need, linkIndexA=i, linkIndexB=j, physicsClientId=kc):
                    pairs += 1
                    assert (i + 1, j + 1) in near
    assert low >= 10 and pairs >= 10  # the postures came close to the table and to the other arm

    def answers():
        robot._clear_memo.clear()
        out = []
        for qs in postures:
            keys = {h: q.tobytes() for h, q in qs.items()}
            out.append((robot._violation(qs, clear_only=True) <= 1e-9, robot._violation(qs),
                        robot._arms_part(qs, keys), *(robot._table_part(h, qs, keys) for h in qs)))
        return out

    with_kinematics = answers()
    robot._native_boxes = False
    try:
        with_pybullet = answers()
    finally:
        robot._native_boxes = True
    assert with_kinematics == with_pybullet
    assert any(not a[0] for a in with_kinematics) and any(a[0] for a in with_kinematics)


def test_box_near_in_c_equals_numpy():
    """``box_near`` (the guard's arm-arm prefilter) gives the same pairs, in the same order, in C and
    in numpy: row-major, or closest first with ties row-major."""
    from subta_sim import kinematic

    if kinematic._PK_BUILT is None:
        pytest.skip("subta_sim._pandakin is not built")
    rng = np.random.default_rng(3)
    for _ in range(200):
        na, nb = rng.integers(1, 14, size=2)
        a = np.sort(rng.uniform(0, 1, size=(na, 2, 3)), axis=1).ravel().tolist()
        b = np.sort(rng.uniform(0, 1, size=(nb, 2, 3)), axis=1).ravel().tolist()
        if rng.random() < 0.3:
            b[:6] = a[:6]  # a tie at distance 0
        reach = float(rng.uniform(0, 0.3))
        for by_gap in (False, True):
            was = kinematic.native()
            try:
                kinematic.native(True)
                c = kinematic.box_near(a, b, reach, by_gap)
                kinematic.native(False)
                py = kinematic.box_near(a, b, reach, by_gap)
            finally:
                kinematic.native(was)
            assert c == py


@pytest.fixture
def dls_robot(task):
    r = PybulletRobot(PybulletParams(ik_solver="dls"))
    r.connect(_ctx(task))
    yield r
    r.close()


def test_remembered_ee_pose_equals_pybullets_forward_kinematics(dls_robot):
    """``ik_solver: dls``: ``_twin_ee`` remembers the twin's EE pose per posture; a posture asked
    again, after others, gives exactly what pybullet's forward kinematics gives for it. (With
    ``native``, the default, the EE pose is the Panda's own forward kinematics instead:
    ``test_native_ik_solves_as_the_pybullet_kinematics_dls_does``.)"""
    robot = dls_robot
    rng = np.random.default_rng(3)
    arm = robot._arms["left"]
    p, kc = robot._p, robot._kin_cid
    postures = [arm.lower + (arm.upper - arm.lower) * rng.uniform(0.1, 0.9, size=7) for _ in range(20)]
    first = [robot._twin_ee(arm.twin, q) for q in postures]
    for q, hit in zip(reversed(postures), reversed(first), strict=True):
        assert robot._twin_ee(arm.twin, q) == hit
        p.resetJointStatesMultiDof(arm.twin, ARM_JOINTS, [[float(v)] for v in q], physicsClientId=kc)
        robot._twin_q.pop(arm.twin, None)
        st = p.getLinkState(arm.twin, EE_LINK, computeForwardKinematics=True, physicsClientId=kc)
        assert (st[4], st[5]) == hit


def test_native_ik_solves_as_the_pybullet_kinematics_dls_does(task):
    """``ik_solver: native``: the EE pose from the Panda's own forward kinematics is pybullet's to
    a micrometre, and the DLS on it lands where the DLS on pybullet's kinematics does (the same
    steps; the two forward kinematics differ by about 5e-7), with the same limit flags."""
    robot = PybulletRobot(PybulletParams())
    robot.connect(_ctx(task))
    try:
        rng = np.random.default_rng(5)
        arm = robot._arms["left"]
        m = robot.params.joint_limit_margin_rad
        lo, hi = arm.lower + m, arm.upper - m
        diffs, flags = [], 0
        for _ in range(300):
            q0 = rng.uniform(lo, hi)
            qt = np.clip(q0 + rng.normal(0.0, 0.15, 7), lo, hi)
            robot.params.ik_solver = "dls"
            robot._ee_memo.clear()
            pos, quat = robot._twin_pose(arm, qt)
            robot.params.ik_solver = "native"
            robot._ee_memo.clear()
            pos_n, quat_n = robot._twin_pose(arm, qt)
            assert np.linalg.norm(pos_n - pos) < 1e-6 and quat_angle_deg(quat_n, quat) < 1e-3
            rest = robot._rest_for(arm, pos)
            out = {}
            for solver in ("dls", "native"):
                robot.params.ik_solver = solver
                robot._ee_memo.clear()
                out[solver] = robot._solve_ik(arm, pos, quat, q0, rest=rest)
            diffs.append(float(np.max(np.abs(out["dls"][0] - out["native"][0]))))
            flags += out["dls"][2] != out["native"][2]
            assert np.all(out["native"][0] >= lo - 1e-12) and np.all(out["native"][0] <= hi + 1e-12)
        assert float(np.median(diffs)) < 1e-6 and float(np.percentile(diffs, 95)) < 1e-5, (np.median(diffs), max(diffs))
        assert flags <= 3
    finally:
        robot.close()


@pytest.mark.parametrize("stiffness", [None, 1e6])
def test_table_contact_stiffness_reaches_bullet(task, stiffness):
    """``table_contact_stiffness`` sets the table's contact stiffness and damping in pybullet;
    unset, the table keeps Bullet's rigid contact (pybullet reports -1 for both)."""
    robot = PybulletRobot(PybulletParams(table_contact_stiffness=stiffness, table_contact_damping=500.0))
    robot.connect(_ctx(task, seed=0))
    try:
        info = robot._p.getDynamicsInfo(robot._table, -1, physicsClientId=robot._cid)
        damping, stiff = info[8], info[9]
        if stiffness is None:
            assert (damping, stiff) == (-1.0, -1.0)
        else:
            assert (damping, stiff) == (500.0, stiffness)
    finally:
        robot.close()


def _wild_run(task, seed, guard, ticks=120):
    """A robot driven by random targets near the table and the blocks (the clearance guards, the
    wrist choice and the IK all ask the kinematics client); returns its kinematics client and
    every observation, exactly."""
    prm = PybulletParams(arm_block_clearance_m=guard)
    robot = PybulletRobot(prm)
    robot.connect(_ctx(task, seed=seed))
    kin = robot._kin_cid
    rng = np.random.default_rng(99)
    lo, hi = np.array(prm.workspace_min_m), np.array(prm.workspace_max_m)
    seen = []
    try:
        for _ in range(ticks):
            targets = {}
            for hand in ("left", "right"):
                pos = rng.uniform(lo, hi)
                pos[2] = rng.uniform(-0.05, 0.15)  # down at the table and the blocks
                targets[hand] = _at_random_orientation(rng, pos)
            closed = {h: bool(rng.integers(2)) for h in ("left", "right")}
            robot.command(RobotCommand(ee_target=targets, gripper_closed=closed))
            robot.step(DT)
            obs = robot.observe()
            seen.append((obs.ee, obs.joints, obs.blocks, obs.grasped, dict(robot.safety_counts)))
    finally:
        robot.close()
    return kin, seen


@pytest.mark.parametrize("guard", [0.0, 0.03])
def test_a_kept_kinematics_client_gives_the_robot_a_new_one_gives(task, guard, monkeypatch):
    # A closed robot's kinematics client (the twins of both arms, the table, and with the block
    # guard the blocks' copies) is kept for the next robot of the same cell in the process, which
    # then loads no twin URDFs. The robot it gives must be the same, bit for bit, as one with a
    # client of its own. (Another seed first, so a block copy left behind would show.)
    import subta_sim.robot as mod

    monkeypatch.setattr(mod, "_KIN_POOL", [])
    kin_a, _ = _wild_run(task, 3, guard)
    assert [e[1] for e in mod._KIN_POOL] == [kin_a]  # kept
    kin_b, kept = _wild_run(task, 4, guard)
    assert kin_b == kin_a  # the kept client was used
    monkeypatch.setattr(mod, "_KIN_POOL", [])
    kin_c, fresh = _wild_run(task, 4, guard)
    assert kin_c != kin_a  # a client of its own
    assert kept == fresh
    counts = fresh[-1][4]
    assert counts["clearance"] + counts["joint_limit"] > 0  # the guards had work to do


def test_a_robot_of_another_cell_does_not_take_a_kept_client(task, monkeypatch):
    import subta_sim.robot as mod

    monkeypatch.setattr(mod, "_KIN_POOL", [])
    a = PybulletRobot(PybulletParams())
    a.connect(_ctx(task))
    kin_a = a._kin_cid
    a.close()
    b = PybulletRobot(PybulletParams(left_base_m=(-0.45, 0.0, 0.0)))
    b.connect(_ctx(task))
    try:
        assert b._kin_cid != kin_a
        assert [e[1] for e in mod._KIN_POOL] == [kin_a]
    finally:
        b.close()


@pytest.mark.parametrize("anchor", [False, True])
def test_friction_anchor_keeps_a_resting_horse_from_creeping(anchor):
    """The horse built at its goal poses (two standing legs, the body across them, neck and tail on
    top), with the arms at home and nothing touching it: without Bullet's friction anchor the
    structure creeps round (about 1 deg in 6 s, the body most); with ``friction_anchor`` it stays."""
    horse = TaskLibrary().get("horse")
    robot = PybulletRobot(PybulletParams(friction_anchor=anchor))
    robot.connect(SessionContext(task=horse, mode="m1", seed=0, rate_hz=RATE_HZ, retarget=None))
    try:
        kw = {"physicsClientId": robot.physics_client}
        ids = list(robot.block_body_ids.values())
        spot = np.array([0.0, 0.58, 0.0005])
        for bid, pose in zip(ids, horse.goals[0].poses.values(), strict=True):
            robot._p.resetBasePositionAndOrientation(bid, list(np.asarray(pose.position) + spot),
                                                     list(pose.quaternion), **kw)
        home = robot.observe().ee
        _hold(robot, home, {"left": False, "right": False}, 0.5)  # settle onto each other
        before = robot.observe().blocks
        obs = _hold(robot, home, {"left": False, "right": False}, 6.0)
        turned = [quat_angle_deg(before[n].quaternion, obs.blocks[n].quaternion) for n in before]
        moved = [float(np.linalg.norm(np.subtract(before[n].position, obs.blocks[n].position))) for n in before]
    finally:
        robot.close()
    if anchor:
        assert max(turned) < 0.05 and max(moved) < 1e-4
    else:
        assert max(turned) > 0.3  # the creep the anchor is there to stop
