"""Where the structures of a study first came apart: per session, the first tick on which a block
that had been set down turned by more than ``--min-deg`` in one tick while no hand held it, and
what the hand nearest to it was doing then.

    python benchmarks/scan_first_knocks.py runs/study-DIR [runs/study-DIR2 ...] [--task horse]
        [--failed] [--min-deg 3]

A block counts as set down from 0.5 s after its first ``release`` event on. The turn of a tick is
the box angle between its simulated poses on two consecutive ticks of the tick log (symmetries
ignored). The hand nearest the block (by the distance of its EE to the block's centre) decides the
kind, first match (the block's goal is the one the simulated person last took it for, from the
operator's ``grasp`` events, else its node in ``metrics.json``):

1. ``snap to surface``: that hand is in Snap to Surface (a plane or a target snap drives it);
2. ``carrying a block``: it holds another block;
3. ``going for a block``: it is in Approach, Snap to, Align with or Grasp Object;
4. ``just let go``: it let go of a block within the last second;
5. ``hand free``: anything else (in M1, which has no behaviors, every empty hand that has not just
   let go).

It prints one line per session (seed, success, tick and time, the block and its goal node from
``metrics.json``, the turn, the kind, and each hand's behavior, held block and EE distance), then
a count of the kinds per mode. Folders are pooled; a session in two of them is counted once. A
folder that does not exist, an unreadable ``events.jsonl`` line or ``metrics.json`` exits with
code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
from pathlib import Path

from _recordings import (
    POSE_FIELDS,
    BadRecord,
    block_pose,
    missing_folder,
    read_events,
    read_log_rows,
    read_metrics,
    study_sessions,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.metrics import box_angle_deg  # noqa: E402

HANDS = ("left", "right")
KINDS = ("snap to surface", "carrying a block", "going for a block", "just let go", "hand free")
_GOING = ("approach_object", "snap_to_object", "align_with_object", "grasp_object")


def _kind(row: dict, hand: str, let_go_t: float | None) -> str:
    beh = str(row.get(f"{hand}.behavior") or "")
    if beh == "snap_to_surface":
        return KINDS[0]
    if row.get(f"{hand}.grasped"):
        return KINDS[1]
    if beh in _GOING:
        return KINDS[2]
    if let_go_t is not None and float(row["t_s"]) - let_go_t <= 1.0:
        return KINDS[3]
    return KINDS[4]


def _first_knock(sess: Path, metrics: dict, min_deg: float) -> dict | None:
    """The session's first knock (a dict for the report), or None without one."""
    goal_of = {b.get("block"): b.get("goal_node") for b in metrics.get("per_block") or []}
    events = read_events(sess)
    first_release: dict[str, float] = {}
    releases: list[tuple[float, str]] = []  # (t, hand)
    meant: list[tuple[int, str, str]] = []  # (tick, block, goal) of the person's grasps
    for e in events:
        if e.get("type") == "operator" and e.get("event") == "grasp" and e.get("block"):
            meant.append((int(e["tick"]), str(e["block"]), str(e.get("goal"))))
        if e.get("type") == "release" and e.get("block"):
            first_release.setdefault(str(e["block"]), float(e["t_s"]))
            releases.append((float(e["t_s"]), str(e.get("hand"))))
    if not first_release:
        return None
    blocks = sorted(first_release)
    cols = ["tick", "t_s", *(f"block.{b}.{a}" for b in blocks for a in POSE_FIELDS),
            *(f"{h}.{c}" for h in HANDS for c in ("behavior", "grasped", "ee.x", "ee.y", "ee.z"))]
    rows = read_log_rows(sess, cols)
    prev = None
    for row in rows:
        if prev is None or not all(f"block.{b}.x" in row for b in blocks):
            prev = row
            continue
        t = float(row["t_s"])
        held = {row.get(f"{h}.grasped") for h in HANDS}
        for b in blocks:
            if b in held or t < first_release[b] + 0.5 - 1e-9:
                continue
            turn = box_angle_deg(block_pose(prev, b), block_pose(row, b))
            if turn <= min_deg:
                continue
            centre = tuple(float(row[f"block.{b}.{a}"]) for a in "xyz")
            dist = {h: math.dist(centre, tuple(float(row[f"{h}.ee.{a}"]) for a in "xyz")) for h in HANDS}
            near = min(HANDS, key=lambda h: dist[h])
            let_go = max((rt for rt, rh in releases if rh == near and rt <= t), default=None)
            hands = "; ".join(f"{h}: {row.get(f'{h}.behavior') or '-'}"
                              f"{' holding ' + str(row.get(f'{h}.grasped')) if row.get(f'{h}.grasped') else ''}"
                              f", EE {dist[h] * 100:.1f} cm" for h in HANDS)
            goal = next((g for k, mb, g in reversed(meant) if mb == b and k <= int(row["tick"])), goal_of.get(b))
            return {"tick": int(row["tick"]), "t_s": t, "block": b, "goal": goal, "turn": turn,
                    "kind": _kind(row, near, let_go), "hands": hands}
        prev = row
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--task", help="only this task's sessions")
    ap.add_argument("--failed", action="store_true", help="only the sessions that failed")
    ap.add_argument("--min-deg", type=float, default=3.0, help="a knock: a turn over this in one tick (deg)")
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_first_knocks"):
        return 2
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    sessions: collections.Counter = collections.Counter()
    for sess, cfg in study_sessions(args.dirs):
        if args.task and cfg.get("task") != args.task:
            continue
        try:
            metrics = read_metrics(sess)
            if metrics is None:
                continue
            success = bool(metrics.get("success"))
            if args.failed and success:
                continue  # its tick log is not read
            got = _first_knock(sess, metrics, args.min_deg)
        except BadRecord as err:
            print(f"scan_first_knocks: {err}", file=sys.stderr)
            return 2
        mode = str(cfg.get("mode")).upper()
        sessions[mode] += 1
        if got is None:
            counts[mode]["no knock"] += 1
            print(f"{sess.name}: success {success}, no knock")
            continue
        counts[mode][got["kind"]] += 1
        print(f"{sess.name}: success {success}, tick {got['tick']} ({got['t_s']:.2f} s), {got['block']} "
              f"({got['goal']}) turned {got['turn']:.1f} deg: {got['kind']} ({got['hands']})")
    kinds = (*KINDS, "no knock")
    print(f"\nFirst knock per session (a set-down block turning over {args.min_deg:g} deg in a tick), "
          "by what the nearest hand was doing\n")
    print("| mode | sessions | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for mode in sorted(sessions):
        print(f"| {mode} | {sessions[mode]} | " + " | ".join(str(counts[mode][k]) for k in kinds) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
