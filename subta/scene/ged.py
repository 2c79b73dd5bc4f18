"""Exact graph edit distance between scene graphs (the task planner's kernel).

The distance is the one :func:`networkx.graph_edit_distance` computes on the same two
``h`` graphs with the cost functions from :func:`networkx_costs`: the cheapest sequence
of node / edge insertions, deletions and substitutions turning ``current`` into ``goal``.
It is computed by an exact branch and bound over node assignments that is much faster
than networkx's generic search on scene graphs (docs/planner.md has the details):

* the problem is rewritten as maximising *savings*: every node and edge is first
  assumed deleted and re-inserted (a constant), and each matched node pair / matched
  edge pair saves part of that;
* nodes are labelled by (orientation, support) only (blocks are identical), so the
  savings table is built per label pair, not per node pair;
* the search assigns the nodes of ``current`` in breadth-first order of their
  connected components (isolated nodes last), so edges are decided as early as possible;
* the upper bound on what the unassigned rest can still save is the sum of
  - a label-multiset bound on the nodes,
  - per assigned node and direction, a label-multiset bound on its undecided edges
    against the still-free edges of its image (these pools are disjoint), and
  - a label-multiset bound on edges between two unassigned nodes against edges
    between two free goal nodes;
* isolated current nodes are assigned at the end by an exact label-class assignment
  (exact label matches first, which is optimal because the node cost is a metric,
  then a small memoised Hungarian on the rest);
* the incumbent starts from a greedy completion of a ``hint`` mapping (the previous
  planning call's mapping) so that, in steady state, the search only has to prove it.

Costs are flat numbers in :class:`GedCosts`. Nothing here imports more than numpy,
networkx and pydantic.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import networkx as nx
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["GedCosts", "GedResult", "PreparedGraph", "prepare", "ged", "networkx_costs", "mapping_cost",
           "edge_subst_cost", "node_subst_cost", "clear_cache"]

_EPS = 1e-9
_FREE = -1  # not assigned yet
_DEL = -2  # assigned to "deleted"


class GedCosts(BaseModel):
    """Costs of the graph edit operations. All non-negative; defaults in brackets.

    * ``node_ins`` / ``node_del`` [1]: add / remove a block node.
    * node substitution costs ``node_subst_orientation`` [1] if the orientation class
      (stand / lie / side-lie) differs plus ``node_subst_support`` [1] if the support
      (table / block / air) differs; 0 for equal labels.
    * ``edge_ins`` / ``edge_del`` [1]: add / remove one directed edge (a neighbour
      relation is two directed edges).
    * edge substitution: ``edge_subst`` [0.5] per differing entry of the attribute
      tuple (ori, front, pos_parent, pos_neighbor) with ``edge_subst_mode:
      per_attribute``, or ``edge_subst`` once if any entry differs with ``flat``.
      The edge kind (parent / neighbour) follows from the attribute tuple (which of
      pos_parent / pos_neighbor is non-zero), so it is not compared separately.

    As in networkx, a substitution dearer than deleting plus inserting is never used
    (the search picks delete + insert instead).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    node_ins: float = Field(1.0, ge=0, description="Insert a node (a block still to be placed).")
    node_del: float = Field(1.0, ge=0, description="Delete a node (a block that is not part of the goal).")
    node_subst_orientation: float = Field(1.0, ge=0, description="Substitute a node whose orientation class differs.")
    node_subst_support: float = Field(1.0, ge=0, description="Substitute a node whose support (table/block/air) differs.")
    edge_ins: float = Field(1.0, ge=0, description="Insert one directed edge.")
    edge_del: float = Field(1.0, ge=0, description="Delete one directed edge.")
    edge_subst: float = Field(0.5, ge=0, description="Substitute an edge: per differing attribute, or flat.")
    edge_subst_mode: Literal["per_attribute", "flat"] = Field(
        "per_attribute", description="per_attribute: edge_subst times the number of differing attribute entries; "
        "flat: edge_subst once if the attribute tuples differ.")


def node_subst_cost(a: Mapping[str, Any], b: Mapping[str, Any], costs: GedCosts) -> float:
    c = 0.0
    if a["orientation"] != b["orientation"]:
        c += costs.node_subst_orientation
    if a["support"] != b["support"]:
        c += costs.node_subst_support
    return c


def edge_subst_cost(a: tuple, b: tuple, costs: GedCosts) -> float:
    a, b = tuple(a), tuple(b)
    if a == b:
        return 0.0
    if costs.edge_subst_mode == "flat":
        return costs.edge_subst
    diff = sum(1 for x, y in zip(a, b, strict=True) if x != y)
    return costs.edge_subst * diff


def networkx_costs(costs: GedCosts) -> dict[str, Any]:
    """The same costs as keyword arguments of :func:`networkx.graph_edit_distance`."""
    return {
        "node_subst_cost": lambda a, b: node_subst_cost(a, b, costs),
        "node_del_cost": lambda a: costs.node_del,
        "node_ins_cost": lambda a: costs.node_ins,
        "edge_subst_cost": lambda a, b: edge_subst_cost(a["attr"], b["attr"], costs),
        "edge_del_cost": lambda a: costs.edge_del,
        "edge_ins_cost": lambda a: costs.edge_ins,
    }


@dataclass
class GedResult:
    """Outcome of :func:`ged`.

    ``mapping``: every current node -> its goal node, or None when deleted.
    ``edit_path``: the operations with a non-zero cost (zero-cost substitutions of equal
    labels are left out; ``mapping`` has every pair), each a dict with ``op`` and
    ``cost``; their costs add up to ``distance``.
    ``inserted``: goal nodes no current node maps to. ``expanded``: search nodes visited.
    """

    distance: float
    mapping: dict[Hashable, Hashable | None]
    edit_path: list[dict[str, Any]]
    inserted: list[Hashable] = field(default_factory=list)
    expanded: int = 0


class PreparedGraph:
    """A scene graph in index form (labels, adjacency). Prepare a goal once, reuse it."""

    __slots__ = ("graph", "names", "labels", "out", "inn", "edges", "isolated", "n", "n_edges")

    def __init__(self, g: nx.DiGraph):
        self.graph = g
        self.names = list(g.nodes)
        index = {n: i for i, n in enumerate(self.names)}
        self.n = len(self.names)
        self.labels = [(d["orientation"], d["support"]) for _, d in g.nodes(data=True)]
        self.out: list[list[tuple[int, tuple]]] = [[] for _ in range(self.n)]
        self.inn: list[list[tuple[int, tuple]]] = [[] for _ in range(self.n)]
        self.edges: dict[tuple[int, int], tuple] = {}
        for a, b, d in g.edges(data=True):
            if a == b:
                raise ValueError("scene graphs have no self-loops")
            i, j, attr = index[a], index[b], tuple(d["attr"])
            self.edges[(i, j)] = attr
            self.out[i].append((j, attr))
            self.inn[j].append((i, attr))
        self.n_edges = len(self.edges)
        self.isolated = [not self.out[i] and not self.inn[i] for i in range(self.n)]


def prepare(g: nx.DiGraph | PreparedGraph) -> PreparedGraph:
    return g if isinstance(g, PreparedGraph) else PreparedGraph(g)


# --- tiny exact assignment (isolated nodes) ------------------------------------------------


def _hungarian_max(w: list[list[float]]) -> float:
    """Maximum-weight assignment value of a rectangular matrix (rows <= cols), O(n^2 m)."""
    n = len(w)
    if n == 0:
        return 0.0
    m = len(w[0])
    inf = float("inf")
    u = [0.0] * (n + 1)
    v = [0.0] * (m + 1)
    p = [0] * (m + 1)
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [inf] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0 = p[j0]
            delta = inf
            j1 = 0
            row = w[i0 - 1]
            for j in range(1, m + 1):
                if not used[j]:
                    cur = -row[j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j] = cur
                        way[j] = j0
                    if minv[j] < delta:
                        delta = minv[j]
                        j1 = j
            for j in range(m + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while True:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
            if j0 == 0:
                break
    return sum(w[p[j] - 1][j - 1] for j in range(1, m + 1) if p[j])


# --- the solver -------------------------------------------------------------------------------


class _Solver:
    def __init__(self, g1: PreparedGraph, g2: PreparedGraph, costs: GedCosts):
        self.g1, self.g2, self.costs = g1, g2, costs
        c = costs
        self.full_n = c.node_del + c.node_ins
        self.full_e = c.edge_del + c.edge_ins
        # Best saving of a non-equal pair (for the multiset bounds).
        self.part_n = max(0.0, self.full_n - min(c.node_subst_orientation, c.node_subst_support))
        es_min = c.edge_subst
        self.part_e = max(0.0, self.full_e - es_min)
        # Label classes shared by both graphs.
        labels = sorted(set(g1.labels) | set(g2.labels), key=repr)
        self.lab_index = {lab: k for k, lab in enumerate(labels)}
        self.n_lab = len(labels)
        lab_sav = [[self.full_n - node_subst_cost({"orientation": a[0], "support": a[1]},
                                                  {"orientation": b[0], "support": b[1]}, c)
                    for b in labels] for a in labels]
        self.lab_sav = lab_sav
        self.l1 = [self.lab_index[lab] for lab in g1.labels]
        self.l2 = [self.lab_index[lab] for lab in g2.labels]
        self.sn = [[lab_sav[a][b] for b in self.l2] for a in self.l1]
        # Edge attribute classes.
        attrs = sorted(set(g1.edges.values()) | set(g2.edges.values()))
        self.attr_index = {a: k for k, a in enumerate(attrs)}
        self.n_attr = len(attrs)
        self.se = [[self.full_e - min(edge_subst_cost(a, b, c), self.full_e) for b in attrs] for a in attrs]
        ai = self.attr_index
        self.out1 = [[(j, ai[a]) for j, a in lst] for lst in g1.out]
        self.in1 = [[(j, ai[a]) for j, a in lst] for lst in g1.inn]
        self.out2 = [[(j, ai[a]) for j, a in lst] for lst in g2.out]
        self.in2 = [[(j, ai[a]) for j, a in lst] for lst in g2.inn]
        self.e1 = [(i, j, ai[a]) for (i, j), a in g1.edges.items()]
        self.e2 = [(i, j, ai[a]) for (i, j), a in g2.edges.items()]
        self.e2map = {(i, j): ai[a] for (i, j), a in g2.edges.items()}
        self.const = c.node_del * g1.n + c.node_ins * g2.n + c.edge_del * g1.n_edges + c.edge_ins * g2.n_edges
        self.order, self.n_struct = self._order()
        self.iso_memo: dict[tuple, float] = {}
        self.expanded = 0

    def _order(self) -> tuple[list[int], int]:
        g1 = self.g1
        nbrs = [sorted({j for j, _ in g1.out[i]} | {j for j, _ in g1.inn[i]}) for i in range(g1.n)]
        seen = [False] * g1.n
        comps: list[list[int]] = []
        for start in sorted(range(g1.n), key=lambda i: -len(nbrs[i])):
            if seen[start] or g1.isolated[start]:
                continue
            comp = [start]
            seen[start] = True
            k = 0
            while k < len(comp):
                x = comp[k]
                k += 1
                for y in sorted(nbrs[x], key=lambda i: -len(nbrs[i])):
                    if not seen[y]:
                        seen[y] = True
                        comp.append(y)
            comps.append(comp)
        comps.sort(key=len, reverse=True)
        order = [i for comp in comps for i in comp]
        n_struct = len(order)
        order += [i for i in range(g1.n) if g1.isolated[i]]
        return order, n_struct

    # gain of assigning u -> v given the current partial assignment
    def _gain(self, phi: list[int], u: int, v: int) -> float:
        if v < 0:
            return 0.0
        g = self.sn[u][v]
        e2map, se = self.e2map, self.se
        for j, a in self.out1[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2map.get((v, pj))
                if b is not None:
                    g += se[a][b]
        for j, a in self.in1[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2map.get((pj, v))
                if b is not None:
                    g += se[a][b]
        return g

    @staticmethod
    def _pool(c1: dict, c2: dict, n1: int, n2: int, full: float, part: float) -> float:
        if not n1 or not n2:
            return 0.0
        m = 0
        if len(c1) <= len(c2):
            for k, x in c1.items():
                y = c2.get(k)
                if y:
                    m += x if x < y else y
        else:
            for k, y in c2.items():
                x = c1.get(k)
                if x:
                    m += x if x < y else y
        k = n1 if n1 < n2 else n2
        return m * full + (k - m) * part

    def _bound(self, phi: list[int], used: list[bool], c1: list[int], c2: list[int], n_free1: int,
               n_free2: int) -> float:
        # nodes
        m = 0
        for k in range(self.n_lab):
            x, y = c1[k], c2[k]
            m += x if x < y else y
        k = n_free1 if n_free1 < n_free2 else n_free2
        b = m * self.full_n + (k - m) * self.part_n
        # edges between two unassigned / two free nodes
        pa: dict = {}
        na = 0
        for i, j, a in self.e1:
            if phi[i] == _FREE and phi[j] == _FREE:
                pa[a] = pa.get(a, 0) + 1
                na += 1
        if na:
            pb: dict = {}
            nb = 0
            for x, y, a in self.e2:
                if not used[x] and not used[y]:
                    pb[a] = pb.get(a, 0) + 1
                    nb += 1
            b += self._pool(pa, pb, na, nb, self.full_e, self.part_e)
        # per assigned node and direction: undecided edges against its image's free edges
        out1, in1, out2, in2 = self.out1, self.in1, self.out2, self.in2
        for i in self.assigned:
            v = phi[i]
            if v < 0:
                continue
            for lst1, lst2 in ((out1[i], out2[v]), (in1[i], in2[v])):
                p1: dict = {}
                n1 = 0
                for j, a in lst1:
                    if phi[j] == _FREE:
                        p1[a] = p1.get(a, 0) + 1
                        n1 += 1
                if not n1:
                    continue
                p2: dict = {}
                n2 = 0
                for y, a in lst2:
                    if not used[y]:
                        p2[a] = p2.get(a, 0) + 1
                        n2 += 1
                if n2:
                    b += self._pool(p1, p2, n1, n2, self.full_e, self.part_e)
        return b

    def _isolated_value(self, c1: list[int], c2: list[int]) -> float:
        """Exact best node savings of the remaining (isolated) current nodes."""
        key = (tuple(c1), tuple(c2))
        val = self.iso_memo.get(key)
        if val is not None:
            return val
        r1, r2 = list(c1), list(c2)
        val = 0.0
        for k in range(self.n_lab):  # exact label matches first (optimal: the node cost is a metric)
            x = min(r1[k], r2[k])
            val += x * self.full_n
            r1[k] -= x
            r2[k] -= x
        rows = [k for k in range(self.n_lab) for _ in range(r1[k])]
        cols = [k for k in range(self.n_lab) for _ in range(r2[k])]
        if rows and cols:
            ls = self.lab_sav
            w = [[max(0.0, ls[a][b]) for b in cols] for a in rows]
            if len(rows) > len(cols):
                w = [list(col) for col in zip(*w, strict=True)]
            val += _hungarian_max(w)
        self.iso_memo[key] = val
        return val

    def _isolated_assign(self, phi: list[int], used: list[bool]) -> None:
        """Materialise an optimal assignment of the isolated nodes (after the search)."""
        rest = [u for u in self.order[self.n_struct:] if phi[u] == _FREE]
        free = [v for v in range(self.g2.n) if not used[v]]
        if not rest:
            return
        # exact matches first
        by_lab: dict[int, list[int]] = {}
        for v in free:
            by_lab.setdefault(self.l2[v], []).append(v)
        left = []
        for u in rest:
            lst = by_lab.get(self.l1[u])
            if lst:
                v = lst.pop(0)
                phi[u] = v
                used[v] = True
            else:
                left.append(u)
        free = [v for v in free if not used[v]]
        # the rest: greedy by saving is optimal here only up to the Hungarian; do it exactly
        # by trying the Hungarian value and a simple augmenting greedy that reaches it.
        cands = sorted(((self.sn[u][v], u, v) for u in left for v in free if self.sn[u][v] > _EPS), reverse=True)
        target = self._isolated_value(self._counts1(left), self._counts2(free)) if left and free else 0.0
        best = self._best_iso_assignment(left, free, target)
        if best is None:  # greedy fallback (should not happen)
            best = {}
            taken: set[int] = set()
            for _s, u, v in cands:
                if u not in best and v not in taken:
                    best[u] = v
                    taken.add(v)
        for u in left:
            v = best.get(u)
            if v is None:
                phi[u] = _DEL
            else:
                phi[u] = v
                used[v] = True

    def _counts1(self, us: list[int]) -> list[int]:
        c = [0] * self.n_lab
        for u in us:
            c[self.l1[u]] += 1
        return c

    def _counts2(self, vs: list[int]) -> list[int]:
        c = [0] * self.n_lab
        for v in vs:
            c[self.l2[v]] += 1
        return c

    def _best_iso_assignment(self, left: list[int], free: list[int], target: float) -> dict[int, int] | None:
        # small DFS over label classes (left has no exact-label partner in free)
        best: dict[int, int] = {}
        val = [0.0]
        done = [False]

        def rec(k: int, taken: set[int], cur: float, assign: dict[int, int]) -> None:
            if done[0]:
                return
            if k == len(left):
                if cur >= target - _EPS:
                    best.clear()
                    best.update(assign)
                    val[0] = cur
                    done[0] = True
                return
            u = left[k]
            tried: set[int] = set()
            for v in free:
                if v in taken or self.l2[v] in tried or self.sn[u][v] <= _EPS:
                    continue
                tried.add(self.l2[v])
                taken.add(v)
                assign[u] = v
                rec(k + 1, taken, cur + self.sn[u][v], assign)
                del assign[u]
                taken.discard(v)
                if done[0]:
                    return
            rec(k + 1, taken, cur, assign)

        rec(0, set(), 0.0, {})
        return best if done[0] else None

    # --- search ------------------------------------------------------------------------------

    def solve(self, hint: Mapping[int, int | None] | None) -> tuple[float, list[int]]:
        g1, g2 = self.g1, self.g2
        n1, n2 = g1.n, g2.n
        phi = [_FREE] * n1
        used = [False] * n2
        c1 = [0] * self.n_lab
        c2 = [0] * self.n_lab
        for u in range(n1):
            c1[self.l1[u]] += 1
        for v in range(n2):
            c2[self.l2[v]] += 1
        self.assigned: list[int] = []
        # incumbent: greedy completion of the hint in search order
        inc_phi, inc_val = self._greedy(hint)
        self.best_val = inc_val
        self.best_phi = inc_phi
        root_bound = self._bound(phi, used, c1, c2, n1, n2)
        if root_bound > self.best_val + _EPS:
            self._dfs(0, phi, used, c1, c2, 0.0)
        return self.const - self.best_val, self.best_phi

    def _greedy(self, hint: Mapping[int, int | None] | None) -> tuple[list[int], float]:
        n1, n2 = self.g1.n, self.g2.n
        phi = [_FREE] * n1
        used = [False] * n2
        val = 0.0
        for u in self.order[: self.n_struct]:
            choice = _DEL
            gain = 0.0
            if hint is not None and u in hint:
                h = hint[u]
                if h is not None and 0 <= h < n2 and not used[h]:
                    choice, gain = h, self._gain(phi, u, h)
            if choice == _DEL:
                for v in range(n2):
                    if not used[v]:
                        g = self._gain(phi, u, v)
                        if g > gain + _EPS:
                            choice, gain = v, g
            phi[u] = choice
            if choice >= 0:
                used[choice] = True
            val += gain
        rest1 = [u for u in self.order[self.n_struct:]]
        free = [v for v in range(n2) if not used[v]]
        if rest1:
            val += self._isolated_value(self._counts1(rest1), self._counts2(free))
            self._isolated_assign(phi, used)
        return phi, val

    def _dfs(self, depth: int, phi: list[int], used: list[bool], c1: list[int], c2: list[int], cur: float) -> None:
        self.expanded += 1
        if depth == self.n_struct:
            free1 = [u for u in self.order[depth:]]
            total = cur
            if free1:
                total += self._isolated_value(c1, c2)
            if total > self.best_val + _EPS:
                self.best_val = total
                final = list(phi)
                fused = list(used)
                self._isolated_assign(final, fused)
                self.best_phi = final
            return
        u = self.order[depth]
        n2 = self.g2.n
        cands = []
        for v in range(n2):
            if not used[v]:
                cands.append((self._gain(phi, u, v), v))
        cands.sort(key=lambda t: -t[0])
        cands.append((0.0, _DEL))
        n_free1 = len(phi) - depth - 1
        n_free2 = sum(c2)
        lu = self.l1[u]
        self.assigned.append(u)
        c1[lu] -= 1
        for g, v in cands:
            phi[u] = v
            if v >= 0:
                used[v] = True
                lv = self.l2[v]
                c2[lv] -= 1
                nf2 = n_free2 - 1
            else:
                nf2 = n_free2
            ub = cur + g + self._bound(phi, used, c1, c2, n_free1, nf2)
            if ub > self.best_val + _EPS:
                self._dfs(depth + 1, phi, used, c1, c2, cur + g)
            if v >= 0:
                used[v] = False
                c2[lv] += 1
        phi[u] = _FREE
        c1[lu] += 1
        self.assigned.pop()


# --- public API -------------------------------------------------------------------------------

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 256


def clear_cache() -> None:
    _CACHE.clear()


def _content_key(g: PreparedGraph) -> tuple:
    return (tuple(zip(g.names, g.labels, strict=True)),
            tuple(sorted(((g.names[i], g.names[j], a) for (i, j), a in g.edges.items()), key=repr)))


def mapping_cost(current: nx.DiGraph | PreparedGraph, goal: nx.DiGraph | PreparedGraph,
                 mapping: Mapping[Hashable, Hashable | None], costs: GedCosts | None = None) -> float:
    """Cost of the edit path induced by a node mapping (current node -> goal node or None)."""
    costs = costs or GedCosts()
    p1, p2 = prepare(current), prepare(goal)
    return float(sum(op["cost"] for op in _edit_path(p1, p2, _to_index(p1, p2, mapping), costs)))


def _to_index(p1: PreparedGraph, p2: PreparedGraph, mapping: Mapping) -> list[int]:
    idx2 = {n: i for i, n in enumerate(p2.names)}
    out = []
    for n in p1.names:
        t = mapping.get(n)
        out.append(idx2[t] if t is not None and t in idx2 else _DEL)
    return out


def _edit_path(p1: PreparedGraph, p2: PreparedGraph, phi: list[int], costs: GedCosts) -> list[dict[str, Any]]:
    ops: list[dict[str, Any]] = []
    n1, n2 = p1.names, p2.names
    covered = set()
    for u, v in enumerate(phi):
        if v < 0:
            ops.append({"op": "delete_node", "current": n1[u], "cost": costs.node_del})
            continue
        covered.add(v)
        a, b = p1.labels[u], p2.labels[v]
        c = node_subst_cost({"orientation": a[0], "support": a[1]}, {"orientation": b[0], "support": b[1]}, costs)
        if c > 0:
            ops.append({"op": "substitute_node", "current": n1[u], "goal": n2[v], "cost": c,
                        "from": {"orientation": a[0], "support": a[1]}, "to": {"orientation": b[0], "support": b[1]}})
    for v in range(p2.n):
        if v not in covered:
            ops.append({"op": "insert_node", "goal": n2[v], "cost": costs.node_ins})
    full = costs.edge_del + costs.edge_ins
    matched2 = set()
    for (i, j), a in p1.edges.items():
        vi, vj = phi[i], phi[j]
        b = p2.edges.get((vi, vj)) if vi >= 0 and vj >= 0 else None
        if b is None:
            ops.append({"op": "delete_edge", "current": [n1[i], n1[j]], "attr": list(a), "cost": costs.edge_del})
            continue
        matched2.add((vi, vj))
        c = edge_subst_cost(a, b, costs)
        if c > full + _EPS:
            ops.append({"op": "delete_edge", "current": [n1[i], n1[j]], "attr": list(a), "cost": costs.edge_del})
            ops.append({"op": "insert_edge", "goal": [n2[vi], n2[vj]], "attr": list(b), "cost": costs.edge_ins})
        elif c > 0:
            ops.append({"op": "substitute_edge", "current": [n1[i], n1[j]], "goal": [n2[vi], n2[vj]],
                        "from": list(a), "to": list(b), "cost": c})
    for (x, y), b in p2.edges.items():
        if (x, y) not in matched2:
            ops.append({"op": "insert_edge", "goal": [n2[x], n2[y]], "attr": list(b), "cost": costs.edge_ins})
    return ops


def ged(current: nx.DiGraph | PreparedGraph, goal: nx.DiGraph | PreparedGraph, costs: GedCosts | None = None,
        *, hint: Mapping[Hashable, Hashable | None] | None = None, cache: bool = True) -> GedResult:
    """Exact graph edit distance from ``current`` to ``goal`` with its optimal mapping and edit path.

    ``hint``: a mapping (current node -> goal node or None), e.g. the previous call's,
    used as the first incumbent; it only changes speed, never the distance.
    ``cache``: reuse results for identical labelled graphs (an LRU of 256 entries).
    """
    costs = costs or GedCosts()
    p1, p2 = prepare(current), prepare(goal)
    key = None
    if cache:
        key = (_content_key(p1), _content_key(p2), costs)
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return GedResult(hit.distance, dict(hit.mapping), [dict(o) for o in hit.edit_path], list(hit.inserted), 0)
    solver = _Solver(p1, p2, costs)
    ihint = None
    if hint:
        idx1 = {n: i for i, n in enumerate(p1.names)}
        idx2 = {n: i for i, n in enumerate(p2.names)}
        ihint = {idx1[k]: (idx2.get(v) if v is not None else None) for k, v in hint.items() if k in idx1}
    dist, phi = solver.solve(ihint)
    path = _edit_path(p1, p2, phi, costs)
    mapping = {p1.names[u]: (p2.names[v] if v >= 0 else None) for u, v in enumerate(phi)}
    used = {v for v in phi if v >= 0}
    res = GedResult(float(round(dist, 12)), mapping, path, [p2.names[v] for v in range(p2.n) if v not in used],
                    solver.expanded)
    if key is not None:
        _CACHE[key] = res
        if len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
        res = GedResult(res.distance, dict(res.mapping), [dict(o) for o in res.edit_path], list(res.inserted),
                        res.expanded)
    return res
