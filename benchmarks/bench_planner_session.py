"""Benchmark: the task planner's time per planning call inside full M3 sessions.

    python benchmarks/bench_planner_session.py [--tasks wall-12,stack-20] [--seeds 2] [--timeout 60]
        [--set planner.large_task_max_expansions=null] [--set k=v ...]

``bench_ged.py`` times the GED kernel on states drawn from the goal. This one times what a
session pays: every ``GedPlanner.plan`` call (one a tick: ``h`` of the tracked scene, the
GED search when the scene graph changed, the next target and pose), in M3 sessions of the
given tasks from ``configs/m3-large.yaml`` (the ``oracle`` intention, since the learned model
handles up to 5 blocks, and a pick-up band that holds 20 blocks). For
each task it prints the calls, how many ran a search, the median / p99 / max time per
call (all calls, and the calls that searched), the GED calls the search budget stopped
(not exact), and the session's real-time factor. Pins itself to one CPU core; sessions
write to a temporary folder. ``--ab-pair`` runs every GED call twice more without the result
cache, with and without the pair bound and the local improvement, in turn first (their results
unused, so the session is the normal one), and prints both versions' median and p99 per call and
budget stops (the real-time factor then includes those calls). ``--ab-budget EXPANSIONS:VISITS``
likewise runs every GED call once more, uncached, with that search budget and enumeration visit
budget (``planner.large_task_max_expansions`` and ``planner.large_task_enumeration_visits``; on
the calls that run with a budget, which are those of large goals by default) and prints its
median and p99 time per call beside the same calls run uncached as the session runs them, and
how many of its distances came out higher or lower (its result is not used, so the session is
the normal one).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_ged import print_aligned  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="wall-12,stack-20", help="comma-separated task names")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=60.0, help="simulated seconds per session")
    ap.add_argument("--set", action="append", default=[], help="config override key=value (repeatable)")
    ap.add_argument("--ab-pair", action="store_true",
                    help="also run every GED call again without the pair bound and local improvement "
                    "(docs/planner.md; its result is not used) and print both calls' times")
    ap.add_argument("--ab-budget", default=None, metavar="EXPANSIONS:VISITS",
                    help="also run every GED call with this search budget and enumeration visit budget "
                    "(uncached; its result is not used) and compare time and distance")
    args = ap.parse_args()
    alt: tuple[int, int] | None = None
    if args.ab_budget is not None:
        try:
            e_s, v_s = args.ab_budget.split(":")
            alt = (int(e_s), int(v_s))
            if alt[0] < 1 or alt[1] < 0:
                raise ValueError
        except ValueError:
            ap.error(f"--ab-budget: expected EXPANSIONS:VISITS (integers, expansions >= 1, visits >= 0), "
                     f"got {args.ab_budget!r}")
    if args.seeds < 1 or args.timeout <= 0:
        ap.error("--seeds must be at least 1 and --timeout above 0")

    import subta_planning.planner as planner_mod
    from subta.config.loader import load_config
    from subta.errors import UserError
    from subta.plugins.manager import get_manager
    from subta.scene.ged import pair_steps
    from subta.session.runner import run_session
    from subta.tasks.library import TaskLibrary

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    calls: list[tuple[float, bool]] = []  # (seconds, searched)
    ged_stats = {"calls": 0, "stopped": 0}
    ab: list[tuple[float, float, bool, bool]] = []  # (s with, s without, exact with, exact without)
    abb: list[tuple[float, float, float, float]] = []  # (s as run, s alternative, distance as run, distance alt.)
    plan0, ged0 = planner_mod.GedPlanner.plan, planner_mod.ged

    def timed_plan(self, world):
        n = ged_stats["calls"]
        t0 = time.perf_counter()
        out = plan0(self, world)
        calls.append((time.perf_counter() - t0, ged_stats["calls"] > n))
        return out

    def counted_ged(*a, **k):
        res = ged0(*a, **k)
        ged_stats["calls"] += 1
        ged_stats["stopped"] += not res.exact
        if args.ab_pair:  # the same call twice more, without the result cache, in turn first
            kk = dict(k, cache=False)
            out = {}
            for on in ((True, False) if len(ab) % 2 == 0 else (False, True)):
                pair_steps(on)
                try:
                    t2 = time.perf_counter()
                    r = ged0(*a, **kk)
                    out[on] = (time.perf_counter() - t2, r.exact)
                finally:
                    pair_steps(True)
            ab.append((out[True][0], out[False][0], out[True][1], out[False][1]))
        if alt is not None:  # as run and with the alternative budgets, both uncached, in turn first
            large = k.get("max_expansions") is not None
            variants = {"run": dict(k, cache=False),
                        "alt": dict(k, cache=False, max_expansions=alt[0], enumeration_visits=alt[1]) if large
                        else dict(k, cache=False)}
            got = {}
            for name in (("run", "alt") if len(abb) % 2 == 0 else ("alt", "run")):
                t2 = time.perf_counter()
                r = ged0(*a, **variants[name])
                got[name] = (time.perf_counter() - t2, r.distance)
            abb.append((got["run"][0], got["alt"][0], got["run"][1], got["alt"][1]))
        return res

    planner_mod.GedPlanner.plan, planner_mod.ged = timed_plan, counted_ged
    lib = TaskLibrary()
    try:
        tasks = [lib.get(name) for name in args.tasks.split(",")]
    except UserError as exc:
        print(exc, file=sys.stderr)
        return 2
    cfg = ROOT / "configs" / "m3-large.yaml"
    header = ("task", "seed", "calls", "searched", "med_ms", "p99_ms", "max_ms", "search_med_ms", "search_p99_ms",
              "ged_calls", "budget_stops", "rtf")
    if args.ab_pair:
        header += ("ged_med_ms", "ged_p99_ms", "ged_stops", "nopair_med_ms", "nopair_p99_ms", "nopair_stops")
    if alt is not None:
        header += ("run_med_ms", "run_p99_ms", "alt_med_ms", "alt_p99_ms", "alt_higher", "alt_lower", "alt_mean_diff")
    rows = [header]
    print(" | ".join(header), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for task in tasks:
            name = task.name
            sets = ["observers=[]", f"timeout_s={args.timeout}"]
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                calls.clear()
                ab.clear()
                abb.clear()
                ged_stats.update(calls=0, stopped=0)
                rc = load_config(cfg, sets + args.set, {"task": name, "seed": seed, "output": f"{tmp}/{name}-{seed}"})
                t0 = time.perf_counter()
                res = run_session(rc, get_manager())
                wall = time.perf_counter() - t0
                t = np.array([c[0] for c in calls]) * 1e3
                ts = np.array([c[0] for c in calls if c[1]]) * 1e3
                row = (name, str(seed), str(len(t)), str(len(ts)), f"{np.median(t):.2f}", f"{np.percentile(t, 99):.2f}",
                       f"{t.max():.1f}", f"{np.median(ts):.2f}" if len(ts) else "-",
                       f"{np.percentile(ts, 99):.2f}" if len(ts) else "-", str(ged_stats["calls"]),
                       str(ged_stats["stopped"]), f"{res.metrics['time_s'] / wall:.1f}x")
                if args.ab_pair:
                    on = np.array([x[0] for x in ab]) * 1e3
                    off = np.array([x[1] for x in ab]) * 1e3
                    row += ((f"{np.median(on):.2f}", f"{np.percentile(on, 99):.2f}", str(sum(not x[2] for x in ab)),
                             f"{np.median(off):.2f}", f"{np.percentile(off, 99):.2f}", str(sum(not x[3] for x in ab)))
                            if len(ab) else ("-",) * 6)
                if alt is not None:
                    if abb:
                        tr = np.array([x[0] for x in abb]) * 1e3
                        ta = np.array([x[1] for x in abb]) * 1e3
                        dd = np.array([x[3] - x[2] for x in abb])
                        row += (f"{np.median(tr):.2f}", f"{np.percentile(tr, 99):.2f}", f"{np.median(ta):.2f}",
                                f"{np.percentile(ta, 99):.2f}", str(int((dd > 1e-9).sum())), str(int((dd < -1e-9).sum())),
                                f"{dd.mean():+.3f}")
                    else:
                        row += ("-",) * 7
                rows.append(row)
                print(" | ".join(row), flush=True)
    print()
    print_aligned(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
