"""How far correctly placed blocks drift after they are let go, and how much of that is the anchor.

    python benchmarks/scan_settling.py STUDY_DIR [STUDY_DIR ...] [--mode m3] [--after-s 0.75]

The metric (``subta.metrics.placement_metrics``) scores every block against the target that
the anchor block's *final* pose gives it. So a block's final error has two parts: what the
block itself did after it was let go, and what the anchor did (a turned anchor turns every
target around it). For each correctly placed, non-anchor block (``metrics.json``
``per_block``) this scan takes the tick ``--after-s`` after the block's last release and
scores the block's pose with the metric's own frame choice (goal variant, anchor node, the
box symmetry of the anchor that fits the final poses best) three ways:

* *settled*: the block and the anchor both as they were at that tick;
* *block only*: the block's final pose against the anchor as it was at that tick (what the
  block itself moved afterwards);
* *final*: both final (the metric's figure; it is recomputed here, and the scan fails if it
  differs from ``metrics.json`` by more than 0.1 mm / 0.01 deg).

It also prints how far the anchor moved between that tick and the end (mean, degrees and
mm), and the final *tilt* of the block and of the anchor: the angle between the box axis
nearest the vertical and the vertical. Every goal block sits level, so an orientation error
well above the two tilts is a turn about the vertical (yaw). Means per task and over all
tasks. Reads ``events.jsonl``, ``metrics.json`` and the tick log. Exit code 2 on a missing
folder or a recording it cannot read.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _recordings import BadRecord, block_pose, missing_folder, read_events, read_log_rows, study_sessions  # noqa: E402

from subta.geometry import Pose  # noqa: E402
from subta.metrics import BOX_SYMMETRIES, box_angle_deg  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402


def _frame(anchor: Pose, sym: np.ndarray, node_pose: Pose) -> Pose:
    """World <- task frame when the anchor block sits at goal node pose ``node_pose``."""
    return anchor.compose(Pose.from_matrix(sym, np.zeros(3))).compose(node_pose.inverse())


def _tilt_deg(p: Pose) -> float:
    """Angle between the box axis nearest the vertical and the vertical, degrees."""
    r = p.rotation
    return float(np.degrees(np.arccos(min(1.0, max(abs(float(r[2, k])) for k in range(3))))))


def _err(block: Pose, target: Pose) -> tuple[float, float]:
    return float(np.linalg.norm(block.p - target.p)), box_angle_deg(block, target)


def scan_session(sess: Path, lib: TaskLibrary, after_ticks: int) -> tuple[str, list[dict]] | None:
    """Per correct non-anchor block of one session: its errors settled / block only / final, and
    the anchor's motion after its settling tick. None for a session with no such block."""
    try:
        m = json.loads((sess / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise BadRecord(f"{sess / 'metrics.json'}: unreadable ({err})") from None
    per = m.get("per_block") or []
    anchor = next((b for b in per if b.get("anchor")), None)
    correct = [b for b in per if b.get("correct") and not b.get("anchor")]
    if anchor is None or not correct:
        return None
    task = lib.get(m["task"])
    variant = next((g for g in task.goals if g.name == m.get("goal")), None)
    if variant is None:
        raise BadRecord(f"{sess / 'metrics.json'}: goal variant {m.get('goal')!r} is not one of task {m['task']!r}")
    last_release: dict[str, int] = {}
    for e in read_events(sess):
        if e.get("type") == "release" and "block" in e:
            last_release[e["block"]] = int(e["tick"])
    names = [anchor["block"]] + [b["block"] for b in correct]
    cols = ["tick"] + [f"block.{n}.{a}" for n in names for a in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    rows = read_log_rows(sess, cols)
    if not rows:
        raise BadRecord(f"{sess}: no tick log (log/*.parquet)")
    by_tick = {int(r["tick"]): r for r in rows}
    ticks = sorted(by_tick)
    final = by_tick[ticks[-1]]
    g_anchor = variant.poses[anchor["goal_node"]]
    a_end = block_pose(final, anchor["block"])
    # the anchor's box symmetry the metric chose: the one that fits the final poses best
    best_sym, best_total = None, math.inf
    for s in BOX_SYMMETRIES:
        t = _frame(a_end, s, g_anchor)
        total = sum(float(np.linalg.norm(block_pose(final, b["block"]).p - t.compose(variant.poses[b["goal_node"]]).p))
                    for b in correct)
        if total < best_total - 1e-12:
            best_sym, best_total = s, total
    out = []
    t_end = _frame(a_end, best_sym, g_anchor)
    for b in correct:
        name, node = b["block"], variant.poses[b["goal_node"]]
        fin = _err(block_pose(final, name), t_end.compose(node))
        if abs(fin[0] - b["pos_err_m"]) > 1e-4 or abs(fin[1] - b["ori_err_deg"]) > 1e-2:
            raise BadRecord(f"{sess / 'metrics.json'}: block {name}: recomputed error {fin} differs from the "
                            f"recorded ({b['pos_err_m']}, {b['ori_err_deg']})")
        rel = last_release.get(name)
        if rel is None:
            continue  # never let go by a hand (pushed into place): no settling tick
        tk = next((t for t in ticks if t >= rel + after_ticks), ticks[-1])
        row = by_tick[tk]
        a_then = block_pose(row, anchor["block"])
        t_then = _frame(a_then, best_sym, g_anchor)
        out.append({
            "settled": _err(block_pose(row, name), t_then.compose(node)),
            "block_only": _err(block_pose(final, name), t_then.compose(node)),
            "final": fin,
            "anchor_moved": (float(np.linalg.norm(a_end.p - a_then.p)), box_angle_deg(a_end, a_then)),
            "tilt": (_tilt_deg(block_pose(final, name)), _tilt_deg(a_end)),
        })
    return m["task"], out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="`subta study --output` folders")
    ap.add_argument("--mode", default="m3")
    ap.add_argument("--after-s", type=float, default=0.75, help="settling time after a release, seconds")
    ap.add_argument("--rate-hz", type=float, default=20.0, help="the sessions' control rate")
    args = ap.parse_args()
    if missing_folder(args.dirs, "scan_settling"):
        return 2
    lib = TaskLibrary()
    after = max(1, int(round(args.after_s * args.rate_hz)))
    per_task: dict[str, list[dict]] = collections.defaultdict(list)
    n = 0
    try:
        for sess, cfg in study_sessions(args.dirs):
            if str(cfg.get("mode", "")).lower() != args.mode.lower() and f"-{args.mode}-seed" not in sess.name:
                continue
            got = scan_session(sess, lib, after)
            n += 1
            if got is not None:
                per_task[got[0]].extend(got[1])
    except BadRecord as err:
        print(f"scan_settling: {err}", file=sys.stderr)
        return 2
    print(f"{n} sessions ({args.mode}); a block's settling tick: {args.after_s:g} s after its last release")
    print()
    print("Correctly placed non-anchor blocks, mean error (mm / deg): settled (block and anchor then), "
          "block only (block final, anchor then), final (the metric); the anchor's motion afterwards")
    print()
    print("| task | blocks | settled mm | settled deg | block only mm | block only deg | final mm | final deg "
          "| anchor moved mm | anchor turned deg | block tilt deg | anchor tilt deg |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    every: list[dict] = []
    for task in sorted(per_task) + ["all"]:
        v = every if task == "all" else per_task[task]
        if task != "all":
            every += v
        if not v:
            continue

        def mean(key: str, i: int, scale: float, v: list[dict] = v) -> str:
            return f"{scale * statistics.mean(x[key][i] for x in v):.{1 if scale > 1 else 2}f}"

        print(f"| {task} | {len(v)} | {mean('settled', 0, 1e3)} | {mean('settled', 1, 1)} | "
              f"{mean('block_only', 0, 1e3)} | {mean('block_only', 1, 1)} | {mean('final', 0, 1e3)} | "
              f"{mean('final', 1, 1)} | {mean('anchor_moved', 0, 1e3)} | {mean('anchor_moved', 1, 1)} | "
              f"{mean('tilt', 0, 1)} | {mean('tilt', 1, 1)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
