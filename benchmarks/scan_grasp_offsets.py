"""How well the held block's pose in the gripper is known: one reading at the grasp against
the mean over the carry (``behaviors.offset_average_ticks``), from recorded sessions.

    python benchmarks/scan_grasp_offsets.py runs/SESSION_OR_STUDY [...] [--settle 3] [--window 40]

For every grasp the snap behaviors took over (behavior event ``-> align_with_surface``), the
tick log gives the truth: the simulated block in the actual EE frame at the end of the carry. Against
it the script scores (1) the reading the behaviors take at the grasp, the tracked block in the
EE frame of that tick, and (2) the mean of up to ``--window`` readings over the carry (from
``--settle`` ticks after the grasp until the next Snap to Surface or release), each tracked
pose paired with the EE pose of the tick it was measured (the tracker's ``latency_ticks``
from the session's ``config.json``), as ``offset_average_ticks`` does. It reproduces the
averaging offline from the log; it does not read the behaviors' own state. Prints the
median and mean error of each, in mm and degrees. A folder may be a session or a study.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np
from _recordings import POSE_FIELDS, BadRecord, read_events, read_log_rows, study_sessions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _pose(row: dict, prefix: str):
    from subta.geometry import Pose

    return Pose(tuple(row[f"{prefix}.{a}"] for a in "xyz"), tuple(row[f"{prefix}.q{a}"] for a in "xyzw"))


def _err(a, b) -> tuple[float, float]:
    from subta.geometry import quat_angle_deg

    return 1000.0 * float(np.linalg.norm(a.p - b.p)), quat_angle_deg(a.q, b.q)


def _mean(offsets: list) -> object:
    from subta.geometry import Pose

    ps = np.array([o.p for o in offsets])
    q0 = offsets[0].q
    qs = np.array([o.q if float(o.q @ q0) >= 0 else -o.q for o in offsets])
    q = qs.sum(axis=0)
    return Pose(tuple(ps.mean(axis=0)), tuple(q / np.linalg.norm(q)))


def scan(sess: Path, cfg: dict, settle: int, window: int) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    # A tick row logs the robot as observed after that tick's step, and the tracked blocks the
    # tracker reported at its start from the row before's observation: the pose tracked on row k
    # was measured on row k - 1 - latency_ticks.
    lag = 1 + int((cfg.get("tracker") or {}).get("latency_ticks", 1) or 0)
    events = read_events(sess)
    grasps = [e for e in events if e.get("type") == "behavior" and e.get("to") == "align_with_surface"
              and e.get("block") and e.get("hand")]
    if not grasps:
        return []
    cols = ["tick"]
    for e in grasps:
        h, b = e["hand"], e["block"]
        cols += [f"{h}.ee.{a}" for a in POSE_FIELDS] + [f"{h}.grasped"]
        cols += [f"block.{b}.{a}" for a in POSE_FIELDS] + [f"tracked.{b}.{a}" for a in POSE_FIELDS]
    rows = {r["tick"]: r for r in read_log_rows(sess, sorted(set(cols)))}
    out = []
    for e in grasps:
        h, b, tk = e["hand"], e["block"], int(e["tick"])
        end = next((int(x["tick"]) for x in events if x.get("type") == "behavior" and x.get("hand") == h
                    and int(x.get("tick", 0)) > tk and x.get("to") in ("snap_to_surface", "release_object", "free")),
                   None)
        if tk not in rows:
            continue
        at_grasp = _pose(rows[tk], f"{h}.ee").inverse().compose(_pose(rows[tk], f"tracked.{b}"))
        readings, last = [], None
        for k in range(tk + settle, (end if end is not None else tk + settle + window)):
            if k not in rows or k - lag not in rows or rows[k].get(f"{h}.grasped") != b:
                break
            readings.append(_pose(rows[k - lag], f"{h}.ee").inverse().compose(_pose(rows[k], f"tracked.{b}")))
            last = k
        if not readings:
            continue
        # the truth where the snap would use the offset: the end of the carry
        truth = _pose(rows[last], f"{h}.ee").inverse().compose(_pose(rows[last], f"block.{b}"))
        out.append((_err(at_grasp, truth), _err(_mean(readings[-window:]), truth)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--settle", type=int, default=3, help="readings skipped after the grasp (ticks)")
    ap.add_argument("--window", type=int, default=40, help="readings averaged at most (the last ones)")
    args = ap.parse_args(argv)
    for d in args.dirs:
        if not d.is_dir():
            print(f"scan_grasp_offsets: {d}: no such folder", file=sys.stderr)
            return 2
    sessions = []
    for d in args.dirs:
        if (d / "events.jsonl").exists():
            import json

            sessions.append((d, json.loads((d / "config.json").read_text())))
        else:
            sessions.extend(study_sessions([d]))
    res = []
    try:
        for sess, cfg in sessions:
            res += scan(sess, cfg, args.settle, args.window)
    except BadRecord as err:
        print(f"scan_grasp_offsets: {err}", file=sys.stderr)
        return 2
    if not res:
        print("no grasps with a carry found")
        return 0
    print(f"{len(res)} grasps in {len(sessions)} sessions")
    print("| offset | median mm | median deg | mean mm | mean deg |")
    print("|---|---|---|---|---|")
    for i, name in enumerate(("one reading at the grasp", f"mean over the carry (<= {args.window})")):
        mm = [r[i][0] for r in res]
        dg = [r[i][1] for r in res]
        print(f"| {name} | {statistics.median(mm):.2f} | {statistics.median(dg):.2f} | "
              f"{statistics.fmean(mm):.2f} | {statistics.fmean(dg):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
