"""Probe: does a linear-programming relaxation of the GED close the gap the kernel cannot prove?

    .venv/bin/python benchmarks/probe_ged_lp.py [--tasks stack-20] [--cases partial+loose] [--reps 20]
        [--budget 20000] [--milp-s 20] [--milp-all]

bench_ged.py's 20-block ``partial+loose`` states (the same draws, ``--seed``) are where the
kernel's bounds fall short: a few blocks built, most of the twenty loose in one band. For each
state this prints the kernel's answer (``--budget`` search expansions; proved or not), its pair
bound (docs/planner.md), and the bound of the GED's standard linear relaxation (node variables
``x[i,k]``, one per current and goal node; edge variables ``y[e,f]``, one per current and goal
edge whose substitution saves anything; each side's nodes used at most once; an edge pair only
as far as both its ends are mapped onto the goal edge's ends, from either graph's side), solved
with scipy's HiGHS (``linprog``), with the time it took. For the states the kernel did not prove
(all with ``--milp-all``) the same model as an integer programme (``scipy.optimize.milp``, HiGHS,
``--milp-s`` seconds at most): its value, and whether HiGHS proved it optimal.

Savings form: distance = (all of both graphs deleted and inserted) - (savings of the mapped node
and edge pairs), as in the kernel. The integer programme is exact (its feasible points are the
partial injective mappings), so an optimal MILP value is the distance; a bound is rounded up to
the savings' quantum (0.5 with the default costs), as the kernel rounds its own.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.scene.ged import GedCosts, edge_subst_cost, ged, node_subst_cost, prepare, warm_up  # noqa: E402
from subta.tasks.library import TaskLibrary  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_ged import drawn_states, pair_lower_bound, print_aligned  # noqa: E402


def relaxation(g1, g2, c: GedCosts):
    """(constant, savings vector, A_ub (csr), b_ub) of the GED as a 0-1 programme in savings form."""
    from scipy.sparse import coo_matrix

    n1, n2, e1, e2 = list(g1.nodes), list(g2.nodes), list(g1.edges), list(g2.edges)
    i1 = {u: k for k, u in enumerate(n1)}
    i2 = {u: k for k, u in enumerate(n2)}
    const = len(n1) * c.node_del + len(n2) * c.node_ins + len(e1) * c.edge_del + len(e2) * c.edge_ins
    full_n, full_e = c.node_del + c.node_ins, c.edge_del + c.edge_ins
    obj: list[float] = []
    xi: dict[tuple[int, int], int] = {}
    for a, u in enumerate(n1):
        for b, v in enumerate(n2):
            xi[a, b] = len(obj)
            obj.append(full_n - min(node_subst_cost(g1.nodes[u], g2.nodes[v], c), full_n))
    yi: dict[tuple[int, int], int] = {}
    for p, (u, w) in enumerate(e1):
        for q, (v, z) in enumerate(e2):
            t = full_e - min(edge_subst_cost(g1.edges[u, w]["attr"], g2.edges[v, z]["attr"], c), full_e)
            if t > 0:
                yi[p, q] = len(obj)
                obj.append(t)
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    ub: list[float] = []

    def row(terms: list[tuple[int, float]], bound: float) -> None:
        r = len(ub)
        for j, v in terms:
            rows.append(r)
            cols.append(j)
            vals.append(v)
        ub.append(bound)

    for a in range(len(n1)):
        row([(xi[a, b], 1.0) for b in range(len(n2))], 1.0)
    for b in range(len(n2)):
        row([(xi[a, b], 1.0) for a in range(len(n1))], 1.0)
    for p, (u, w) in enumerate(e1):  # a current edge on goal edges leaving k only as far as u is on k (heads alike)
        tail, head = defaultdict(list), defaultdict(list)
        for q, (v, z) in enumerate(e2):
            if (p, q) in yi:
                tail[i2[v]].append(yi[p, q])
                head[i2[z]].append(yi[p, q])
        for b, lst in tail.items():
            row([(j, 1.0) for j in lst] + [(xi[i1[u], b], -1.0)], 0.0)
        for b, lst in head.items():
            row([(j, 1.0) for j in lst] + [(xi[i1[w], b], -1.0)], 0.0)
    for q, (v, z) in enumerate(e2):  # the same from the goal edge's side
        tail, head = defaultdict(list), defaultdict(list)
        for p, (u, w) in enumerate(e1):
            if (p, q) in yi:
                tail[i1[u]].append(yi[p, q])
                head[i1[w]].append(yi[p, q])
        for a, lst in tail.items():
            row([(j, 1.0) for j in lst] + [(xi[a, i2[v]], -1.0)], 0.0)
        for a, lst in head.items():
            row([(j, 1.0) for j in lst] + [(xi[a, i2[z]], -1.0)], 0.0)
    a_ub = coo_matrix((vals, (rows, cols)), shape=(len(ub), len(obj))).tocsr()
    return const, np.asarray(obj, dtype=float), a_ub, np.asarray(ub, dtype=float)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=["stack-20"])
    ap.add_argument("--cases", nargs="*", default=["partial+loose"])
    ap.add_argument("--reps", type=int, default=20, help="states per task and case type (bench_ged.py's draws)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=20000, help="the kernel's max_expansions")
    ap.add_argument("--milp-s", type=float, default=20.0, help="time limit of each integer programme, s (0: none run)")
    ap.add_argument("--milp-all", action="store_true", help="the integer programme on every state, not only unproved")
    args = ap.parse_args()
    if args.reps < 1 or args.budget < 1 or args.milp_s < 0:
        ap.error("--reps and --budget must be at least 1, --milp-s at least 0")
    from scipy.optimize import Bounds, LinearConstraint, linprog, milp

    warm_up()
    lib = TaskLibrary()
    costs = GedCosts()
    q = 0.5  # the savings' quantum with the default costs
    header = ("task", "case", "#", "kernel", "proved", "kernel_ms", "pair_bound", "lp_bound", "lp_ms", "vars",
              "rows", "milp", "milp_status", "milp_s")
    out = [header]
    print(" | ".join(header), flush=True)
    summary = defaultdict(int)
    for name in args.tasks:
        task = lib.get(name)
        goal = task.goals[0]
        p2 = prepare(goal.graph)
        for kind, rep, g1 in drawn_states(task, args.reps, args.seed):
            if kind not in args.cases:
                continue
            t0 = time.perf_counter()
            res = ged(g1, p2, costs, cache=False, max_expansions=args.budget)
            t_k = time.perf_counter() - t0
            lb_pair = pair_lower_bound(g1, p2, costs)
            const, obj, a_ub, b_ub = relaxation(g1, goal.graph, costs)
            t0 = time.perf_counter()
            lp = linprog(-obj, A_ub=a_ub, b_ub=b_ub, bounds=(0, 1), method="highs")
            t_lp = time.perf_counter() - t0
            lb_lp = math.ceil((const + lp.fun) / q - 1e-9) * q if lp.status == 0 else float("nan")
            m_val, m_stat, t_m = "-", "-", "-"
            if args.milp_s > 0 and (args.milp_all or not res.exact):
                t0 = time.perf_counter()
                m = milp(-obj, constraints=LinearConstraint(a_ub, -np.inf, b_ub), integrality=np.ones(len(obj)),
                         bounds=Bounds(0, 1), options={"time_limit": args.milp_s})
                t_m = f"{time.perf_counter() - t0:.1f}"
                m_stat = {0: "optimal", 1: "time limit"}.get(m.status, str(m.status))
                m_val = f"{const + m.fun:.1f}" if m.x is not None else "none"
                summary["milp_run"] += 1
                summary["milp_optimal"] += m.status == 0
                if m.x is not None and const + m.fun < res.distance - 1e-9:
                    summary["milp_better"] += 1
            summary["states"] += 1
            summary["proved"] += res.exact
            summary["lp_below_pair"] += lb_lp < float(lb_pair) - 1e-9 if isinstance(lb_pair, float) else 0
            summary["lp_closes"] += (not res.exact) and lb_lp >= res.distance - 1e-9
            r = (name, kind, str(rep), f"{res.distance:.1f}", "yes" if res.exact else "no", f"{1e3 * t_k:.1f}",
                 str(lb_pair), f"{lb_lp:.1f}", f"{1e3 * t_lp:.0f}", str(len(obj)), str(a_ub.shape[0]),
                 m_val, m_stat, t_m)
            out.append(r)
            print(" | ".join(r), flush=True)
    print()
    print_aligned(out)
    s = summary
    print(f"\n{s['states']} states, {s['proved']} proved by the kernel; the LP bound is below the pair bound on "
          f"{s['lp_below_pair']}, and proves {s['lp_closes']} of the kernel's unproved answers. Integer programme: "
          f"{s['milp_optimal']} of {s['milp_run']} solved to optimality within {args.milp_s:g} s, "
          f"{s['milp_better']} better than the kernel's answer.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
