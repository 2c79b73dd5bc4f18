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
* fast path: every connected component of ``current`` is embedded into ``goal`` with
  equal labels and equal edge attributes (bounded backtracking), the isolated nodes are
  assigned by label; when that meets the label-multiset bound (every current edge saved in
  full) it is optimal and no search runs (partial builds, the goal plus far-away blocks).
  Components that do not embed are completed greedily (graphs over 8 nodes; a second
  incumbent sets aside the nodes with a label or edge attribute the goal lacks, a turned
  block, and embeds the rest exactly) and the ``hint`` (the previous planning call's
  mapping) is completed as another incumbent;
* small graphs (up to 7 non-isolated current nodes): a plain pure-Python enumeration of
  the images with a label-multiset + best-edge-saving bound, the isolated nodes assigned
  by label at each leaf (cheaper than one numpy / scipy bound); past a budget of visits the
  search below takes over;
* otherwise a depth-first branch and bound assigns the nodes of ``current`` (breadth first
  through their connected components, largest first) to free goal nodes or "deleted".
  Its bound at every search node is a maximum-weight assignment (scipy's
  ``linear_sum_assignment``, or a small Hungarian without scipy) of the free current
  nodes to the free goal nodes with weight = node saving + exact saving of the edges to
  already assigned nodes (kept incrementally) + half the best matching of the node's
  *neighbour bundles* (both directed edges to one free neighbour together) against the goal
  node's bundles to free goal nodes (a bipartite "star" bound; each free-free edge counted
  half at both ends). Star values depend only on two bundle multisets and are memoised.
  Bounds are rounded down to the savings' quantum (0.5 with the default costs). At the root,
  where that does not prune, a Lagrangian refinement prices the free goal nodes at the
  assignment's column duals and bounds every free component that is a tree (loose pairs
  and chains) by an exact dynamic programme over its edges, which sees that its blocks
  need adjacent goal nodes. The assignment itself, completed, is a candidate incumbent;
  when no free current node has an undecided edge left, it is optimal and the node is a
  leaf (isolated nodes are never branched on). A child whose forced assignment bound (the
  dual objective minus the reduced cost of its entry) cannot beat the incumbent is not
  searched. Isomorphic components (loose pairs of the same kind) are interchangeable: their
  first nodes' images are searched in increasing order only;
* the search stops as soon as the incumbent meets the best bound at the root;
* a nearly embedded structure (a few blocks with a foreign label or edge attribute, a turned
  block) that the search does not finish in a few nodes gets a proof search branching on those
  blocks first: it proves the incumbent optimal, or its value becomes a threshold below which
  the restarted search prunes.

Everything after the incumbents only prunes, so the search returns the first optimal
candidate in its own order whatever the bounds are: ties are broken as before.

Costs are flat numbers in :class:`GedCosts`. Nothing here imports more than numpy,
networkx and pydantic (and scipy's ``linear_sum_assignment`` when installed).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
from array import array
from collections import OrderedDict
from collections.abc import Callable, Hashable, Mapping
from typing import Any, Literal

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


@functools.cache
def _scipy_lsa():
    """scipy's ``linear_sum_assignment``, imported on first use (importing scipy.optimize takes
    about half a second, which a process that never plans, an M1 session, need not pay); None
    without scipy, which is not a core dependency: a pure-Python Hungarian does the same job."""
    try:
        from scipy.optimize import linear_sum_assignment
    except ImportError:  # pragma: no cover - depends on the environment
        return None
    return linear_sum_assignment


__all__ = ["GedCosts", "GedResult", "PreparedGraph", "prepare", "ged", "networkx_costs", "mapping_cost",
           "edge_subst_cost", "node_subst_cost", "clear_cache", "warm_up", "SEARCH_MIN_NODES", "fast_path"]

# The small-graph path in C (subta/scene/_gedfast.c, built by `pip install` where a C compiler is
# there; optional): an exact port of the solver's steps for the graphs it takes, with the same
# distance and mapping. Everything else, and everything without it, runs the Python below.
# SUBTA_GED_PURE=1 turns it off (as does fast_path(False)).
try:
    from subta.scene import _gedfast as _C  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - depends on the build
    _C = None
if _C is not None and os.environ.get("SUBTA_GED_PURE", "") not in ("", "0"):
    _C = None
_C_BUILT = _C


def fast_path(enabled: bool | None = None) -> bool:
    """Whether calls use the C path (``subta.scene._gedfast``); ``enabled`` turns it on or off
    (on only where it was built). Returns the state."""
    global _C
    if enabled is not None:
        _C = _C_BUILT if enabled else None
    return _C is not None

_PAIR_STEPS = True


def pair_steps(enabled: bool | None = None) -> bool:
    """Whether graphs of more than 7 connected nodes get the pair bound and the local
    improvement (docs/planner.md, "The pair bound"); ``enabled`` turns them on or off, for
    same-run comparisons (``benchmarks/bench_ged.py --ab-pair``). Returns the state."""
    global _PAIR_STEPS
    if enabled is not None:
        _PAIR_STEPS = bool(enabled)
    return _PAIR_STEPS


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


_EPS = 1e-9
_FREE = -1  # not assigned yet
_DEL = -2  # assigned to "deleted"
_SMALL_NODES = 7  # non-isolated current nodes up to this: plain enumeration first (see _small_search)
SEARCH_MIN_NODES = _SMALL_NODES + 1  # from this many non-isolated current nodes the assignment-bound search is
# the normal path (smaller graphs reach it only past the plain enumeration's visit budget)
_SMALL_VISITS = 3000  # its budget in visited nodes
# With the C path (subta/scene/_gedfast.c) the same enumeration runs first for graphs of up to
# _ENUM_NODES connected nodes too, with this budget (about 10 ms there), before the search.
_ENUM_NODES = 24
_ENUM_VISITS = 60000
_POLISH = True  # the local improvement once more after a budget-stopped search (off only for comparisons)
_PROOF_ODD = 8  # a proof search (see _Solver._search_or_prove) where at most this many blocks are foreign
_PROOF_FIRST = 24  # the search's own nodes before it
_PROOF_NODES = 80  # the proof search's node budget
_DUAL_ROUNDS = 4  # relaxation rounds of the duals that screen a search node's children


class GedResult:
    """Outcome of :func:`ged`.

    ``mapping``: every current node -> its goal node, or None when deleted.
    ``edit_path``: the operations with a non-zero cost (zero-cost substitutions of equal
    labels are left out; ``mapping`` has every pair), each a dict with ``op`` and
    ``cost``; their costs add up to ``distance``.
    ``inserted``: goal nodes no current node maps to. ``expanded``: search nodes visited.
    ``exact``: True unless a ``max_expansions`` budget cut the search short (``distance``
    is then an upper bound).

    ``mapping``, ``edit_path`` and ``inserted`` are built on first access (the solver keeps
    the optimal assignment in index form); every access after that returns the same object.
    """

    __slots__ = ("distance", "expanded", "exact", "_mapping", "_edit_path", "_inserted", "_src")

    def __init__(self, distance: float, mapping: dict[Hashable, Hashable | None] | None = None,
                 edit_path: list[dict[str, Any]] | None = None, inserted: list[Hashable] | None = None,
                 expanded: int = 0, exact: bool = True):
        self.distance = distance
        self._mapping = mapping
        self._edit_path = edit_path
        self._inserted = inserted
        self.expanded = expanded
        self.exact = exact
        self._src = None

    @classmethod
    def _lazy(cls, distance: float, p1: PreparedGraph, p2: PreparedGraph, phi: list[int], costs: GedCosts,
              expanded: int, exact: bool) -> GedResult:
        r = cls.__new__(cls)
        r.distance, r.expanded, r.exact = distance, expanded, exact
        r._mapping = r._edit_path = r._inserted = None
        r._src = (p1, p2, phi, costs)
        return r

    @property
    def mapping(self) -> dict[Hashable, Hashable | None]:
        if self._mapping is None:
            if self._src is None:
                self._mapping = {}
            else:
                p1, p2, phi, _c = self._src
                n2 = p2.names
                self._mapping = {a: (n2[v] if v >= 0 else None) for a, v in zip(p1.names, phi, strict=True)}
        return self._mapping

    @mapping.setter
    def mapping(self, value: dict[Hashable, Hashable | None]) -> None:
        self._mapping = value

    @property
    def edit_path(self) -> list[dict[str, Any]]:
        if self._edit_path is None:
            self._edit_path = [] if self._src is None else _edit_path(*self._src)
        return self._edit_path

    @edit_path.setter
    def edit_path(self, value: list[dict[str, Any]]) -> None:
        self._edit_path = value

    @property
    def inserted(self) -> list[Hashable]:
        if self._inserted is None:
            if self._src is None:
                self._inserted = []
            else:
                _p1, p2, phi, _c = self._src
                used = set(phi)
                self._inserted = [p2.names[v] for v in range(p2.n) if v not in used]
        return self._inserted

    @inserted.setter
    def inserted(self, value: list[Hashable]) -> None:
        self._inserted = value

    def __repr__(self) -> str:
        return (f"GedResult(distance={self.distance!r}, mapping={self.mapping!r}, exact={self.exact!r}, "
                f"expanded={self.expanded!r})")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GedResult):
            return NotImplemented
        return (self.distance, self.mapping, self.edit_path, self.inserted, self.exact) == (
            other.distance, other.mapping, other.edit_path, other.inserted, other.exact)

    __hash__ = None  # type: ignore[assignment]


# Global, append-only registries: node labels (orientation, support), edge attribute tuples,
# "bundles" (the one or two directed edges between a node and one neighbour: (out attr id + 1,
# in attr id + 1), 0 for absent) and "stars" (sorted tuples of bundle ids) get small integer
# ids once, so prepared graphs and cost tables can be reused.
_LABELS: dict[tuple, int] = {}
_LABEL_LIST: list[tuple] = []
_ATTRS: dict[tuple, int] = {}
_ATTR_LIST: list[tuple] = []
_BUNDLES: dict[tuple[int, int], int] = {}
_BUNDLE_LIST: list[tuple[int, int]] = []
_STAR_IDS: dict[tuple, int] = {(): 0}
_STAR_KEYS: list[tuple] = [()]
for _o in (1, 2, 3):
    for _s in ("table", "block", "air"):
        _LABELS[(_o, _s)] = len(_LABEL_LIST)
        _LABEL_LIST.append((_o, _s))


def _intern(ids: dict, keys: list, key) -> int:
    """Small integer id of ``key`` (ids[key] indexes keys), assigned on first sight."""
    k = ids.get(key)
    if k is None:
        k = ids[key] = len(keys)
        keys.append(key)
    return k


def _label_id(lab: tuple) -> int:
    return _intern(_LABELS, _LABEL_LIST, lab)


def _attr_id(attr: tuple) -> int:
    return _intern(_ATTRS, _ATTR_LIST, attr)


def _bundle_id(b: tuple[int, int]) -> int:
    return _intern(_BUNDLES, _BUNDLE_LIST, b)


_REVERSE: dict[int, int] = {}


def _reverse(p: int) -> int:
    """The bundle seen from the other end (directions swapped)."""
    q = _REVERSE.get(p)
    if q is None:
        a, b = _BUNDLE_LIST[p]
        q = _REVERSE[p] = _bundle_id((b, a))
    return q


def _star_id(key: tuple) -> int:
    return _intern(_STAR_IDS, _STAR_KEYS, key)


class PreparedGraph:
    """A scene graph in index form (label ids, adjacency). Prepare a goal once, reuse it.

    Everything the solver derives from one graph alone (neighbour bundles, search order,
    embedding indices) is computed on first use and kept, so a prepared goal pays for it once.
    """

    __slots__ = ("graph", "names", "l", "out", "inn", "edges", "n", "n_edges", "_key", "_pairs", "_nb", "_struct", "_goal",
                 "aux")

    def __init__(self, g: nx.DiGraph):
        self.graph = g
        node = g._node
        names = self.names = list(node)
        index = {a: i for i, a in enumerate(names)}
        n = self.n = len(names)
        labs = _LABELS
        ls = []
        for d in node.values():
            lab = (d["orientation"], d["support"])
            k = labs.get(lab)
            ls.append(_label_id(lab) if k is None else k)
        self.l = ls
        out: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        inn: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        edges: dict[tuple[int, int], int] = {}
        attrs = _ATTRS
        for a, nbrs in g._adj.items():
            i = index[a]
            oi = out[i]
            for b, d in nbrs.items():
                j = index[b]
                if i == j:
                    raise ValueError("scene graphs have no self-loops")
                at = d["attr"]
                if type(at) is not tuple:
                    at = tuple(at)
                k = attrs.get(at)
                if k is None:
                    k = _attr_id(at)
                edges[(i, j)] = k
                oi.append((j, k))
                inn[j].append((i, k))
        self.out, self.inn, self.edges = out, inn, edges
        self.n_edges = len(edges)
        self._key = self._pairs = self._nb = self._struct = self._goal = None
        self.aux: dict = {}

    @property
    def labels(self) -> list[tuple]:
        return [_LABEL_LIST[k] for k in self.l]

    @property
    def e(self) -> list[tuple[int, int, int]]:
        return [(i, j, k) for (i, j), k in self.edges.items()]

    @property
    def isolated(self) -> list[bool]:
        return [not o and not i for o, i in zip(self.out, self.inn, strict=True)]

    def key(self) -> tuple:
        """Exact labelled content (names included): the memo key."""
        if self._key is None:
            self._key = (tuple(self.names), tuple(self.l), tuple(sorted(self.edges.items())))
        return self._key

    def pair_bundles(self) -> dict[tuple[int, int], tuple[int, int]]:
        """Every pair of linked nodes (i < j), in the order the edges first link them: (attr id + 1
        of the edge i -> j, of the edge j -> i), 0 where there is none."""
        if self._pairs is None:
            d: dict[tuple[int, int], list[int]] = {}
            for (i, j), k in self.edges.items():
                key, side = ((i, j), 0) if i < j else ((j, i), 1)
                x = d.get(key)
                if x is None:
                    x = d[key] = [0, 0]
                x[side] = k + 1
            self._pairs = {key: (o, i) for key, (o, i) in d.items()}
        return self._pairs

    def bundles(self) -> tuple[list[list[tuple[int, int]]], list[tuple]]:
        """Per node: [(neighbour, bundle id)] (one entry per neighbour, both directions in one
        bundle) and its star key (the sorted bundle ids)."""
        if self._nb is None:
            nb: list[list[tuple[int, int]]] = [[] for _ in range(self.n)]
            for (i, j), (o, r) in self.pair_bundles().items():
                nb[i].append((j, _bundle_id((o, r))))
                nb[j].append((i, _bundle_id((r, o))))
            self._nb = (nb, [tuple(sorted(b for _j, b in lst)) for lst in nb])
        return self._nb

    def structure(self) -> tuple[list[int], int, list]:
        """Search order: the connected components (largest first), each breadth first from its
        highest-degree node, then the isolated nodes; ``n_struct`` = number of non-isolated
        nodes; ``anchor[k]`` for order position k < n_struct: (earlier neighbour, attr id,
        True if the edge goes from it to this node) or None for a component's first node."""
        if self._struct is None:
            out, inn, n = self.out, self.inn, self.n
            deg = [len(out[i]) + len(inn[i]) for i in range(n)]
            seen = [False] * n
            comps = []
            for start in sorted(range(n), key=deg.__getitem__, reverse=True):
                if seen[start] or not deg[start]:
                    continue
                seen[start] = True
                comp, anc = [start], [None]
                k = 0
                while k < len(comp):
                    x = comp[k]
                    k += 1
                    for y, a in out[x]:
                        if not seen[y]:
                            seen[y] = True
                            comp.append(y)
                            anc.append((x, a, True))
                    for y, a in inn[x]:
                        if not seen[y]:
                            seen[y] = True
                            comp.append(y)
                            anc.append((x, a, False))
                comps.append((comp, anc))
            comps.sort(key=lambda c: -len(c[0]))
            order = [i for c in comps for i in c[0]]
            anchor = [a for c in comps for a in c[1]]
            n_struct = len(order)
            order += [i for i in range(n) if not deg[i]]
            self._struct = (order, n_struct, anchor)
        return self._struct

    def goal_index(self) -> tuple[dict, dict, dict]:
        """As a goal: (successors by (node, attr), predecessors by (node, attr), nodes by label)."""
        if self._goal is None:
            succ: dict[tuple[int, int], list[int]] = {}
            pred: dict[tuple[int, int], list[int]] = {}
            for (i, j), k in self.edges.items():
                succ.setdefault((i, k), []).append(j)
                pred.setdefault((j, k), []).append(i)
            bylab: dict[int, list[int]] = {}
            for v, lab in enumerate(self.l):
                bylab.setdefault(lab, []).append(v)
            self._goal = (succ, pred, bylab)
        return self._goal


def prepare(g: nx.DiGraph | PreparedGraph) -> PreparedGraph:
    """Convert a graph once, with everything the solver needs of it as a goal (embedding
    indices, neighbour bundles, star ids) computed up front; the planner prepares its goals
    at reset. A PreparedGraph is returned as it is."""
    if isinstance(g, PreparedGraph):
        return g
    p = PreparedGraph(g)
    p.goal_index()
    p.aux["stars"] = [_star_id(k) for k in p.bundles()[1]]
    return p


class _Tables:
    """Savings tables of one cost setting over the registered labels and attributes, and the
    memoised star values (best matching of two neighbour-bundle multisets)."""

    def __init__(self, c: GedCosts):
        self.costs = c
        self.full_n = c.node_del + c.node_ins
        self.full_e = c.edge_del + c.edge_ins
        self.part_n = max(0.0, self.full_n - min(c.node_subst_orientation, c.node_subst_support))
        self.stars = np.full((64, 64), np.nan)
        self.vec: dict = {}  # (id(goal), goal node, bundle) -> savings over goal nodes (see _Solver._vec)
        self.iso_memo: dict = {}  # (current labels, goal labels) -> _isolated_solve's answer
        self.n_lab = self.n_attr = -1
        self.refresh()

    def refresh(self) -> None:
        c = self.costs
        if self.n_lab != len(_LABEL_LIST):
            self.n_lab = len(_LABEL_LIST)
            self.lab_sav = [[self.full_n - node_subst_cost({"orientation": a[0], "support": a[1]},
                                                           {"orientation": b[0], "support": b[1]}, c)
                             for b in _LABEL_LIST] for a in _LABEL_LIST]
            self.lab_np = np.asarray(self.lab_sav, dtype=float)
        if self.n_attr != len(_ATTR_LIST):
            self.n_attr = len(_ATTR_LIST)
            fe = self.full_e
            self.se = [[fe - min(edge_subst_cost(a, b, c), fe) for b in _ATTR_LIST] for a in _ATTR_LIST]
            # sx[a + 1][b + 1] = se[a][b]; row / column 0: one side has no edge (saves nothing)
            self.sx = [[0.0] * (self.n_attr + 1)] + [[0.0] + row for row in self.se]
        self.quantum = _quantum(sorted({x for row in self.lab_sav for x in row} | {x for row in self.se for x in row}))
        self._cbuf = None

    def cbuf(self) -> tuple:
        """The tables as the C path reads them: (lab_sav, n_lab, se, n_attr, constants), row-major doubles."""
        if self._cbuf is None:
            c = self.costs
            self._cbuf = (array("d", [x for row in self.lab_sav for x in row]), len(self.lab_sav),
                          array("d", [x for row in self.se for x in row]), len(self.se),
                          (float(self.full_n), float(self.full_e), float(self.part_n), float(c.node_del),
                           float(c.node_ins), float(c.edge_del), float(c.edge_ins)))
        return self._cbuf

    def star_matrix(self) -> np.ndarray:
        m = self.stars
        if m.shape[0] < len(_STAR_KEYS):
            size = m.shape[0]
            while size < len(_STAR_KEYS):
                size *= 2
            big = np.full((size, size), np.nan)
            big[: m.shape[0], : m.shape[0]] = m
            self.stars = m = big
        return m

    def bundle_sav(self, p: int, q: int) -> float:
        a, b = _BUNDLE_LIST[p], _BUNDLE_LIST[q]
        sx = self.sx
        return sx[a[0]][b[0]] + sx[a[1]][b[1]]

    def _bundle_matrix(self) -> np.ndarray:
        """bundle_sav over all registered bundles (rebuilt when new bundles appear)."""
        bm = self.__dict__.get("_bm")
        nb = len(_BUNDLE_LIST)
        if bm is None or bm.shape[0] != nb:
            sx = np.asarray(self.sx)
            bl = np.asarray(_BUNDLE_LIST, dtype=np.intp).reshape(-1, 2)
            bm = sx[bl[:, 0][:, None], bl[:, 0][None, :]] + sx[bl[:, 1][:, None], bl[:, 1][None, :]]
            self._bm = bm
        return bm

    def star_fill(self, ri: np.ndarray, ci: np.ndarray) -> None:
        """Star values of the pairs (ri, ci): the best matching of the two bundle multisets.
        Pairs of the same shape (a x b bundles) are done together: every injective map of the
        smaller side into the larger one is enumerated (up to 6 x 6), so the value is the exact
        maximum; larger stars go one by one through the Hungarian."""
        m = self.star_matrix()
        groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for i, j in {(int(a), int(b)) for a, b in zip(ri.tolist(), ci.tolist(), strict=True)}:
            x, y = _STAR_KEYS[i], _STAR_KEYS[j]
            if not x or not y:
                m[i, j] = 0.0
                continue
            groups.setdefault((len(x), len(y)), []).append((i, j))
        if not groups:
            return
        bm = self._bundle_matrix()
        for (na, nb), pairs in groups.items():
            small, big = min(na, nb), max(na, nb)
            ii = np.array([i for i, _j in pairs], dtype=np.intp)
            jj = np.array([j for _i, j in pairs], dtype=np.intp)
            if big > 6:
                bs = self.bundle_sav
                for i, j in pairs:
                    x, y = _STAR_KEYS[i], _STAR_KEYS[j]
                    w = [[bs(a, b) for b in y] for a in x]
                    if len(x) > len(y):
                        w = [list(col) for col in zip(*w, strict=True)]
                    m[i, j] = _hungarian_max(w)[0]
                continue
            xs = np.array([_STAR_KEYS[i] for i, _j in pairs], dtype=np.intp)
            ys = np.array([_STAR_KEYS[j] for _i, j in pairs], dtype=np.intp)
            w = bm[xs[:, :, None], ys[:, None, :]]  # (pairs, na, nb)
            if small == 1:
                m[ii, jj] = w.reshape(len(pairs), -1).max(axis=1)
                continue
            if na > nb:
                w = w.transpose(0, 2, 1)
            perms = _PERMS.get((small, big))
            if perms is None:
                perms = _PERMS[(small, big)] = np.array(list(itertools.permutations(range(big), small)),
                                                        dtype=np.intp)
            vals = w[:, np.arange(small)[None, :], perms]  # (pairs, maps, small)
            m[ii, jj] = vals.sum(axis=2).max(axis=1)


_PERMS: dict[tuple[int, int], np.ndarray] = {}


_TABLES: dict[GedCosts, _Tables] = {}


def _quantum(values: list[float]) -> float:
    """The largest q > 0 of which every value is an integer multiple (to 1e-9; every mapping's
    savings are sums of these values, so a multiple of q too), or 0 when there is none with a
    denominator up to 1000 (then bounds are not rounded)."""
    from fractions import Fraction
    from math import gcd

    num, den = 0, 1
    for x in values:
        if abs(x) <= 1e-12:
            continue
        f = Fraction(x).limit_denominator(1000)
        if abs(float(f) - x) > 1e-9:
            return 0.0
        # gcd of num/den and f: gcd of the numerators over the lcm of the denominators
        lcm = den * f.denominator // gcd(den, f.denominator)
        num = gcd(num * (lcm // den), abs(f.numerator) * (lcm // f.denominator))
        den = lcm
    return num / den if num else 0.0


_LAST_TABLES: list = [None, None]  # the last cost setting asked for and its tables (hashing a model costs ~1 us)


def _tables(c: GedCosts) -> _Tables:
    t = _LAST_TABLES[1]
    if _LAST_TABLES[0] is c and t.n_lab == len(_LABEL_LIST) and t.n_attr == len(_ATTR_LIST):
        return t
    t = _tables_of(c)
    _LAST_TABLES[0], _LAST_TABLES[1] = c, t
    return t


def _tables_of(c: GedCosts) -> _Tables:
    t = _TABLES.get(c)
    if t is None:
        t = _TABLES[c] = _Tables(c)
    elif t.n_lab != len(_LABEL_LIST) or t.n_attr != len(_ATTR_LIST):
        t.refresh()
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


def warm_up() -> bool:
    """Import what the assignment-bound search uses (scipy's ``linear_sum_assignment``) now
    rather than in the first search of the process, which would otherwise pay the import
    (0.5-0.8 s here) inside one planning call. Graphs of ``SEARCH_MIN_NODES`` or more
    non-isolated nodes go to that search; smaller ones only past the plain enumeration's visit
    budget. Returns whether scipy is there (without it a pure-Python
    Hungarian does the job and there is nothing to import)."""
    return _scipy_lsa() is not None


def _lsa_max(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a maximum-weight assignment of ``w`` (any shape)."""
    lsa = _scipy_lsa()
    if lsa is not None:
        return lsa(w, maximize=True)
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


def _isolated_solve(rows: list[int], cols: list[int], lab_sav: list[list[float]],
                    full_n: float, memo: dict | None = None) -> tuple[float, list[tuple[int, int]]]:
    """Best node savings pairing current-label list ``rows`` with goal-label list ``cols``.

    Exact label matches first (optimal: the node cost is a weighted Hamming metric, so
    swapping towards an exact match never loses), then a Hungarian on the rest.
    Returns the value and pairs (row position, col position) with positive saving.
    ``memo``: a dict of earlier answers of the same cost setting (the answer is a function of
    the two label lists alone; the caller must not change the pairs list it gets)."""
    if memo is not None:
        key = (tuple(rows), tuple(cols))
        hit = memo.get(key)
        if hit is None:
            if len(memo) > 20000:
                memo.clear()
            hit = memo[key] = _isolated_solve(rows, cols, lab_sav, full_n)
        return hit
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
            val += full_n
        else:
            rest_r.append(k)
    rest_c = [k for k in range(len(cols)) if k not in taken]
    if rest_r and rest_c:
        w = [[max(0.0, lab_sav[rows[r]][cols[c]]) for c in rest_c] for r in rest_r]
        flip = len(rest_r) > len(rest_c)
        if flip:
            w = [list(col) for col in zip(*w, strict=True)]
        v, col = _hungarian_max(w)
        val += v
        for i, j in enumerate(col):
            r, c = (rest_r[j], rest_c[i]) if flip else (rest_r[i], rest_c[j])
            if lab_sav[rows[r]][cols[c]] > _EPS:
                pairs.append((r, c))
    return val, pairs


def _max_matching(gain: dict[int, dict[int, float]], max_states: int) -> float | None:
    """Weight of a maximum-weight matching of the graph ``gain`` (node -> {neighbour: weight > 0}),
    by dynamic programming over its nodes in breadth-first order: a state is the set of nodes
    seen, unmatched and with neighbours still to come (a bit mask), with its best weight so far.
    None where a component needs more than ``max_states`` states (a dense graph). The C path's
    ``max_matching`` is a port of it (same order, same states, same figure)."""
    total = 0.0
    seen: set[int] = set()
    for start in sorted(gain):
        if start in seen:
            continue
        order = [start]
        seen.add(start)
        k = 0
        while k < len(order):
            for y in sorted(gain[order[k]]):
                if y not in seen:
                    seen.add(y)
                    order.append(y)
            k += 1
        pos = {x: i for i, x in enumerate(order)}
        last = [max(pos[y] for y in gain[x]) for x in order]  # position of each node's last neighbour
        states = {0: 0.0}
        for i, x in enumerate(order):
            bit = 1 << i
            nbrs = [(1 << pos[y], w) for y, w in gain[x].items() if pos[y] < i]
            nxt: dict[int, float] = {}
            for s, val in states.items():
                s0 = s | bit if last[i] > i else s
                if nxt.get(s0, -1.0) < val:
                    nxt[s0] = val
                for b, w in nbrs:
                    if s & b:
                        s1, v1 = s & ~b, val + w
                        if nxt.get(s1, -1.0) < v1:
                            nxt[s1] = v1
            # nodes whose last neighbour was x are closed: drop them from the states
            done = 0
            for b, _w in nbrs:
                j = b.bit_length() - 1
                if last[j] == i:
                    done |= b
            if done:
                merged: dict[int, float] = {}
                for s, val in nxt.items():
                    s2 = s & ~done
                    if merged.get(s2, -1.0) < val:
                        merged[s2] = val
                nxt = merged
            if len(nxt) > max_states:
                return None
            states = nxt
        total += max(states.values())
    return total


def _goal_bundle_index(g2: PreparedGraph) -> list[dict[int, int]]:
    """Per goal node v: {neighbour w: bundle id from v towards w}, kept on the goal."""
    bd2 = g2.aux.get("bd")
    if bd2 is None:
        bd2 = g2.aux["bd"] = [dict(lst) for lst in g2.bundles()[0]]
    return bd2


def _by_gain(x: tuple[float, int]) -> tuple[float, int]:
    return -x[0], x[1]


def _component_symmetry(g: PreparedGraph, max_size: int = 5) -> dict[int, int]:
    """Interchangeable components of ``g``: for the first node (in search order) of every
    connected component with an earlier component that is isomorphic to it by a labelled
    isomorphism mapping first node to first node, that earlier component's first node.

    The components share no edges, so permuting the images of isomorphic components keeps the
    value of a mapping: some optimal mapping has their first nodes' images in increasing order
    (deleted last), and the search only looks at those (components up to ``max_size`` nodes)."""
    if "sym" in g.aux:
        return g.aux["sym"]
    order, ns, anchor = g.structure()
    if sum(1 for k in range(ns) if anchor[k] is None) < 2:
        g.aux["sym"] = {}
        return g.aux["sym"]
    comps, start = [], 0
    while start < ns:
        end = start + 1
        while end < ns and anchor[end] is not None:
            end += 1
        comps.append(order[start:end])
        start = end
    sym: dict[int, int] = {}
    groups: dict[tuple, list[list[int]]] = {}
    edges, lab = g.edges, g.l
    for comp in comps:
        if len(comp) > max_size:
            continue
        cs = set(comp)
        inv = (len(comp), lab[comp[0]], tuple(sorted(lab[u] for u in comp)),
               tuple(sorted(k for (i, _j), k in edges.items() if i in cs)))
        groups.setdefault(inv, []).append(comp)
    for group in groups.values():
        if len(group) < 2:
            continue
        last: dict[tuple, int] = {}
        for comp in group:
            root, rest = comp[0], comp[1:]
            best = None
            for perm in itertools.permutations(rest):
                seq = (root, *perm)
                pos = {u: k for k, u in enumerate(seq)}
                code = (tuple(lab[u] for u in seq),
                        tuple(sorted((pos[i], pos[j], k) for (i, j), k in edges.items() if i in pos and j in pos)))
                if best is None or code < best:
                    best = code
            prev = last.get(best)
            if prev is not None:
                sym[root] = prev
            last[best] = root
    g.aux["sym"] = sym
    return sym


class _Solver:
    def __init__(self, g1: PreparedGraph, g2: PreparedGraph, costs: GedCosts, max_expansions: int | None = None,
                 enumeration_visits: int | None = None):
        self.g1, self.g2, self.costs = g1, g2, costs
        self.limit = max_expansions
        self.enum_visits = _ENUM_VISITS if enumeration_visits is None else int(enumeration_visits)
        self.aborted = False
        t = self.t = _tables(costs)
        self.full_n, self.full_e = t.full_n, t.full_e
        self.const = (costs.node_del * g1.n + costs.node_ins * g2.n + costs.edge_del * g1.n_edges
                      + costs.edge_ins * g2.n_edges)
        self.expanded = 0
        self.q = t.quantum
        self.threshold = -float("inf")  # an achievable value: bounds below it are pruned (see _search_or_prove)
        self.stop_at = float("inf")  # the search stops on reaching it (the proof search's own stop)
        self.proved = False  # the proof search showed the incumbent optimal

    def _floor(self, x: float) -> float:
        """A bound ``x`` on savings rounded down to the savings' quantum (every mapping's savings
        are a multiple of it), which prunes search nodes that could only tie."""
        q = self.q
        return math.floor(x / q + 1e-6) * q if q else x

    # --- values ----------------------------------------------------------------------------------

    def _value(self, phi: list[int]) -> float:
        ls, l1, l2 = self.t.lab_sav, self.g1.l, self.g2.l
        val = 0.0
        for u, v in enumerate(phi):
            if v >= 0:
                val += ls[l1[u]][l2[v]]
        e2map, se = self.g2.edges, self.t.se
        for (i, j), a in self.g1.edges.items():
            vi, vj = phi[i], phi[j]
            if vi >= 0 and vj >= 0:
                b = e2map.get((vi, vj))
                if b is not None:
                    val += se[a][b]
        return val

    def _gain(self, phi: list[int], u: int, v: int) -> float:
        """Savings of assigning u -> v given the assigned nodes (node pair + decided edges)."""
        g = self.t.lab_sav[self.g1.l[u]][self.g2.l[v]]
        e2map, se = self.g2.edges, self.t.se
        for j, a in self.g1.out[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2map.get((v, pj))
                if b is not None:
                    g += se[a][b]
        for j, a in self.g1.inn[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2map.get((pj, v))
                if b is not None:
                    g += se[a][b]
        return g

    def _complete(self, phi: list[int], used: list[bool], nodes: list[int]) -> None:
        """Greedy: each free node of ``nodes`` in turn to its best free goal node (or deleted)."""
        n2 = self.g2.n
        for u in nodes:
            if phi[u] != _FREE:
                continue
            best, bv = _DEL, _EPS
            for v in range(n2):
                if not used[v]:
                    g = self._gain(phi, u, v)
                    if g > bv:
                        best, bv = v, g
            phi[u] = best
            if best >= 0:
                used[best] = True

    def _pass_room(self, phi: list[int], nodes: list[int]) -> list[float]:
        """For a greedy pass over ``nodes``: room[k] = the most the nodes from position k on can
        gain (full node saving each, full saving of each edge to a node outside ``nodes`` or
        earlier in them)."""
        out1, in1 = self.g1.out, self.g1.inn
        at = {u: k for k, u in enumerate(nodes)}
        room = [0.0] * (len(nodes) + 1)
        fn, fe = self.full_n, self.full_e
        for k in range(len(nodes) - 1, -1, -1):
            u = nodes[k]
            ne = sum(1 for j, _a in out1[u] if at.get(j, -1) < k) + sum(1 for j, _a in in1[u] if at.get(j, -1) < k)
            room[k] = room[k + 1] + fn + fe * ne
        return room

    def _greedy_run(self, phi: list[int], used: list[bool], nodes: list[int], root: int,
                    room: list[float] | None = None, floor: float | None = None) -> float | None:
        """One greedy pass over ``nodes`` (breadth-first order of one component) with the first
        node at goal node ``root``: each next node to the free goal node next to its assigned
        neighbours' images (any free goal node if there is none) with the best gain (the gain
        as in ``_gain``, summed in the same order). Returns the sum of the gains, or None when
        (with ``room`` from ``_pass_room`` and a ``floor``) that sum provably ends below
        ``floor`` (the pass is then left unfinished)."""
        out1, in1 = self.g1.out, self.g1.inn
        g2 = self.g2
        adj2 = g2.aux.get("adj")
        if adj2 is None:  # per goal node: its predecessors, its successors
            adj2 = g2.aux["adj"] = ([tuple(y for y, _b in lst) for lst in g2.inn],
                                    [tuple(y for y, _b in lst) for lst in g2.out])
        pred2, succ2 = adj2
        l1, l2, ls, se, e2 = self.g1.l, g2.l, self.t.lab_sav, self.t.se, g2.edges
        n2 = g2.n
        u = nodes[0]
        total = ls[l1[u]][l2[root]]
        for j, a in out1[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2.get((root, pj))
                if b is not None:
                    total += se[a][b]
        for j, a in in1[u]:
            pj = phi[j]
            if pj >= 0:
                b = e2.get((pj, root))
                if b is not None:
                    total += se[a][b]
        phi[u] = root
        used[root] = True
        check = room is not None and floor is not None
        for k in range(1, len(nodes)):
            if check and total + room[k] < floor - 1e-6:
                return None
            u = nodes[k]
            ou = [(phi[j], a) for j, a in out1[u] if phi[j] >= 0]
            iu = [(phi[j], a) for j, a in in1[u] if phi[j] >= 0]
            near: set[int] = set()
            for pj, _a in ou:
                near.update(pred2[pj])
            for pj, _a in iu:
                near.update(succ2[pj])
            cand = sorted(y for y in near if not used[y]) or [v for v in range(n2) if not used[v]]
            lsu = ls[l1[u]]
            choice, gain = _DEL, _EPS
            for v in cand:
                g = lsu[l2[v]]
                for pj, a in ou:
                    b = e2.get((v, pj))
                    if b is not None:
                        g += se[a][b]
                for pj, a in iu:
                    b = e2.get((pj, v))
                    if b is not None:
                        g += se[a][b]
                if g > gain:
                    choice, gain = v, g
            phi[u] = choice
            if choice >= 0:
                used[choice] = True
                total += gain
        return total

    def _split_components(self, nodes: list[int]) -> list[list[int]]:
        """``nodes`` (in the current graph's search order) cut into its connected components:
        a component starts at each node with no anchor."""
        order, _ns, anchor = self.g1.structure()
        at = {u: k for k, u in enumerate(order)}
        comps: list[list[int]] = []
        for u in nodes:
            if not comps or anchor[at[u]] is None:
                comps.append([u])
            else:
                comps[-1].append(u)
        return comps

    def _greedy_components(self, phi: list[int], used: list[bool], nodes: list[int]) -> None:
        """Greedy incumbent for the components (``nodes``, consecutive in search order) that have
        no exact embedding: per component, one greedy pass from every free goal node with the
        first node's label (every free goal node if none has it); the best pass is kept."""
        l1, l2 = self.g1.l, self.g2.l
        for comp in self._split_components(nodes):
            lab = l1[comp[0]]
            roots = [v for v in range(self.g2.n) if not used[v] and l2[v] == lab] or \
                [v for v in range(self.g2.n) if not used[v]]
            best, best_val = None, -1.0
            # a pass is abandoned once its gains so far plus the most its remaining nodes can add
            # (full node and edge savings) stay below the best pass so far: it cannot be kept
            rem = self._pass_room(phi, comp)
            best_pass = None
            for root in roots:
                ph, us = list(phi), list(used)
                got = self._greedy_run(ph, us, comp, root, rem, best_pass)
                if got is None:
                    continue
                val = self._value(ph)
                if val > best_val + _EPS:
                    best, best_val, best_pass = (ph, us), val, got
            if best is None:
                for u in comp:
                    phi[u] = _DEL
                continue
            phi[:], used[:] = best

    def _isolated_assign(self, phi: list[int], used: list[bool], rest: list[int]) -> float:
        """Optimal assignment of the isolated nodes ``rest`` (by labels) to the free goal nodes."""
        for u in rest:
            phi[u] = _DEL
        free = [v for v in range(self.g2.n) if not used[v]]
        if not rest or not free:
            return 0.0
        l1, l2 = self.g1.l, self.g2.l
        val, pairs = _isolated_solve([l1[u] for u in rest], [l2[v] for v in free], self.t.lab_sav, self.full_n,
                                     self.t.iso_memo)
        for r, c in pairs:
            phi[rest[r]] = free[c]
            used[free[c]] = True
        return val

    # --- fast path: exact labelled embedding ------------------------------------------------------

    def _embed(self) -> tuple[list[int], float, bool]:
        """Incumbent: each connected component of ``current`` embedded into the goal with equal
        labels and equal edge attributes (backtracking within the component, bounded), the
        components that do not embed completed greedily, the isolated nodes assigned
        optimally by label. Returns (mapping, value, proven): ``proven`` when the value meets
        the label-multiset bound (then it is optimal and no search is needed)."""
        g1, g2 = self.g1, self.g2
        order, ns, anchor = g1.structure()
        succ2, pred2, bylab2 = g2.goal_index()
        n1, n2 = g1.n, g2.n
        l1, l2 = g1.l, g2.l
        out1, in1, e2 = g1.out, g1.inn, g2.edges
        phi = [_FREE] * n1
        used = [False] * n2
        failed: list[int] = []
        # backtracking budget per component node: small graphs, where a failed embedding costs
        # more than the plain enumeration that follows it, get less
        bscale = 16 if ns > _SMALL_NODES else 4
        start = 0
        while start < ns:
            end = start + 1
            while end < ns and anchor[end] is not None:
                end += 1
            # component = order[start:end]; depth-first over its positions
            cand: list = [None] * (end - start)
            ptr = [0] * (end - start)
            pos, steps, budget = start, 0, bscale * (end - start) + 2 * bscale
            while start <= pos < end:
                u = order[pos]
                q = pos - start
                lst = cand[q]
                if lst is None:
                    anc = anchor[pos]
                    if anc is None:
                        lst = bylab2.get(l1[u], ())
                    else:
                        x, a, fwd = anc
                        lst = (succ2 if fwd else pred2).get((phi[x], a), ())
                    cand[q] = lst
                    k = 0
                else:
                    k = ptr[q]
                    v = phi[u]
                    if v >= 0:
                        used[v] = False
                        phi[u] = _FREE
                lu = l1[u]
                found = -1
                nl = len(lst)
                while k < nl:
                    w = lst[k]
                    k += 1
                    steps += 1
                    if used[w] or l2[w] != lu:
                        continue
                    for j, a in out1[u]:
                        pj = phi[j]
                        if pj >= 0 and e2.get((w, pj)) != a:
                            break
                    else:
                        for j, a in in1[u]:
                            pj = phi[j]
                            if pj >= 0 and e2.get((pj, w)) != a:
                                break
                        else:
                            found = w
                            break
                if found < 0:
                    cand[q] = None
                    pos -= 1
                    if steps > budget:
                        break
                    continue
                ptr[q] = k
                phi[u] = found
                used[found] = True
                pos += 1
            if pos < end:  # no embedding found: undo the component
                for u in order[start:end]:
                    v = phi[u]
                    if v >= 0:
                        used[v] = False
                    phi[u] = _FREE
                failed.extend(order[start:end])
            start = end
        if failed:
            # small graphs: the root assignment's completion is as good an incumbent, and cheaper
            if n1 > 8:
                # two incumbents: set the foreign nodes aside and embed the rest, or greedy
                ph2, us2 = list(phi), list(used)
                self._greedy_components(ph2, us2, self._near_embed(ph2, us2, failed))
                self._greedy_components(phi, used, failed)
                self._isolated_assign(ph2, us2, order[ns:])
                self._isolated_assign(phi, used, order[ns:])
                v1, v2 = self._value(phi), self._value(ph2)
                return (ph2, v2, False) if v2 > v1 + _EPS else (phi, v1, False)
            else:
                for u in failed:
                    phi[u] = _DEL
            self._isolated_assign(phi, used, order[ns:])
            return phi, self._value(phi), False
        val = ns * self.full_n + g1.n_edges * self.full_e
        if ns < n1:
            val += self._isolated_assign(phi, used, order[ns:])
        # bound: label multisets for the nodes, every current edge saved in full
        if val >= n1 * self.full_n + g1.n_edges * self.full_e - _EPS:
            return phi, val, True
        c2 = {lab: len(vs) for lab, vs in bylab2.items()}
        m = 0
        for lab in l1:
            k = c2.get(lab)
            if k:
                m += 1
                c2[lab] = k - 1
        k = n1 if n1 < n2 else n2
        ub = m * self.full_n + (k - m) * self.t.part_n + g1.n_edges * self.full_e
        return phi, val, val >= ub - _EPS

    def _near_embed(self, phi: list[int], used: list[bool], nodes: list[int]) -> list[int]:
        """Incumbent for components that do not embed (``nodes``, consecutive in search order):
        per component, its nodes with a label or edge attributes the goal does not have (a
        turned block, up to 3) are set aside, the rest is embedded exactly piece by piece and
        the set-aside nodes go to their best free goal nodes. Returns the nodes of the
        components where that failed (for the greedy incumbent)."""
        g1, g2 = self.g1, self.g2
        order, _ns, _anchor = g1.structure()
        at = {u: k for k, u in enumerate(order)}
        labs2, attrs2 = set(g2.l), set(g2.edges.values())
        l1 = g1.l
        left: list[int] = []
        for comp in self._split_components(nodes):
            odd = [u for u in comp if l1[u] not in labs2]
            bad = [(i, j) for (i, j), a in g1.edges.items() if a not in attrs2 and i in at and
                   at[i] >= at[comp[0]] and at[i] <= at[comp[-1]]]
            oddset = set(odd)
            bad = [(i, j) for i, j in bad if i not in oddset and j not in oddset]
            while bad and len(odd) <= 3:  # cover the foreign edges, the endpoint with most first
                cnt: dict[int, int] = {}
                for i, j in bad:
                    cnt[i] = cnt.get(i, 0) + 1
                    cnt[j] = cnt.get(j, 0) + 1
                x = max(cnt, key=cnt.__getitem__)
                odd.append(x)
                bad = [(i, j) for i, j in bad if x not in (i, j)]
            if not odd or len(odd) > 3:
                left.extend(comp)
                continue
            oddset = set(odd)
            rest = [u for u in comp if u not in oddset]
            if not self._embed_subset(rest, phi, used):
                left.extend(comp)
                continue
            self._complete(phi, used, odd)
        return left

    def _embed_subset(self, nodes: list[int], phi: list[int], used: list[bool]) -> bool:
        """Exact labelled embedding of ``nodes`` (each connected piece by bounded backtracking
        along its breadth-first order); on failure nothing is left assigned."""
        g1 = self.g1
        succ2, pred2, bylab2 = self.g2.goal_index()
        l1, l2, out1, in1, e2 = g1.l, self.g2.l, g1.out, g1.inn, self.g2.edges
        inside = set(nodes)
        seen: set[int] = set()
        done: list[int] = []
        for s0 in sorted(nodes, key=lambda x: -(len(out1[x]) + len(in1[x]))):
            if s0 in seen:
                continue
            seen.add(s0)
            seq: list[int] = [s0]
            anc: list = [None]
            k = 0
            while k < len(seq):
                x = seq[k]
                k += 1
                for y, a in out1[x]:
                    if y in inside and y not in seen:
                        seen.add(y)
                        seq.append(y)
                        anc.append((x, a, True))
                for y, a in in1[x]:
                    if y in inside and y not in seen:
                        seen.add(y)
                        seq.append(y)
                        anc.append((x, a, False))
            budget = [16 * len(seq) + 32]

            def bt(k: int, seq=seq, anc=anc, budget=budget) -> bool:
                if k == len(seq):
                    return True
                u = seq[k]
                an = anc[k]
                if an is None:
                    lst = bylab2.get(l1[u], ())
                else:
                    x, a, fwd = an
                    lst = (succ2 if fwd else pred2).get((phi[x], a), ())
                lu = l1[u]
                for w in lst:
                    budget[0] -= 1
                    if budget[0] < 0:
                        return False
                    if used[w] or l2[w] != lu:
                        continue
                    if any(phi[j] >= 0 and e2.get((w, phi[j])) != a for j, a in out1[u]) or \
                            any(phi[j] >= 0 and e2.get((phi[j], w)) != a for j, a in in1[u]):
                        continue
                    phi[u] = w
                    used[w] = True
                    if bt(k + 1):
                        return True
                    phi[u] = _FREE
                    used[w] = False
                return False

            if not bt(0):
                for u in done:
                    used[phi[u]] = False
                    phi[u] = _FREE
                return False
            done.extend(seq)
        return True

    def _from_hint(self, hint: Mapping[int, int | None]) -> list[int]:
        phi = [_FREE] * self.g1.n
        used = [False] * self.g2.n
        for u, v in hint.items():
            if v is None:
                phi[u] = _DEL
            elif 0 <= v < self.g2.n and not used[v]:
                phi[u] = v
                used[v] = True
        order, ns, _a = self.g1.structure()
        self._complete(phi, used, order[:ns])
        self._isolated_assign(phi, used, [u for u in order[ns:] if phi[u] == _FREE])
        return phi

    def solve(self, hint: Mapping[int, int | None] | None) -> tuple[float, list[int]]:
        phi, val, proven = self._embed()
        if not proven and hint:
            h = self._from_hint(hint)
            hv = self._value(h)
            if hv > val + _EPS:
                phi, val = h, hv
        self.best_phi, self.best_val = phi, val
        if not proven:
            ns = self.g1.structure()[1]
            if ns > _SMALL_NODES:
                # nothing beats an incumbent that meets the pair bound: the enumeration and the
                # search would keep it (they replace an incumbent only by a better mapping)
                cap = self.pair_bound() if _PAIR_STEPS else math.inf
                cap = self._floor(cap) if cap < math.inf else cap
                if cap <= self.best_val + _EPS:
                    self.proved = True
                    return self.const - self.best_val, self.best_phi
                done, visits = self._enumerate_large()
                if not done:
                    # the local improvement, not for a nearly embedded structure (a turned or moved
                    # block): its incumbent is usually optimal already, and the proof search is
                    # made for it
                    local = _PAIR_STEPS and self._proof_order() is None
                    if local:
                        self._improve()
                    if cap <= self.best_val + _EPS:
                        self.proved = True
                    else:
                        self.stop_at = min(self.stop_at, cap)  # a mapping reaching the bound ends it
                        before = self.best_val
                        self._search_or_prove()
                        if local and _POLISH and self.aborted and self.best_val > before + _EPS:
                            # the budget stopped the search on a mapping it found: polish that one too,
                            # and if it then meets the bound it is optimal after all
                            self._improve()
                            if cap <= self.best_val + _EPS:
                                self.aborted = False
                                self.proved = True
                # counted after the search, whose root and budget go by its own count
                self.expanded += visits
            elif not self._small_search():
                self._search()
        return self.const - self.best_val, self.best_phi

    def _enumerate_large(self) -> tuple[bool, int]:
        """With the C path: the plain enumeration of _small_search for more than _SMALL_NODES
        connected nodes, in C, with a budget of _ENUM_VISITS visits, from the incumbent. Its
        incumbent is kept. Returns (finished, visits): not finished, the search goes on from that
        incumbent; (False, 0) where it did not run (no C path, too big)."""
        if _C is None or self.g1.structure()[1] > _ENUM_NODES or self.enum_visits <= 0:
            return False, 0
        args = _c_args(self.g2, self.costs)
        r = None if args is None else _C.enumerate(self.g1.l, self.g1.edges, *args, list(self.best_phi),
                                                   self.best_val, self.enum_visits)
        if r is None:
            return False, 0
        done, phi, val, visits = r
        if val > self.best_val + _EPS:
            self.best_phi, self.best_val = phi, val
        return done, min(visits, self.enum_visits)

    # --- local improvement of the incumbent ----------------------------------------------------------

    def _improve(self) -> None:
        """Better the incumbent by local moves until none helps: two current nodes swap their
        images, or a node moves to a free goal node. A loose band of blocks the embedding had to
        complete greedily is often several edits from the optimum; a few passes close most of
        that, so the pair bound can then prove the result. Deterministic (a fixed scan order)."""
        g1, g2, t = self.g1, self.g2, self.t
        nb1 = g1.bundles()[0]
        bd2 = _goal_bundle_index(g2)
        ls, l1, l2, bs = t.lab_sav, g1.l, g2.l, t.bundle_sav
        phi = list(self.best_phi)
        n1 = g1.n

        def part_of(nodes: tuple[int, ...]) -> float:
            """Value of the labels of ``nodes`` and of every bundle with an end among them (a
            bundle between two of them once): all of the savings that their images decide."""
            v = 0.0
            for u in nodes:
                pu = phi[u]
                if pu < 0:
                    continue
                v += ls[l1[u]][l2[pu]]
                row = bd2[pu]
                for x, p in nb1[u]:
                    if x in nodes and x < u:
                        continue  # counted from x's side
                    px = phi[x]
                    if px >= 0:
                        q = row.get(px)
                        if q is not None:
                            v += bs(p, q)
            return v

        full_n, full_e = t.full_n, t.full_e

        def short(u: int) -> bool:
            """u's label or one of its bundles saves less than in full. A swap of two nodes that
            are not short cannot gain (their part is already the most it can be), so only swaps
            with a short node are tried: the same moves are taken as in a full scan."""
            pu = phi[u]
            if pu < 0 or ls[l1[u]][l2[pu]] < full_n - _EPS:
                return True
            row = bd2[pu]
            for x, p in nb1[u]:
                px = phi[x]
                q = row.get(px) if px >= 0 else None
                o, i = _BUNDLE_LIST[p]
                if q is None or bs(p, q) < full_e * ((o > 0) + (i > 0)) - _EPS:
                    return True
            return False

        bad = [short(u) for u in range(n1)]

        def touched(*nodes: int) -> None:
            for u in nodes:
                bad[u] = short(u)
                for x, _p in nb1[u]:
                    bad[x] = short(x)


        gained = 0.0
        improved = True
        while improved:
            improved = False
            for a in range(n1):
                for b in range(a + 1, n1):
                    if phi[a] == phi[b] or not (bad[a] or bad[b]):
                        continue
                    before = part_of((a, b))
                    phi[a], phi[b] = phi[b], phi[a]
                    d = part_of((a, b)) - before
                    if d > _EPS:
                        gained += d
                        improved = True
                        touched(a, b)
                    else:
                        phi[a], phi[b] = phi[b], phi[a]
            taken = set(phi)
            free = [v for v in range(g2.n) if v not in taken]
            for a in range(n1):
                if not bad[a]:
                    continue
                for k, w in enumerate(free):
                    before = part_of((a,))
                    old = phi[a]
                    phi[a] = w
                    d = part_of((a,)) - before
                    if d > _EPS:
                        gained += d
                        improved = True
                        free[k] = old if old >= 0 else -1
                        touched(a)
                        if not bad[a]:
                            break
                    else:
                        phi[a] = old
                free = [v for v in free if v >= 0]
            if not improved and g2.pair_bundles():
                d = self._pair_moves(phi, part_of, bad, touched)
                if d > _EPS:
                    gained += d
                    improved = True
        if gained > _EPS:
            val = self._value(phi)
            if val > self.best_val + _EPS:
                self.best_phi, self.best_val = phi, val

    def _pair_moves(self, phi: list[int], part_of: Callable[[tuple[int, ...]], float], bad: list[bool],
                    touched: Callable[..., None]) -> float:
        """One pass of the local improvement's pair moves, in place on ``phi``: two linked current
        blocks move together onto two linked goal nodes (either way round), and the blocks that
        held those take the two images left free. A move of single blocks cannot carry a loose
        pair from one layer to another (half way, both lose their shared bundle), and those are
        the moves that a loose band still needs after the single moves (docs/planner.md). Tried
        only for a pair with a block that does not save in full, and only onto goal nodes where
        the pair's own bundle saves more than where it is (the rest is the single moves' work),
        so this is a heuristic neighbourhood, not a full scan. Returns the savings gained."""
        holder = {v: u for u, v in enumerate(phi) if v >= 0}
        gained = 0.0
        bd2, bs = _goal_bundle_index(self.g2), self.t.bundle_sav
        targets = [(x, y, bd2[x][y]) for a, b in self.g2.pair_bundles() for x, y in ((a, b), (b, a))]
        nb1 = self.g1.bundles()[0]
        for u, v in self.g1.pair_bundles():
            p = next(b for w, b in nb1[u] if w == v)  # their bundle, from u's side
            for x, y, q in targets:
                if not (bad[u] or bad[v]):
                    break  # both save in full where they are now: moving them together cannot gain
                ou, ov = phi[u], phi[v]
                # the point of the move is the pair's own bundle: only targets where it saves more
                q0 = bd2[ou].get(ov) if ou >= 0 and ov >= 0 else None
                if bs(p, q) <= (bs(p, q0) if q0 is not None else 0.0) + _EPS:
                    continue
                moved = [h for h in (holder.get(x), holder.get(y)) if h is not None and h != u and h != v]
                freed = [o for o in (ou, ov) if o != x and o != y]
                nodes = (u, v, *moved)
                before = part_of(nodes)
                old = [phi[w] for w in nodes]
                phi[u], phi[v] = x, y
                for h, o in zip(moved, freed, strict=False):  # len(moved) <= len(freed) always
                    phi[h] = o
                d = part_of(nodes) - before
                if d > _EPS:
                    gained += d
                    for w, o in zip(nodes, old, strict=True):
                        if o >= 0 and holder.get(o) == w:
                            del holder[o]
                    for w in nodes:
                        if phi[w] >= 0:
                            holder[phi[w]] = w
                    touched(*nodes)
                else:
                    for w, o in zip(nodes, old, strict=True):
                        phi[w] = o
        return gained

    # --- the pair bound: a root bound on the savings of any mapping ----------------------------------
    #
    # The savings of a mapping are its node savings plus, for every current bundle (the edges
    # between two current nodes), what mapping it onto the goal bundle between their images saves.
    # Bounded separately: the node savings by the best label assignment, and each bundle by the
    # best it saves on any goal bundle of the class it lands on: a *pair* (edges both ways, as
    # between two neighbours) or a *one-way* bundle (a parent edge). The coupling kept: a goal
    # node has at most cap_pair pair bundles, so the current bundles a mapping puts on pairs have
    # at most that many at any current node; with cap_pair = 1 (a stack's layers, say) they form
    # a matching of the current graph, and the bound takes the best such matching (exactly, by a
    # dynamic programme over the graph in breadth-first order). Beside the search's assignment
    # bound, which lets every node pick its best neighbourhood on its own, this sees that a goal
    # with few pairs cannot take every current pair as one: on the 20-block stack's loose-band
    # states it meets the optimum on most states the search cannot finish.

    _PAIR_DP_STATES = 4096  # the matching programme's states at most; past it the bound is not used

    def pair_bound(self) -> float:
        """Upper bound on the value (savings) of every mapping; inf where it is not computed."""
        g1, g2, t = self.g1, self.g2, self.t
        key = ("pairs", self.costs)
        goal = g2.aux.get(key)
        if goal is None:
            nb2 = g2.bundles()[0]
            pair_ids, one_ids, per_node = set(), set(), []
            for lst in nb2:
                k = 0
                for _w, q in lst:
                    a, b = _BUNDLE_LIST[q]
                    if a and b:
                        pair_ids.add(q)
                        k += 1
                    else:
                        one_ids.add(q)
                per_node.append(k)
            goal = g2.aux[key] = (sorted(pair_ids), sorted(one_ids), max(per_node, default=0), sum(per_node) // 2, {},
                                  sorted(g2.l))
        pair_ids, one_ids, cap, n_pairs, memo, labs2 = goal
        node = _isolated_solve(sorted(g1.l), labs2, t.lab_sav, t.full_n, t.iso_memo)[0]
        bs = t.bundle_sav
        base = 0.0
        edges: list[tuple[int, int, float]] = []
        for (u, v), (o, i) in g1.pair_bundles().items():
            s = memo.get((o, i))
            if s is None:
                p = _bundle_id((o, i))
                s = memo[(o, i)] = (max((bs(p, q) for q in pair_ids), default=0.0),
                                    max((bs(p, q) for q in one_ids), default=0.0))
            base += s[1]
            d = s[0] - s[1]
            if d > _EPS:
                edges.append((u, v, d))
        if not edges or not cap:
            return node + base
        top = sum(sorted((e[2] for e in edges), reverse=True)[:n_pairs])
        if cap > 1:
            return node + base + top
        m = -1.0
        if _C is not None and g1.n <= 64:
            try:
                m = _C.max_matching(edges, self._PAIR_DP_STATES)
            except OverflowError:  # a step too big for its table: the same programme in Python
                m = -1.0
        if m is not None and m < 0:
            gain: dict[int, dict[int, float]] = {}
            for u, v, d in edges:
                gain.setdefault(u, {})[v] = d
                gain.setdefault(v, {})[u] = d
            m = _max_matching(gain, self._PAIR_DP_STATES)
        return float("inf") if m is None else node + base + min(m, top)

    # --- a proof search for nearly embedded graphs ------------------------------------------------
    #
    # A structure with one block turned or moved embeds into the goal except for that block (and
    # the incumbent is usually optimal), but the search, branching in breadth-first order from the
    # middle of the structure, takes long to show it. Branching on the blocks with a foreign label
    # or foreign edge attributes first shows it in about half the nodes. That search runs first,
    # on its own (a node budget, its own incumbents), and only its value is used: if it proves that
    # nothing beats the incumbent, the incumbent is the answer, as the search would have kept it.
    # Otherwise its value (an achievable one, the optimum if it finished) is a threshold for the
    # search: a subtree whose bound is below it holds no optimal mapping, and once the search
    # reaches the proven optimum it stops. The search then visits the optimal mappings in the
    # same order as without the threshold and keeps the same first one.

    def _proof_order(self) -> list[int] | None:
        """The proof search's branching order, or None where it is not tried: the foreign blocks
        (a foreign label, then the ends of edges with a foreign attribute, as found) first, when
        there are a few of them, all in the largest component, then the search order."""
        g1, g2 = self.g1, self.g2
        labs2, attrs2 = g2.aux.get("labs"), g2.aux.get("attrs")
        if labs2 is None:
            labs2, attrs2 = g2.aux["labs"], g2.aux["attrs"] = set(g2.l), set(g2.edges.values())
        first = [u for u in range(g1.n) if g1.l[u] not in labs2]
        for (i, j), a in g1.edges.items():
            if a not in attrs2:
                first.append(i)
                first.append(j)
        first = list(dict.fromkeys(first))
        if not first or len(first) > _PROOF_ODD:
            return None
        order0, ns, anchor = g1.structure()
        end = 1
        while end < ns and anchor[end] is not None:
            end += 1
        odd = set(first)
        if not odd <= set(order0[:end]):
            return None
        return first + [u for u in order0 if u not in odd]

    def _search_or_prove(self) -> None:
        """The search; for a nearly embedded structure (see above) first the search itself for a
        few nodes (most such cases end there), then the proof search, then the search again
        from the start, with the threshold."""
        order = self._proof_order()
        if order is None or (self.limit is not None and self.limit <= _PROOF_FIRST + _PROOF_NODES):
            self._search()
            return
        init_phi, init_val = list(self.best_phi), self.best_val
        sub = _Solver(self.g1, self.g2, self.costs, _PROOF_FIRST)
        sub.best_phi, sub.best_val = list(init_phi), init_val
        sub.stop_at = self.stop_at
        sub._search()
        self.expanded += sub.expanded
        if not sub.aborted:  # the search itself, finished: its result
            self.best_phi, self.best_val = sub.best_phi, sub.best_val
            return
        found = sub.best_val
        if found <= init_val + _EPS:
            proof = _Solver(self.g1, self.g2, self.costs, _PROOF_NODES)
            proof.best_phi, proof.best_val = list(init_phi), init_val
            proof.stop_at = init_val + 1e-6  # it stops on beating the incumbent: no proof then
            proof._search(order)
            self.expanded += proof.expanded
            if proof.best_val <= init_val + _EPS and not proof.aborted:
                self.proved = True
                return  # the incumbent is optimal: the search would have kept it
            found = max(found, proof.best_val)
        if found > init_val + _EPS:
            self.threshold = found
        if self.limit is not None:
            self.limit += self.expanded
        self._search()

    # --- small graphs: plain enumeration (pure Python) ------------------------------------------
    #
    # Up to _SMALL_NODES non-isolated current nodes, a depth-first enumeration of their images
    # (a free goal node or deleted, in search order, best gain first) with a cheap bound costs
    # less than one numpy / scipy assignment bound: the bound is the label-multiset bound of the
    # nodes left plus the best saving of every undecided edge on its own; the isolated nodes are
    # assigned optimally by label at each leaf. Past _SMALL_VISITS the assignment-bound search
    # takes over (keeping the incumbent).

    def _small_search(self) -> bool:
        """Exact enumeration for small graphs; False if it ran past its budget."""
        g1, g2, t = self.g1, self.g2, self.t
        order, ns, _anchor = g1.structure()
        n1, n2 = g1.n, g2.n
        seq, iso = order[:ns], order[ns:]
        l1, l2 = g1.l, g2.l
        ls, se = t.lab_sav, t.se
        a2 = g2.aux.get("a2")
        if a2 is None:
            a2 = [[-1] * n2 for _ in range(n2)]
            for (i, j), k in g2.edges.items():
                a2[i][j] = k
            g2.aux["a2"] = a2
        at = {u: k for k, u in enumerate(seq)}
        back: list[list[tuple[int, int, bool]]] = [[] for _ in range(ns)]
        rest_e = [0.0] * (ns + 1)
        mx = g2.aux.get(("mx", t))  # current attr -> its best saving against any goal edge (per goal and costs)
        if mx is None:
            mx = g2.aux[("mx", t)] = {}
        for (i, j), a in g1.edges.items():
            ki, kj = at[i], at[j]
            if ki < kj:
                back[kj].append((i, a, False))  # decided at j: goal edge (phi[i], phi[j])
            else:
                back[ki].append((j, a, True))  # decided at i: goal edge (phi[i], phi[j])
            m = mx.get(a)
            if m is None:
                m = mx[a] = max((se[a][b] for b in set(g2.edges.values())), default=0.0)
            rest_e[max(ki, kj)] += m
        for k in range(ns - 1, -1, -1):
            rest_e[k] += rest_e[k + 1]
        # label counts of the current nodes still to place (positions k.. plus the isolated ones)
        c1s: list[dict[int, int]] = [{} for _ in range(ns + 1)]
        for u in iso:
            c1s[ns][l1[u]] = c1s[ns].get(l1[u], 0) + 1
        for k in range(ns - 1, -1, -1):
            c = dict(c1s[k + 1])
            c[l1[seq[k]]] = c.get(l1[seq[k]], 0) + 1
            c1s[k] = c
        rem = [ns - k + len(iso) for k in range(ns + 1)]
        c2f0 = g2.aux.get("c2f")  # goal label counts
        if c2f0 is None:
            c2f0 = g2.aux["c2f"] = {}
            for lab in l2:
                c2f0[lab] = c2f0.get(lab, 0) + 1
        c2f = dict(c2f0)
        nsav = [ls[l1[u]] for u in range(n1)]
        full_n, part_n = self.full_n, self.t.part_n
        sym = _component_symmetry(g1)
        iso_l = [l1[u] for u in iso]
        phi = [_FREE] * n1
        used = [False] * n2
        iso_memo: dict[tuple, float] = {}
        state = {"best": self.best_val, "phi": None, "visits": 0, "over": False}
        limit = _SMALL_VISITS

        def iso_value() -> float:
            if not iso_l:
                return 0.0
            key = tuple(used)
            v = iso_memo.get(key)
            if v is None:
                free = [l2[x] for x in range(n2) if not used[x]]
                v = iso_memo[key] = _isolated_solve(iso_l, free, ls, full_n, t.iso_memo)[0] if free else 0.0
            return v

        def node_ub(k: int, free_n: int) -> float:
            m = 0
            for lab, cnt in c1s[k].items():
                c = c2f.get(lab, 0)
                m += cnt if cnt < c else c
            q = rem[k] if rem[k] < free_n else free_n
            return m * full_n + (q - m) * part_n

        def rec(k: int, cur: float, free_n: int) -> None:
            state["visits"] += 1
            if state["visits"] > limit:
                state["over"] = True
                return
            u = seq[k]
            nu, bk = nsav[u], back[k]
            a0 = sym.get(u)
            lo = -1 if a0 is None else phi[a0]
            gains = []
            if lo != _DEL:
                for v in range(n2):
                    if used[v] or v <= lo:
                        continue
                    g = nu[l2[v]]
                    for j, a, out in bk:
                        pj = phi[j]
                        if pj >= 0:
                            b = a2[v][pj] if out else a2[pj][v]
                            if b >= 0:
                                g += se[a][b]
                    gains.append((g, v))
                gains.sort(key=_by_gain)  # best gain first, ties: the earlier goal node
            k1 = k + 1
            best = state["best"]
            if k1 == ns:  # the children are leaves: evaluate them here
                for g, v in gains:
                    if iso_l:
                        used[v] = True
                        val = cur + g + iso_value()
                        used[v] = False
                    else:
                        val = cur + g
                    if val > best + _EPS:
                        phi[u] = v
                        best = state["best"] = val
                        state["phi"] = list(phi)
                        phi[u] = _FREE
                val = cur + iso_value()
                if val > best + _EPS:
                    phi[u] = _DEL
                    state["best"] = val
                    state["phi"] = list(phi)
                    phi[u] = _FREE
                return
            # a bound valid for every child (its own is no larger): children in gain order
            ub = node_ub(k1, free_n) + rest_e[k1]
            for g, v in gains:
                if cur + g + ub <= state["best"] + _EPS:
                    break
                phi[u] = v
                used[v] = True
                lab = l2[v]
                c2f[lab] -= 1
                rec(k1, cur + g, free_n - 1)
                c2f[lab] += 1
                used[v] = False
                if state["over"]:
                    phi[u] = _FREE
                    return
            if cur + ub > state["best"] + _EPS:
                phi[u] = _DEL
                rec(k1, cur, free_n)
            phi[u] = _FREE

        if ns == 0 or node_ub(0, n2) + rest_e[0] > self.best_val + _EPS:
            if ns == 0:
                val = iso_value()
                if val > state["best"] + _EPS:
                    state["best"], state["phi"] = val, list(phi)
            else:
                rec(0, 0.0, n2)
        self.expanded += state["visits"]
        best = state["phi"]
        if best is not None:
            used2 = [False] * n2
            for v in best:
                if v >= 0:
                    used2[v] = True
            self._isolated_assign(best, used2, iso)
            self.best_phi, self.best_val = best, self._value(best)
        return not state["over"]

    # --- assignment-bound search (numpy / scipy) -------------------------------------------------
    #
    # Bound at a search node: a maximum-weight assignment (scipy's linear_sum_assignment) of
    # the free current nodes to the free goal nodes (not assigning = deleting, weight 0) with
    # weight(u, v) = node saving + exact saving of u's edges to already assigned nodes (kept
    # incrementally in ``f``) + half the best matching of u's *neighbour bundles* (the one or
    # two directed edges between u and one free neighbour, taken together) against v's
    # bundles to free goal nodes. A bundle pair saves se(out, out') + se(in, in'); every edge
    # between two free nodes is credited half at each end, so the bound is admissible, and
    # taking both directions of a neighbour relation together is tighter than matching the
    # out- and in-edges separately. Star values depend on the two bundle multisets only and
    # are memoised per cost setting.

    def _search(self, order: list[int] | None = None) -> None:
        g1, g2, t = self.g1, self.g2, self.t
        n1, n2 = g1.n, g2.n
        nb1, k1 = g1.bundles()
        nb2, k2 = g2.bundles()
        aux = g2.aux.get("stars")
        if aux is None:
            aux = g2.aux["stars"] = [_star_id(k) for k in k2]
        self.nb1, self.nb2 = nb1, nb2
        self.k1, self.k2 = list(k1), list(k2)
        self.s1 = np.array([_star_id(k) for k in k1], dtype=np.intp)
        self.s2 = np.array(aux, dtype=np.intp)
        vec = g2.aux.get(self.costs)
        if vec is None:
            vec = g2.aux[self.costs] = {}
        self.vec = vec
        self.nsav = t.lab_np[np.ix_(g1.l, g2.l)]
        self.order = g1.structure()[0] if order is None else order
        bd2 = _goal_bundle_index(g2)
        self.bd2 = bd2
        self.sym_prev = _component_symmetry(g1)
        self.root_bound = float("inf")
        self._dfs([_FREE] * n1, [False] * n2, np.zeros((n1, n2)), 0.0)

    def _vec(self, v: int, p: int) -> np.ndarray:
        """Over goal nodes w: saving of a current bundle ``p`` (of a node j towards a node
        mapped to v) when j is mapped to w."""
        key = (v, p)
        r = self.vec.get(key)
        if r is None:
            r = np.zeros(self.g2.n)
            bs = self.t.bundle_sav
            for w, q in self.nb2[v]:
                # nb2[v] holds v's bundle towards w; w's bundle towards v swaps the directions
                a, b = _BUNDLE_LIST[q]
                r[w] = bs(p, _bundle_id((b, a)))
            self.vec[key] = r
        return r

    def _bound(self, phi: list[int], used: list[bool], f: np.ndarray) -> tuple:
        rows = [u for u in range(len(phi)) if phi[u] == _FREE]
        cols = [v for v in range(len(used)) if not used[v]]
        k1 = self.k1
        exact = not any(k1[u] for u in rows)
        if not rows or not cols:
            return 0.0, rows, cols, None, [], [], exact
        if len(rows) == len(phi) and len(cols) == len(used):
            w0 = self.nsav + f
            ra = ca = None
        else:
            # plain advanced indexing (np.ix_ costs more than the whole gather here)
            ra = np.array(rows, dtype=np.intp)[:, None]
            ca = np.array(cols, dtype=np.intp)
            w0 = self.nsav[ra, ca] + f[ra, ca]
        if not exact and self.full_e > 0:
            t = self.t
            m = t.star_matrix()
            if ra is None:
                a, b = self.s1[:, None], self.s2
            else:
                a, b = self.s1[ra], self.s2[ca]
            sm = m[a, b]
            if np.isnan(sm).any():
                bad = np.nonzero(np.isnan(sm))
                a2, b2 = np.broadcast_arrays(a, b)
                t.star_fill(a2[bad], b2[bad])
                sm = t.stars[a, b]
            w = w0 + 0.5 * sm
        else:
            w = w0.copy()
        np.maximum(w, 0.0, out=w)
        r, c = _lsa_max(w)
        vals = w[r, c]
        sel = vals > _EPS
        self.w0 = w0
        return float(vals.sum()), rows, cols, w, r[sel].tolist(), c[sel].tolist(), exact

    # Lagrangian refinement of the assignment bound. The only coupling between the connected
    # components of the free current nodes is that no goal node is used twice; pricing every
    # free goal node at lam_v >= 0 gives the bound sum(lam) + sum over components of the best
    # (savings - prices of the goal nodes used) of that component alone. With lam = the
    # assignment's column duals, the per-row bound max(0, max_v w(u, v) - lam_v) is exactly
    # the row dual, so components bounded row by row give the assignment value back; a free
    # component that is a tree (a loose pair or chain of blocks) is instead solved exactly by
    # dynamic programming over its edges (injectivity inside it relaxed), which sees that its
    # blocks need *adjacent* goal nodes to save their edges.

    def _duals(self, w: np.ndarray, r: list[int], c: list[int], rounds: int | None = None) -> np.ndarray:
        """Smallest column duals v >= 0 of the assignment (r, c) of ``w`` (rows unassigned or
        deleted have dual 0): v_j >= w_ij - u_i for all i, with u_i = w_i,c(i) - v_c(i).
        ``rounds`` caps the relaxation rounds (then v >= 0 may fall short of that fixed point;
        row duals max_j (w_ij - v_j) still make a feasible pair)."""
        n_r, n_c = w.shape
        un = np.ones(n_r, dtype=bool)
        un[r] = False
        v = np.zeros(n_c)
        if un.any():
            np.maximum(v, w[un].max(axis=0), out=v)
        if not r:
            return v
        ra, ca = np.asarray(r), np.asarray(c)
        wa = w[ra]  # rows assigned
        base = wa[np.arange(len(r)), ca]
        for _ in range(len(r) + 1 if rounds is None else rounds):
            cand = (wa - (base - v[ca])[:, None]).max(axis=0)
            nv = np.maximum(v, cand)
            if float((nv - v).max()) <= 1e-12:
                break
            v = nv
        return v

    def _edge_matrix(self, p: int) -> np.ndarray:
        """Over goal node pairs (v, w): saving of a current bundle ``p`` (of x towards y) when
        x -> v and y -> w (0 where v and w are not adjacent)."""
        key = ("E", p)
        m = self.vec.get(key)
        if m is None:
            n2 = self.g2.n
            m = np.zeros((n2, n2))
            bs = self.t.bundle_sav
            for v in range(n2):
                for w, q in self.nb2[v]:
                    m[v, w] = bs(p, q)
            self.vec[key] = m
        return m

    def _refine(self, phi: list[int], rows: list[int], cols: list[int], w: np.ndarray, r: list[int],
                c: list[int]) -> float:
        """The Lagrangian bound (see above) at the assignment's column duals; inf when no free
        component is a tree."""
        nb1, k1 = self.nb1, self.k1
        pos = {u: i for i, u in enumerate(rows)}
        seen = [False] * len(rows)
        trees = []
        for i0, u0 in enumerate(rows):
            if seen[i0] or not k1[u0]:
                continue
            seen[i0] = True
            comp, links, k = [u0], 0, 0
            while k < len(comp):
                x = comp[k]
                k += 1
                for y, _p in nb1[x]:
                    if phi[y] == _FREE:
                        links += 1
                        j = pos[y]
                        if not seen[j]:
                            seen[j] = True
                            comp.append(y)
            if links == 2 * (len(comp) - 1):  # each relation seen from both ends: a tree
                trees.append(comp)
        if not trees:
            return float("inf")
        lam = self._duals(w, r, c)
        w0 = self.w0
        cix = np.ix_(cols, cols)
        # rows outside the trees: their row duals max(0, max_v w(u, v) - lam_v)
        total = float(lam.sum() + np.maximum((w - lam).max(axis=1), 0.0).sum())
        for comp in trees:
            ids = [pos[x] for x in comp]
            total -= float(np.maximum((w[ids] - lam).max(axis=1), 0.0).sum())
            par = {}
            done = {comp[0]}
            for x in comp:
                for y, p in nb1[x]:
                    if phi[y] == _FREE and y not in done:
                        done.add(y)
                        par[y] = (x, p)
            edges = [(pos[x], pos[par[x][0]], self._edge_matrix(par[x][1])[cix]) for x in comp[1:]]
            total += self._tree_dp(pos[comp[0]], edges, w0, lam)
        return total

    @staticmethod
    def _tree_dp(root: int, edges: list, w0: np.ndarray, lam: np.ndarray) -> float:
        """Best (savings - prices) of a free tree component on its own (injectivity relaxed
        except between adjacent blocks). ``edges``: (row, parent row, bundle saving matrix over
        (parent column, row column)) in breadth-first order."""
        b = {root: w0[root] - lam}
        d = {root: 0.0}
        for x, _px, _m in edges:
            b[x] = w0[x] - lam
            d[x] = 0.0
        for x, px, em in reversed(edges):
            m = em + b[x][None, :]
            np.fill_diagonal(m, -np.inf)
            best_x = max(float(b[x].max()), d[x])  # x elsewhere (no saving on the edge) or deleted
            b[px] = b[px] + np.maximum(m.max(axis=1), best_x)
            d[px] = d[px] + best_x
        return max(float(b[root].max()), d[root], 0.0)

    @staticmethod
    def _drop(key: tuple, a: int) -> tuple:
        i = key.index(a)
        return key[:i] + key[i + 1:]

    def _dfs(self, phi: list[int], used: list[bool], f: np.ndarray, cur: float) -> None:
        self.expanded += 1
        if self.limit is not None and self.expanded > self.limit:
            self.aborted = True
            return
        val, rows, cols, w, r, c, exact = self._bound(phi, used, f)
        fl = self._floor
        ub = fl(cur + val)
        if self.expanded == 1:
            self.root_bound = min(ub, self.stop_at)
        # the Lagrangian refinement at the root only (it sets the bound the search stops at);
        # below it lowered one bound in eight by 0.25-1.75 and cost more than the nodes it saved
        if self.expanded == 1 and not exact and ub > self.best_val + _EPS:
            ref = self._refine(phi, rows, cols, w, r, c)
            if ref < val:
                val = ref
                ub = fl(cur + val)
                if self.expanded == 1:
                    self.root_bound = min(ub, self.stop_at)
        lim = max(self.best_val + _EPS, self.threshold - 1e-7)  # prune bounds up to this
        if ub <= lim:
            return
        # the assignment's own completion is a candidate (optimal when no free-free edges are left):
        # its value is cur (the assigned part) + the assignment's exact part (node savings and
        # edges to assigned nodes, w0) + the free-free edges it realises
        cand = list(phi)
        for u in rows:
            cand[u] = _DEL
        wsel = {}
        for i, j in zip(r, c, strict=True):
            cand[rows[i]] = wsel[rows[i]] = cols[j]
        cv = cur + (float(self.w0[r, c].sum()) if r else 0.0)
        if not exact:
            nb1, bd2, sx = self.nb1, self.bd2, self.t.sx
            for x, vx in wsel.items():
                bx = bd2[vx]
                for y, p in nb1[x]:
                    if y > x and phi[y] == _FREE:
                        q = bx.get(cand[y])
                        if q is not None:
                            a, b = _BUNDLE_LIST[p]
                            e, h = _BUNDLE_LIST[q]
                            cv += sx[a][e] + sx[b][h]
        if cv > self.best_val + _EPS:
            self.best_val, self.best_phi = cv, cand
        if exact or self.best_val >= ub - _EPS or self.best_val >= self.root_bound - _EPS:
            return
        k1, k2, s1, s2 = self.k1, self.k2, self.s1, self.s2
        # branch on the first free node (search order) that still has undecided edges
        u = next(x for x in self.order if phi[x] == _FREE and k1[x])
        iu = rows.index(u)
        wu = w[iu].tolist()
        first = wsel.get(u, _DEL)
        kids = sorted(((wu[q], v) for q, v in enumerate(cols) if v != first), reverse=True)
        order = [first] + [v for _g, v in kids] + ([_DEL] if first != _DEL else [])
        a0 = self.sym_prev.get(u)
        if a0 is not None and phi[a0] != _FREE:
            # u roots a component isomorphic to an earlier one rooted at a0: their images are
            # interchangeable, so only u's images after a0's (or deleted, last) are searched
            lo = phi[a0]
            order = [_DEL] if lo == _DEL else [v for v in order if v > lo or v == _DEL]
        # u's bundles towards free current nodes become decided
        touched, undo1 = [], []
        for j, p in self.nb1[u]:
            if phi[j] == _FREE:
                # j's bundle towards u: the same edges, directions swapped
                q = _reverse(p)
                undo1.append((j, k1[j], s1[j]))
                k1[j] = self._drop(k1[j], q)
                s1[j] = _star_id(k1[j])
                touched.append((j, q))
        nb2 = self.nb2
        fu, nu = f[u], self.nsav[u]
        # the assignment bound with u forced to a column is at most the dual objective minus
        # that entry's reduced cost (duals u_i, v_j >= 0 with u_i + v_j >= w_ij), and it bounds
        # that child: children it cannot lift above the incumbent are not searched
        vdu = self._duals(w, r, c, _DUAL_ROUNDS)
        udu = np.maximum((w - vdu).max(axis=1), 0.0)
        dual = cur + float(udu.sum() + vdu.sum()) - float(udu[iu])
        red = dict(zip(cols, (vdu - w[iu]).tolist(), strict=True))  # v_j - w_uj per goal node
        thr = self.threshold - 1e-7
        for v in order:
            lim = max(self.best_val + _EPS, thr)
            if v >= 0:
                if fl(dual - red[v]) <= lim:
                    continue
            elif fl(dual) <= lim:
                continue
            phi[u] = v
            if v >= 0:
                g = float(nu[v] + fu[v])
                used[v] = True
                if touched:
                    f2 = f.copy()
                    for j, q in touched:
                        f2[j] += self._vec(v, q)
                else:
                    f2 = f
                undo2 = []
                for y, p in nb2[v]:
                    if not used[y]:
                        undo2.append((y, k2[y], s2[y]))
                        k2[y] = self._drop(k2[y], _reverse(p))
                        s2[y] = _star_id(k2[y])
                self._dfs(phi, used, f2, cur + g)
                for y, ko, so in reversed(undo2):
                    k2[y], s2[y] = ko, so
                used[v] = False
            else:
                self._dfs(phi, used, f, cur)
            if self.aborted or self.best_val >= self.root_bound - _EPS:
                break
        phi[u] = _FREE
        for j, ko, so in reversed(undo1):
            k1[j], s1[j] = ko, so


# --- public API -------------------------------------------------------------------------------

_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 256
_DEFAULT_COSTS = GedCosts()


def clear_cache() -> None:
    _CACHE.clear()


def _c_args(p2: PreparedGraph, costs: GedCosts) -> tuple | None:
    """The goal's C form and the cost tables, as the C functions take them after the current graph
    (kept on the prepared goal per cost setting and registry size), or None where the C path does
    not take the goal."""
    ent = p2.aux.get("cf")
    if ent is None or ent[0] is not costs or ent[1] != len(_ATTR_LIST) or ent[2] != len(_LABEL_LIST):
        gc = p2.aux.get("c")
        if gc is None:
            gc = p2.aux["c"] = _C.goal(p2.l, p2.edges) or False
        ent = p2.aux["cf"] = (costs, len(_ATTR_LIST), len(_LABEL_LIST),
                              (gc, *_tables(costs).cbuf()) if gc else None)
    return ent[3]


def _remember(key: tuple, dist: float, phi: list[int]) -> None:
    _CACHE[key] = (dist, phi)
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)


class _Parts:
    """The current graph of a call the C path solved from a networkx graph: what GedResult's
    mapping and edit path read of it (names, label ids, edges), as it was at the call."""

    __slots__ = ("names", "_packed", "_l", "_edges")

    def __init__(self, names: list, packed: bytes):
        self.names, self._packed, self._l, self._edges = names, packed, None, None

    @property
    def n(self) -> int:
        return len(self.names)

    def _unpack(self) -> None:
        a = array("i")
        a.frombytes(self._packed)
        n = len(self.names)
        self._l = a[:n].tolist()
        e = a[n:].tolist()
        self._edges = {(e[k], e[k + 1]): e[k + 2] for k in range(0, len(e), 3)}

    @property
    def l(self) -> list[int]:  # noqa: E743 - PreparedGraph's name for it
        if self._l is None:
            self._unpack()
        return self._l

    @property
    def edges(self) -> dict[tuple[int, int], int]:
        if self._edges is None:
            self._unpack()
        return self._edges


def mapping_cost(current: nx.DiGraph | PreparedGraph, goal: nx.DiGraph | PreparedGraph,
                 mapping: Mapping[Hashable, Hashable | None], costs: GedCosts | None = None) -> float:
    """Cost of the edit path induced by a node mapping (current node -> goal node or None)."""
    costs = costs or _DEFAULT_COSTS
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
        a, b = _LABEL_LIST[p1.l[u]], _LABEL_LIST[p2.l[v]]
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
        max_expansions: int | None = None, enumeration_visits: int | None = None) -> GedResult:
    """Exact graph edit distance from ``current`` to ``goal`` with its optimal mapping and edit path.

    ``hint``: a mapping (current node -> goal node or None), e.g. the previous call's,
    used as the first incumbent; it only changes speed, never the distance.
    ``cache``: reuse results for identical labelled graphs (an LRU of 256 entries).
    ``max_expansions``: optional search budget; None (default) always gives the exact
    distance. With a budget the best mapping found is returned and ``exact`` says
    whether it was proven optimal.
    ``enumeration_visits``: the visit budget of the C path's plain enumeration that runs before
    the search on 8-24 connected blocks (None: ``_ENUM_VISITS``, 60 000, some 8-10 ms at 20
    blocks; 0: not run). It changes only speed, and, with ``max_expansions`` set, which mapping
    the budget stops at; without a budget the distance stays exact.
    """
    if enumeration_visits is not None and (isinstance(enumeration_visits, bool) or int(enumeration_visits) < 0):
        raise ValueError(f"enumeration_visits must be None or >= 0, not {enumeration_visits!r}")
    costs = costs or _DEFAULT_COSTS
    p2 = goal if isinstance(goal, PreparedGraph) else PreparedGraph(goal)
    fast = _C
    if fast is not None and not cache and not hint and not isinstance(current, PreparedGraph):
        # the whole call in C, from the networkx graph's own dicts (no PreparedGraph in Python)
        args = _c_args(p2, costs)
        if args is not None:
            r = fast.solve_nx(current._node, current._adj, _LABELS, _ATTRS, *args)
            if r is not None:
                return GedResult._lazy(float(round(r[0], 12)), _Parts(r[3], r[4]), p2, r[1], costs, r[2], True)
    p1 = current if isinstance(current, PreparedGraph) else PreparedGraph(current)
    key = None
    if cache:
        key = (p1.key(), p2.key(), costs)
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return GedResult._lazy(hit[0], p1, p2, hit[1], costs, 0, True)
    ihint = None
    if hint:
        idx1 = {n: i for i, n in enumerate(p1.names)}
        idx2 = {n: i for i, n in enumerate(p2.names)}
        ihint = {idx1[k]: (idx2.get(v) if v is not None else None) for k, v in hint.items() if k in idx1}
    if fast is not None:
        args = _c_args(p2, costs)  # after p1: its labels are registered
        if args is not None:
            flat = None
            if ihint:
                flat = [x for u, v in ihint.items() for x in (u, _DEL if v is None else v)]
            r = fast.solve_prepared(p1.l, p1.edges, *args, flat)
            if r is not None:
                dist = float(round(r[0], 12))
                if key is not None:
                    _remember(key, dist, r[1])
                return GedResult._lazy(dist, p1, p2, r[1], costs, r[2], True)
    solver = _Solver(p1, p2, costs, max_expansions, enumeration_visits)
    dist, phi = solver.solve(ihint)
    dist = float(round(dist, 12))
    exact = not solver.aborted
    if key is not None and exact:
        _remember(key, dist, phi)
    return GedResult._lazy(dist, p1, p2, phi, costs, solver.expanded, exact)
