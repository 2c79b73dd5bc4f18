"""How well the robot held the commanded orientation when blocks were let go, and which
standing blocks toppled, over the sessions of a study.

    python benchmarks/scan_releases.py runs/study-DIR

For every `release` event: the angle between the actual and the commanded EE orientation
on the tick before (the gripper's half-turn symmetry taken into account), whether the
block was standing (its long axis vertical), and whether a standing block had fallen
(long axis no longer near vertical) 2 s later. Prints the counts. With `--turns`, the
standing blocks are also split by whether the wrist turned by more than 90 deg (the
gripper's half-turn twin, docs/robot.md) within 1 s of the release.

It also counts, from the operator's events, the placements whose last `adjust` look before
letting go still saw the block more than `--off-m` off its spot (above or beside it: the arm
held it away), and how many of those the person then saw more than 30 deg off (`placed`).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.geometry import Pose, quat_angle_deg  # noqa: E402


def _pose(row, pre: str) -> Pose:
    return Pose(tuple(row[f"{pre}.{a}"] for a in "xyz"), tuple(row[f"{pre}.q{a}"] for a in "xyzw"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="a `subta study --output` folder (one sub-folder per session)")
    ap.add_argument("--err-deg", type=float, default=5.0, help="orientation miss counted as large, deg")
    ap.add_argument("--off-m", type=float, default=0.05, help="a last look this far off counts as held away, m")
    ap.add_argument("--turns", action="store_true", help="split standing blocks by a wrist turn within 1 s")
    args = ap.parse_args()
    import pandas as pd

    counts: collections.Counter = collections.Counter()
    sessions = sorted(d for d in args.study.iterdir() if (d / "events.jsonl").is_file())
    if not sessions:
        print(f"{args.study}: no session folders with events.jsonl", file=sys.stderr)
        return 2
    held_away, held_away_off = 0, 0
    for d in sessions:
        last: dict[str, dict] = {}
        for line in (d / "events.jsonl").read_text().splitlines():
            e = json.loads(line)
            if e.get("type") != "operator":
                continue
            if e["event"] == "adjust":
                last[e["hand"]] = e
            elif e["event"] == "placed":
                a = last.pop(e["hand"], None)
                if a is not None and (a["gap_m"] > args.off_m or a["off_m"] > args.off_m):
                    held_away += 1
                    held_away_off += e["error_deg"] > 30.0
        parts = sorted((d / "log").glob("*.parquet"))
        if not parts:
            continue
        df = pd.concat([pd.read_parquet(f) for f in parts]).set_index("tick")
        for line in (d / "events.jsonl").read_text().splitlines():
            e = json.loads(line)
            if e.get("type") != "release":
                continue
            h, b, k = e["hand"], e["block"], e["tick"]
            if k - 1 not in df.index or k + 40 not in df.index:
                continue
            before, after = df.loc[k - 1], df.loc[k + 40]
            err = quat_angle_deg(_pose(before, f"{h}.ee").q, _pose(before, f"{h}.ee_cmd").q)
            err = min(err, 180.0 - err)
            r0 = _pose(before, f"block.{b}").rotation
            r1 = _pose(after, f"block.{b}").rotation
            standing = abs(r0[2, 0]) > 0.8
            fell = standing and abs(r1[2, 0]) < 0.7
            kind = "standing" if standing else "other"
            if args.turns and standing:
                q0 = _pose(before, f"{h}.ee").q
                turned = max(quat_angle_deg(q0, _pose(df.loc[kk], f"{h}.ee").q)
                             for kk in range(k, k + 21) if kk in df.index) > 90.0
                kind += ", wrist turned" if turned else ", no turn"
            counts[(kind, f"EE off > {args.err_deg:g} deg" if err > args.err_deg
                    else f"EE off <= {args.err_deg:g} deg", "toppled" if fell else "stayed")] += 1
    print(f"{len(sessions)} sessions in {args.study}")
    print("| block | EE orientation at release | after 2 s | releases |")
    print("|---|---|---|---|")
    for key, n in sorted(counts.items()):
        print(f"| {key[0]} | {key[1]} | {key[2]} | {n} |")
    print(f"\nplacements let go after a last look still more than {args.off_m:g} m off: {held_away} "
          f"({held_away_off} of them then more than 30 deg off)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
