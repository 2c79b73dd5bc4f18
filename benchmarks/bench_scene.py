"""What one physics step costs in a bare pybullet scene like a session's, part by part.

    python benchmarks/bench_scene.py [--steps 2400] [--repeat 3]

Builds the session's scene without a session (a 1.6 x 1.2 m table, two Franka Pandas at
the session's bases holding their home posture under position control, five resting
blocks of the default 15 x 5 x 3 cm profile), lets it settle for 1 s, then times
`--steps` calls of stepSimulation at 240 Hz. It does this for the full scene and for
variants with a part taken away (no arms, one arm, no blocks, ...) and with other solver
iteration counts, and prints the median microseconds per step of `--repeat` runs, so the
share of each part can be read side by side. Pins itself to one CPU core. A session's own
step costs more: blocks touch each other and the arms, and the arms move
(`benchmarks/bench_physics.py` measures steps inside sessions).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time


def _step_us(p, data: str, arms: int = 2, blocks: int = 5, iters: int = 20, table: bool = True,
             motors: bool = True, arm_collisions: bool = True, steps: int = 2400) -> float:
    cid = p.connect(p.DIRECT)
    kw = {"physicsClientId": cid}
    p.setGravity(0, 0, -9.81, **kw)
    p.setTimeStep(1 / 240, **kw)
    p.setPhysicsEngineParameter(numSolverIterations=iters, numSubSteps=0, deterministicOverlappingPairs=1, **kw)
    if table:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.6, 0.025], **kw)
        p.createMultiBody(0, col, -1, [0, 0.3, -0.025], **kw)
    urdf = os.path.join(data, "franka_panda", "panda.urdf")
    q = p.getQuaternionFromEuler([0, 0, math.pi / 2])
    home = [0.0, -0.5, 0.0, -2.2, 0.0, 1.8, 0.785]
    for x in (-0.4, 0.4)[:arms]:
        body = p.loadURDF(urdf, [x, 0, 0], q, useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES, **kw)
        for j in range(7):
            p.resetJointState(body, j, home[j], **kw)
        if not arm_collisions:
            for link in range(-1, p.getNumJoints(body, **kw)):
                p.setCollisionFilterGroupMask(body, link, 0, 0, **kw)
        if motors:
            for j in range(7):
                p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=home[j], force=87,
                                        maxVelocity=2, **kw)
            for j in (9, 10):
                p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=0.04, force=40,
                                        maxVelocity=0.1, **kw)
    bcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.075, 0.025, 0.015], **kw)
    for i in range(blocks):
        p.createMultiBody(0.12, bcol, -1, [-0.3 + 0.15 * i, 0.5, 0.015], **kw)
    for _ in range(240):
        p.stepSimulation(**kw)
    t0 = time.perf_counter()
    for _ in range(steps):
        p.stepSimulation(**kw)
    us = (time.perf_counter() - t0) / steps * 1e6
    p.disconnect(cid)
    return us


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2400)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if args.steps < 1 or args.repeat < 1:
        ap.error("--steps and --repeat must be at least 1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import pybullet as p
    import pybullet_data

    data = pybullet_data.getDataPath()
    variants = [
        ("full scene (2 arms, table, 5 blocks, 20 iterations)", {}),
        ("no arms", {"arms": 0}),
        ("one arm", {"arms": 1}),
        ("no blocks", {"blocks": 0}),
        ("no table, no blocks", {"table": False, "blocks": 0}),
        ("no arms, no blocks", {"arms": 0, "blocks": 0}),
        ("arms without motors", {"motors": False}),
        ("one arm, no table, no blocks", {"arms": 1, "table": False, "blocks": 0}),
        ("... with the arm's collisions off", {"arms": 1, "table": False, "blocks": 0, "arm_collisions": False}),
        ("10 solver iterations", {"iters": 10}),
        ("50 solver iterations", {"iters": 50}),
    ]
    print(f"one core, {args.steps} steps at 240 Hz, median of {args.repeat} runs")
    print(f"{'scene':52s} {'us / step':>10s}")
    for name, kw in variants:
        us = statistics.median(_step_us(p, data, steps=args.steps, **kw) for _ in range(args.repeat))
        print(f"{name:52s} {us:10.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
