"""Scene states derived from a goal, for tests and the benchmark (numpy only).

Every function takes the goal poses (task frame: table z = 0, anchor at the origin), a
``random.Random`` and returns ``{block name: Pose}`` in the task frame. Names of goal
blocks are kept (``leg_left``...), extra blocks are ``x0, x1, ...``.
"""

from __future__ import annotations

import math
import random

import numpy as np

from subta.geometry import Pose, quat_from_rpy, quat_multiply, rotation_z

__all__ = ["partial", "drop_random", "misplace", "add_loose", "loose_band", "with_loose_rest", "CASE_TYPES",
           "make_case", "transform"]

_LIE_Z = 0.015  # half height of a lying 0.15 x 0.05 x 0.03 block


def partial(goal: dict[str, Pose], rng: random.Random, k: int | None = None) -> dict[str, Pose]:
    """The first ``k`` blocks in build order (a partly built structure)."""
    names = list(goal)
    k = rng.randint(1, len(names)) if k is None else k
    return {n: goal[n] for n in names[:k]}


def drop_random(goal: dict[str, Pose], rng: random.Random) -> dict[str, Pose]:
    """A random subset (possibly with unsupported blocks left in the air)."""
    names = list(goal)
    keep = [n for n in names if rng.random() < 0.6] or [names[0]]
    return {n: goal[n] for n in keep}


def misplace(poses: dict[str, Pose], rng: random.Random) -> dict[str, Pose]:
    """Turn one block to another resting orientation or shift it sideways."""
    out = dict(poses)
    name = rng.choice(list(out))
    p = out[name]
    if rng.random() < 0.5:
        turn = quat_from_rpy(*rng.choice([(math.pi / 2, 0, 0), (0, math.pi / 2, 0), (0, 0, math.pi / 2)]))
        out[name] = Pose(p.position, tuple(quat_multiply(p.q, turn)))
    else:
        d = rng.choice([-1, 1]) * rng.uniform(0.03, 0.06)
        out[name] = Pose(tuple(p.p + np.array([d, rng.uniform(-0.02, 0.02), 0.0])), p.quaternion)
    return out


def add_loose(poses: dict[str, Pose], rng: random.Random, n: int = 2) -> dict[str, Pose]:
    """Extra blocks lying on the table far from the structure and from each other."""
    out = dict(poses)
    for i in range(n):
        x = 0.6 + 0.3 * i
        out[f"x{i}"] = Pose((x, -0.4 + rng.uniform(-0.02, 0.02), _LIE_Z),
                            tuple(quat_from_rpy(0, 0, rng.uniform(-math.pi, math.pi))))
    return out


def loose_band(names: list[str], rng: random.Random, spacing_m: float = 0.20) -> dict[str, Pose]:
    """Blocks lying flat in a pick-up band in front of the structure, 20 cm apart, at random
    headings. 15 cm blocks at random headings can come within `h`'s neighbour gap, so some
    of them are related (the benchmark's `partial+loose` states rely on that)."""
    out = {}
    cols = 6
    for i, n in enumerate(names):
        r, c = divmod(i, cols)
        out[n] = Pose((-0.5 + spacing_m * c + rng.uniform(-0.01, 0.01), -0.35 - spacing_m * r, _LIE_Z),
                      tuple(quat_from_rpy(0, 0, rng.uniform(-math.pi, math.pi))))
    return out


def with_loose_rest(goal: dict[str, Pose], rng: random.Random, k: int | None = None) -> dict[str, Pose]:
    """The first ``k`` blocks built; all the other blocks still lie loose in the pick-up band."""
    names = list(goal)
    k = rng.randint(0, len(names)) if k is None else k
    out = {n: goal[n] for n in names[:k]}
    out.update(loose_band(names[k:], rng))
    return out


def transform(poses: dict[str, Pose], yaw: float, xyz: tuple[float, float, float]) -> dict[str, Pose]:
    """The same scene turned by ``yaw`` about z and moved by ``xyz`` (a world placement)."""
    t = Pose.from_matrix(rotation_z(yaw), np.asarray(xyz, dtype=float))
    return {n: t.compose(p) for n, p in poses.items()}


CASE_TYPES = ("partial", "partial+loose", "misplaced", "over-complete", "random-drop")


def make_case(kind: str, goal: dict[str, Pose], rng: random.Random) -> dict[str, Pose]:
    if kind == "partial":
        return partial(goal, rng)
    if kind == "partial+loose":
        return with_loose_rest(goal, rng)
    if kind == "misplaced":
        return misplace(partial(goal, rng, rng.randint(max(1, len(goal) // 2), len(goal))), rng)
    if kind == "over-complete":
        return add_loose(dict(goal), rng, rng.randint(1, 3))
    if kind == "random-drop":
        return drop_random(goal, rng)
    raise ValueError(f"unknown case type '{kind}'")
