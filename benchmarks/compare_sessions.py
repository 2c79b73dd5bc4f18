"""A pilot's sessions beside the same sessions (task, mode, seed) of a study.

    python benchmarks/compare_sessions.py --pilot runs/PILOT [runs/PILOT2 ...] --study runs/STUDY [runs/STUDY2 ...]

Pairs every session folder of the pilot folders with the study's folder of the same name
(``TASK-MODE-seedN``), and prints per task and mode: the pairs, successes, the pairs the pilot
won and lost (a success against a failure), mean progress, knocked blocks, the operator's
failed grasps and its ``snap_rejected`` events, pilot / study.
Sessions without a pair (or without ``metrics.json``, still running) are left out. A folder
that does not exist, or an unreadable ``metrics.json`` or ``events.jsonl`` line, exits with
code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
from pathlib import Path

from _recordings import BadRecord, missing_folder, read_events, study_sessions


def _load(sess: Path) -> dict:
    try:
        m = json.loads((sess / "metrics.json").read_text())
    except json.JSONDecodeError as err:
        raise BadRecord(f"{sess / 'metrics.json'}: not a metrics record ({err.msg})") from None
    events = read_events(sess)
    return {"success": bool(m.get("success")), "progress": float(m.get("progress") or 0.0),
            "knocked": len(m.get("knocked") or []),
            "grasp_failed": sum(e.get("event") == "grasp_failed" for e in events),
            "snap_rejected": sum(e.get("event") == "snap_rejected" for e in events)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pilot", nargs="+", type=Path, required=True)
    ap.add_argument("--study", nargs="+", type=Path, required=True)
    args = ap.parse_args(argv)
    if missing_folder(args.pilot + args.study, "compare_sessions"):
        return 2
    study = {sess.name: sess for sess, _ in study_sessions(args.study) if (sess / "metrics.json").exists()}
    rows: dict[tuple[str, str], list[tuple[dict, dict]]] = collections.defaultdict(list)
    try:
        for sess, cfg in study_sessions(args.pilot):
            other = study.get(sess.name)
            if other is None or not (sess / "metrics.json").exists():
                continue
            rows[(str(cfg.get("task")), str(cfg.get("mode")))].append((_load(sess), _load(other)))
    except BadRecord as err:
        print(f"compare_sessions: {err}", file=sys.stderr)
        return 2
    print("| task | mode | pairs | successes, pilot / study | won / lost | mean progress | knocked blocks "
          "| failed grasps | snap_rejected |")
    print("|---|---|---|---|---|---|---|---|---|")
    every = [pair for pairs in rows.values() for pair in pairs]
    for (task, mode), pairs in [*sorted(rows.items()), (("all", ""), every)]:
        if not pairs:
            continue

        def both(key: str, pairs=pairs) -> str:
            return f"{sum(p[key] for p, _ in pairs)} / {sum(s[key] for _, s in pairs)}"

        prog = (f"{100 * statistics.mean(p['progress'] for p, _ in pairs):.0f} / "
                f"{100 * statistics.mean(s['progress'] for _, s in pairs):.0f} %")
        won = sum(p["success"] and not o["success"] for p, o in pairs)
        lost = sum(o["success"] and not p["success"] for p, o in pairs)
        print(f"| {task} | {mode.upper()} | {len(pairs)} | {both('success')} | {won} / {lost} | {prog} | "
              f"{both('knocked')} | "
              f"{both('grasp_failed')} | {both('snap_rejected')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
