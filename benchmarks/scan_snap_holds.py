"""How often a block held in Snap to Surface turned in the grip, over the sessions of studies.

    python benchmarks/scan_snap_holds.py runs/study-DIR [runs/study-DIR2 ...] [--by-task] [--deg 3]

While a hand is in Snap to Surface with a block grasped, the snap holds the EE still (the
block is being set down on its surface or target). On every such tick after the first of a
hold, the tick log gives the held block's turn since the tick before (the box angle,
symmetries ignored). Per mode (or task and mode) it prints the hold ticks, the ticks on which
the block turned by more than ``--deg`` degrees, the sessions with at least one, and the
largest turn. Folders are pooled; a session that appears in two of them is counted once. A
folder that does not exist exits with code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

from _recordings import POSE_FIELDS, block_pose, missing_folder, read_log_rows, study_sessions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.metrics import box_angle_deg  # noqa: E402

HANDS = ("left", "right")


def _scan_session(sess: Path, deg: float) -> tuple[int, int, float]:
    """(hold ticks, ticks turned more than ``deg``, largest turn) of one session."""
    import pyarrow.parquet as pq

    parts = sorted((sess / "log").glob("*.parquet"))
    if not parts:
        return 0, 0, 0.0
    blocks = sorted({c.split(".")[1] for c in pq.read_schema(parts[0]).names
                     if c.startswith("block.") and c.endswith(".x")})
    rows = read_log_rows(sess, ["tick", *(f"{h}.{c}" for h in HANDS for c in ("behavior", "grasped")),
                                *(f"block.{b}.{a}" for b in blocks for a in POSE_FIELDS)])
    holds, turned, most = 0, 0, 0.0
    prev: dict[str, tuple[str, object]] = {}
    for r in rows:
        for h in HANDS:
            b = r.get(f"{h}.grasped")
            if r.get(f"{h}.behavior") != "snap_to_surface" or not b or r.get(f"block.{b}.x") is None:
                prev.pop(h, None)
                continue
            pose = block_pose(r, b)
            last = prev.get(h)
            if last is not None and last[0] == b:
                a = box_angle_deg(last[1], pose)
                holds += 1
                turned += a > deg
                most = max(most, a)
            prev[h] = (b, pose)
    return holds, turned, most


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--by-task", action="store_true")
    ap.add_argument("--deg", type=float, default=3.0, help="a turn per tick above this counts")
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_snap_holds"):
        return 2
    stats: dict[tuple[str, str], list] = collections.defaultdict(lambda: [0, 0, 0, 0, 0.0])
    for sess, cfg in study_sessions(args.dirs):
        key = (str(cfg.get("mode")), str(cfg.get("task")) if args.by_task else "all")
        holds, turned, most = _scan_session(sess, args.deg)
        s = stats[key]
        s[0] += 1
        s[1] += holds
        s[2] += turned
        s[3] += turned > 0
        s[4] = max(s[4], most)
    print(f"Blocks held in Snap to Surface: ticks on which the held block turned by more than {args.deg:g} deg\n")
    print("| mode | task | sessions | hold ticks | turned | sessions with any | largest turn, deg |")
    print("|---|---|---|---|---|---|---|")
    for key in sorted(stats):
        n, holds, turned, with_any, most = stats[key]
        print(f"| {key[0].upper()} | {key[1]} | {n} | {holds} | {turned} | {with_any} | {most:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
