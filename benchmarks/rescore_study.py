"""Score the recorded sessions of a study again with the current metrics, without running them.

    python benchmarks/rescore_study.py runs/study-DIR --output runs/study-DIR-rescored

For every session of tasks with more than one goal variant (where the choice of variant is
what `subta.metrics` changed in session 11), the placed blocks are rebuilt from the
recording as the session loop builds them: the final block poses and grips from the last
tick of the log, the start poses from its first tick, and the order of the first release
(or slip) of each block from `events.jsonl`. They are scored with `placement_metrics` and
the session's own tolerances (`config.json`). As a check of the rebuild, the same blocks
scored against the goal variant the recording's `metrics.json` chose must give its errors
and counts back; a session where they do not is reported and kept as recorded. Sessions of
other tasks are copied unchanged. Writes `results.jsonl` into ``--output`` (for
`subta study --summarise`) and prints what changed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from subta.errors import UserError  # noqa: E402
from subta.geometry import Pose  # noqa: E402
from subta.metrics import placement_metrics  # noqa: E402
from subta.session.runner import _placed_blocks  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402


class _Grips:
    def __init__(self, grasped: dict):
        self.grasped = grasped


def _blocks(row: dict, names: list[str]) -> dict[str, Pose]:
    return {n: Pose(tuple(row[f"block.{n}.{a}"] for a in "xyz"), tuple(row[f"block.{n}.q{a}"] for a in "xyzw"))
            for n in names}


def _rescore(session: Path, task, record: dict) -> tuple[dict, str]:
    parts = sorted((session / "log").glob("*.parquet"))
    table = pa.concat_tables([pq.read_table(p) for p in parts])
    names = sorted({c.split(".")[1] for c in table.column_names if c.startswith("block.")})
    first = {c: table.column(c)[0].as_py() for c in table.column_names}
    last = {c: table.column(c)[table.num_rows - 1].as_py() for c in table.column_names}
    released: dict[str, float] = {}
    for line in (session / "events.jsonl").read_text(encoding="utf-8").splitlines():
        e = json.loads(line)
        if e.get("type") in ("release", "slip"):
            released.setdefault(e["block"], float(e["t_s"]))
    grips = _Grips({h: last.get(f"{h}.grasped") or None for h in ("left", "right")})
    placed = _placed_blocks(_blocks(last, names), _blocks(first, names), released, grips)
    cfg = json.loads((session / "config.json").read_text(encoding="utf-8"))["metrics"]
    goals = [(g.name, g.poses) for g in task.goals]
    old = placement_metrics(placed, [g for g in goals if g[0] == record.get("goal")] or goals,
                            cfg["pos_tol_m"], cfg["ori_tol_deg"], task.size_m)
    same = (old.n_correct == record["n_correct"] and old.n_placed == record["n_placed"]
            and all(_close(getattr(old, k), record[k]) for k in ("pos_err_m", "ori_err_deg")))
    if not same:
        return record, "rebuild differs from the recording; kept as recorded"
    new = placement_metrics(placed, goals, cfg["pos_tol_m"], cfg["ori_tol_deg"], task.size_m).as_dict()
    out = {**record, **new}
    if record["end_reason"] != "operator_done":
        out["success"] = False
    changed = [k for k in ("goal", "success", "n_correct", "pos_err_m", "ori_err_deg") if out[k] != record[k]]
    return out, ("changed: " + ", ".join(f"{k} {record[k]} -> {out[k]}" for k in changed)) if changed else ""


def _close(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="a `subta study --output` folder")
    ap.add_argument("--output", type=Path, required=True, help="folder for the rescored results.jsonl")
    args = ap.parse_args()
    src = args.study / "results.jsonl"
    if not src.is_file():
        print(f"error: {src}: no such file (not a `subta study` folder)", file=sys.stderr)
        return 2
    if args.output.resolve() == args.study.resolve():
        print("error: --output must not be the study folder (nothing recorded is overwritten)", file=sys.stderr)
        return 2
    lib = TaskLibrary()
    args.output.mkdir(parents=True, exist_ok=True)
    n_changed = n_kept = 0
    with (args.output / "results.jsonl").open("w", encoding="utf-8") as out:
        for n, line in enumerate(src.read_text(encoding="utf-8").splitlines(), 1):
            try:
                record = json.loads(line)
                task = lib.get(record["task"])
            except (ValueError, KeyError, UserError) as exc:
                print(f"error: {src}:{n}: not a session record ({str(exc).splitlines()[0]})", file=sys.stderr)
                return 2
            note = ""
            if len(task.goals) > 1:
                session = args.study / f"{record['task']}-{record['mode']}-seed{record['seed']}"
                record, note = _rescore(session, task, record)
            if note:
                print(f"{record['task']} {record['mode']} seed {record['seed']}: {note}")
                n_changed += note.startswith("changed")
                n_kept += note.startswith("rebuild")
            out.write(json.dumps(record) + "\n")
    print(f"{n_changed} sessions changed, {n_kept} kept as recorded; wrote {args.output / 'results.jsonl'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
