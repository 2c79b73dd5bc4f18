"""The intention dataset: simulated sessions converted to a LeRobot-like episode layout.

Layout (one Parquet file per episode, written as soon as the episode is done)::

    DIR/
      data/chunk-000/episode_000000.parquet
      meta/info.json        # features (dtype, shape), fps, label names, generator config, counts
      meta/episodes.jsonl   # one line per finished episode

Each episode row is one 20 Hz tick. Columns (all scalar, so pandas, polars and pyarrow
read them without extension types):

* ``episode_index``, ``frame_index``, ``timestamp`` (s), ``subject`` (int), ``task`` (str), ``seed``
* ``hand.{left,right}.{x,y,z,qx,qy,qz,qw}``: the operator's hand poses (VR controllers)
* ``ee.{left,right}.{...}``: the robot's end-effector poses
* ``block.{0..4}.{...}``: the *tracked* block poses (what an estimator sees at run time),
  block ``i`` is the session's ``b{i}``; absent blocks (tasks with fewer than 5) are NaN
* ``gt_block.{0..4}.{...}``: the simulator's ground-truth block poses, same padding
* ``n_blocks``: how many of the five block slots are real
* ``left_action``, ``right_action``: class index into ``ACTIONS``
* ``task.<name>``: the multi-hot task label (1 for the task and every task it contains)

This module needs numpy and pyarrow only; torch is not imported here.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from subta.contracts import ACTIONS, HANDS
from subta.errors import UserError

__all__ = ["MAX_BLOCKS", "FPS", "POSE_KEYS", "study_tasks", "generate", "write_episode", "read_info",
           "episode_files", "read_episode", "windows", "Windows", "session_to_episode", "Progress",
           "hand_columns", "block_columns", "new_info", "plan_episodes", "window_starts"]

MAX_BLOCKS = 5
FPS = 20
POSE_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw")
CHUNK = "chunk-000"
FORMAT = "subta-intention-dataset/1"


def hand_columns(prefix: str = "hand") -> list[str]:
    return [f"{prefix}.{h}.{k}" for h in HANDS for k in POSE_KEYS]


def block_columns(prefix: str = "block", n: int = MAX_BLOCKS) -> list[str]:
    return [f"{prefix}.{i}.{k}" for i in range(n) for k in POSE_KEYS]


def study_tasks(lib: Any = None, max_blocks: int = MAX_BLOCKS) -> list[str]:
    """The study's tasks: every library task with at most ``max_blocks`` blocks, sorted."""
    from subta.tasks.library import TaskLibrary

    lib = lib or TaskLibrary()
    return [t.name for t in lib.all() if t.n_blocks <= max_blocks]


# --- progress bar ----------------------------------------------------------------------------


class Progress:
    """A dependency-free progress bar on stderr (one line, redrawn in place)."""

    def __init__(self, total: int, label: str = "", enabled: bool = True, stream: Any = None):
        self.total = max(1, int(total))
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.n = 0
        self.t0 = time.perf_counter()
        self.note = ""
        self._drawn = False

    def update(self, n: int = 1, note: str = "") -> None:
        self.n += n
        self.note = note
        self.draw()

    def draw(self) -> None:
        if not self.enabled:
            return
        frac = min(1.0, self.n / self.total)
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        el = time.perf_counter() - self.t0
        eta = el / self.n * (self.total - self.n) if self.n else float("nan")
        eta_s = _fmt_s(eta) if math.isfinite(eta) else "?"
        line = f"\r{self.label} [{bar}] {self.n}/{self.total} {_fmt_s(el)} elapsed, eta {eta_s} {self.note}"
        self.stream.write(line[:160].ljust(100))
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


# --- conversion ------------------------------------------------------------------------------


def _pose_array(table: Any, prefix: str) -> np.ndarray:
    cols = [f"{prefix}.{k}" for k in POSE_KEYS]
    if not all(c in table.column_names for c in cols):
        return np.full((table.num_rows, 7), np.nan, dtype=np.float32)
    return np.stack([np.asarray(table.column(c).to_numpy(zero_copy_only=False), dtype=np.float32)
                     for c in cols], axis=1)


def session_to_episode(log: Any, *, episode_index: int, subject: int, task: str, seed: int,
                       task_names: list[str], overlap: dict[str, list[str]]) -> Any:
    """One session tick log (pyarrow Table from ``read_log``) as an episode table."""
    import pyarrow as pa

    n = log.num_rows
    names = sorted(c[len("block."):-len(".x")] for c in log.column_names
                   if c.startswith("block.") and c.endswith(".x"))
    # Session blocks are b0..b{n-1}; sort numerically so b10 would follow b9.
    names.sort(key=lambda s: (len(s), s))
    if len(names) > MAX_BLOCKS:
        raise UserError(f"session has {len(names)} blocks, the dataset holds at most {MAX_BLOCKS}",
                        field="task", hint=f"use tasks with at most {MAX_BLOCKS} blocks")
    cols: dict[str, Any] = {
        "episode_index": np.full(n, episode_index, dtype=np.int64),
        "frame_index": np.arange(n, dtype=np.int64),
        "timestamp": np.asarray(log.column("t_s").to_numpy(), dtype=np.float32),
        "subject": np.full(n, subject, dtype=np.int64),
        "task": pa.array([task] * n, type=pa.string()),
        "seed": np.full(n, seed, dtype=np.int64),
    }
    for src, dst in (("hand", "hand"), ("ee", "ee")):
        for h in HANDS:
            arr = _pose_array(log, f"{h}.{src}")
            for j, k in enumerate(POSE_KEYS):
                cols[f"{dst}.{h}.{k}"] = arr[:, j]
    for src, dst in (("tracked", "block"), ("block", "gt_block")):
        for i in range(MAX_BLOCKS):
            arr = (_pose_array(log, f"{src}.{names[i]}") if i < len(names)
                   else np.full((n, 7), np.nan, dtype=np.float32))
            for j, k in enumerate(POSE_KEYS):
                cols[f"{dst}.{i}.{k}"] = arr[:, j]
    cols["n_blocks"] = np.full(n, len(names), dtype=np.int64)
    for h in HANDS:
        labels = log.column(f"{h}.label").to_pylist()
        idx = np.empty(n, dtype=np.int64)
        for t, lab in enumerate(labels):
            if lab not in ACTIONS:
                if lab in ("", None):
                    lab = "idle"
                else:
                    raise UserError(f"unknown action label '{lab}' at tick {t}", field=f"{h}.label",
                                    hint=f"labels must be one of {', '.join(ACTIONS)}")
            idx[t] = ACTIONS.index(lab)
        cols[f"{h}_action"] = idx
    hot = set(overlap.get(task, [task]))
    for name in task_names:
        cols[f"task.{name}"] = np.full(n, 1 if name in hot else 0, dtype=np.int8)
    return pa.table(cols)


def _features(table: Any) -> dict[str, dict]:
    return {f.name: {"dtype": str(f.type), "shape": [1]} for f in table.schema}


def episode_files(dataset_dir: str | Path) -> list[Path]:
    return sorted((Path(dataset_dir) / "data").glob("chunk-*/episode_*.parquet"))


def read_info(dataset_dir: str | Path) -> dict:
    path = Path(dataset_dir) / "meta" / "info.json"
    if not path.exists():
        raise UserError("not an intention dataset (meta/info.json missing)", file=str(dataset_dir),
                        hint="make one with `subta dataset generate --output DIR`")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise UserError(f"corrupt JSON: {exc.msg}", file=str(path), line=exc.lineno) from None
    for key in ("task_names", "action_names", "fps", "max_blocks"):
        if key not in info:
            raise UserError(f"missing key '{key}'", file=str(path), field=key)
    return info


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def write_episode(dataset_dir: str | Path, table: Any, meta: dict, info: dict) -> Path:
    """Add one episode: its Parquet file (atomically), a line in episodes.jsonl, info.json counts."""
    import pyarrow.parquet as pq

    root = Path(dataset_dir)
    (root / "data" / CHUNK).mkdir(parents=True, exist_ok=True)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    idx = int(meta["episode_index"])
    path = root / "data" / CHUNK / f"episode_{idx:06d}.parquet"
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    with (root / "meta" / "episodes.jsonl").open("a", encoding="utf-8") as f:
        f.write(json.dumps(meta) + "\n")
    info = dict(info)
    info["features"] = _features(table)
    info["total_episodes"] = int(info.get("total_episodes", 0)) + 1
    info["total_frames"] = int(info.get("total_frames", 0)) + table.num_rows
    subjects = set(info.get("subjects", []))
    subjects.add(int(meta["subject"]))
    info["subjects"] = sorted(subjects)
    _write_json_atomic(root / "meta" / "info.json", info)
    return path


def new_info(task_names: list[str], generator: dict) -> dict:
    import subta

    return {
        "format": FORMAT,
        "subta_version": getattr(subta, "__version__", "unknown"),
        "fps": FPS,
        "max_blocks": MAX_BLOCKS,
        "chunks": [CHUNK],
        "data_path": "data/{chunk}/episode_{episode_index:06d}.parquet",
        "action_names": list(ACTIONS),
        "task_names": list(task_names),
        "hands": list(HANDS),
        "pose_keys": list(POSE_KEYS),
        "groups": {
            "hands": hand_columns("hand"),
            "blocks": block_columns("block"),
            "gt_blocks": block_columns("gt_block"),
            "ee": hand_columns("ee"),
            "task_multi_hot": [f"task.{t}" for t in task_names],
        },
        "notes": "block.* are tracked poses (estimator input), gt_block.* simulator ground truth; "
                 "block slots >= n_blocks are NaN. Labels: left_action/right_action index action_names.",
        "generator": generator,
        "total_episodes": 0,
        "total_frames": 0,
        "subjects": [],
    }


@dataclass
class PlannedEpisode:
    episode_index: int
    subject: int
    task: str
    seed: int


def plan_episodes(subjects: list[int], episodes_per_subject: int, tasks: list[str], seed: int) -> list[PlannedEpisode]:
    """Which session each episode is: tasks cycle per subject (offset by subject), seeds random."""
    out = []
    for si, subj in enumerate(subjects):
        for e in range(episodes_per_subject):
            rng = np.random.default_rng([int(seed), int(subj), e])
            out.append(PlannedEpisode(len(out), int(subj), tasks[(e + si) % len(tasks)],
                                      int(rng.integers(0, 2**31 - 1))))
    return out


def generate(subjects: int | list[int], episodes_per_subject: int, output: str | Path,
             tasks: list[str] | None = None, seed: int = 0, config: str | Path | None = None,
             progress: bool = True, sets: list[str] = (), resume: bool = True) -> dict:
    """Run simulated M1 sessions and write them as a dataset; returns the final info.json.

    ``subjects``: a count (subjects 0..K-1) or explicit subject ids of the synthetic
    operator's population. Each subject does ``episodes_per_subject`` sessions, cycling
    over ``tasks`` (default: the study tasks), each with its own random seed (block
    layout, noise). An interrupted run is usable as is; run the same command again to
    finish it (episodes already written are skipped).
    """
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.recorder import read_log
    from subta.session.runner import run_session
    from subta.tasks.library import TaskLibrary

    subj_list = list(range(int(subjects))) if isinstance(subjects, int) else [int(s) for s in subjects]
    if not subj_list:
        raise UserError("no subjects", field="subjects", hint="e.g. --subjects 12")
    if episodes_per_subject < 1:
        raise UserError("episodes per subject must be at least 1", field="episodes")
    manager = get_manager()
    lib = TaskLibrary(dirs=manager.task_dirs())
    all_study = study_tasks(lib)
    tasks = list(tasks) if tasks else all_study
    for t in tasks:
        if t not in all_study:
            raise UserError(f"task '{t}' is not a study task (available: {', '.join(all_study)})", field="tasks")
    overlap_all = lib.overlap()
    overlap = {t: [x for x in overlap_all[t] if x in all_study] for t in all_study}
    generator = {"subjects": subj_list, "episodes_per_subject": int(episodes_per_subject), "tasks": tasks,
                 "seed": int(seed), "config": str(config) if config else None, "sets": list(sets),
                 "mode": "m1"}
    root = Path(output)
    info_path = root / "meta" / "info.json"
    done: set[int] = set()
    if info_path.exists():
        info = read_info(root)
        if not resume:
            raise UserError("output folder already holds a dataset", file=str(root),
                            hint="choose another --output or delete it")
        if info.get("generator") != generator:
            raise UserError("output folder holds a dataset made with other settings", file=str(info_path),
                            field="generator", hint="choose another --output, or repeat the original command")
        eps_path = root / "meta" / "episodes.jsonl"
        if eps_path.exists():
            for line in eps_path.read_text(encoding="utf-8").splitlines():
                if line.strip():
                    done.add(int(json.loads(line)["episode_index"]))
    else:
        root.mkdir(parents=True, exist_ok=True)
        info = new_info(all_study, generator)
        (root / "meta").mkdir(parents=True, exist_ok=True)
        _write_json_atomic(info_path, info)
    plan = [p for p in plan_episodes(subj_list, episodes_per_subject, tasks, seed) if p.episode_index not in done]
    bar = Progress(len(plan), "episodes", enabled=progress)
    bar.draw()
    try:
        for ep in plan:
            sets_ep = [*sets, f"operator.subject={ep.subject}"]
            with tempfile.TemporaryDirectory(prefix="subta-ds-") as tmp:
                rc = load_config(config, sets=sets_ep,
                                 overrides={"task": ep.task, "seed": ep.seed, "mode": "m1", "output": tmp})
                res = run_session(rc, manager, output_dir=Path(tmp))
                if res.reason == "interrupted":  # Ctrl-C inside the session: keep no half episode
                    raise KeyboardInterrupt
                log = read_log(tmp)
            table = session_to_episode(log, episode_index=ep.episode_index, subject=ep.subject, task=ep.task,
                                       seed=ep.seed, task_names=all_study, overlap=overlap)
            meta = {"episode_index": ep.episode_index, "subject": ep.subject, "task": ep.task, "seed": ep.seed,
                    "length": table.num_rows, "end_reason": res.reason,
                    "success": bool(res.metrics.get("success", False)),
                    "tasks": overlap.get(ep.task, [ep.task])}
            write_episode(root, table, meta, info)
            info = read_info(root)
            bar.update(1, f"{ep.task} s{ep.subject} ({res.reason})")
    finally:
        bar.close()
    return read_info(root)


# --- reading ---------------------------------------------------------------------------------


def read_episode(path: str | Path) -> Any:
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path)
    except Exception as exc:  # noqa: BLE001
        raise UserError(f"corrupt episode file ({type(exc).__name__}: {exc})", file=str(path),
                        hint="delete it and its line in meta/episodes.jsonl, then re-run generate") from None


@dataclass
class Windows:
    """Fixed-length windows of a dataset; labels are those of each window's last tick."""

    hands: np.ndarray        # (N, L, 2, 7) float32
    blocks: np.ndarray       # (N, L, 5, 7) float32, NaN filled (forward, then 0)
    block_mask: np.ndarray   # (N, 5) bool, the real block slots
    left: np.ndarray         # (N,) int64
    right: np.ndarray        # (N,) int64
    task: np.ndarray         # (N, n_tasks) float32 multi-hot
    subject: np.ndarray      # (N,) int64
    episode: np.ndarray      # (N,) int64
    task_names: list[str]
    action_names: list[str]

    def __len__(self) -> int:
        return int(self.left.shape[0])

    def subset(self, idx: np.ndarray) -> Windows:
        return Windows(self.hands[idx], self.blocks[idx], self.block_mask[idx], self.left[idx], self.right[idx],
                       self.task[idx], self.subject[idx], self.episode[idx], self.task_names, self.action_names)


def _ffill(a: np.ndarray) -> np.ndarray:
    """Forward-fill NaN rows along axis 0 (tracker dropouts), then zeros."""
    a = a.copy()
    bad = np.isnan(a).any(axis=-1)
    if bad.any():
        last = None
        for t in range(a.shape[0]):
            if bad[t]:
                if last is not None:
                    a[t] = last
            else:
                last = a[t]
        a[np.isnan(a)] = 0.0
    return a


def window_starts(n_frames: int, length: int, stride: int) -> range:
    if n_frames < length:
        return range(0)
    return range(0, n_frames - length + 1, stride)


def windows(dataset_dir: str | Path, length: int = 60, stride: int = 20) -> Windows:
    """Cut every episode into windows of ``length`` ticks every ``stride`` ticks (3 s / 1 s at 20 Hz)."""
    if length < 2 or stride < 1:
        raise UserError("window length must be >= 2 and stride >= 1", field="length")
    info = read_info(dataset_dir)
    task_names = info["task_names"]
    files = episode_files(dataset_dir)
    if not files:
        raise UserError("dataset has no episodes", file=str(dataset_dir),
                        hint="run `subta dataset generate` into it")
    hc, bc = hand_columns("hand"), block_columns("block")
    tc = [f"task.{t}" for t in task_names]
    out: dict[str, list] = {k: [] for k in ("hands", "blocks", "mask", "left", "right", "task", "subject",
                                            "episode")}
    for f in files:
        t = read_episode(f)
        missing = [c for c in (*hc, *bc, *tc, "n_blocks", "left_action", "right_action", "subject",
                               "episode_index") if c not in t.column_names]
        if missing:
            raise UserError(f"episode lacks columns: {', '.join(missing[:5])}", file=str(f))
        n = t.num_rows
        starts = window_starts(n, length, stride)
        if len(starts) == 0:
            continue

        def arr(cols: list[str], t=t) -> np.ndarray:
            return np.stack([np.asarray(t.column(c).to_numpy(zero_copy_only=False), dtype=np.float32)
                             for c in cols], axis=1)

        hands = _ffill(arr(hc).reshape(n, 2, 7).reshape(n, 14)).reshape(n, 2, 7)
        blocks = arr(bc).reshape(n, MAX_BLOCKS, 7)
        nb = int(t.column("n_blocks")[0].as_py())
        for i in range(MAX_BLOCKS):
            blocks[:, i] = _ffill(blocks[:, i]) if i < nb else 0.0
        mask = np.arange(MAX_BLOCKS) < nb
        left = t.column("left_action").to_numpy()
        right = t.column("right_action").to_numpy()
        task = arr(tc)
        subj = int(t.column("subject")[0].as_py())
        epi = int(t.column("episode_index")[0].as_py())
        for s in starts:
            e = s + length
            out["hands"].append(hands[s:e])
            out["blocks"].append(blocks[s:e])
            out["mask"].append(mask)
            out["left"].append(left[e - 1])
            out["right"].append(right[e - 1])
            out["task"].append(task[e - 1])
            out["subject"].append(subj)
            out["episode"].append(epi)
    if not out["left"]:
        raise UserError(f"no episode is at least {length} ticks long", file=str(dataset_dir), field="length")
    return Windows(np.stack(out["hands"]).astype(np.float32), np.stack(out["blocks"]).astype(np.float32),
                   np.stack(out["mask"]), np.asarray(out["left"], dtype=np.int64),
                   np.asarray(out["right"], dtype=np.int64), np.stack(out["task"]).astype(np.float32),
                   np.asarray(out["subject"], dtype=np.int64), np.asarray(out["episode"], dtype=np.int64),
                   list(task_names), list(info["action_names"]))
