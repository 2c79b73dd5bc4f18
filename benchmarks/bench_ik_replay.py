"""Open-loop IK comparison: replay a session's commanded EE stream into a fresh robot per solver setting.

Every setting gets the same commanded EE poses of both hands (gripper open), tick by
tick, and the tracking error of the actual EE is measured. This compares how well each
IK setting follows the same targets; it is open loop (the recorded person does not react
to the robot), so it does not predict closed-loop success (docs/robot.md).

    .venv/bin/subta run configs/m1.yaml --task horse --seed 0 --output /tmp/ik-log
    .venv/bin/python benchmarks/bench_ik_replay.py /tmp/ik-log --ticks 1200
"""

from __future__ import annotations

import argparse
import glob
import json
import time
from pathlib import Path

import numpy as np

VARIANTS = {
    "pybullet": {"ik_solver": "pybullet"},
    "dls, no null-space pull": {"ik_solver": "dls", "ik_nullspace_gain": 0.0},
    "dls, joints 1+3, gain 0.3 (default)": {"ik_solver": "dls"},
    "dls, joints 1+3, gain 0.1": {"ik_solver": "dls", "ik_nullspace_gain": 0.1},
    "dls, joint 3 only, gain 0.3": {"ik_solver": "dls", "ik_nullspace_joints": [3]},
    "dls default, no stall stop": {"ik_solver": "dls", "ik_stall_ratio": 100.0},
    "dls default, no restart": {"ik_solver": "dls", "ik_restart_residual_m": 0.0},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path, help="a session output folder (its log/*.parquet and config.json)")
    ap.add_argument("--ticks", type=int, default=1200, help="ticks replayed (from the start)")
    args = ap.parse_args()

    import pandas as pd

    from subta.contracts import RobotCommand, SessionContext
    from subta.geometry import Pose, quat_angle_deg
    from subta.tasks.library import TaskLibrary
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    parts = sorted(glob.glob(str(args.log / "log" / "*.parquet")))
    if not parts:
        raise SystemExit(f"error: no log/*.parquet in {args.log}")
    cfg = json.loads((args.log / "config.json").read_text())
    df = pd.concat([pd.read_parquet(f) for f in parts]).iloc[: args.ticks]
    hands = ("left", "right")
    cols = [f"{h}.ee_cmd.{a}" for h in hands for a in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    cmd = df[cols].to_numpy(dtype=float).reshape(len(df), 2, 7)
    task = TaskLibrary().get(cfg["task"])
    rate = float(cfg.get("rate_hz", 20.0))

    print(f"replay of {args.log} ({len(df)} ticks, task {task.name}, seed {cfg.get('seed', 0)})")
    print("| setting | pos median (m) | pos p90 (m) | ori median (deg) | ori p90 (deg) | clearance clips | "
          "Jacobians / tick | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    import pybullet

    real_jacobian = pybullet.calculateJacobian
    n_jac = [0]

    def counted_jacobian(*a, **kw):  # the DLS iterations, counted (one Jacobian per iteration)
        n_jac[0] += 1
        return real_jacobian(*a, **kw)

    for name, params in VARIANTS.items():
        n_jac[0] = 0
        pybullet.calculateJacobian = counted_jacobian
        robot = PybulletRobot(PybulletParams(**params))
        robot.connect(SessionContext(task=task, mode="m1", seed=int(cfg.get("seed", 0)), rate_hz=rate,
                                     retarget=None))
        t0 = time.perf_counter()
        e_pos, e_ori = [], []
        for i in range(len(df)):
            tgt = {h: Pose(tuple(cmd[i, k, :3]), tuple(cmd[i, k, 3:])) for k, h in enumerate(hands)}
            robot.command(RobotCommand(ee_target=tgt, gripper_closed={h: False for h in hands}))
            robot.step(1.0 / rate)
            if i >= 20:  # skip the start-up from the home posture
                obs = robot.observe()
                for h in hands:
                    e_pos.append(float(np.linalg.norm(np.subtract(obs.ee[h].position, tgt[h].position))))
                    e_ori.append(quat_angle_deg(np.asarray(obs.ee[h].quaternion), np.asarray(tgt[h].quaternion)))
        wall = time.perf_counter() - t0
        clips = robot.safety_counts.get("clearance", 0)
        robot.close()
        pybullet.calculateJacobian = real_jacobian
        p, o = np.asarray(e_pos), np.asarray(e_ori)
        print(f"| {name} | {np.median(p):.3f} | {np.percentile(p, 90):.3f} | {np.median(o):.1f} | "
              f"{np.percentile(o, 90):.1f} | {clips} | {n_jac[0] / len(df):.1f} | {wall:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
