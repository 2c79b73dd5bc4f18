"""How far the open gripper moved sideways right after letting go of a block, and whether
that block moved, over the sessions of studies.

    python benchmarks/scan_withdrawals.py runs/study-DIR [runs/study-DIR2 ...] [--by-task]

For every behavior event `release_object -> free` ("block released": the fingers are open
and hold nothing) it reads the session's tick log (`log/*.parquet`) from that tick on:

* the largest horizontal distance the actual EE went from where it was at that tick while
  it was still less than `--clear-m` (3 cm) above that height (the fingers still around or
  just over the block; within `--window-s`, 1 s). This includes the person's own withdrawal
  (back along the gripper's approach axis, which is horizontal for a block stood up);
* over the same ticks, the largest horizontal change of the offset between the commanded EE
  and the operator's hand from the tick before (the system's part: a re-indexed grasp
  offset dropped at the release makes the command jump; the retargeting's scale is 1, so
  the offset is otherwise constant);
* whether the block let go had moved more than `--moved-m` (1 cm) `--after-s` (1.5 s) later.

Prints per mode (and task): the releases, the median and 90th percentile of each motion and
how many were over 1 cm, and how many released blocks moved. M1 has no
behavior events and is skipped. A folder that does not exist, or an unreadable line of an
`events.jsonl`, exits with code 2 and names it.
"""

from __future__ import annotations

import argparse
import collections
import math
import statistics
import sys
from pathlib import Path

from _recordings import BadRecord, missing_folder, read_events, study_sessions


def _quantile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    if not xs:
        return math.nan
    k = min(len(xs) - 1, max(0, int(math.ceil(q * len(xs))) - 1))
    return xs[k]


def _scan_session(sess: Path, args: argparse.Namespace) -> list[tuple[float, float, bool]]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    releases = [(int(e["tick"]), e["hand"], e["block"]) for e in read_events(sess)
                if e.get("type") == "behavior" and e.get("from") == "release_object" and e.get("to") == "free"
                and e.get("cause") == "block released" and e.get("block")]
    if not releases:
        return []
    parts = sorted((sess / "log").glob("*.parquet"))
    if not parts:
        return []
    names = pq.read_schema(parts[0]).names
    cols = [c for c in names
            if c in ("tick", "t_s") or ".ee." in c or ".ee_cmd." in c or ".hand." in c or c.startswith("block.")]
    tabs = [pq.read_table(part, columns=cols) for part in parts]  # only the columns it needs
    d = pa.concat_tables(tabs, promote_options="default").to_pydict()
    index = {tk: i for i, tk in enumerate(d["tick"])}
    ts = d["t_s"]
    rate = 1.0 / (ts[1] - ts[0]) if len(ts) > 1 and ts[1] > ts[0] else 20.0  # ticks per second
    win = int(round(args.window_s * rate))
    after = int(round(args.after_s * rate))
    out = []
    n = len(d["tick"])
    for tick, hand, block in releases:
        i0 = index.get(tick)
        if i0 is None or f"{hand}.ee.x" not in d or f"block.{block}.x" not in d:
            continue
        x0, y0, z0 = (d[f"{hand}.ee.{k}"][i0] for k in "xyz")
        ib = max(0, i0 - 1)
        ox, oy = (d[f"{hand}.ee_cmd.{k}"][ib] - d[f"{hand}.hand.{k}"][ib] for k in "xy")
        side = jump = 0.0
        for i in range(i0, min(n, i0 + win + 1)):
            if d[f"{hand}.ee.z"][i] - z0 >= args.clear_m:
                break
            side = max(side, math.hypot(d[f"{hand}.ee.x"][i] - x0, d[f"{hand}.ee.y"][i] - y0))
            jump = max(jump, math.hypot(d[f"{hand}.ee_cmd.x"][i] - d[f"{hand}.hand.x"][i] - ox,
                                        d[f"{hand}.ee_cmd.y"][i] - d[f"{hand}.hand.y"][i] - oy))
        j = min(n - 1, i0 + after)
        b0 = [d[f"block.{block}.{k}"][i0] for k in "xyz"]
        b1 = [d[f"block.{block}.{k}"][j] for k in "xyz"]
        moved = math.dist(b0, b1) > args.moved_m
        out.append((side, jump, moved))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--by-task", action="store_true")
    ap.add_argument("--clear-m", type=float, default=0.03)
    ap.add_argument("--window-s", type=float, default=1.0)
    ap.add_argument("--after-s", type=float, default=1.5)
    ap.add_argument("--moved-m", type=float, default=0.01)
    args = ap.parse_args(argv)
    if missing_folder(args.dirs, "scan_withdrawals"):
        return 2
    rows: dict[tuple[str, str], list[tuple[float, float, bool]]] = collections.defaultdict(list)
    for sess, cfg in study_sessions(args.dirs):
        mode = str(cfg.get("mode"))
        if mode == "m1":
            continue
        key = (mode, str(cfg.get("task")) if args.by_task else "all")
        try:
            rows[key] += _scan_session(sess, args)
        except BadRecord as err:
            print(f"scan_withdrawals: {err}", file=sys.stderr)
            return 2
    print(f"{'mode':5s} {'task':14s} {'releases':>8s} {'EE side med/p90 mm':>18s} {'>1cm':>5s} "
          f"{'cmd jump med/p90 mm':>19s} {'>1cm':>5s} {'block moved':>11s}")
    for (mode, task), xs in sorted(rows.items()):
        side = [s for s, _, _ in xs]
        jump = [j for _, j, _ in xs]
        cells = []
        for v in (side, jump):
            med = statistics.median(v) * 1e3 if v else math.nan
            cells.append(f"{med:8.1f} / {_quantile(v, 0.9) * 1e3:6.1f} {sum(x > 0.01 for x in v):5d}")
        print(f"{mode:5s} {task:14s} {len(xs):8d} {cells[0]:>24s} {cells[1]:>25s} {sum(m for _, _, m in xs):11d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
