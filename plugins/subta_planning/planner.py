"""Planner ``ged``: graph edit distance to the goal graph, and the next block to place.

Every tick :meth:`GedPlanner.plan` builds the scene graph ``G_t = h(tracked poses)``
(held blocks, i.e. blocks in the air, left out), and only when its labels changed it
recomputes the exact graph edit distance to every goal variant, picks the variant and
derives the next step from the optimal mapping. docs/planner.md describes the rules.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections import deque
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from subta.contracts import SessionContext, WorldState
from subta.geometry import Pose, rotation_z, yaw_of
from subta.scene.ged import SEARCH_MIN_NODES, GedCosts, GedResult, edge_subst_cost, ged, node_subst_cost, prepare, warm_up
from subta.scene.graph import BlockGeometry, SceneGraphParams, scene_graph

__all__ = ["GedPlannerParams", "GedPlanner", "plan_scene", "current_graph", "graph_to_json"]


class GedPlannerParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    costs: GedCosts = Field(default_factory=GedCosts, description="Edit operation costs (see docs/planner.md).")
    contact_tol_m: float = Field(0.012, gt=0, description="h: vertical slack for 'resting on'.")
    same_height_tol_m: float = Field(0.012, gt=0, description="h: bottoms this close are at the same height.")
    neighbor_gap_m: float = Field(0.085, gt=0, description="h: neighbours are at most this far apart.")
    center_tol_m: float = Field(0.015, gt=0, description="h: offsets below this are 'center'.")
    assembly_spot_m: tuple[float, float, float] = Field(
        (0.0, 0.58, 0.0), description="World position of the task frame origin while nothing is placed (yaw 0).")
    disambiguate_anchor: bool = Field(
        True, description="With one block placed (it could be any goal node of its kind), read it as the node "
        "whose next slots lie nearest a block a hand is carrying.")
    anchor_first_set_down: bool = Field(
        True, description="With no correct relation in the scene yet, the first block a hand set down (the planner's "
        "memory of blocks carried and set down) anchors the frame wherever it lies, as the first placed block does in "
        "the metrics; a block already lying within anchor_spot_radius_m of the assembly spot is the fallback (off: "
        "only that one, so a first block set down farther off gives no frame and no targets).")
    anchor_spot_radius_m: float = Field(
        0.12, gt=0, description="With no correct relation yet, a lone block this close (horizontally) to the assembly "
        "spot counts as the placed anchor.")
    intention_weight: float = Field(
        2.0, ge=0, description="Score = distance + intention_weight * (1 - p), p the estimated probability of "
        "the variant's task in world.intention['task'] (p = 1 when there is no estimate).")
    max_expansions: int | None = Field(
        None, ge=1, description="Search budget per goal for every task; None (the default): exact, except for "
        "large tasks (large_task_max_expansions).")
    large_task_blocks: int = Field(
        8, ge=1, description="Goals of this many blocks or more are large: their planning calls get "
        "large_task_max_expansions when max_expansions is None.")
    large_task_max_expansions: int | None = Field(
        500, ge=1, description="Search budget per goal of a large task (a planning call stops there with the best "
        "mapping found, and the plan's `exact` is false; some 50 ms at 20 blocks). None: exact, which at 20 blocks "
        "can take minutes a call (docs/planner.md).")
    large_task_enumeration_visits: int | None = Field(
        None, ge=0, description="Visit budget of the GED kernel's plain enumeration (C path) that runs before the "
        "search in a large task's planning call; None: the kernel's default (60 000, some 8-10 ms at 20 blocks); 0: "
        "not run. With large_task_max_expansions it sets how long a call may take: 50 and 10000 take a 20-block call "
        "from some 55 ms to some 14 ms, with a higher distance on about one call in ten (docs/planner.md, "
        "'Planning latency').")
    reread_max_nodes: int = Field(
        6, ge=0, description="Identical blocks make some structures readable in several ways at the same edit cost "
        "(two blocks at right angles are a handle and its crossbar, or a crossbar and its prong): with at most this "
        "many goal nodes, every reading of the placed blocks that costs no more is tried and the one whose goal "
        "poses fit the blocks best is kept (0: keep the search's first optimum).")
    rest_average: int = Field(
        40, ge=1, description="A resting block's pose is the mean of up to this many tracked poses since it came to "
        "rest (the tracker's noise averages out of the frame and the targets; 1: the latest pose only).")
    rest_tol_m: float = Field(0.004, gt=0, description="... it counts as resting while it stays this close to that "
                              "mean (and within 2 degrees of it).")
    refresh_ticks: int = Field(10, ge=0, description="With the scene graph unchanged, the next step (frame, target "
                               "poses) is derived again from the newest poses every this many ticks, without a new "
                               "search (0: only when the graph changes).")
    reread_gain_m: float = Field(
        0.01, ge=0, description="... a reading replaces the search's only if it fits the placed blocks this much "
        "better (summed centre distances, m).")
    disambiguate_reading: bool = Field(
        True, description="(on since session 18) With two or more blocks placed and several readings that cost no "
        "more and fit them equally well (within reread_gain_m; e.g. snake's tail and body_1 look like its body_2 "
        "and head), take the one whose next slots lie nearest a block a hand is carrying, as disambiguate_anchor "
        "does for one block (off: the best fit, the search's reading on a tie; sessions up to 17).")


_COS_1DEG = math.cos(math.radians(1.0))  # quaternion dot of two poses 2 degrees apart (half-angle)


def _sg_params(p: GedPlannerParams) -> SceneGraphParams:
    return SceneGraphParams(contact_tol_m=p.contact_tol_m, same_height_tol_m=p.same_height_tol_m,
                            neighbor_gap_m=p.neighbor_gap_m, center_tol_m=p.center_tol_m, table_z_m=0.0)


def current_graph(poses: dict[str, Pose], size_m, params: SceneGraphParams):
    """``h`` of the scene without blocks in the air (held); repeated, since what rested on a
    removed block is in the air too."""
    poses = dict(poses)
    while True:
        g = scene_graph(poses, size_m, params)
        air = [n for n, d in g.nodes(data=True) if d["support"] == "air"]
        if not air:
            return g, poses
        for n in air:
            poses.pop(n)


def _labels_key(g) -> tuple:
    return (tuple(sorted((n, d["orientation"], d["support"]) for n, d in g.nodes(data=True))),
            tuple(sorted((a, b, tuple(d["attr"])) for a, b, d in g.edges(data=True))))


def graph_to_json(g) -> dict:
    """Node-link form with poses as [x, y, z, qx, qy, qz, qw] and attr tuples as lists."""
    import networkx as nx

    h = g.copy()
    for _n, d in h.nodes(data=True):
        if isinstance(d.get("pose"), Pose):
            d["pose"] = d["pose"].as_list()
    for _a, _b, d in h.edges(data=True):
        d["attr"] = list(d["attr"])
    return nx.node_link_data(h, edges="edges")


def _heading(pose: Pose, size_m) -> float:
    return _heading_of(pose.position, pose.quaternion, tuple(size_m))


@functools.lru_cache(maxsize=4096)  # the goal poses' headings come back every planning call
def _heading_of(position: tuple, quaternion: tuple, size_m: tuple) -> float:
    u = BlockGeometry(Pose(position, quaternion), size_m).u  # long horizontal axis (defined for every orientation class)
    return math.atan2(float(u[1]), float(u[0]))


def _upright_yaw_transform(block: Pose, goal: Pose, size_m, yaw_offset: float = 0.0) -> Pose:
    """T_world_task with T * goal ~= block, restricted to a yaw and a table-level translation."""
    return _upright_of(block.position, block.quaternion, goal.position, goal.quaternion, tuple(size_m), yaw_offset)


@functools.lru_cache(maxsize=4096)  # a reading's frame is asked for once per permutation of a re-read
def _upright_of(bp: tuple, bq: tuple, gp: tuple, gq: tuple, size_m: tuple, yaw_offset: float) -> Pose:
    block, goal = Pose(bp, bq), Pose(gp, gq)
    yaw = _heading(block, size_m) - _heading(goal, size_m) + yaw_offset
    r = rotation_z(yaw)
    t = block.p - r @ goal.p
    t[2] = 0.0
    return Pose.from_matrix(r, t)


def _frame(anchor: str, placed: list[str], mapping: dict, cur_poses: dict[str, Pose],
           goal_poses: dict[str, Pose], size_m) -> Pose:
    """Frame from the anchor; of the two yaws a box allows (it looks the same turned by
    180 degrees), the one that best fits the other placed blocks, else the one nearer 0."""
    best, best_err = None, math.inf
    for off in (0.0, math.pi):
        t = _upright_yaw_transform(cur_poses[anchor], goal_poses[mapping[anchor]], size_m, off)
        err = sum(float(np.linalg.norm(t.compose(goal_poses[mapping[b]]).p - cur_poses[b].p))
                  for b in placed if b != anchor)
        y = abs(math.atan2(math.sin(yaw_of(t.q)), math.cos(yaw_of(t.q))))
        err += 1e-6 * y
        if err < best_err:
            best, best_err = t, err
    assert best is not None
    return best


class _InducedCost:
    """Edit cost of reading the placed blocks as goal nodes ``sig``, over their own nodes and
    the edges among them. Called for many readings of the same blocks (a re-read), so the node
    and edge costs are looked up once (networkx's lookups were most of a re-read)."""

    def __init__(self, placed: list[str], g, gg, costs: GedCosts):
        self.placed, self.gg, self.costs = placed, gg, costs
        self.g_nodes = {b: g.nodes[b] for b in placed}
        self.g_edges = {(a, b): g.edges[a, b]["attr"] for a in placed for b in placed if a != b and g.has_edge(a, b)}
        self.gg_adj = gg._adj
        self.node_memo: dict = {}
        self.edge_memo: dict = {}
        self.pairs = [(a, b) for a in placed for b in placed if a != b]

    def __call__(self, sig: dict) -> float:
        costs, gg, nm, em = self.costs, self.gg, self.node_memo, self.edge_memo
        c = 0.0
        for b in self.placed:
            key = (b, sig[b])
            v = nm.get(key)
            if v is None:
                v = nm[key] = node_subst_cost(self.g_nodes[b], gg.nodes[sig[b]], costs)
            c += v
        adj, ge = self.gg_adj, self.g_edges
        for a, b in self.pairs:
            x = ge.get((a, b))
            d2 = adj[sig[a]].get(sig[b])
            if x is not None and d2 is not None:
                y = d2["attr"]
                key = (tuple(x), tuple(y))
                v = em.get(key)
                if v is None:
                    v = em[key] = min(edge_subst_cost(x, y, costs), costs.edge_del + costs.edge_ins)
                c += v
            elif x is not None:
                c += costs.edge_del
            elif d2 is not None:
                c += costs.edge_ins
        return c


def _fit(sig: dict, anchor: str, placed: list[str], cur_poses, goal_poses, size_m) -> float:
    fr = _frame(anchor, placed, sig, cur_poses, goal_poses, size_m)
    return sum(float(np.linalg.norm(fr.compose(goal_poses[sig[b]]).p - cur_poses[b].p)) for b in placed)


def _buildable(gg, nodes, built: set) -> list[str]:
    """The goal nodes of ``nodes`` (in their order) not built yet whose goal parents are all built."""
    return [m for m in nodes if m not in built
            and all(p in built for p in gg.predecessors(m) if gg.edges[p, m]["kind"] == "parent")]


def _slot_distance(sig: dict, anchor: str, placed: list[str], gg, cur_poses, goal_poses, size_m,
                   carried: list[Pose]) -> float:
    """Under reading ``sig`` of the placed blocks: the horizontal distance from the nearest
    carried block to the nearest goal slot that could be built next (its parents read as placed)."""
    slots = _buildable(gg, goal_poses, set(sig.values()))
    if not slots:
        return math.inf
    fr = _frame(anchor, placed, sig, cur_poses, goal_poses, size_m)
    return min(float(np.linalg.norm(fr.compose(goal_poses[m]).p[:2] - c.p[:2])) for m in slots for c in carried)


def _reread(mapping: dict, anchor: str, placed: list[str], reserved: set, g, gg, cur_poses, goal_poses,
            params: GedPlannerParams, size_m, carried: list[Pose] | None = None) -> dict:
    """Of the readings of the placed blocks as goal nodes that cost no more than the
    search's, the one whose goal poses (in the frame of the anchor) fit the blocks best;
    with ``disambiguate_reading`` and a block carried, of those that fit about equally well,
    the one whose next slots lie nearest it."""
    if len(placed) < 2 or len(goal_poses) > params.reread_max_nodes:
        return mapping
    nodes = [n for n in goal_poses if n not in reserved]
    order = [anchor, *sorted(b for b in placed if b != anchor)]
    base = {b: mapping[b] for b in order}
    induced = _InducedCost(order, g, gg, params.costs)
    base_cost = induced(base)
    base_fit = _fit(base, anchor, order, cur_poses, goal_poses, size_m)
    best = (base_fit - params.reread_gain_m, base)
    fits = [(base_fit, base)]
    for perm in itertools.permutations(nodes, len(order)):
        sig = dict(zip(order, perm, strict=True))
        if sig == base or induced(sig) > base_cost + 1e-9:
            continue
        f = _fit(sig, anchor, order, cur_poses, goal_poses, size_m)
        fits.append((f, sig))
        if f < best[0] - 1e-9:
            best = (f, sig)
    sig = best[1]
    if params.disambiguate_reading and carried and len(fits) > 1:
        f_min = min(f for f, _ in fits)
        good = [s for f, s in fits if f <= f_min + params.reread_gain_m + 1e-9]
        if len(good) > 1:
            # ties (no slot near any carried block): the reading chosen by fit
            sig = min(good, key=lambda s: (_slot_distance(s, anchor, order, gg, cur_poses, goal_poses, size_m,
                                                          carried), s is not best[1]))
    if sig is base:
        return mapping
    # the other blocks take over the nodes the placed ones gave up
    freed = [n for n in base.values() if n not in sig.values()]
    out = {}
    for b, n in mapping.items():
        if b in sig:
            out[b] = sig[b]
        elif n in sig.values():
            out[b] = freed.pop(0) if freed else None
        else:
            out[b] = n
    return {b: n for b, n in out.items() if n is not None}


def plan_scene(cur_graph, cur_poses: dict[str, Pose], all_poses: dict[str, Pose], goals: list, params: GedPlannerParams,
               size_m, intention: Any = None, hints: dict | None = None, origin: Pose | None = None,
               placed_order: list[str] | None = None, memo: dict | None = None) -> dict:
    """The plan for one scene. ``goals``: [(task name, GoalVariant, PreparedGraph)].

    ``cur_poses``: poses in ``cur_graph``; ``all_poses``: every tracked block (held ones
    too, they are candidates to place). ``origin``: the frame used while nothing is placed.
    ``placed_order``: blocks in the order they were first set down after being carried
    (the planner's memory); the earliest one still correctly in the structure anchors the
    frame, as the first placed block does in the paper and in ``subta.metrics``. Without
    it (a single state, ``subta plan``) the anchor is the earliest goal node in build order.
    ``memo``: with ``memo["chosen"]`` set (the search result of an earlier call on the same
    labels) the search is skipped and only the step is derived from the new poses; the
    chosen result is stored there.
    """
    if memo is not None and memo.get("chosen") is not None:
        best = memo["chosen"]
    else:
        probs = {}
        if isinstance(intention, dict) and isinstance(intention.get("task"), dict):
            probs = {str(k): float(v) for k, v in intention["task"].items()}
        p1 = prepare(cur_graph)
        best = None
        for task_name, variant, prepared in goals:
            hint = (hints or {}).get((task_name, variant.name))
            large = prepared.n >= params.large_task_blocks
            budget = params.max_expansions
            if budget is None and large:
                budget = params.large_task_max_expansions
            visits = params.large_task_enumeration_visits if large else None
            res = ged(p1, prepared, params.costs, hint=hint, max_expansions=budget, enumeration_visits=visits)
            p = probs.get(task_name, 1.0) if probs else 1.0
            score = res.distance + params.intention_weight * (1.0 - p)
            if best is None or score < best[0] - 1e-9:
                best = (score, task_name, variant, prepared, res)
        assert best is not None
        if memo is not None:
            memo["chosen"] = best
    score, task_name, variant, prepared, res = best
    if hints is not None:
        hints[(task_name, variant.name)] = res.mapping
    step = _next_step(cur_graph, cur_poses, all_poses, variant, res, params, origin, size_m, placed_order)
    return {
        "distance": res.distance,
        "exact": res.exact,
        "score": score,
        "task": task_name,
        "goal": variant.name,
        "costs": params.costs.model_dump(),
        "mapping": res.mapping,
        "edit_path": res.edit_path,
        **step,
    }


def _same_kind(g, c: str, gg, n: str) -> bool:
    """Whether block ``c`` of G_t has goal node ``n``'s label (orientation and support)."""
    a, b = g.nodes[c], gg.nodes[n]
    return a.get("orientation") == b.get("orientation") and a.get("support") == b.get("support")


def _parentless(gg, n: str) -> bool:
    """Whether goal node ``n`` rests on no other goal node."""
    return not any(gg.edges[q, n]["kind"] == "parent" for q in gg.predecessors(n))


def _loose_tie_to_spot(g, gg, mapping: dict, order: list, near: list[str]) -> dict:
    """Nothing built yet, and the search gave the first node's reading to another loose block.

    Loose blocks (no relation in G_t) with the same label are interchangeable: swapping
    their goal nodes leaves every edit cost the same. The search breaks such ties by name,
    so the block the person set down at the assembly spot may be read as a later node
    (which it is not: it lacks that node's support), and no anchor is found. Of the loose
    blocks ``near`` the spot (nearest first), the first that can take the earliest
    parentless goal node of its label from an interchangeable block gets it, and that block
    gets its reading. Returns a new mapping (or ``mapping``).
    """
    owner = {t: c for c, t in mapping.items()}
    for c in near:
        for n in order:
            if not (_parentless(gg, n) and _same_kind(g, c, gg, n)):
                continue
            other = owner.get(n)
            if other == c:
                return mapping
            if other is None or not (g.degree(other) == 0 and _same_kind(g, other, gg, n)):
                continue  # not interchangeable (the swap could change the edit cost)
            new = {k: v for k, v in mapping.items() if k not in (c, other)}
            new[c] = n
            if c in mapping:
                new[other] = mapping[c]
            return new
    return mapping


def _next_step(g, cur_poses, all_poses, variant, res: GedResult, params: GedPlannerParams, origin: Pose | None,
               size_m, placed_order: list[str] | None = None) -> dict:
    gg = variant.graph
    order = list(variant.poses)  # build order
    rank = {n: i for i, n in enumerate(order)}
    first = {b: i for i, b in enumerate(placed_order or [])}

    def anchor_key(c: str) -> tuple:
        # the first block set down anchors the frame (its yaw and place carry the whole
        # structure: a later block read as the anchor turns the frame by its own error)
        return (first.get(c, len(first)), rank[mapping[c]])

    mapping = {c: t for c, t in res.mapping.items() if t is not None}
    # Blocks touched by a costly edit: node substitution, edge deletion or substitution.
    bad: set[str] = set()
    for op in res.edit_path:
        if op["op"] == "substitute_node":
            bad.add(op["current"])
        elif op["op"] in ("substitute_edge", "delete_edge"):
            # blame the block placed later in build order (it was placed relative to the other)
            a, b = op["current"]
            if a in mapping and b in mapping:
                bad.add(a if rank[mapping[a]] > rank[mapping[b]] else b)
    # The structure: the connected part of G_t holding the earliest matched goal node that
    # has a correct relation to another matched block (or the only block near the spot).
    und = g.to_undirected(as_view=True)
    good_edge_nodes = set()
    for a, b in g.edges:
        if a in mapping and b in mapping and gg.has_edge(mapping[a], mapping[b]) \
                and tuple(g.edges[a, b]["attr"]) == tuple(gg.edges[mapping[a], mapping[b]]["attr"]):
            good_edge_nodes.update((a, b))
    origin = origin or Pose(tuple(params.assembly_spot_m))
    structure: set[str] = set()
    anchor = None
    cands = sorted((c for c in mapping if c in good_edge_nodes and c not in bad), key=anchor_key)
    if not cands:  # no correct relation yet: a matched block related to another matched (misplaced) one
        cands = sorted((c for c in mapping if c not in bad and any(n in mapping for n in und[c])), key=anchor_key)
    if cands:
        anchor = cands[0]
        import networkx as nx

        structure = set(nx.node_connected_component(und, anchor))
    else:
        # a single correct block near the assembly spot counts as the placed anchor; with
        # anchor_first_set_down, the first block set down does first, wherever it lies
        spot = {c: float(np.linalg.norm(cur_poses[c].p[:2] - origin.p[:2])) for c in g.nodes if g.degree(c) == 0}
        first_down = None
        if params.anchor_first_set_down:
            first_down = next((c for c in placed_order or [] if c in spot), None)
        loose_near = sorted((c for c, d in spot.items() if d < params.anchor_spot_radius_m or c == first_down),
                            key=lambda c: (c != first_down, spot[c], c))
        near = [c for c in loose_near if c in mapping and c not in bad]
        if not near:
            swapped = _loose_tie_to_spot(g, gg, mapping, order, loose_near)
            for c in set(mapping) | set(swapped):
                if mapping.get(c) != swapped.get(c):  # a label substitution is blamed on its block
                    bad.discard(c)
                    if c in swapped and not _same_kind(g, c, gg, swapped[c]):
                        bad.add(c)
            mapping = swapped
            near = [c for c in loose_near if c in mapping and c not in bad]
        if near:
            anchor = min(near, key=lambda c: (c != first_down, rank[mapping[c]], spot[c]))
            structure = {anchor}
    placed = [c for c in structure if c in mapping and c not in bad]
    misplaced = sorted((c for c in structure if c in bad and c in mapping), key=lambda c: rank[mapping[c]])
    carried = [all_poses[c] for c in all_poses if c not in cur_poses]  # held blocks (not resting)
    reread = False
    if anchor is not None:
        new = _reread(mapping, anchor, placed, {mapping[c] for c in misplaced}, g, gg, cur_poses, variant.poses,
                      params, size_m, carried)
        reread = new != mapping
        mapping = new
    if anchor is not None and structure == {anchor} and carried and params.disambiguate_anchor:
        # One block down is any goal node of its kind: take the reading under which a slot
        # that could be built next lies nearest a block a hand is carrying (the person's
        # motion tells which part they started with).
        kind = gg.nodes[mapping[anchor]].get("orientation")
        best = None
        for n in order:
            if gg.nodes[n].get("orientation") != kind or not _parentless(gg, n):
                continue
            d = _slot_distance({anchor: n}, anchor, [anchor], gg, cur_poses, variant.poses, size_m, carried)
            if best is None or d < best[0] - 1e-9:
                best = (d, n)
        if best is not None and best[1] != mapping[anchor]:
            old_node = mapping[anchor]
            mapping = {c: (best[1] if c == anchor else (old_node if t == best[1] else t)) for c, t in mapping.items()}
    if anchor is not None:
        frame = _frame(anchor, placed, mapping, cur_poses, variant.poses, size_m)
    else:
        frame = origin
    built_goal = {mapping[c] for c in placed}
    corrective = False
    if misplaced:
        block = misplaced[0]
        node = mapping[block]
        corrective = True
    else:
        node = None
        if not built_goal:
            node = order[0]
        else:
            # breadth-first over parents and neighbours from what is built; take the first
            # unbuilt node whose goal parents are all built (ties: build order)
            seen = set(built_goal)
            queue = deque(sorted(built_goal, key=rank.get))
            while queue and node is None:
                x = queue.popleft()
                nbrs = sorted(set(gg.successors(x)) | set(gg.predecessors(x)), key=rank.get)
                for y in nbrs:
                    if y in seen:
                        continue
                    seen.add(y)
                    parents = [p for p in gg.predecessors(y) if gg.edges[p, y]["kind"] == "parent"]
                    if all(p in built_goal for p in parents):
                        node = y
                        break
                    queue.append(y)
            if node is None:  # disconnected rest: the first unbuilt node in build order
                node = next((n for n in order if n not in built_goal), None)
        block = None
    target_pose = frame.compose(variant.poses[node]) if node is not None else None
    # Every goal node that could be built now (its parents are built), next target first:
    # with two hands, each held block can go to its own slot (the blocks are identical).
    frontier = []
    if node is not None and anchor is not None:  # before the first block is down there is no frame
        cands = [node] if corrective else [node, *(n for n in _buildable(gg, order, built_goal) if n != node)]
        frontier = [{"node": n, "pose": frame.compose(variant.poses[n]).as_list()} for n in cands]
    if not corrective and node is not None:
        loose = [c for c in all_poses if c not in structure]
        if loose and target_pose is not None:
            block = min(loose, key=lambda c: (float(np.linalg.norm(all_poses[c].p - target_pose.p)), c))
    return {
        "next_target_block": block,
        "next_goal_node": node,
        "next_target_pose": target_pose.as_list() if target_pose is not None else None,
        "frontier": frontier,
        "corrective": corrective,
        "anchor_block": anchor,
        "placed": sorted(placed),
        "misplaced": misplaced,
        "reading": {c: mapping[c] for c in sorted(placed)},
        "reread": reread,
        "done": res.distance == 0.0 and not misplaced,
    }


class GedPlanner:
    """Component ``planner: ged``. ``reset(ctx)`` takes the task; ``plan(world)`` each tick."""

    def __init__(self, params: GedPlannerParams | None = None):
        self.params = params or GedPlannerParams()
        self.sg = _sg_params(self.params)
        self.task = None
        self.goals: list = []
        self._key = None
        self._plan: dict | None = None
        self.hints: dict = {}
        self.recomputed = 0
        self._carried: set[str] = set()  # blocks seen in the air (held) and not yet set down
        self.placed_order: list[str] = []  # blocks in the order they were first set down
        self._rest: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}  # block -> (mean p, mean q, n)
        self._memo: dict = {}
        self._since = 0  # ticks since the step was last derived

    def reset(self, ctx: SessionContext) -> None:
        self.set_task(ctx.task)

    def set_task(self, task) -> None:
        self.task = task
        self.goals = [(task.name, v, prepare(v.graph)) for v in task.goals]
        if int(task.n_blocks) >= SEARCH_MIN_NODES:
            # its scenes go to the kernel's search: import its assignment solver now, not in the
            # first planning call of the session (docs/benchmarks.md, Task planner)
            warm_up()
        self._key = None
        self._plan = None
        self.hints = {}
        self._carried = set()
        self.placed_order = []
        self._rest = {}
        self._memo = {}
        self._since = 0

    def plan(self, world: WorldState) -> dict | None:
        if self.task is None:
            ctx_task = getattr(world, "task", None)
            if ctx_task is None:
                return None
            self.set_task(ctx_task)
        all_poses = self._averaged({n: tb.pose for n, tb in world.blocks.items()})
        g, poses = current_graph(all_poses, self.task.size_m, self.sg)
        probs = None
        if isinstance(world.intention, dict) and isinstance(world.intention.get("task"), dict):
            probs = tuple(sorted((str(k), round(float(v), 2)) for k, v in world.intention["task"].items()))
        held = tuple(sorted(set(all_poses) - set(poses)))
        for b in sorted(self._carried - set(held)):
            if b in poses and b not in self.placed_order:
                self.placed_order.append(b)
        # (a block the tracker lost while it was carried stays carried until seen again)
        self._carried = set(held) | {b for b in self._carried if b not in all_poses}
        key = (_labels_key(g), probs, held)
        self._since += 1
        if key == self._key and self._plan is not None:
            if not self.params.refresh_ticks or self._since < self.params.refresh_ticks:
                return self._plan
        else:
            self._key = key
            self._memo = {}
            self.recomputed += 1
        self._since = 0
        self._plan = plan_scene(g, poses, all_poses, self.goals, self.params, self.task.size_m, world.intention,
                                self.hints, placed_order=self.placed_order, memo=self._memo)
        return self._plan

    def _averaged(self, raw: dict[str, Pose]) -> dict[str, Pose]:
        """Resting blocks at the mean of their tracked poses since they came to rest."""
        p = self.params
        out = {}
        for n, pose in raw.items():
            pos, q = np.asarray(pose.p, dtype=float), np.asarray(pose.q, dtype=float)
            prev = self._rest.get(n)
            if prev is not None and p.rest_average > 1:
                mp, mq, k = prev
                if float(mq @ q) < 0.0:
                    q = -q
                if float(np.linalg.norm(pos - mp)) < p.rest_tol_m and abs(float(mq @ q)) > _COS_1DEG:
                    k = min(k + 1, p.rest_average)
                    mp = mp + (pos - mp) / k
                    mq = mq + (q - mq) / k
                    mq = mq / np.linalg.norm(mq)
                    self._rest[n] = (mp, mq, k)
                    out[n] = Pose(tuple(mp), tuple(mq))
                    continue
            self._rest[n] = (pos, q, 1)
            out[n] = pose
        for n in set(self._rest) - set(raw):
            del self._rest[n]
        return out
