"""What the scan scripts share: the sessions of study folders and their event logs.

The scripts run as ``python benchmarks/scan_*.py``, so this folder is on their import path.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path


class BadRecord(ValueError):
    """A session's recording that cannot be read (named by file and line)."""


def missing_folder(dirs: list[Path], tool: str) -> bool:
    """Print which of ``dirs`` is not a folder (as ``tool``) and say whether one is missing."""
    for d in dirs:
        if not d.is_dir():
            print(f"{tool}: {d}: no such study folder", file=sys.stderr)
            return True
    return False


def study_sessions(dirs: list[Path]) -> Iterator[tuple[Path, dict]]:
    """Every session folder of the study folders with its resolved config; a session whose
    name came up in an earlier folder is skipped (folders are pooled), as is one without a
    readable ``config.json``."""
    seen = set()
    for d in dirs:
        for ev in sorted(d.glob("*/events.jsonl")):
            sess = ev.parent
            if sess.name in seen:
                continue
            seen.add(sess.name)
            try:
                with open(sess / "config.json") as fh:
                    cfg = json.load(fh)
            except (OSError, json.JSONDecodeError):
                continue
            yield sess, cfg


def read_metrics(sess: Path) -> dict | None:
    """The session's ``metrics.json``; None if it has none (a session still running or cut
    short); a file that is not JSON raises BadRecord naming it."""
    mfile = sess / "metrics.json"
    try:
        return json.loads(mfile.read_text(encoding="utf-8"))
    except OSError:
        return None
    except json.JSONDecodeError as err:
        raise BadRecord(f"{mfile}:{err.lineno}: not a metrics file ({err.msg})") from None


def read_events(sess: Path) -> list[dict]:
    """The session's ``events.jsonl``; a line that is not JSON raises BadRecord naming it."""
    out = []
    with open(sess / "events.jsonl") as fh:
        for n, line in enumerate(fh, 1):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise BadRecord(f"{sess / 'events.jsonl'}:{n}: not an event ({err.msg})") from None
    return out


def read_log_rows(sess: Path, columns: list[str]) -> list[dict]:
    """The session's tick log (`log/*.parquet`) as one dict per tick, with only those of
    ``columns`` the log has (reading only what is needed keeps a study's scan quick);
    [] without a log."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = sorted((sess / "log").glob("*.parquet"))
    if not parts:
        return []
    names = set(pq.read_schema(parts[0]).names)
    cols = [c for c in columns if c in names]
    return pa.concat_tables([pq.read_table(p, columns=cols) for p in parts], promote_options="default").to_pylist()


POSE_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def block_pose(row: dict, block: str):
    """Block ``block``'s simulated pose on a tick row of the log (``block.<name>.x`` ... ``.qw``)."""
    from subta.geometry import Pose

    return Pose(tuple(row[f"block.{block}.{a}"] for a in "xyz"), tuple(row[f"block.{block}.q{a}"] for a in "xyzw"))
