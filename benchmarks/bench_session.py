"""Real-time factor of full headless sessions (simulated seconds per wall second).

    python benchmarks/bench_session.py [--seeds 3] [--mode m1] [--tasks arch,horse]

Pins itself to one CPU core, runs one full session per task and seed (until the
operator is done or the timeout), and prints the median real-time factor per task
beside the 10x target. Sessions write to a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.config.loader import load_config  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mode", default="m1")
    ap.add_argument("--tasks", default=None)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    lib = TaskLibrary()
    tasks = args.tasks.split(",") if args.tasks else [n for n in lib.names() if lib.get(n).n_blocks <= 5]
    cfg = Path(__file__).resolve().parents[1] / "configs" / f"{args.mode}.yaml"
    print(f"one core, mode {args.mode}, {args.seeds} seeds per task; target >= 10x real time")
    print(f"{'task':14s} {'median RTF':>10s} {'min':>6s} {'max':>6s} {'sim s (median)':>15s}")
    all_rtf = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in tasks:
            rtfs, sims = [], []
            for seed in range(args.seeds):
                rc = load_config(cfg, args.set, {"task": task, "seed": seed, "output": f"{tmp}/{task}-{seed}"})
                t0 = time.perf_counter()
                res = run_session(rc, get_manager())
                wall = time.perf_counter() - t0
                rtfs.append(res.metrics["time_s"] / wall)
                sims.append(res.metrics["time_s"])
            all_rtf += rtfs
            print(f"{task:14s} {statistics.median(rtfs):10.1f} {min(rtfs):6.1f} {max(rtfs):6.1f} "
                  f"{statistics.median(sims):15.1f}")
    print(f"{'all':14s} {statistics.median(all_rtf):10.1f} {min(all_rtf):6.1f} {max(all_rtf):6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
