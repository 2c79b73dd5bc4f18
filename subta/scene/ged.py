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
* a cheap root bound (label-multiset bounds on nodes and edges) and a greedy incumbent
  (completion of a ``hint`` mapping, e.g. the previous planning call's, and greedy runs
  from each root image) settle the easy cases at once: when the incumbent meets the root
  bound (e.g. ``current`` is a labelled subgraph of ``goal``) no search runs;
* otherwise a depth-first branch and bound assigns the nodes of ``current`` (breadth first
  through their connected components, largest first) to free goal nodes or "deleted".
  Its bound at every search node is a maximum-weight assignment (scipy's
  ``linear_sum_assignment``, or a small Hungarian without scipy) of the free current
  nodes to the free goal nodes with weight = node saving + exact saving of the edges to already assigned nodes (kept
  incrementally) + half the best matching of the node's edges to free nodes against the
  goal node's edges to free goal nodes, per direction (a bipartite "star" bound; each
  free-free edge counted half at both ends). The star matchings depend only on two
  attribute multisets and are memoised. The assignment itself, completed, is a candidate
  incumbent; when no free current node has an undecided edge left, it is optimal and the
  node is a leaf (isolated nodes are never branched on);
* the search stops as soon as the incumbent meets the best bound at the root.

Costs are flat numbers in :class:`GedCosts`. Nothing here imports more than numpy,
networkx and pydantic (and scipy's ``linear_sum_assignment`` when installed).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

try:  # scipy is not a core dependency: without it a pure-Python Hungarian does the same job (slower)
    from scipy.optimize import linear_sum_assignment as _scipy_lsa
except ImportError:  # pragma: no cover - depends on the environment
    _scipy_lsa = None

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
    node_subst_support: float = Field(1.0, ge=0,
                                      description="Substitute a node whose support (table/block/air) differs.")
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
    ``exact``: True unless a ``max_expansions`` budget cut the search short.
    """

    distance: float
    mapping: dict[Hashable, Hashable | None]
    edit_path: list[dict[str, Any]]
    inserted: list[Hashable] = field(default_factory=list)
    expanded: int = 0
    exact: bool = True  # False only when max_expansions stopped the search (distance is then an upper bound)


# Global, append-only registries: node labels (orientation, support) and edge attribute
# tuples get small integer ids once, so prepared graphs and cost tables can be reused.
_LABELS: dict[tuple, int] = {}
_LABEL_LIST: list[tuple] = []
_ATTRS: dict[tuple, int] = {}
_ATTR_LIST: list[tuple] = []
for _o in (1, 2, 3):
    for _s in ("table", "block", "air"):
        _LABELS[(_o, _s)] = len(_LABEL_LIST)
        _LABEL_LIST.append((_o, _s))


def _label_id(lab: tuple) -> int:
    k = _LABELS.get(lab)
    if k is None:
        k = _LABELS[lab] = len(_LABEL_LIST)
        _LABEL_LIST.append(lab)
    return k


def _attr_id(attr: tuple) -> int:
    k = _ATTRS.get(attr)
    if k is None:
        k = _ATTRS[attr] = len(_ATTR_LIST)
        _ATTR_LIST.append(attr)
    return k


class PreparedGraph:
    """A scene graph in index form (label ids, adjacency). Prepare a goal once, reuse it."""

    __slots__ = ("graph", "names", "labels", "l", "out", "inn", "edges", "e", "isolated", "n", "n_edges", "_key", "aux")

    def __init__(self, g: nx.DiGraph):
        self.graph = g
        names = self.names = list(g.nodes)
        index = {n: i for i, n in enumerate(names)}
        n = self.n = len(names)
        self.labels = [(d["orientation"], d["support"]) for d in g._node.values()]
        self.l = [_label_id(lab) for lab in self.labels]
        out: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        inn: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        edges: dict[tuple[int, int], int] = {}
        e = []
        for a, nbrs in g._adj.items():
            i = index[a]
            for b, d in nbrs.items():
                j = index[b]
                if i == j:
                    raise ValueError("scene graphs have no self-loops")
                k = _attr_id(tuple(d["attr"]))
                edges[(i, j)] = k
                out[i].append((j, k))
                inn[j].append((i, k))
                e.append((i, j, k))
        self.out, self.inn, self.edges, self.e = out, inn, edges, e
        self.n_edges = len(e)
        self.isolated = [not out[i] and not inn[i] for i in range(n)]
        self._key = None
        self.aux: dict = {}

    def key(self) -> tuple:
        """Exact labelled content (names included): the memo key."""
        if self._key is None:
            self._key = (tuple(self.names), tuple(self.l), tuple(sorted(self.e)))
        return self._key


def prepare(g: nx.DiGraph | PreparedGraph) -> PreparedGraph:
    return g if isinstance(g, PreparedGraph) else PreparedGraph(g)


class _Tables:
    """Savings tables of one cost setting over the registered labels and attributes."""

    def __init__(self, c: GedCosts):
        self.full_n = c.node_del + c.node_ins
        self.full_e = c.edge_del + c.edge_ins
        self.part_n = max(0.0, self.full_n - min(c.node_subst_orientation, c.node_subst_support))
        self.part_e = max(0.0, self.full_e - c.edge_subst)
        self.n_lab = len(_LABEL_LIST)
        self.n_attr = len(_ATTR_LIST)
        self.lab_sav = [[self.full_n - node_subst_cost({"orientation": a[0], "support": a[1]},
                                                       {"orientation": b[0], "support": b[1]}, c)
                         for b in _LABEL_LIST] for a in _LABEL_LIST]
        self.se = [[self.full_e - min(edge_subst_cost(a, b, c), self.full_e) for b in _ATTR_LIST]
                   for a in _ATTR_LIST]


_TABLES: dict[GedCosts, _Tables] = {}
_STARS: dict[tuple, dict] = {}  # per (costs, number of attrs): star ids and their matching values


def _tables(c: GedCosts) -> _Tables:
    t = _TABLES.get(c)
    if t is None or t.n_lab != len(_LABEL_LIST) or t.n_attr != len(_ATTR_LIST):
        t = _TABLES[c] = _Tables(c)
    return t


# --- tiny exact assignment (isolated nodes) ------------------------------------------------


def _hungarian_max(w: list[list[float]]) -> tuple[float, list[int]]:
    """Maximum-weight assignment of a rectangular matrix (rows <= cols), O(n^2 m).

    Returns the value and, per row, its column."""
    n = len(w)
    if n == 0:
        return 0.0, []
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
    col = [0] * n
    for j in range(1, m + 1):
        if p[j]:
            col[p[j] - 1] = j - 1
    return sum(w[i][col[i]] for i in range(n)), col


def _lsa_max(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a maximum-weight assignment of ``w`` (any shape)."""
    if _scipy_lsa is not None:
        return _scipy_lsa(w, maximize=True)
    flip = w.shape[0] > w.shape[1]
    m = w.T if flip else w
    _v, col = _hungarian_max(m.tolist())
    r, c = np.arange(len(col)), np.asarray(col, dtype=np.intp)
    if flip:
        r, c = c, r
        order = np.argsort(r)
        r, c = r[order], c[order]
    return r, c


# --- the solver -------------------------------------------------------------------------------


class _Solver:
    def __init__(self, g1: PreparedGraph, g2: PreparedGraph, costs: GedCosts, max_expansions: int | None = None):
        self.g1, self.g2, self.costs = g1, g2, costs
        self.limit = max_expansions
        self.aborted = False
        t = self.t = _tables(costs)
        self.full_n, self.full_e, self.part_n, self.part_e = t.full_n, t.full_e, t.part_n, t.part_e
        self.n_lab = t.n_lab
        self.lab_sav = t.lab_sav
        self.se = t.se
        self.l1, self.l2 = g1.l, g2.l
        self.out1, self.in1, self.out2, self.in2 = g1.out, g1.inn, g2.out, g2.inn
        self.e1, self.e2 = g1.e, g2.e
        self.e2map = g2.edges
        self.const = (costs.node_del * g1.n + costs.node_ins * g2.n + costs.edge_del * g1.n_edges
                      + costs.edge_ins * g2.n_edges)
        self.order, self.n_struct = self._order()
        self.iso_memo: dict[tuple, float] = {}
        self.expanded = 0

    def _order(self) -> tuple[list[int], int]:
        g1 = self.g1
        if not g1.n_edges:
            return list(range(g1.n)), 0
        nbrs = [{j for j, _ in g1.out[i]} | {j for j, _ in g1.inn[i]} for i in range(g1.n)]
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

    def _gain(self, phi: list[int], u: int, v: int) -> float:
        """Savings of assigning u -> v given the assigned nodes (node pair + decided edges)."""
        if v < 0:
            return 0.0
        g = self.lab_sav[self.l1[u]][self.l2[v]]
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

    def _pool(self, c1: dict, c2: dict, n1: int, n2: int, full: float, part: float) -> float:
        """Bound on the savings of matching edge multisets ``c1`` and ``c2`` (attr id -> count).

        ``m`` equal pairs at most save ``full`` each; any other pair saves at most the best
        saving of an unequal attribute pair present in the two pools."""
        m = 0
        for k, x in c1.items():
            y = c2.get(k)
            if y:
                m += x if x < y else y
        k = n1 if n1 < n2 else n2
        if k == m or part <= 0.0:
            return m * full
        se = self.se
        best = 0.0
        for a in c1:
            row = se[a]
            for b in c2:
                if a != b and row[b] > best:
                    best = row[b]
        return m * full + (k - m) * best

    def _bound(self, phi: list[int], used: list[bool], c1: list[int], c2: list[int], n_free1: int,
               n_free2: int) -> float:
        """Upper bound on the savings the unassigned current nodes can still add."""
        m = 0
        for k in range(self.n_lab):
            x, y = c1[k], c2[k]
            m += x if x < y else y
        k = n_free1 if n_free1 < n_free2 else n_free2
        b = m * self.full_n + (k - m) * self.part_n
        full_e, part_e = self.full_e, self.part_e
        # edges between two unassigned current nodes against edges between two free goal nodes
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
            if nb:
                b += self._pool(pa, pb, na, nb, full_e, part_e)
        # per assigned node and direction: its undecided edges against its image's free edges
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
                    b += self._pool(p1, p2, n1, n2, full_e, part_e)
        return b

    def _isolated_solve(self, rows: list[int], cols: list[int]) -> tuple[float, list[tuple[int, int]]]:
        """Best node savings pairing current-label list ``rows`` with goal-label list ``cols``.

        Exact label matches first (optimal: the node cost is a weighted Hamming metric, so
        swapping towards an exact match never loses), then a Hungarian on the rest.
        Returns the value and pairs (row position, col position) with positive saving."""
        val = 0.0
        pairs: list[tuple[int, int]] = []
        by_lab: dict[int, list[int]] = {}
        for k, lab in enumerate(cols):
            by_lab.setdefault(lab, []).append(k)
        rest_r, taken = [], set()
        for k, lab in enumerate(rows):
            lst = by_lab.get(lab)
            if lst:
                c = lst.pop()
                taken.add(c)
                pairs.append((k, c))
                val += self.full_n
            else:
                rest_r.append(k)
        rest_c = [k for k in range(len(cols)) if k not in taken]
        if rest_r and rest_c:
            ls = self.lab_sav
            w = [[max(0.0, ls[rows[r]][cols[c]]) for c in rest_c] for r in rest_r]
            flip = len(rest_r) > len(rest_c)
            if flip:
                w = [list(col) for col in zip(*w, strict=True)]
            v, col = _hungarian_max(w)
            val += v
            for i, j in enumerate(col):
                r, c = (rest_r[j], rest_c[i]) if flip else (rest_r[i], rest_c[j])
                if ls[rows[r]][cols[c]] > _EPS:
                    pairs.append((r, c))
        return val, pairs

    def _isolated_value(self, c1: list[int], c2: list[int]) -> float:
        """Exact best node savings of the remaining (isolated) current nodes, by label counts."""
        key = (tuple(c1), tuple(c2))
        val = self.iso_memo.get(key)
        if val is None:
            rows = [k for k in range(self.n_lab) for _ in range(c1[k])]
            cols = [k for k in range(self.n_lab) for _ in range(c2[k])]
            val = self._isolated_solve(rows, cols)[0]
            self.iso_memo[key] = val
        return val

    def _isolated_assign(self, phi: list[int], used: list[bool]) -> None:
        """Materialise an optimal assignment of the unassigned isolated nodes."""
        rest = [u for u in self.order[self.n_struct:] if phi[u] == _FREE]
        if not rest:
            return
        free = [v for v in range(self.g2.n) if not used[v]]
        _val, pairs = self._isolated_solve([self.l1[u] for u in rest], [self.l2[v] for v in free])
        for u in rest:
            phi[u] = _DEL
        for r, c in pairs:
            phi[rest[r]] = free[c]
            used[free[c]] = True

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
        root_bound = self.root_bound = self._bound(phi, used, c1, c2, n1, n2)
        # incumbent: greedy completion of the hint, greedy runs from each root image
        inc_phi, inc_val = self._greedy(hint)
        self.best_val = inc_val
        self.best_phi = inc_phi
        if root_bound > self.best_val + _EPS:
            self._lap_solve()
        return self.const - self.best_val, self.best_phi

    def _greedy(self, hint: Mapping[int, int | None] | None) -> tuple[list[int], float]:
        """Incumbent: the hint completed greedily, and greedy runs from every root image."""
        best_phi, best_val = None, -1.0
        runs: list[dict[int, int]] = []
        if hint:
            runs.append(dict(hint))
        if self.n_struct:
            u0 = self.order[0]
            l0 = self.l1[u0]
            roots = [v for v in range(self.g2.n) if self.l2[v] == l0] or list(range(self.g2.n))
            runs.extend({u0: v} for v in roots)
        if not runs:
            runs.append({})
        for seed in runs:
            phi, val = self._greedy_run(seed)
            if val > best_val + _EPS:
                best_phi, best_val = phi, val
                if best_val >= self.root_bound - _EPS:
                    break
        return best_phi, best_val

    def _greedy_run(self, seed: Mapping[int, int | None]) -> tuple[list[int], float]:
        n2 = self.g2.n
        phi = [_FREE] * self.g1.n
        used = [False] * n2
        out1, in1, out2, in2 = self.out1, self.in1, self.out2, self.in2
        val = 0.0
        for u in self.order[: self.n_struct]:
            choice, gain = _DEL, 0.0
            h = seed.get(u, _FREE)
            if h is not None and 0 <= h < n2 and not used[h]:
                choice, gain = h, self._gain(phi, u, h)
            else:
                cand = set()
                for j, _a in out1[u]:
                    pj = phi[j]
                    if pj >= 0:
                        cand.update(y for y, _b in in2[pj] if not used[y])
                for j, _a in in1[u]:
                    pj = phi[j]
                    if pj >= 0:
                        cand.update(y for y, _b in out2[pj] if not used[y])
                if not cand:
                    cand = [v for v in range(n2) if not used[v]]
                for v in sorted(cand):
                    g = self._gain(phi, u, v)
                    if g > gain + _EPS:
                        choice, gain = v, g
            phi[u] = choice
            if choice >= 0:
                used[choice] = True
            val += gain
        if self.n_struct < self.g1.n:
            rest1 = self.order[self.n_struct:]
            free = [v for v in range(n2) if not used[v]]
            val += self._isolated_value(self._counts1(rest1), self._counts2(free))
            self._isolated_assign(phi, used)
        return phi, val

    # --- assignment-bound search (numpy / scipy) -------------------------------------------------
    #
    # Bound at a search node: a maximum-weight assignment (scipy's linear_sum_assignment)
    # of the free current nodes to the free goal nodes (not assigning = deleting, weight 0)
    # with weight(u, v) = node saving + exact saving of u's edges to already assigned nodes
    # (kept incrementally in ``f``) + half the best matching of u's edges to free current
    # nodes against v's edges to free goal nodes, per direction (an edge between two free
    # nodes is counted half at each end). Star values depend on the two attribute multisets
    # only and are memoised in a table indexed by star ids.

    def _star_id(self, key: tuple) -> int:
        st = self.stars
        k = st["ids"].get(key)
        if k is None:
            k = st["ids"][key] = len(st["keys"])
            st["keys"].append(key)
            m = st["m"]
            if k >= m.shape[0]:
                big = np.full((2 * m.shape[0], 2 * m.shape[0]), np.nan)
                big[: m.shape[0], : m.shape[0]] = m
                st["m"] = big
        return k

    def _star_fill(self, ri: np.ndarray, ci: np.ndarray) -> None:
        m, keys, se = self.stars["m"], self.stars["keys"], self.se
        for i, j in {(int(a), int(b)) for a, b in zip(ri.tolist(), ci.tolist(), strict=True)}:
            x, y = keys[i], keys[j]
            if not x or not y:
                m[i, j] = 0.0
                continue
            w = np.array([[se[a][b] for b in y] for a in x])
            r, c = _lsa_max(w)
            m[i, j] = float(w[r, c].sum())

    def _lap_solve(self) -> None:
        g1, g2 = self.g1, self.g2
        n1, n2 = g1.n, g2.n
        skey = (self.costs, len(_ATTR_LIST))
        st = _STARS.get(skey)
        if st is None:
            st = _STARS[skey] = {"ids": {}, "keys": [], "m": np.full((64, 64), np.nan)}
        self.stars = st
        self._star_id(())
        aux = g2.aux.get(skey)
        if aux is None:
            ko = [tuple(sorted(b for _y, b in g2.out[v])) for v in range(n2)]
            ki = [tuple(sorted(b for _y, b in g2.inn[v])) for v in range(n2)]
            aux = g2.aux[skey] = (ko, ki, [self._star_id(k) for k in ko], [self._star_id(k) for k in ki], {})
        self.k2o, self.k2i = list(aux[0]), list(aux[1])
        self.s2o, self.s2i = np.array(aux[2], dtype=np.intp), np.array(aux[3], dtype=np.intp)
        self.vec = aux[4]
        self.k1o = [tuple(sorted(a for _j, a in g1.out[u])) for u in range(n1)]
        self.k1i = [tuple(sorted(a for _j, a in g1.inn[u])) for u in range(n1)]
        self.s1o = np.array([self._star_id(k) for k in self.k1o], dtype=np.intp)
        self.s1i = np.array([self._star_id(k) for k in self.k1i], dtype=np.intp)
        ls = np.asarray(self.lab_sav, dtype=float)
        self.nsav = ls[np.ix_(g1.l, g2.l)]
        phi = [_FREE] * n1
        used = [False] * n2
        self._lap_dfs(phi, used, np.zeros((n1, n2)), 0.0)

    def _vec(self, v: int, a: int, out: bool) -> np.ndarray:
        """Over goal nodes w: saving of a current edge with attr ``a`` matched to v->w (out) or w->v."""
        key = (v, a, out)
        r = self.vec.get(key)
        if r is None:
            r = np.zeros(self.g2.n)
            se_a = self.se[a]
            for w, b in (self.out2[v] if out else self.in2[v]):
                r[w] = se_a[b]
            self.vec[key] = r
        return r

    def _lap_bound(self, phi: list[int], used: list[bool], f: np.ndarray) -> tuple:
        rows = [u for u in range(len(phi)) if phi[u] == _FREE]
        cols = [v for v in range(len(used)) if not used[v]]
        k1o, k1i = self.k1o, self.k1i
        exact = not any(k1o[u] or k1i[u] for u in rows)
        if not rows or not cols:
            return 0.0, rows, cols, [], [], exact
        ix = np.ix_(rows, cols)
        w = self.nsav[ix] + f[ix]
        if not exact and self.full_e > 0:
            m = self.stars["m"]
            a1, b1 = self.s1o[rows], self.s2o[cols]
            a2, b2 = self.s1i[rows], self.s2i[cols]
            so = m[np.ix_(a1, b1)]
            si = m[np.ix_(a2, b2)]
            if np.isnan(so).any():
                bad = np.nonzero(np.isnan(so))
                self._star_fill(a1[bad[0]], b1[bad[1]])
                so = self.stars["m"][np.ix_(a1, b1)]
            if np.isnan(si).any():
                bad = np.nonzero(np.isnan(si))
                self._star_fill(a2[bad[0]], b2[bad[1]])
                si = self.stars["m"][np.ix_(a2, b2)]
            w += 0.5 * (so + si)
        np.maximum(w, 0.0, out=w)
        r, c = _lsa_max(w)
        vals = w[r, c]
        sel = vals > _EPS
        return float(vals.sum()), rows, cols, r[sel].tolist(), c[sel].tolist(), exact

    def _value(self, phi: list[int]) -> float:
        ls, l1, l2 = self.lab_sav, self.l1, self.l2
        val = 0.0
        for u, v in enumerate(phi):
            if v >= 0:
                val += ls[l1[u]][l2[v]]
        e2map, se = self.e2map, self.se
        for i, j, a in self.e1:
            vi, vj = phi[i], phi[j]
            if vi >= 0 and vj >= 0:
                b = e2map.get((vi, vj))
                if b is not None:
                    val += se[a][b]
        return val

    @staticmethod
    def _drop(key: tuple, a: int) -> tuple:
        i = key.index(a)
        return key[:i] + key[i + 1:]

    def _lap_dfs(self, phi: list[int], used: list[bool], f: np.ndarray, cur: float) -> None:
        self.expanded += 1
        if self.limit is not None and self.expanded > self.limit:
            self.aborted = True
            return
        val, rows, cols, r, c, exact = self._lap_bound(phi, used, f)
        if self.expanded == 1 and cur + val < self.root_bound:
            self.root_bound = cur + val
        if cur + val <= self.best_val + _EPS:
            return
        # the assignment's own completion is a candidate (optimal when no free-free edges are left)
        cand = list(phi)
        for u in rows:
            cand[u] = _DEL
        wsel = {}
        for i, j in zip(r, c, strict=True):
            cand[rows[i]] = wsel[rows[i]] = cols[j]
        cv = self._value(cand)
        if cv > self.best_val + _EPS:
            self.best_val, self.best_phi = cv, cand
        if exact or self.best_val >= cur + val - _EPS or self.best_val >= self.root_bound - _EPS:
            return
        k1o, k1i, k2o, k2i = self.k1o, self.k1i, self.k2o, self.k2i
        s1o, s1i, s2o, s2i = self.s1o, self.s1i, self.s2o, self.s2i
        # branch on the first free node (search order) that still has undecided edges
        u = next(x for x in self.order if phi[x] == _FREE and (k1o[x] or k1i[x]))
        fu, nu = f[u], self.nsav[u]
        first = wsel.get(u, _DEL)
        kids = sorted(((nu[v] + fu[v], v) for v in cols if v != first), reverse=True)
        order = [first] + [v for _g, v in kids] + ([_DEL] if first != _DEL else [])
        # u's edges to free current nodes become decided
        touched, undo1 = [], []
        for j, a in self.out1[u]:
            if phi[j] == _FREE:
                undo1.append((j, k1o[j], k1i[j], s1o[j], s1i[j]))
                k1i[j] = self._drop(k1i[j], a)
                s1i[j] = self._star_id(k1i[j])
                touched.append((j, a, True))
        for j, a in self.in1[u]:
            if phi[j] == _FREE:
                undo1.append((j, k1o[j], k1i[j], s1o[j], s1i[j]))
                k1o[j] = self._drop(k1o[j], a)
                s1o[j] = self._star_id(k1o[j])
                touched.append((j, a, False))
        out2, in2 = self.out2, self.in2
        for v in order:
            phi[u] = v
            if v >= 0:
                g = float(nu[v] + fu[v])
                used[v] = True
                f2 = f.copy()
                for j, a, is_out in touched:
                    f2[j] += self._vec(v, a, is_out)
                undo2 = []
                for y, b in out2[v]:
                    if not used[y]:
                        undo2.append((y, k2o[y], k2i[y], s2o[y], s2i[y]))
                        k2i[y] = self._drop(k2i[y], b)
                        s2i[y] = self._star_id(k2i[y])
                for y, b in in2[v]:
                    if not used[y]:
                        undo2.append((y, k2o[y], k2i[y], s2o[y], s2i[y]))
                        k2o[y] = self._drop(k2o[y], b)
                        s2o[y] = self._star_id(k2o[y])
                self._lap_dfs(phi, used, f2, cur + g)
                for y, ko, ki, so, si in reversed(undo2):
                    k2o[y], k2i[y], s2o[y], s2i[y] = ko, ki, so, si
                used[v] = False
            else:
                self._lap_dfs(phi, used, f, cur)
            if self.aborted or self.best_val >= self.root_bound - _EPS:
                break
        phi[u] = _FREE
        for j, ko, ki, so, si in reversed(undo1):
            k1o[j], k1i[j], s1o[j], s1i[j] = ko, ki, so, si


# --- public API -------------------------------------------------------------------------------

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 256


def clear_cache() -> None:
    _CACHE.clear()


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
    attrs = _ATTR_LIST
    for (i, j), ka in p1.edges.items():
        vi, vj = phi[i], phi[j]
        a = attrs[ka]
        kb = p2.edges.get((vi, vj)) if vi >= 0 and vj >= 0 else None
        b = attrs[kb] if kb is not None else None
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
    for (x, y), kb in p2.edges.items():
        if (x, y) not in matched2:
            ops.append({"op": "insert_edge", "goal": [n2[x], n2[y]], "attr": list(attrs[kb]),
                        "cost": costs.edge_ins})
    return ops


def ged(current: nx.DiGraph | PreparedGraph, goal: nx.DiGraph | PreparedGraph, costs: GedCosts | None = None,
        *, hint: Mapping[Hashable, Hashable | None] | None = None, cache: bool = True,
        max_expansions: int | None = None) -> GedResult:
    """Exact graph edit distance from ``current`` to ``goal`` with its optimal mapping and edit path.

    ``hint``: a mapping (current node -> goal node or None), e.g. the previous call's,
    used as the first incumbent; it only changes speed, never the distance.
    ``cache``: reuse results for identical labelled graphs (an LRU of 256 entries).
    ``max_expansions``: optional search budget; None (default) always gives the exact
    distance. With a budget the best mapping found is returned and ``exact`` says
    whether it was proven optimal.
    """
    costs = costs or GedCosts()
    p1, p2 = prepare(current), prepare(goal)
    key = None
    if cache:
        key = (p1.key(), p2.key(), costs)
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return GedResult(hit.distance, dict(hit.mapping), [dict(o) for o in hit.edit_path], list(hit.inserted), 0)
    solver = _Solver(p1, p2, costs, max_expansions)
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
                    solver.expanded, not solver.aborted)
    if key is not None and res.exact:
        _CACHE[key] = res
        if len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
        res = GedResult(res.distance, dict(res.mapping), [dict(o) for o in res.edit_path], list(res.inserted),
                        res.expanded, res.exact)
    return res
