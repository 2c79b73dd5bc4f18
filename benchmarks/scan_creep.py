"""How far each task's goal structure creeps when it is built at its goal poses and left alone.

    python benchmarks/scan_creep.py [--tasks horse,arch] [--seconds 6] [--set robot.KEY=VALUE ...]

(``--tasks`` by default: every task of up to 8 blocks.)

For every task and every goal variant, the simulated cell (``robot: pybullet``
with the session defaults, plus ``--set``) is set up, the blocks are put at the variant's goal
poses around the assembly spot, the arms stay at home with open grippers, and after 0.5 s of
settling the blocks' poses are taken; then ``--seconds`` more are simulated. Nothing touches the
structure, so a real one would not move. Prints, per variant, the largest and mean turn (deg)
and move (mm) of a block, once with ``friction_anchor`` off and once on (side by side, in the
same run). Exit code 2 on an unknown task or a bad ``--set``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))


def creep(task, variant, params: dict, seconds: float, rate_hz: float = 20.0) -> tuple[list[float], list[float]]:
    from subta.contracts import RobotCommand, SessionContext
    from subta.geometry import quat_angle_deg
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    prm = PybulletParams(**params)
    robot = PybulletRobot(prm)
    robot.connect(SessionContext(task=task, mode="m1", seed=0, rate_hz=rate_hz, retarget=None))
    try:
        kw = {"physicsClientId": robot.physics_client}
        spot = np.array([prm.assembly_center_m[0], prm.assembly_center_m[1], 0.0005])
        ids = robot.block_body_ids
        poses = list(variant.poses.values())
        for name, pose in zip(sorted(ids)[:len(poses)], poses, strict=True):
            robot._p.resetBasePositionAndOrientation(ids[name], list(np.asarray(pose.position) + spot),
                                                     list(pose.quaternion), **kw)
        home = robot.observe().ee
        open_ = {h: False for h in home}

        def hold(s: float):
            for _ in range(int(round(s * rate_hz))):
                robot.command(RobotCommand(ee_target=home, gripper_closed=open_))
                robot.step(1.0 / rate_hz)
            return robot.observe().blocks

        settled = hold(0.5)
        before = {n: settled[n] for n in sorted(ids)[:len(poses)]}
        after = hold(seconds)
    finally:
        robot.close()
    turned = [quat_angle_deg(before[n].quaternion, after[n].quaternion) for n in before]
    moved = [1000.0 * float(np.linalg.norm(np.subtract(before[n].position, after[n].position))) for n in before]
    return turned, moved


def main(argv: list[str] | None = None) -> int:
    from pydantic import ValidationError

    from subta.config.loader import parse_set
    from subta.errors import UserError
    from subta.tasks.library import TaskLibrary
    from subta_sim.params import PybulletParams

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=None, help="comma-separated task names (default: all)")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--set", action="append", default=[], metavar="robot.KEY=VALUE")
    a = ap.parse_args(argv)
    lib = TaskLibrary()
    # Default: the study tasks (the planner benchmark's 12 and 20 blocks do not fit the default pick-up band).
    names = a.tasks.split(",") if a.tasks else [n for n in lib.names() if lib.get(n).n_blocks <= 8]
    params: dict = {}
    try:
        tasks = [lib.get(n) for n in names]
        for s in a.set:
            key, value = parse_set(s)
            if len(key) != 2 or key[0] != "robot":
                raise UserError(f"--set {s}: only robot.KEY=VALUE settings apply here", field="--set")
            params[key[1]] = value
        PybulletParams(**params)
    except (UserError, KeyError, ValidationError) as e:
        print(e if isinstance(e, UserError) else f"error: {e}", file=sys.stderr)
        return 2
    print(f"Goal structures left alone for {a.seconds:g} s after 0.5 s of settling: largest / mean block turn (deg) "
          "and move (mm)\n")
    print("| task | variant | blocks | anchor off: turn max / mean | move max / mean "
          "| anchor on: turn max / mean | move max / mean |")
    print("|---|---|---|---|---|---|---|")
    for task in tasks:
        for variant in task.goals:
            row = []
            for anchor in (False, True):
                t, m = creep(task, variant, {**params, "friction_anchor": anchor}, a.seconds)
                row += [f"{max(t):.2f} / {np.mean(t):.2f}", f"{max(m):.2f} / {np.mean(m):.2f}"]
            print(f"| {task.name} | {variant.name} | {len(variant.poses)} | " + " | ".join(row) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
