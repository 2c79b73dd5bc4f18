"""How far the anchor (the first block set down) turned after it was set down, and what the hands
were doing meanwhile, over the sessions of studies.

    python benchmarks/scan_anchor.py runs/study-DIR [runs/study-DIR2 ...] [--by-task] [--successful]

The metrics take every target relative to the anchor's final pose (subta.metrics), so a turn
of the anchor after the other blocks were placed relative to it shows up in every block's
error. For each session with an anchor (`metrics.json`, `per_block`), the tick log gives the
anchor's pose on every tick from 0.5 s after it was first let go (`release` events) to the
end. Each tick's turn (the box angle between consecutive poses, symmetries ignored) while no
hand holds the anchor is summed, and attributed to what the hands were doing then, first match:

1. a hand in Snap to Surface or Release Object (setting a block down);
2. a hand carrying a block;
3. a hand going for a block (Approach, Snap to, Align with, Grasp Object);
4. the hands free (or M1, where there are no behaviors: `free` and carrying only).

`small` sums only the per-tick turns under 3 deg: the slow turning under a push, without
the anchor toppling over. `net` is the angle between the anchor's pose 0.5 s after its
*last* release and at the end (the median over the sessions). Folders are pooled; a session
that appears in two of them is counted once. A folder that does not exist, an unreadable
`events.jsonl` line or `metrics.json` exits with code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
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

KINDS = ("setting a block down", "carrying a block", "going for a block", "hands free")
_SETTING = ("snap_to_surface", "release_object")
_GOING = ("approach_object", "snap_to_object", "align_with_object", "grasp_object")
HANDS = ("left", "right")


def _kind(row: dict) -> str:
    states = [str(row.get(f"{h}.behavior") or "") for h in HANDS]
    if any(s in _SETTING for s in states):
        return KINDS[0]
    if any(row.get(f"{h}.grasped") for h in HANDS):
        return KINDS[1]
    if any(s in _GOING for s in states):
        return KINDS[2]
    return KINDS[3]


def _scan_session(sess: Path) -> tuple[collections.Counter, collections.Counter, float] | None:
    """(turn per kind, small turns per kind, net turn) of the session's anchor; None without one."""
    metrics = read_metrics(sess)
    if metrics is None:
        return None
    anchor = next((b.get("block") for b in metrics.get("per_block") or [] if b.get("anchor")), None)
    if anchor is None:
        return None
    rel = [int(e["tick"]) for e in read_events(sess) if e.get("type") == "release" and e.get("block") == anchor]
    if not rel:
        return None
    d = read_log_rows(sess, ["tick", *(f"block.{anchor}.{a}" for a in POSE_FIELDS),
                             *(f"{h}.{c}" for h in HANDS for c in ("behavior", "grasped"))])
    if not d or f"block.{anchor}.x" not in d[0]:
        return None
    turns: collections.Counter = collections.Counter()
    small: collections.Counter = collections.Counter()
    prev, first_pose, last_pose = None, None, None
    for row in d:
        if int(row["tick"]) < rel[0] + 10:
            continue
        pose = block_pose(row, anchor)
        if first_pose is None and int(row["tick"]) >= rel[-1] + 10:
            first_pose = pose
        held = any(row.get(f"{h}.grasped") == anchor for h in HANDS)
        if prev is not None and not held:
            a = box_angle_deg(prev, pose)
            if a > 1e-6:
                k = _kind(row)
                turns[k] += a
                if a < 3.0:
                    small[k] += a
        prev = last_pose = pose
    net = box_angle_deg(first_pose, last_pose) if first_pose is not None and last_pose is not None else 0.0
    return turns, small, net


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--by-task", action="store_true")
    ap.add_argument("--successful", action="store_true", help="only the sessions that succeeded")
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_anchor"):
        return 2
    turns: dict[tuple[str, str], collections.Counter] = collections.defaultdict(collections.Counter)
    small: dict[tuple[str, str], collections.Counter] = collections.defaultdict(collections.Counter)
    nets: dict[tuple[str, str], list[float]] = collections.defaultdict(list)
    for sess, cfg in study_sessions(args.dirs):
        if args.successful:
            try:
                if not json.loads((sess / "metrics.json").read_text(encoding="utf-8")).get("success"):
                    continue
            except (OSError, json.JSONDecodeError):
                continue
        key = (str(cfg.get("mode")), str(cfg.get("task")) if args.by_task else "all")
        try:
            got = _scan_session(sess)
        except BadRecord as err:
            print(f"scan_anchor: {err}", file=sys.stderr)
            return 2
        if got is None:
            continue
        t, s, net = got
        turns[key] += t
        small[key] += s
        nets[key].append(net)
    print("Turns of the anchor after it was set down (deg, summed over ticks), by what the hands were doing;"
          " small: ticks under 3 deg\n")
    head = " | ".join(f"{k}, all / small" for k in KINDS)
    print(f"| mode | task | sessions | all / small | {head} | net turn, median |")
    print("|---|---|---|---|" + "---|" * len(KINDS) + "---|")
    for key in sorted(nets):
        t, s = turns[key], small[key]
        cells = " | ".join(f"{t[k]:.0f} / {s[k]:.0f}" for k in KINDS)
        print(f"| {key[0].upper()} | {key[1]} | {len(nets[key])} | {sum(t.values()):.0f} / {sum(s.values()):.0f} | "
              f"{cells} | {statistics.median(nets[key]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
