"""The physics-free robot backend ``kinematic``."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

import subta_sim.kinematic as kin
from subta.contracts import HANDS, RobotCommand, SessionContext
from subta.geometry import Pose, quat_angle_deg, quat_from_matrix, quat_from_rpy
from subta.tasks.library import TaskLibrary
from subta_sim.kinematic import PANDA_LIMITS, KinematicParams, KinematicRobot, panda_fk

DOWN = (1.0, 0.0, 0.0, 0.0)  # EE z pointing down, as the synthetic operator grasps


def _robot(task: str = "horse", seed: int = 0, **params) -> KinematicRobot:
    r = KinematicRobot(KinematicParams(**params))
    ctx = SessionContext(task=TaskLibrary().get(task), mode="m1", seed=seed, rate_hz=20.0, retarget=None)
    r.connect(ctx)
    return r


def _drive(r: KinematicRobot, hand: str, pose: Pose, closed: bool, ticks: int) -> None:
    for _ in range(ticks):
        r.command(RobotCommand(ee_target={hand: pose}, gripper_closed={hand: closed}))
        r.step(0.05)


def test_forward_kinematics_matches_pybullets_panda():
    # The joint chain is a fact table; pybullet's own forward kinematics of the same URDF is the check.
    pb = pytest.importorskip("pybullet")
    import pybullet_data

    cid = pb.connect(pb.DIRECT)
    try:
        urdf = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        base = (0.4, 0.1, 0.0)
        base_q = quat_from_rpy(0.0, 0.0, math.radians(90.0))
        body = pb.loadURDF(urdf, base, list(base_q), useFixedBase=True, physicsClientId=cid)
        lo = [pb.getJointInfo(body, j, physicsClientId=cid)[8] for j in range(7)]
        hi = [pb.getJointInfo(body, j, physicsClientId=cid)[9] for j in range(7)]
        assert np.allclose(lo, PANDA_LIMITS[0], atol=1e-4) and np.allclose(hi, PANDA_LIMITS[1], atol=1e-4)
        rng = np.random.default_rng(0)
        base_r = Pose((0, 0, 0), tuple(base_q)).rotation
        for _ in range(50):
            q = rng.uniform(PANDA_LIMITS[0], PANDA_LIMITS[1])
            for j in range(7):
                pb.resetJointState(body, j, float(q[j]), physicsClientId=cid)
            st = pb.getLinkState(body, 11, computeForwardKinematics=True, physicsClientId=cid)
            p, r = panda_fk(q, np.array(base), base_r)
            assert np.allclose(p, st[4], atol=1e-6)
            assert quat_angle_deg(quat_from_matrix(r), np.array(st[5])) < 1e-3
    finally:
        pb.disconnect(cid)


def test_connect_places_the_same_blocks_as_pybullet_and_imports_no_pybullet():
    code = ("import sys; from subta_sim.kinematic import KinematicRobot; "
            "assert 'pybullet' not in sys.modules, 'kinematic imports pybullet'")
    subprocess.run([sys.executable, "-c", code], check=True)
    r = _robot("horse", 3)
    obs = r.observe()
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    pb = PybulletRobot(PybulletParams())
    try:
        pb.connect(SessionContext(task=TaskLibrary().get("horse"), mode="m1", seed=3, rate_hz=20.0, retarget=None))
        assert set(pb.initial_block_poses) == set(obs.blocks)
        for name, pose in obs.blocks.items():
            assert pose.position == pytest.approx(pb.initial_block_poses[name].position, abs=1e-12)
            assert quat_angle_deg(pose.q, pb.initial_block_poses[name].q) < 1e-6
        pb_ee = pb.observe().ee
    finally:
        pb.close()
    for h in HANDS:  # the same home posture gives the same EE pose
        assert np.allclose(obs.ee[h].p, pb_ee[h].p, atol=1e-6)
        assert quat_angle_deg(obs.ee[h].q, pb_ee[h].q) < 1e-3
    for h in HANDS:
        assert len(obs.joints[h]) == 7 and obs.grasped[h] is None


def test_safety_limits_hold_under_random_input():
    r = _robot()
    prm = r.params
    rng = np.random.default_rng(1)
    prev = r.observe()
    dq_max = prm.max_joint_speed_rad_s * 0.05
    for _t in range(300):
        cmd = {}
        for h in HANDS:
            kind = rng.integers(4)
            if kind == 0:
                pos = rng.uniform(-3, 3, 3)
            elif kind == 1:
                pos = np.array([np.nan, 0.0, 1.0])
            else:
                pos = prev.ee[h].p + rng.normal(0, 0.3, 3)
            q = rng.normal(size=4) if kind != 3 else np.zeros(4)
            cmd[h] = Pose(tuple(pos), tuple(q))
        r.command(RobotCommand(ee_target=cmd, gripper_closed={h: bool(rng.integers(2)) for h in HANDS}))
        r.step(0.05)
        obs = r.observe()
        for h in HANDS:
            q = np.array(obs.joints[h])
            assert np.all(q >= PANDA_LIMITS[0] + prm.joint_limit_margin_rad - 1e-9)
            assert np.all(q <= PANDA_LIMITS[1] - prm.joint_limit_margin_rad + 1e-9)
            assert np.max(np.abs(q - np.array(prev.joints[h]))) <= dq_max + 1e-9
            assert np.linalg.norm(obs.ee[h].p - prev.ee[h].p) <= prm.max_ee_speed_m_s * 0.05 + 1e-6
            assert np.all(np.isfinite(obs.ee[h].p))
        prev = obs
    assert r.safety_counts["workspace"] > 0 and r.safety_counts["invalid_target"] > 0


def test_ik_tracks_a_reachable_target():
    r = _robot()
    start = r.observe().ee["right"]
    goal = Pose((start.p[0] - 0.1, start.p[1] + 0.1, 0.15), DOWN)
    _drive(r, "right", goal, False, 60)
    ee = r.observe().ee["right"]
    assert np.linalg.norm(ee.p - goal.p) < 1e-3
    assert quat_angle_deg(ee.q, np.array(DOWN)) < 0.5


def test_grasp_carry_and_release_onto_another_block():
    r = _robot("tower", 0)
    obs = r.observe()
    # the two blocks nearest the right arm's base (both within its reach)
    a, b = sorted(obs.blocks, key=lambda n: float(np.linalg.norm(obs.blocks[n].p - np.array([0.4, 0.0, 0.0]))))[:2]
    pa = obs.blocks[a]
    # fingers across the block's short side: EE y along the block's y axis
    grip_q = tuple(quat_from_matrix(pa.rotation @ np.diag([1.0, -1.0, -1.0])))
    above = Pose((pa.p[0], pa.p[1], 0.12), grip_q)
    _drive(r, "right", above, False, 60)
    _drive(r, "right", Pose(tuple(pa.p), grip_q), False, 40)
    _drive(r, "right", Pose(tuple(pa.p), grip_q), True, 4)  # the fingers take 0.15 s to close on it
    obs = r.observe()
    assert obs.grasped["right"] == a
    size = np.asarray(TaskLibrary().get("tower").size_m)
    assert obs.gripper_width_m["right"] == pytest.approx(size[1], abs=1e-4)  # squared up between the fingers
    # carry it over block b and let go a little above b's top
    pb_ = obs.blocks[b]
    over = Pose((pb_.p[0], pb_.p[1], pb_.p[2] + size[2] + 0.03), grip_q)
    _drive(r, "right", Pose((pa.p[0], pa.p[1], 0.15), grip_q), True, 30)
    _drive(r, "right", Pose((pb_.p[0], pb_.p[1], 0.15), grip_q), True, 60)
    _drive(r, "right", over, True, 40)
    carried = r.observe().blocks[a]
    assert np.linalg.norm(carried.p[:2] - pb_.p[:2]) < 0.01  # it moved with the hand
    _drive(r, "right", over, False, 1)
    obs = r.observe()
    assert obs.grasped["right"] is None
    placed = obs.blocks[a]
    assert placed.p[2] == pytest.approx(pb_.p[2] + size[2], abs=1e-6)  # resting on b's top face
    assert abs(placed.rotation[2, 2]) == pytest.approx(1.0, abs=1e-9)  # level


def test_closing_on_nothing_grasps_nothing():
    r = _robot()
    _drive(r, "left", Pose((-0.3, 0.6, 0.2), DOWN), True, 10)
    obs = r.observe()
    assert obs.grasped["left"] is None and obs.gripper_width_m["left"] == 0.0


def test_a_full_session_runs_on_the_kinematic_backend(tmp_path):
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rc = load_config(os.path.join(root, "configs", "m1.yaml"), ["robot.type=kinematic", "timeout_s=40"],
                     {"task": "tower", "seed": 0, "output": str(tmp_path / "s")})
    res = run_session(rc, get_manager())
    assert (tmp_path / "s" / "metrics.json").exists() and (tmp_path / "s" / "log").is_dir()
    assert res.metrics["time_s"] > 1.0
    assert res.metrics["progress"] > 0.0  # the simulated person placed blocks with it


def test_video_with_a_backend_without_camera_says_so(tmp_path, capsys):
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rc = load_config(os.path.join(root, "configs", "m1.yaml"), ["robot.type=kinematic", "timeout_s=1", "video=true"],
                     {"task": "tower", "seed": 0, "output": str(tmp_path / "s")})
    run_session(rc, get_manager())
    assert "has no camera" in capsys.readouterr().err
    assert not (tmp_path / "s" / "session.mp4").exists()
    assert (tmp_path / "s" / "metrics.json").exists()


def test_a_vision_tracker_on_the_kinematic_backend_is_a_clear_user_error(tmp_path):
    from subta.config.loader import load_config
    from subta.errors import UserError
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rc = load_config(os.path.join(root, "configs", "m1.yaml"), ["robot.type=kinematic", "tracker.type=aruco"],
                     {"task": "tower", "seed": 0, "output": str(tmp_path / "s")})
    with pytest.raises(UserError, match="tracker.type"):
        run_session(rc, get_manager())


def test_a_task_too_big_for_the_pick_up_band_is_a_clear_user_error(tmp_path):
    """Before, 12 blocks in the default band ended in a ValueError traceback from the layout."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run([sys.executable, "-m", "subta.cli.main", "run", os.path.join(root, "configs", "m1.yaml"),
                        "--task", "wall-12", "--output", str(tmp_path / "s"), "--set", "robot.type=kinematic",
                        "--set", "robot.placement_attempts=20"], capture_output=True, text=True, cwd=root)
    assert r.returncode == 2, r.stderr
    assert "robot.block_x_range_m" in r.stderr and "could not place 12 blocks" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.skipif(kin._PK_BUILT is None, reason="the C extension subta_sim._pandakin is not built")
def test_forward_kinematics_in_c_is_the_python_one_to_the_bit():
    """plugins/subta_sim/_pandakin.c runs _fk_floats' operations in the same order (no fused
    multiply-adds), so the EE pose is equal to the last bit, for any base pose."""
    rng = np.random.default_rng(7)
    for _ in range(3000):
        q = rng.uniform(PANDA_LIMITS[0] - 0.5, PANDA_LIMITS[1] + 0.5).tolist()
        bp = rng.uniform(-1.0, 1.0, 3).tolist()
        br = Pose((0, 0, 0), tuple(quat_from_rpy(*rng.uniform(-math.pi, math.pi, 3)))).rotation.ravel().tolist()
        p_py, r_py, _axes = kin._fk_floats(q, bp, br)
        p_c, r_c = kin._PK_BUILT.fk(q, bp, br)
        assert p_c == p_py and r_c == r_py


@pytest.mark.skipif(kin._PK_BUILT is None, reason="the C extension subta_sim._pandakin is not built")
def test_ik_in_c_takes_the_python_loops_steps():
    """The C DLS against the Python loop on the same seeds and targets (near, far, out of reach,
    beyond the limits): the same joints to 1e-9 rad (the 6x6 solve differs in the last bits),
    the same limit flag and residual; the switch and SUBTA_KIN_PURE choose the path."""
    r = _robot()
    arm = r._arms["left"]
    rng = np.random.default_rng(11)
    worst = 0.0
    for k in range(400):
        q0 = rng.uniform(r._lo, r._hi)
        qt = q0 + rng.normal(0.0, (0.05, 0.3, 1.0)[k % 3], 7)  # may lie past the limits: unreachable poses too
        pos, rot = panda_fk(qt, arm.base_p, arm.base_r)
        if k % 10 == 0:
            pos = pos + np.array([0.0, 0.0, 1.5])  # out of reach
        quat = quat_from_matrix(rot)
        try:
            assert kin.native(False) is False
            q_py, lim_py, res_py = r._ik(arm, pos, quat, q0)
        finally:
            assert kin.native(True) is True
        q_c, lim_c, res_c = r._ik(arm, pos, quat, q0)
        worst = max(worst, float(np.max(np.abs(q_c - q_py))))
        assert lim_c == lim_py
        assert res_c == pytest.approx(res_py, abs=1e-9)
        assert np.all(q_c >= r._lo) and np.all(q_c <= r._hi)
    assert worst < 1e-9, worst
    env = dict(os.environ, SUBTA_KIN_PURE="1")
    out = subprocess.run([sys.executable, "-c", "import subta_sim.kinematic as k; print(k.native())"], env=env,
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
