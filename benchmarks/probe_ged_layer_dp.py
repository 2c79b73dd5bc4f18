"""Probe: does a goal-side dynamic programme with Lagrangian prices close the GED gap at 20 blocks?

    .venv/bin/python benchmarks/probe_ged_layer_dp.py [--tasks stack-20] [--cases partial+loose]
        [--states 1 2 8 12 13 18] [--iters 100] [--budget 20000] [--seed 0]

bench_ged.py's 20-block ``partial+loose`` states (the same draws, ``--seed``; ``--states`` picks
them by their number there, default the six that take over a second) are where the kernel's
bounds fall short. This tries a bound of another kind than the kernel's (docs/planner.md) and
probe_ged_lp.py's linear relaxation.

The relaxation: every goal node picks a current node or none, goal node by goal node in the
goal's own order (the build order), and a mapping's savings are counted from the goal's side
(node savings, and each goal bundle saves what the current bundle between its two ends' picks
would). The picks need not be distinct except among goal nodes that are linked or share a
linked node in the order (a programme state holds the picks of the goal nodes still linked to
nodes to come: at most three in the stack, so (n + 1)^4 cells a step). Dropping the rest of
injectivity is paid for with a price ``mu_u >= 0`` per current node: the bound is
``sum(mu) + max over the picks of (savings - sum of mu over the picks)``, valid for every ``mu``
(an injective mapping picks every current node at most once). The prices are then lowered by
subgradient steps of Polyak's size towards the kernel's answer: the step is given the answer, so
this is the most the probe can show for a number of steps, not what a solver could do blind.

For each state it prints the kernel's distance (``--budget`` expansions; proved or not), its
pair bound, this bound with no prices, after ``--iters`` steps (rounded up to the savings'
quantum, 0.5 with the default costs, as the kernel rounds its own) and the time one programme
takes (numpy).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.scene.ged import GedCosts, edge_subst_cost, ged, node_subst_cost, prepare, warm_up  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402
from subta_planning.states import CASE_TYPES  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_ged import drawn_states, pair_lower_bound, print_aligned  # noqa: E402

_NEG = -1e9


class LayerProgramme:
    """The relaxation above for one current graph ``g1`` and goal ``g2`` (networkx)."""

    def __init__(self, g1, g2, c: GedCosts):
        self.cur = list(g1.nodes)
        self.goal = list(g2.nodes)
        n, m = self.n, self.m = len(self.cur), len(self.goal)
        i1 = {a: k for k, a in enumerate(self.cur)}
        full_n, full_e = c.node_del + c.node_ins, c.edge_del + c.edge_ins
        self.const = (n * c.node_del + m * c.node_ins + g1.number_of_edges() * c.edge_del
                      + g2.number_of_edges() * c.edge_ins)
        ns = np.zeros((n + 1, m))  # row n: the goal node picks nothing (inserted)
        for a in self.cur:
            for j, v in enumerate(self.goal):
                ns[i1[a], j] = full_n - min(full_n, node_subst_cost(g1.nodes[a], g2.nodes[v], c))
        self.ns = ns
        self.bundle: dict[tuple[int, int], np.ndarray] = {}  # (earlier k, later j) -> [pick of k, pick of j]
        for j, v in enumerate(self.goal):
            for k in range(j):
                w = self.goal[k]
                fw, bw = g2.has_edge(w, v), g2.has_edge(v, w)
                if not (fw or bw):
                    continue
                s = np.zeros((n + 1, n + 1))
                for a in self.cur:
                    for b in self.cur:
                        if a == b:
                            continue
                        x = 0.0
                        if fw and g1.has_edge(a, b):
                            x += full_e - min(full_e, edge_subst_cost(g1.edges[a, b]["attr"], g2.edges[w, v]["attr"], c))
                        if bw and g1.has_edge(b, a):
                            x += full_e - min(full_e, edge_subst_cost(g1.edges[b, a]["attr"], g2.edges[v, w]["attr"], c))
                        s[i1[a], i1[b]] = x
                self.bundle[(k, j)] = s
        self.last = [max([j for j in range(m) if (k, j) in self.bundle] + [k]) for k in range(m)]
        distinct = np.zeros((n + 1, n + 1))
        np.fill_diagonal(distinct, _NEG)
        distinct[n, n] = 0.0  # any number of goal nodes may pick nothing
        self.distinct = distinct

    def run(self, mu: np.ndarray) -> tuple[float, list[int]]:
        """(bound for these prices, the picks that attain it; n = nothing)."""
        n = self.n
        front: list[int] = []
        table = np.zeros(())
        steps = []
        for j in range(self.m):
            node = self.ns[:, j].copy()
            node[:n] -= mu
            axes = front + [j]
            nd = len(axes)
            table = table[..., None] + node.reshape((1,) * len(front) + (n + 1,))
            for a, k in enumerate(front):
                shape = [1] * nd
                shape[a] = shape[-1] = n + 1
                add = self.distinct if (k, j) not in self.bundle else self.distinct + self.bundle[(k, j)]
                table = table + add.reshape(shape)
            keep = [a for a, k in enumerate(axes) if self.last[k] > j]
            drop = tuple(a for a in range(nd) if a not in keep)
            steps.append((axes, table))
            if drop:
                table = table.max(axis=drop)
            front = [axes[a] for a in keep]
        value = float(table) + float(mu.sum())
        picks: dict[int, int] = {}
        for axes, tab in reversed(steps):
            sub = tab[tuple(picks.get(k, slice(None)) for k in axes)]
            free = [k for k in axes if k not in picks]
            if free:
                for k, p in zip(free, np.unravel_index(int(np.argmax(sub)), sub.shape), strict=True):
                    picks[k] = int(p)
        return value, [picks[j] for j in range(self.m)]

    def lagrange(self, iters: int, target_savings: float) -> float:
        """The least bound over ``iters`` subgradient steps (Polyak's step towards the target)."""
        mu = np.zeros(self.n)
        best = math.inf
        for _ in range(iters):
            value, picks = self.run(mu)
            best = min(best, value)
            used = np.bincount([p for p in picks if p < self.n], minlength=self.n)
            g = 1.0 - used
            gg = float(g @ g)
            if gg == 0.0 or value <= target_savings + 1e-9:
                break
            mu = np.maximum(0.0, mu - 0.7 * (value - target_savings) / gg * g)
        return best


def _dist(lower: float, q: float) -> str:
    """A bound on the distance, rounded up to the savings' quantum."""
    return f"{math.ceil(lower / q - 1e-9) * q:.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=["stack-20"])
    ap.add_argument("--cases", nargs="*", default=["partial+loose"])
    ap.add_argument("--states", nargs="*", type=int, default=[1, 2, 8, 12, 13, 18],
                    help="bench_ged.py's state numbers (0-19) within each case type")
    ap.add_argument("--iters", type=int, default=100, help="subgradient steps per state")
    ap.add_argument("--budget", type=int, default=20000, help="the kernel's max_expansions")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.iters < 1 or args.budget < 1:
        ap.error("--iters and --budget must be at least 1")
    if any(not 0 <= s < 20 for s in args.states):
        ap.error("--states must be between 0 and 19 (bench_ged.py draws 20 states per case type)")
    lib = TaskLibrary()
    unknown = [t for t in args.tasks if t not in lib.names()]
    if unknown:
        ap.error(f"unknown task {unknown[0]!r} (tasks: {', '.join(lib.names())})")
    bad = [k for k in args.cases if k not in CASE_TYPES]
    if bad:
        ap.error(f"unknown case type {bad[0]!r} (case types: {', '.join(CASE_TYPES)})")
    warm_up()
    costs = GedCosts()
    q = 0.5  # the savings' quantum with the default costs
    rows = [("task", "case", "#", "kernel", "proved", "kernel_ms", "pair_bound", "dp_no_prices", "dp_after_steps",
             "dp_ms")]
    print(" | ".join(rows[0]), flush=True)
    for name in args.tasks:
        task = lib.get(name)
        goal = task.goals[0]
        p2 = prepare(goal.graph)
        for kind, rep, g1 in drawn_states(task, 20, args.seed):
            if kind not in args.cases or rep not in args.states:
                continue
            t0 = time.perf_counter()
            res = ged(g1, p2, costs, cache=False, max_expansions=args.budget)
            t_k = time.perf_counter() - t0
            prog = LayerProgramme(g1, goal.graph, costs)
            t0 = time.perf_counter()
            v0, _ = prog.run(np.zeros(prog.n))
            t_dp = time.perf_counter() - t0
            best = prog.lagrange(args.iters, prog.const - res.distance)
            rows.append((name, kind, str(rep), f"{res.distance:.1f}", "yes" if res.exact else "no",
                         f"{1e3 * t_k:.0f}", str(pair_lower_bound(g1, p2, costs)), _dist(prog.const - v0, q),
                         _dist(prog.const - best, q), f"{1e3 * t_dp:.1f}"))
            print(" | ".join(rows[-1]), flush=True)
    print()
    print_aligned(rows)
    print(f"\nbounds are on the distance (higher is tighter); dp_after_steps after {args.iters} steps whose size "
          "is given the kernel's answer")
    return 0


if __name__ == "__main__":
    sys.exit(main())
