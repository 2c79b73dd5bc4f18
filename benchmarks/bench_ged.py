"""Benchmark: the exact GED kernel (subta.scene.ged) against networkx.graph_edit_distance.

    .venv/bin/python benchmarks/bench_ged.py [--reps 20] [--nx-reps 5] [--nx-timeout 2] [--repeat 5] [--seed 0]
        [--tasks stack-20] [--cases misplaced] [--per-case] [--pure] [--budget N] [--enum-visits N]

Per task size (horse: 5, wall-12: 12, stack-20: 20 blocks) and case type (states derived
from the goal, see plugins/subta_planning/states.py) it prints the kernel's median, p99
and max time per call (result cache off, the goal graph prepared once as the planner
does, the current graph converted on every call), networkx's median on the first
``--nx-reps`` cases with a timeout (cases it does not finish are counted, not timed),
and the speedup on the cases both finished. Same costs (GedCosts defaults) for both.
scipy's assignment solver is imported before the first case (``subta.scene.ged.warm_up``, as
the planner does for tasks of ``SEARCH_MIN_NODES`` or more blocks), so no case pays the import.
``--pure`` times the kernel without its C path (as where the extension is not built).

Each case runs the kernel ``--repeat`` times back to back; its time is the median of
those calls (``ged_*`` columns, ``speedup_med``). The first of them comes right after the
previous case's networkx run, with the CPU caches full of networkx's data: that call is
reported on its own (``cold_*``, ``speedup_cold``). At 5 blocks a call takes some 10-100 us
and the cold call pays several times that, which is most of what such a call costs in a
planning loop that does other work in between. ``--repeat 1`` times the cold call only.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

import networkx as nx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "plugins"))

from subta.scene.ged import GedCosts, fast_path, ged, networkx_costs, pair_steps, prepare, warm_up  # noqa: E402
from subta.scene.graph import scene_graph  # noqa: E402
from subta.tasks.library import GOAL_GRAPH_PARAMS, TaskLibrary  # noqa: E402
from subta_planning.states import CASE_TYPES, make_case  # noqa: E402

TASKS = ("horse", "wall-12", "stack-20")



def print_aligned(rows: list[tuple[str, ...]]) -> None:
    """Print ``rows`` (the first is the header) as columns padded to their widest cell, with a rule
    under the header (the benchmark scripts' plain-text table)."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))

def drawn_states(task, reps: int, seed: int):
    """(case type, number, current graph) of every state this benchmark draws for ``task``, in its
    order: the same draws, so a probe that keeps only some of them sees this benchmark's states."""
    rng = random.Random(seed)
    goal = task.goals[0]
    for kind in CASE_TYPES:
        for rep in range(reps):
            yield kind, rep, scene_graph(make_case(kind, goal.poses, rng), task.size_m, GOAL_GRAPH_PARAMS)


def pair_lower_bound(g1, prepared, costs) -> float | str:
    """The distance the pair bound guarantees (docs/planner.md), for --per-case; '-' where the
    kernel does not use it (up to 7 connected blocks)."""
    from subta.scene.ged import PreparedGraph, _Solver

    s = _Solver(PreparedGraph(g1), prepared, costs)
    if s.g1.structure()[1] <= 7:
        return "-"
    b = s.pair_bound()
    return "-" if b == float("inf") else s.const - s._floor(b)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20, help="cases per task and case type")
    ap.add_argument("--nx-reps", type=int, default=5, help="of those, how many also run networkx")
    ap.add_argument("--nx-timeout", type=float, default=2.0, help="networkx timeout per case, seconds")
    ap.add_argument("--budget", type=int, default=300000, help="kernel max_expansions safety net (reported)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--repeat", type=int, default=5,
                    help="kernel calls per case; its time is their median (the first, cold one is also reported)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", nargs="*", default=None,
                    help="only these case types (the states are drawn as in a full run, so they are the same)")
    ap.add_argument("--enum-visits", type=int, default=None,
                    help="visit budget of the C path's enumeration before the search (ged's enumeration_visits; "
                    "default: the kernel's)")
    ap.add_argument("--per-case", action="store_true",
                    help="also print each case's median time, distance and pair bound (the distance it guarantees)")
    ap.add_argument("--pure", action="store_true",
                    help="the kernel without its C path (subta/scene/_gedfast.c), as on a machine without a C compiler")
    ap.add_argument("--ab-pair", action="store_true",
                    help="also time every case without the pair bound and local improvement (docs/planner.md), "
                    "the calls alternating with the normal ones, and print those figures beside them")
    args = ap.parse_args()
    if args.pure:
        fast_path(False)
    print(f"GED kernel: {'C path' if fast_path() else 'pure Python'}", flush=True)
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    if args.enum_visits is not None and args.enum_visits < 0:
        ap.error("--enum-visits must be at least 0")
    # the first search of a process imports scipy's assignment solver (0.5-0.8 s); the planner
    # does that when it is given a task of SEARCH_MIN_NODES or more blocks, so it is not timed here
    warm_up()
    lib = TaskLibrary()
    costs = GedCosts()
    nxc = networkx_costs(costs)
    rows = [("task", "blocks", "case", "n", "ged_med_ms", "ged_p99_ms", "ged_max_ms", "cold_med_ms", "cold_p99_ms",
             "nx_done", "nx_med_ms", "speedup_med", "speedup_cold")
            + (("nopair_med_ms", "nopair_p99_ms", "nopair_max_ms") if args.ab_pair else ())]
    for name in args.tasks:
        task = lib.get(name)
        goal = task.goals[0]
        prepared = prepare(goal.graph)
        rng = random.Random(args.seed)
        for kind in CASE_TYPES:
            t_ged, t_cold, t_nx, ratio, ratio_cold, not_exact, nx_total = [], [], [], [], [], 0, 0
            t_off, off_not_exact = [], 0
            for rep in range(args.reps):
                g1 = scene_graph(make_case(kind, goal.poses, rng), task.size_m, GOAL_GRAPH_PARAMS)
                if args.cases is not None and kind not in args.cases:
                    continue  # drawn all the same, so the states of the other case types stay the same
                calls, off = [], []
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    res = ged(g1, prepared, costs, cache=False, max_expansions=args.budget,
                              enumeration_visits=args.enum_visits)
                    calls.append(time.perf_counter() - t0)
                    if args.ab_pair:
                        pair_steps(False)
                        try:
                            t0 = time.perf_counter()
                            res_off = ged(g1, prepared, costs, cache=False, max_expansions=args.budget,
                                          enumeration_visits=args.enum_visits)
                            off.append(time.perf_counter() - t0)
                        finally:
                            pair_steps(True)
                        if res_off.exact and res.exact and abs(res_off.distance - res.distance) > 1e-9:
                            print(f"  !! the pair steps changed an exact distance on {name}/{kind}")
                    if calls[-1] > 0.05 and (not off or off[-1] > 0.05):  # slow: the median would not differ
                        break
                if off:
                    t_off.append(float(np.median(off)))
                    off_not_exact += not res_off.exact
                dt = float(np.median(calls))
                if args.per_case:
                    lb = pair_lower_bound(g1, prepared, costs)
                    print(f"  {name} {kind} #{rep}: {1e3 * dt:.2f} ms, distance {res.distance}"
                          f"{'' if res.exact else ' (not proved)'}, pair bound {lb}", flush=True)
                t_ged.append(dt)
                t_cold.append(calls[0])
                not_exact += not res.exact
                if rep < args.nx_reps:
                    nx_total += 1
                    t0 = time.perf_counter()
                    d = nx.graph_edit_distance(g1, goal.graph, **nxc, timeout=args.nx_timeout)
                    tn = time.perf_counter() - t0
                    if tn < 0.95 * args.nx_timeout:
                        t_nx.append(tn)
                        ratio.append(tn / dt)
                        ratio_cold.append(tn / calls[0])
                        if d < res.distance - 1e-9:
                            print(f"  !! networkx below the kernel on {name}/{kind}: {d} < {res.distance}")
            if args.cases is not None and kind not in args.cases:
                continue
            g = np.array(t_ged) * 1e3
            gc = np.array(t_cold) * 1e3
            rows.append((name, str(len(goal.poses)), kind, str(len(g)), f"{np.median(g):.3f}",
                         f"{np.percentile(g, 99):.3f}", f"{g.max():.2f}" + ("*" if not_exact else ""),
                         f"{np.median(gc):.3f}", f"{np.percentile(gc, 99):.3f}",
                         f"{len(t_nx)}/{nx_total}",
                         f"{1e3 * np.median(t_nx):.2f}" if t_nx else "-",
                         f"{np.median(ratio):.0f}x" if ratio else "-",
                         f"{np.median(ratio_cold):.0f}x" if ratio_cold else "-")
                        + ((f"{1e3 * np.median(t_off):.3f}", f"{1e3 * np.percentile(t_off, 99):.3f}",
                            f"{1e3 * max(t_off):.2f}" + ("*" if off_not_exact else "")) if args.ab_pair else ()))
            print(" | ".join(rows[-1]), flush=True)
    print()
    print_aligned(rows)
    if any(r[6].endswith("*") for r in rows[1:]):
        print("\n* the max_expansions safety net stopped at least one case (its time is a lower bound)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
