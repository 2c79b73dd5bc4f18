"""Wrist turns with a block in hand over the sessions of studies: how often an arm holding a
block spun its EE round for seconds on end, and what its hand's behavior was then.

    python benchmarks/scan_unwinds.py runs/study-DIR [runs/study-DIR2 ...] [--by-task] [--deg 4] [--ticks 20]

An arm whose IK restart moves it over to the wrist turned the other way round (docs/robot.md)
turns its EE at the angular speed limit, about 6 deg a tick, for 2-3 s: nearly a full turn of
joint 7, with the block in the fingers. From the tick log: a run of at least ``--ticks``
consecutive ticks on which a hand held a block (``<hand>.grasped``) and its EE turned by more
than ``--deg`` degrees since the tick before is one turn-round. Per mode (or task and mode) it
prints the sessions, the turn-rounds, the sessions with any, their summed EE turn and how many
began in each behavior state of the hand (M1 has none). Folders are pooled; a session that
appears in two of them is counted once. A folder that does not exist exits with code 2 and
names it.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

from _recordings import POSE_FIELDS, missing_folder, read_log_rows, study_sessions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.geometry import quat_angle_deg  # noqa: E402

HANDS = ("left", "right")


def scan_session(sess: Path, deg: float, ticks: int) -> list[tuple[str, float]]:
    """The turn-rounds of one session: (the hand's behavior where it began, summed EE turn, deg)."""
    cols = ["tick", *(f"{h}.{c}" for h in HANDS for c in ("behavior", "grasped")),
            *(f"{h}.ee.{a}" for h in HANDS for a in POSE_FIELDS[3:])]
    rows = read_log_rows(sess, cols)
    out = []
    for h in HANDS:
        prev_q, run, turned, began = None, 0, 0.0, ""
        for r in [*rows, {}]:  # the empty row ends a run still open at the end
            q = tuple(r.get(f"{h}.ee.q{a}") for a in "xyzw")
            held = bool(r.get(f"{h}.grasped")) and None not in q
            a = quat_angle_deg(prev_q, q) if held and prev_q is not None else 0.0
            if held and a > deg:
                if run == 0:
                    began = str(r.get(f"{h}.behavior") or "none")
                run += 1
                turned += a
            else:
                if run >= ticks:
                    out.append((began, turned))
                run, turned = 0, 0.0
            prev_q = q if held else None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--by-task", action="store_true")
    ap.add_argument("--deg", type=float, default=4.0, help="an EE turn per tick above this counts")
    ap.add_argument("--ticks", type=int, default=20, help="... on at least this many ticks in a row")
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_unwinds"):
        return 2
    stats: dict[tuple[str, str], dict] = collections.defaultdict(
        lambda: {"n": 0, "runs": 0, "with": 0, "deg": 0.0, "began": collections.Counter()})
    for sess, cfg in study_sessions(args.dirs):
        key = (str(cfg.get("mode")), str(cfg.get("task")) if args.by_task else "all")
        found = scan_session(sess, args.deg, args.ticks)
        s = stats[key]
        s["n"] += 1
        s["runs"] += len(found)
        s["with"] += bool(found)
        s["deg"] += sum(t for _, t in found)
        s["began"].update(b for b, _ in found)
    print(f"EE turned round with a block in hand: at least {args.ticks} ticks in a row, over {args.deg:g} deg each\n")
    print("| mode | task | sessions | turn-rounds | sessions with any | summed turn, deg | began in |")
    print("|---|---|---|---|---|---|---|")
    for key in sorted(stats):
        s = stats[key]
        began = ", ".join(f"{b} {n}" for b, n in s["began"].most_common()) or "-"
        print(f"| {key[0].upper()} | {key[1]} | {s['n']} | {s['runs']} | {s['with']} | {s['deg']:.0f} | {began} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
