"""How the operator's failed grasps ended and how Snap to Object ended, over the sessions of studies.

    python benchmarks/scan_grasps.py runs/study-DIR [runs/study-DIR2 ...] [--by-task] [--far-m 0.05]

Two tables, per mode (and task with ``--by-task``):

1. Every operator event ``grasp_failed`` (`events.jsonl`: the fingers closed but the block the
   person meant was not held within their grasp timeout), split by what the tick log
   (`log/*.parquet`) shows on the tick before it: the fingers held another block; they held
   nothing and the EE was within ``--far-m`` (5 cm) of the meant block (a miss at the block);
   or they held nothing more than that away (the block was no longer where the fingers
   closed: knocked, pushed, or the grasp pose was somewhere else).
2. Every behavior event ``-> snap_to_object`` (M2 and M3), by how that hand's next behavior
   event ended it: the EE reached the grasp pose (`align_with_object`), the snap timed out,
   the block moved, or the person overrode it (lifted, moved away sideways), or anything
   else (by its cause).

Folders are pooled; a session that appears in two of them is counted once. A folder that
does not exist, or an unreadable line of an `events.jsonl`, exits with code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
from pathlib import Path

from _recordings import BadRecord, missing_folder, read_events, study_sessions

GRASP_KINDS = ("held another block", "empty, at the block", "empty, away from it")
SNAP_ENDS = (("EE at grasp pose", "reached"), ("grasp pose not reached", "timed out"),
             ("block moved", "block moved"), ("override", "overridden"))


def _snap_end(cause: str) -> str:
    for key, name in SNAP_ENDS:
        if key in cause:
            return name
    return "other: " + cause[:40]


def _scan_session(sess: Path, far_m: float) -> tuple[collections.Counter, collections.Counter]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    events = read_events(sess)
    grasps: collections.Counter = collections.Counter()
    snaps: collections.Counter = collections.Counter()
    for i, e in enumerate(events):
        if e.get("type") == "behavior" and e.get("to") == "snap_to_object":
            nxt = next((x for x in events[i + 1:] if x.get("type") == "behavior" and x.get("hand") == e.get("hand")),
                       None)
            snaps[_snap_end(str(nxt.get("cause", ""))) if nxt else "session ended"] += 1
    failed = [e for e in events if e.get("event") == "grasp_failed" and e.get("hand") and e.get("block")]
    parts = sorted((sess / "log").glob("*.parquet"))
    if not failed or not parts:
        return grasps, snaps
    names = pq.read_schema(parts[0]).names
    cols = [c for c in names if c == "tick" or c.endswith(".grasped") or ".ee." in c or c.startswith("block.")]
    d = pa.concat_tables([pq.read_table(p, columns=cols) for p in parts], promote_options="default").to_pydict()
    index = {tk: k for k, tk in enumerate(d["tick"])}
    for e in failed:
        hand, block = e["hand"], e["block"]
        k = index.get(int(e["tick"]) - 1, index.get(int(e["tick"])))
        if k is None or f"{hand}.ee.x" not in d or f"block.{block}.x" not in d:
            continue
        if d.get(f"{hand}.grasped", [None] * (k + 1))[k]:
            grasps[GRASP_KINDS[0]] += 1
            continue
        gap = math.dist([d[f"{hand}.ee.{a}"][k] for a in "xyz"], [d[f"block.{block}.{a}"][k] for a in "xyz"])
        grasps[GRASP_KINDS[1] if gap <= far_m else GRASP_KINDS[2]] += 1
    return grasps, snaps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--by-task", action="store_true")
    ap.add_argument("--far-m", type=float, default=0.05)
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_grasps"):
        return 2
    grasps: dict[tuple[str, str], collections.Counter] = collections.defaultdict(collections.Counter)
    snaps: dict[tuple[str, str], collections.Counter] = collections.defaultdict(collections.Counter)
    sessions: collections.Counter = collections.Counter()
    for sess, cfg in study_sessions(args.dirs):
        key = (str(cfg.get("mode")), str(cfg.get("task")) if args.by_task else "all")
        try:
            g, s = _scan_session(sess, args.far_m)
        except BadRecord as err:
            print(f"scan_grasps: {err}", file=sys.stderr)
            return 2
        sessions[key] += 1
        grasps[key] += g
        snaps[key] += s
    print(f"Failed grasps (operator grasp_failed), by what the fingers held; 'away': the EE more than "
          f"{args.far_m * 100:.0f} cm from the meant block\n")
    print("| mode | task | sessions | failed grasps | " + " | ".join(GRASP_KINDS) + " |")
    print("|---|---|---|---|" + "---|" * len(GRASP_KINDS))
    for key in sorted(sessions):
        c = grasps[key]
        print(f"| {key[0].upper()} | {key[1]} | {sessions[key]} | {sum(c.values())} | "
              + " | ".join(str(c[k]) for k in GRASP_KINDS) + " |")
    print("\nSnap to Object, by how it ended\n")
    ends = [name for _, name in SNAP_ENDS]
    others = sorted({k for c in snaps.values() for k in c if k not in ends})
    print("| mode | task | snaps | " + " | ".join(ends + others) + " |")
    print("|---|---|---|" + "---|" * (len(ends) + len(others)))
    for key in sorted(sessions):
        if key[0] == "m1":
            continue
        c = snaps[key]
        print(f"| {key[0].upper()} | {key[1]} | {sum(c.values())} | " + " | ".join(str(c[k]) for k in ends + others)
              + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
