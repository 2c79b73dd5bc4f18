"""The session recording: a columnar tick log, an event log, and their readers.

The tick log is a folder of Parquet parts (``log/part-00000.parquet``...), one per
second of session time, each a complete file; a killed process loses at most the
part it was filling. pandas, polars and pyarrow read the folder as one table.
Events go to ``events.jsonl``, one JSON object per line, flushed as they happen.
"""

from __future__ import annotations

import array
import itertools
import json
from pathlib import Path
from typing import Any

from subta.contracts import HANDS, WorldState
from subta.errors import UserError
from subta.geometry import Pose

__all__ = ["Recorder", "read_log", "read_events", "pose_columns"]

_POSE_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def pose_columns(prefix: str) -> list[str]:
    return [f"{prefix}.{k}" for k in _POSE_KEYS]


_POSE_COLUMNS: dict[str, tuple[str, ...]] = {}  # prefix -> pose_columns(prefix), built once per prefix


def _put_pose(row: dict, prefix: str, pose: Pose | None) -> None:
    cols = _POSE_COLUMNS.get(prefix)
    if cols is None:
        if len(_POSE_COLUMNS) > 4096:
            _POSE_COLUMNS.clear()
        cols = _POSE_COLUMNS[prefix] = tuple(pose_columns(prefix))
    values = pose.as_list() if pose is not None else [float("nan")] * 7
    for c, v in zip(cols, values, strict=True):
        row[c] = float(v)


def _arrow_column(pa: Any, values: list) -> Any:
    """One column of a part as a pyarrow array, built from its buffers.

    ``pa.array`` on a list imports pandas the first time (0.3 s, half of a short session's
    log), only to ask whether the list is a pandas object. The tick rows hold plain
    Python floats, ints, bools and strings, so those columns are laid out directly, as
    ``pa.array`` would (float64, int64, bool, string; no nulls: a NaN stays a NaN). A
    column of anything else (a numpy scalar, None, mixed types) goes through
    ``pa.array`` as before.
    """
    n = len(values)
    kind = type(values[0])
    if not all(type(v) is kind for v in values):
        return pa.array(values)
    if kind is float:
        return pa.Array.from_buffers(pa.float64(), n, [None, pa.py_buffer(array.array("d", values))])
    if kind is bool:
        bits = bytearray((n + 7) // 8)  # Arrow booleans: one bit each, least significant first
        for i, v in enumerate(values):
            if v:
                bits[i >> 3] |= 1 << (i & 7)
        return pa.Array.from_buffers(pa.bool_(), n, [None, pa.py_buffer(bits)])
    if kind is int:
        try:
            data = array.array("q", values)
        except OverflowError:
            return pa.array(values)
        return pa.Array.from_buffers(pa.int64(), n, [None, pa.py_buffer(data)])
    if kind is str:
        enc = [v.encode("utf-8") for v in values]
        offsets = list(itertools.accumulate(map(len, enc), initial=0))
        if offsets[-1] >= 2**31:
            return pa.array(values)
        return pa.Array.from_buffers(pa.string(), n, [None, pa.py_buffer(array.array("i", offsets)),
                                                      pa.py_buffer(b"".join(enc))])
    return pa.array(values)


def tick_row(world: WorldState, block_names: list[str]) -> dict[str, Any]:
    """One flat row per tick: raw input, assisted command, robot, blocks, labels, beliefs."""
    row: dict[str, Any] = {"tick": world.tick, "t_s": world.t_s}
    op, cmd, rob = world.operator, world.command, world.robot
    for h in HANDS:
        _put_pose(row, f"{h}.hand", op.hands[h].pose if op else None)
        row[f"{h}.grip"] = float(op.hands[h].grip) if op else float("nan")
        _put_pose(row, f"{h}.ee_cmd", cmd.ee_target[h] if cmd else None)
        row[f"{h}.gripper_cmd"] = bool(cmd.gripper_closed[h]) if cmd else False
        _put_pose(row, f"{h}.ee", rob.ee[h] if rob else None)
        row[f"{h}.gripper_width_m"] = float(rob.gripper_width_m[h]) if rob else float("nan")
        row[f"{h}.grasped"] = (rob.grasped.get(h) or "") if rob else ""
        row[f"{h}.label"] = (op.labels.get(h) or "") if op else ""
        beh = world.behaviors.get(h)
        row[f"{h}.behavior"] = beh.get("state", "") if isinstance(beh, dict) else ""
        row[f"{h}.feedback"] = json.dumps(beh, default=str) if isinstance(beh, dict) else ""
    row["task_label"] = (op.task_label or "") if op else ""
    for b in block_names:
        _put_pose(row, f"block.{b}", rob.blocks.get(b) if rob else None)
        tb = world.blocks.get(b)
        _put_pose(row, f"tracked.{b}", tb.pose if tb else None)
        row[f"tracked.{b}.confidence"] = float(tb.confidence) if tb else 0.0
    row["intention"] = json.dumps(world.intention, default=str) if world.intention is not None else ""
    row["plan"] = json.dumps(world.plan, default=str) if world.plan is not None else ""
    return row


class Recorder:
    def __init__(self, out_dir: Path, block_names: list[str], rows_per_part: int):
        self.dir = Path(out_dir)
        self.log_dir = self.dir / "log"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for old in self.log_dir.glob("part-*.parquet"):
            old.unlink()
        self.block_names = block_names
        self.rows_per_part = max(1, rows_per_part)
        self._rows: list[dict] = []
        self._part = 0
        self._events = (self.dir / "events.jsonl").open("w", encoding="utf-8")
        self.n_events = 0

    def tick(self, world: WorldState) -> None:
        self._rows.append(tick_row(world, self.block_names))
        if len(self._rows) >= self.rows_per_part:
            self.flush()

    def event(self, event: dict) -> None:
        self._events.write(json.dumps(event, default=str) + "\n")
        self._events.flush()
        self.n_events += 1

    def flush(self) -> None:
        if not self._rows:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = list(self._rows[0])
        table = pa.Table.from_arrays([_arrow_column(pa, [r[c] for r in self._rows]) for c in cols], names=cols)
        tmp = self.log_dir / f".part-{self._part:05d}.tmp"
        # One part holds a second of ticks (20 rows at 20 Hz): compression, dictionaries and
        # column statistics cost most of the write at that size and save nothing.
        # Written to memory first, then to the file in one write: pyarrow writing to the file
        # itself makes a write call per column chunk (about a third of the part's cost at 100
        # columns). The bytes are the same.
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf, compression="none", use_dictionary=False, write_statistics=False)
        with open(tmp, "wb") as fh:
            fh.write(buf.getvalue())
        tmp.rename(self.log_dir / f"part-{self._part:05d}.parquet")  # atomic: readers never see half a part
        self._part += 1
        self._rows = []

    def close(self) -> None:
        self.flush()
        self._events.close()


def read_log(out_dir: str | Path):
    """The tick log of a session folder as a pyarrow Table (``.to_pandas()`` for pandas)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    log_dir = Path(out_dir) / "log"
    parts = sorted(log_dir.glob("part-*.parquet"))
    if not parts:
        raise UserError("no session log here (expected log/part-*.parquet)", file=str(out_dir),
                        hint="pass the output folder of `subta run`")
    tables = []
    for p in parts:
        try:
            tables.append(pq.read_table(p))
        except Exception as exc:  # noqa: BLE001 - any decode failure is a corrupt recording
            raise UserError(f"corrupt log part ({type(exc).__name__}: {exc})", file=str(p),
                            hint="the parts before it are intact; delete this one to replay the rest") from None
    return pa.concat_tables(tables)


def read_events(out_dir: str | Path) -> list[dict]:
    path = Path(out_dir) / "events.jsonl"
    out = []
    if not path.exists():
        return out
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise UserError(f"corrupt event line: {exc.msg}", file=str(path), line=i) from None
    return out
