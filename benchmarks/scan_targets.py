"""Where M3's placement error comes from: target snaps against the planner's targets.

    python benchmarks/scan_targets.py STUDY_DIR [STUDY_DIR ...] [--mode m3]

Reads recorded sessions (``events.jsonl``, ``metrics.json`` and the tick log) and prints
two tables.

1. Per task, for every release that ended a Snap to Surface onto a planned target (the
   event's cause names the planned target): the median horizontal distance and angle
   between the block and the nearest target of the plan in force when the snap began, at
   the release and 2 s later, and the median horizontal gap between the commanded and the
   actual end-effector at the tick before the release (how well the arm tracked the snap).
2. Over all tasks, the metric's error of the correctly placed, non-anchor blocks
   (``metrics.json`` ``per_block``), split by how the block was last let go (target snap,
   plane snap, no snap) and by whether the anchor block was knocked during the session.
3. Per task, the correctly placed non-anchor blocks last let go with a plane snap (not a
   target snap): where the plan in force when that snap began put its targets. Either it
   had no target yet (no frame: nothing placed, or no frontier), or the nearest target
   was farther than ``--snap-m`` from the block, or it was within that but turned by more
   than ``--snap-deg``, or it was within both. With the metric's mean error of each group.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from subta.geometry import Pose  # noqa: E402
from subta.metrics import box_angle_deg  # noqa: E402


def _events(d: Path) -> list[dict]:
    return [json.loads(line) for line in (d / "events.jsonl").read_text(encoding="utf-8").splitlines() if line]


def _releases(events: list[dict]) -> list[tuple[str, dict, dict | None]]:
    """(how, release event, snap event) for every release: how = target / plane / none."""
    snapping: dict[str, dict] = {}
    out = []
    for e in events:
        if e.get("type") == "behavior" and e.get("to") == "snap_to_surface":
            snapping[e["hand"]] = e
        elif e.get("type") == "behavior" and e.get("from") == "snap_to_surface" and e.get("to") != "release_object":
            snapping.pop(e["hand"], None)
        elif e.get("type") == "release":
            s = snapping.pop(e["hand"], None)
            if s is not None and s.get("block") == e["block"]:
                out.append(("target" if "planned target" in s["cause"] else "plane", e, s))
            else:
                out.append(("none", e, None))
    return out


def _block_pose(row, b: str) -> Pose:
    return Pose(tuple(float(row[f"block.{b}.{a}"]) for a in "xyz"),
                tuple(float(row[f"block.{b}.{a}"]) for a in ("qx", "qy", "qz", "qw")))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--mode", default="m3")
    ap.add_argument("--snap-m", type=float, default=0.06, help="the behaviors' target_snap_m (configs/m3.yaml)")
    ap.add_argument("--snap-deg", type=float, default=35.0, help="the behaviors' target_snap_deg")
    args = ap.parse_args()
    for root in args.dirs:
        if not Path(root).is_dir():
            print(f"error: {root}: no such folder (a `subta study --output` folder)", file=sys.stderr)
            return 2
    import pandas as pd

    per_task: dict[str, list[tuple[float, float, float, float, float]]] = collections.defaultdict(list)
    split: dict[tuple[str, bool], list[tuple[float, float]]] = collections.defaultdict(list)
    plane: dict[str, list[tuple[str, float, float, float]]] = collections.defaultdict(list)
    n_sessions = 0
    for root in args.dirs:
        for d in sorted(Path(p) for p in glob.glob(f"{root}/*-{args.mode}-seed*")):
            if not (d / "metrics.json").exists():
                continue
            n_sessions += 1
            m = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
            rel = _releases(_events(d))
            last = {e["block"]: how for how, e, _s in rel}
            anchor = next((b["block"] for b in m.get("per_block", []) if b.get("anchor")), None)
            knocked = any(k["block"] == anchor for k in m.get("knocked", []))
            for b in m.get("per_block", []):
                if b.get("correct") and not b.get("anchor"):
                    split[(last.get(b["block"], "none"), knocked)].append((b["pos_err_m"], b["ori_err_deg"]))
            snaps = [(e, s) for how, e, s in rel if how == "target"]
            last_rel = {e["block"]: (how, s) for how, e, s in rel}
            correct = {b["block"]: b for b in m.get("per_block", []) if b.get("correct") and not b.get("anchor")}
            plane_lets = [(b, last_rel[b][1]) for b in correct if last_rel.get(b, ("none",))[0] == "plane"]
            if not snaps and not plane_lets:
                continue
            parts = sorted((d / "log").glob("part-*.parquet"))
            df = pd.concat([pd.read_parquet(p) for p in parts]).set_index("tick")
            plans = df["plan"].ffill()
            last_tick = int(df.index[-1])
            task = d.name.split(f"-{args.mode}-seed")[0]
            for b, s in plane_lets:
                raw = plans.get(s["tick"])
                plan = json.loads(raw) if isinstance(raw, str) else None
                cands = [f["pose"] for f in (plan or {}).get("frontier") or [] if f.get("pose")]
                at = _block_pose(df.loc[int(s["tick"])], b)
                why, dist = "no target", math.nan
                if cands:
                    near = min(cands, key=lambda v: float(np.linalg.norm(np.asarray(v[:2]) - np.asarray(at.p[:2]))))
                    dist = float(np.linalg.norm(np.asarray(near[:2]) - np.asarray(at.p[:2])))
                    turned = box_angle_deg(at, Pose(tuple(near[:3]), tuple(near[3:]))) > args.snap_deg
                    why = "far" if dist > args.snap_m else ("turned" if turned else "within")
                plane[task].append((why, dist, correct[b]["pos_err_m"], correct[b]["ori_err_deg"]))
            for e, s in snaps:
                raw = plans.get(s["tick"])
                plan = json.loads(raw) if isinstance(raw, str) else None
                cands = [f["pose"] for f in (plan or {}).get("frontier") or [] if f.get("pose")]
                if not cands:
                    continue
                b, h, tk = e["block"], e["hand"], int(e["tick"])
                at = _block_pose(df.loc[tk], b)
                tgt_list = min(cands, key=lambda v: float(np.linalg.norm(np.asarray(v[:2]) - np.asarray(at.p[:2]))))
                tgt = Pose(tuple(tgt_list[:3]), tuple(tgt_list[3:]))
                later = _block_pose(df.loc[min(tk + 40, last_tick)], b)
                row = df.loc[tk - 1]
                track = float(np.hypot(row[f"{h}.ee_cmd.x"] - row[f"{h}.ee.x"], row[f"{h}.ee_cmd.y"] - row[f"{h}.ee.y"]))
                per_task[d.name.split(f"-{args.mode}-seed")[0]].append((
                    float(np.linalg.norm(np.asarray(at.p[:2]) - np.asarray(tgt.p[:2]))), box_angle_deg(at, tgt),
                    float(np.linalg.norm(np.asarray(later.p[:2]) - np.asarray(tgt.p[:2]))), box_angle_deg(later, tgt),
                    track))
    print(f"{n_sessions} sessions ({args.mode})")
    print()
    print("Target snaps: block against the planned target (median)")
    print()
    print("| task | target snaps | at release (mm) | at release (deg) | 2 s later (mm) | 2 s later (deg) "
          "| EE command-actual (mm) |")
    print("|---|---|---|---|---|---|---|")
    allv = []
    for task in sorted(per_task):
        v = per_task[task]
        allv += v
        med = [statistics.median(x[i] for x in v) for i in range(5)]
        print(f"| {task} | {len(v)} | {1000 * med[0]:.1f} | {med[1]:.2f} | {1000 * med[2]:.1f} | {med[3]:.2f} "
              f"| {1000 * med[4]:.1f} |")
    if allv:
        med = [statistics.median(x[i] for x in allv) for i in range(5)]
        print(f"| all | {len(allv)} | {1000 * med[0]:.1f} | {med[1]:.2f} | {1000 * med[2]:.1f} | {med[3]:.2f} "
              f"| {1000 * med[4]:.1f} |")
    print()
    print("Correctly placed non-anchor blocks (metrics.json), by how they were last let go (mean)")
    print()
    print("| let go | anchor knocked | blocks | position error (mm) | orientation error (deg) |")
    print("|---|---|---|---|---|")
    for (how, kn), v in sorted(split.items()):
        print(f"| {how} | {'yes' if kn else 'no'} | {len(v)} | {1000 * statistics.mean(x for x, _ in v):.1f} "
              f"| {statistics.mean(y for _, y in v):.2f} |")
    print()
    print(f"Correctly placed non-anchor blocks let go with a plane snap: the plan's nearest target when the snap "
          f"began (none; farther than {100 * args.snap_m:g} cm; nearer but turned over {args.snap_deg:g} deg; "
          f"within both). Block counts, the median distance of the far ones, and the metric's mean error")
    print()
    print("| task | plane snaps | no target | far | turned | within | far: median distance (cm) "
          "| position error (mm) | orientation error (deg) |")
    print("|---|---|---|---|---|---|---|---|---|")
    every = []
    for task in sorted(plane) + ["all"]:
        v = every if task == "all" else plane[task]
        if task != "all":
            every += v
        if not v:
            continue
        c = collections.Counter(w for w, *_ in v)
        far = [x for w, x, *_ in v if w == "far"]
        far_cm = f"{100 * statistics.median(far):.1f}" if far else "-"
        print(f"| {task} | {len(v)} | {c['no target']} | {c['far']} | {c['turned']} | {c['within']} | {far_cm} | "
              f"{1000 * statistics.mean(x[2] for x in v):.1f} | {statistics.mean(x[3] for x in v):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
