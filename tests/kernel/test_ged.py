"""The exact graph edit distance kernel (subta.scene.ged) against networkx and brute force."""

from __future__ import annotations

import itertools
import math
import random
import sys
import time
from pathlib import Path

import networkx as nx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from subta.geometry import Pose, quat_from_rpy
from subta.scene.ged import GedCosts, clear_cache, ged, mapping_cost, networkx_costs, prepare
from subta.scene.graph import scene_graph
from subta.tasks.library import GOAL_GRAPH_PARAMS, TaskLibrary

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins"))
from subta_planning.states import CASE_TYPES, make_case, transform, with_loose_rest  # noqa: E402

LIB = TaskLibrary()
SMALL = [(t, g) for t in LIB.all() for g in t.goals if len(g.poses) <= 6]
COSTS = [GedCosts(), GedCosts(edge_subst_mode="flat", edge_subst=1.5, node_subst_support=0.5),
         GedCosts(node_ins=2.0, node_del=0.5, edge_ins=0.7, edge_del=1.3, edge_subst=0.2, node_subst_orientation=3.0)]


def path_cost(g1: nx.DiGraph, g2: nx.DiGraph, mapping: dict, costs: GedCosts) -> float:
    """Cost of the edit path a node mapping induces, from networkx_costs alone (independent of the kernel)."""
    c = networkx_costs(costs)
    total = 0.0
    images = {v for v in mapping.values() if v is not None}
    for u in g1:
        v = mapping.get(u)
        total += c["node_del_cost"](g1.nodes[u]) if v is None else c["node_subst_cost"](g1.nodes[u], g2.nodes[v])
    total += sum(c["node_ins_cost"](g2.nodes[v]) for v in g2 if v not in images)
    matched = set()
    for a, b in g1.edges:
        va, vb = mapping.get(a), mapping.get(b)
        if va is not None and vb is not None and g2.has_edge(va, vb):
            matched.add((va, vb))
            total += min(c["edge_subst_cost"](g1.edges[a, b], g2.edges[va, vb]),
                         c["edge_del_cost"](g1.edges[a, b]) + c["edge_ins_cost"](g2.edges[va, vb]))
        else:
            total += c["edge_del_cost"](g1.edges[a, b])
    total += sum(c["edge_ins_cost"](g2.edges[e]) for e in g2.edges if e not in matched)
    return total


def brute_force(g1: nx.DiGraph, g2: nx.DiGraph, costs: GedCosts) -> float:
    n1, n2 = list(g1), list(g2)
    best = math.inf
    for k in range(min(len(n1), len(n2)) + 1):
        for us in itertools.combinations(n1, k):
            for vs in itertools.permutations(n2, k):
                m = {u: None for u in n1}
                m.update(zip(us, vs, strict=True))
                best = min(best, path_cost(g1, g2, m, costs))
    return best


def networkx_ged(g1, g2, costs, timeout=2.0):
    """networkx's value, or None when it did not finish within ``timeout``."""
    t0 = time.perf_counter()
    d = nx.graph_edit_distance(g1, g2, **networkx_costs(costs), timeout=timeout)
    return None if time.perf_counter() - t0 >= 0.95 * timeout else d


def state_graph(task, poses):
    return scene_graph(poses, task.size_m, GOAL_GRAPH_PARAMS)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(SMALL) - 1), st.sampled_from(CASE_TYPES), st.integers(0, 10**6), st.integers(0, 2),
       st.floats(-math.pi, math.pi))
def test_equals_networkx_on_derived_states(ti, kind, seed, ci, yaw):
    task, goal = SMALL[ti]
    costs = COSTS[ci]
    rng = random.Random(seed)
    poses = transform(make_case(kind, goal.poses, rng), yaw, (0.1, 0.5, 0.0))
    g1 = state_graph(task, poses)
    if g1.number_of_nodes() > 6:
        return
    clear_cache()
    res = ged(g1, goal.graph, costs)
    assert res.exact
    # the result is achievable: its mapping costs exactly the distance, and the edit path adds up
    assert path_cost(g1, goal.graph, res.mapping, costs) == pytest.approx(res.distance, abs=1e-9)
    assert sum(op["cost"] for op in res.edit_path) == pytest.approx(res.distance, abs=1e-9)
    ref = networkx_ged(g1, goal.graph, costs)
    if ref is None:
        return
    # networkx's search is incomplete in rare cases (see test_networkx_misses_optimum): it can
    # only be above the optimum, never below, and then brute force confirms our value.
    assert res.distance <= ref + 1e-9
    if res.distance < ref - 1e-9:
        assert g1.number_of_nodes() <= 5 and goal.graph.number_of_nodes() <= 5
        assert res.distance == pytest.approx(brute_force(g1, goal.graph, costs), abs=1e-9)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(SMALL) - 1), st.sampled_from(CASE_TYPES), st.integers(0, 10**6), st.integers(0, 2))
def test_equals_brute_force(ti, kind, seed, ci):
    task, goal = SMALL[ti]
    if len(goal.poses) > 5:
        return
    g1 = state_graph(task, make_case(kind, goal.poses, random.Random(seed)))
    if g1.number_of_nodes() > 5:
        return
    assert ged(g1, goal.graph, COSTS[ci], cache=False).distance == pytest.approx(
        brute_force(g1, goal.graph, COSTS[ci]), abs=1e-9)


def test_networkx_misses_optimum():
    """A reproducer: networkx 3.x's search never tries to substitute the first node once its
    assignment bound prefers deleting it, so here it reports 9 where 3 is achievable."""
    task = LIB.get("pyramid")
    goal = task.goals[0]
    poses = {k: goal.poses[k] for k in ("base_left", "base_right", "cross")}
    poses["x0"] = Pose((0.5, 0.5, 0.015), tuple(quat_from_rpy(0, 0, 1.0)))
    g1 = state_graph(task, poses)
    res = ged(g1, goal.graph, GedCosts())
    assert res.distance == 3.0  # delete x0, insert top and its edge
    assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == 3.0
    assert brute_force(g1, goal.graph, GedCosts()) == 3.0
    nx_value = nx.graph_edit_distance(g1, goal.graph, **networkx_costs(GedCosts()))
    assert nx_value >= 3.0  # 9.0 with networkx 3.6


def _two(attr_a=(2, 1, 0, 2), attr_b=(2, 1, 0, 1), ori=2):
    g = nx.DiGraph()
    g.add_node("a", orientation=2, support="table")
    g.add_node("b", orientation=ori, support="table")
    g.add_edge("a", "b", attr=attr_a, kind="neighbor")
    g.add_edge("b", "a", attr=attr_b, kind="neighbor")
    return g


def test_hand_made_distances():
    c = GedCosts()
    for _t, goal in SMALL:
        assert ged(goal.graph, goal.graph, c).distance == 0.0
        empty = nx.DiGraph()
        n, e = goal.graph.number_of_nodes(), goal.graph.number_of_edges()
        res = ged(empty, goal.graph, c)
        assert res.distance == n * c.node_ins + e * c.edge_ins
        assert len(res.inserted) == n
        assert ged(goal.graph, empty, c).distance == n * c.node_del + e * c.edge_del
    g = _two()
    # b turned to stand: node substitution 1, both edges change one attribute entry (0.5 each)
    assert ged(g, _two(ori=1, attr_a=(1, 1, 0, 2)), c).distance == 1.5
    assert ged(g, _two(ori=1, attr_a=(1, 1, 0, 2)), GedCosts(edge_subst_mode="flat", edge_subst=0.3)).distance == 1.3
    # substitution dearer than delete + insert is never used
    far = _two(attr_a=(1, 2, 1, 0), attr_b=(3, 2, 3, 0))
    assert ged(g, far, GedCosts(edge_subst=5.0)).distance == 4.0
    # a lone extra node is deleted
    g3 = g.copy()
    g3.add_node("x", orientation=3, support="table")
    res = ged(g3, g, c)
    assert res.distance == 1.0 and res.mapping["x"] is None
    assert {"op": "delete_node", "current": "x", "cost": 1.0} in res.edit_path


def test_hint_and_budget_do_not_change_the_distance():
    task = LIB.get("horse")
    goal = task.goals[0]
    rng = random.Random(3)
    for kind in CASE_TYPES:
        g1 = state_graph(task, make_case(kind, goal.poses, rng))
        exact = ged(g1, goal.graph, cache=False)
        wrong_hint = dict(zip(g1.nodes, reversed(list(goal.graph.nodes)), strict=False))
        assert ged(g1, goal.graph, hint=wrong_hint, cache=False).distance == exact.distance
        assert ged(g1, prepare(goal.graph), hint=exact.mapping, cache=False).distance == exact.distance
        budget = ged(g1, goal.graph, max_expansions=1, cache=False)
        assert budget.distance >= exact.distance
        assert budget.exact or budget.distance >= exact.distance
        assert mapping_cost(g1, goal.graph, exact.mapping) == pytest.approx(exact.distance)


def test_large_tasks_are_consistent():
    """12 and 20 blocks: no networkx reference, but the mapping must cost the distance and
    a complete build must be at distance 0."""
    rng = random.Random(5)
    for name in ("wall-12", "stack-20"):
        task = LIB.get(name)
        goal = task.goals[0]
        assert ged(state_graph(task, transform(goal.poses, 0.7, (0.2, 0.5, 0))), goal.graph).distance == 0.0
        for kind in ("partial", "misplaced", "over-complete"):
            g1 = state_graph(task, make_case(kind, goal.poses, rng))
            res = ged(g1, goal.graph, cache=False)
            assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == pytest.approx(res.distance)


def _random_graph(rng: random.Random, n: int, p: float, prefix: str) -> nx.DiGraph:
    """A small random scene-like graph: labels and edge attributes from the scene vocabulary."""
    g = nx.DiGraph()
    for i in range(n):
        g.add_node(f"{prefix}{i}", orientation=rng.choice((1, 2, 3)), support=rng.choice(("table", "block")))
    names = list(g)
    for a in names:
        for b in names:
            if a != b and rng.random() < p:
                attr = rng.choice([(2, 1, 1, 0), (2, 2, 3, 0), (1, 1, 0, 2), (2, 1, 0, 1), (3, 2, 0, 2)])
                g.add_edge(a, b, attr=attr, kind="parent" if attr[2] else "neighbor")
    return g


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2), st.integers(1, 4), st.integers(1, 4))
def test_random_graphs_equal_brute_force(seed, ci, n1, n2):
    """Random dense labelled graphs (weak greedy incumbents, so the assignment-bound search runs)."""
    rng = random.Random(seed)
    g1, g2 = _random_graph(rng, n1, 0.5, "c"), _random_graph(rng, n2, 0.5, "g")
    res = ged(g1, g2, COSTS[ci], cache=False)
    assert res.exact
    ref = brute_force(g1, g2, COSTS[ci])
    assert res.distance == pytest.approx(ref, abs=1e-9)
    assert path_cost(g1, g2, res.mapping, COSTS[ci]) == pytest.approx(ref, abs=1e-9)


def test_assignment_search_on_loose_blocks():
    """Partly built 12-block wall with the rest loose in the band (the hard case): the search
    must finish, its mapping must cost the distance, and a hint must not change it."""
    task = LIB.get("wall-12")
    goal = task.goals[0]
    rng = random.Random(11)
    for _ in range(3):
        g1 = state_graph(task, make_case("partial+loose", goal.poses, rng))
        res = ged(g1, goal.graph, cache=False)
        assert res.exact
        assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == pytest.approx(res.distance)
        assert ged(g1, goal.graph, hint=res.mapping, cache=False).distance == pytest.approx(res.distance)


def _search_only(g1, g2, costs: GedCosts) -> float:
    """The branch and bound alone (no embedding fast path, no incumbent): an independent
    exact reference for graphs too large for brute force and networkx."""
    from subta.scene.ged import _DEL, _Solver

    s = _Solver(prepare(g1), prepare(g2), costs)
    s.best_phi, s.best_val = [_DEL] * s.g1.n, 0.0
    s._search()
    return s.const - s.best_val


ALL_GOALS = [(t, g) for t in LIB.all() for g in t.goals]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(ALL_GOALS) - 1), st.sampled_from(("partial", "misplaced", "over-complete", "random-drop")),
       st.integers(0, 10**6), st.integers(0, 2))
def test_fast_path_equals_search_on_every_task(ti, kind, seed, ci):
    """Every task (12 and 20 blocks included): the full kernel (embedding fast path, bound
    check, search) gives the distance of the plain branch and bound, and its mapping costs it."""
    task, goal = ALL_GOALS[ti]
    g1 = state_graph(task, transform(make_case(kind, goal.poses, random.Random(seed)), 0.3, (0.1, 0.4, 0.0)))
    res = ged(g1, prepare(goal.graph), COSTS[ci], cache=False)
    assert res.exact
    assert res.distance == pytest.approx(_search_only(g1, goal.graph, COSTS[ci]), abs=1e-9)
    assert path_cost(g1, goal.graph, res.mapping, COSTS[ci]) == pytest.approx(res.distance, abs=1e-9)
    assert sum(op["cost"] for op in res.edit_path) == pytest.approx(res.distance, abs=1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(ALL_GOALS) - 1), st.integers(0, 10**6), st.integers(0, 2))
def test_loose_states_equal_search(ti, seed, ci):
    """Partly built with the rest loose (pairs and chains of loose blocks: the Lagrangian tree
    bound runs) on every task: any number loose up to 5 blocks, up to 6 (12 blocks) or 4 (20) loose."""
    task, goal = ALL_GOALS[ti]
    rng = random.Random(seed)
    n = len(goal.poses)
    k = rng.randint(0, n) if n <= 5 else rng.randint(n - (6 if n <= 12 else 4), n)
    g1 = state_graph(task, with_loose_rest(goal.poses, rng, k))
    res = ged(g1, prepare(goal.graph), COSTS[ci], cache=False)
    assert res.exact
    assert res.distance == pytest.approx(_search_only(g1, goal.graph, COSTS[ci]), abs=1e-9)
    assert path_cost(g1, goal.graph, res.mapping, COSTS[ci]) == pytest.approx(res.distance, abs=1e-9)


def _random_forest(rng: random.Random, n: int, prefix: str) -> nx.DiGraph:
    """Loose blocks: small trees (pairs, chains) of neighbour relations, as in the pick-up band."""
    g = nx.DiGraph()
    for i in range(n):
        g.add_node(f"{prefix}{i}", orientation=rng.choice((1, 2, 2)), support=rng.choice(("table", "block")))
    names = list(g)
    for i in range(1, n):
        if rng.random() < 0.7:
            a, b = names[rng.randrange(i)], names[i]
            g.add_edge(a, b, attr=rng.choice([(2, 1, 0, 2), (2, 2, 0, 1), (2, 1, 2, 0)]), kind="neighbor")
            if rng.random() < 0.8:
                g.add_edge(b, a, attr=rng.choice([(2, 1, 0, 1), (2, 2, 0, 1), (2, 1, 0, 2)]), kind="neighbor")
    return g


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2), st.integers(2, 5), st.integers(0, len(SMALL) - 1))
def test_loose_forests_equal_brute_force(seed, ci, n1, gi):
    """Forests of loose pairs / chains against small goals and random graphs (tree bound)."""
    rng = random.Random(seed)
    g1 = _random_forest(rng, n1, "c")
    g2 = SMALL[gi][1].graph if rng.random() < 0.5 and len(SMALL[gi][1].poses) <= 5 else _random_graph(rng, 4, 0.4, "g")
    res = ged(g1, g2, COSTS[ci], cache=False)
    ref = brute_force(g1, g2, COSTS[ci])
    assert res.distance == pytest.approx(ref, abs=1e-9)
    assert _search_only(g1, g2, COSTS[ci]) == pytest.approx(ref, abs=1e-9)
    assert path_cost(g1, g2, res.mapping, COSTS[ci]) == pytest.approx(ref, abs=1e-9)


def test_result_is_built_lazily_and_cached_results_are_independent():
    task = LIB.get("horse")
    goal = task.goals[0]
    g1 = state_graph(task, make_case("misplaced", goal.poses, random.Random(2)))
    clear_cache()
    a = ged(g1, goal.graph)
    b = ged(g1, goal.graph)  # from the cache
    assert a.distance == b.distance and a.mapping == b.mapping and a.edit_path == b.edit_path
    a.edit_path.append({"op": "x", "cost": 0.0})
    a.mapping.clear()
    assert ged(g1, goal.graph).mapping == b.mapping and len(ged(g1, goal.graph).edit_path) == len(b.edit_path)
    assert set(b.inserted) == set(goal.graph.nodes) - {v for v in b.mapping.values() if v is not None}



def _copies(rng: random.Random, k: int, prefix: str) -> nx.DiGraph:
    """``k`` copies of one random labelled pair of blocks (the last copy added in reverse order, so
    its first node in the search order may be the other end), plus a lone block: isomorphic loose
    components, whose images the search takes in increasing order only."""
    labs = [(rng.choice((1, 2)), rng.choice(("table", "block"))) for _ in range(2)]
    fwd = rng.choice([(2, 1, 0, 2), (2, 2, 0, 1), (2, 1, 2, 0)])
    back = rng.choice([None, (2, 1, 0, 1), (2, 2, 0, 2)])
    g = nx.DiGraph()
    for c in range(k):
        names = [f"{prefix}{c}_{i}" for i in range(2)]
        idx = (1, 0) if c == k - 1 else (0, 1)
        for i in idx:
            g.add_node(names[i], orientation=labs[i][0], support=labs[i][1])
        g.add_edge(names[0], names[1], attr=fwd, kind="neighbor")
        if back is not None:
            g.add_edge(names[1], names[0], attr=back, kind="neighbor")
    g.add_node(f"{prefix}lone", orientation=2, support="table")
    return g


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2), st.integers(0, len(SMALL) - 1))
def test_isomorphic_components_equal_brute_force(seed, ci, gi):
    """Symmetry breaking between isomorphic components keeps the distance exact."""
    from subta.scene.ged import _component_symmetry

    rng = random.Random(seed)
    g1 = _copies(rng, 3, "c")
    p1 = prepare(g1)
    sym = _component_symmetry(p1)
    assert p1.names.index("c0_0") in sym.values()  # the second copy is tied to the first
    g2 = SMALL[gi][1].graph if rng.random() < 0.5 and len(SMALL[gi][1].poses) <= 5 else _random_graph(rng, 4, 0.5, "g")
    res = ged(g1, g2, COSTS[ci], cache=False)
    ref = brute_force(g1, g2, COSTS[ci])
    assert res.distance == pytest.approx(ref, abs=1e-9)
    assert _search_only(g1, g2, COSTS[ci]) == pytest.approx(ref, abs=1e-9)
    assert path_cost(g1, g2, res.mapping, COSTS[ci]) == pytest.approx(ref, abs=1e-9)


def test_symmetry_ties_only_root_isomorphic_components():
    """Two copies of a directed pair are tied first node to first node; the same pair added the
    other way round (its first node plays the other end's role) and a pair with another label
    are not tied to them."""
    from subta.scene.ged import _component_symmetry

    g = nx.DiGraph()

    def pair(a, b, lab_b="table"):
        g.add_node(a, orientation=2, support="table")
        g.add_node(b, orientation=2, support=lab_b)
        g.add_edge(a, b, attr=(2, 1, 0, 2), kind="neighbor")
        g.add_edge(b, a, attr=(2, 1, 0, 1), kind="neighbor")

    pair("a0", "a1")
    pair("b0", "b1")
    g.add_node("c1", orientation=2, support="table")  # c1 first: the search starts that pair at c1
    pair("c0", "c1")
    pair("d0", "d1", lab_b="block")
    p = prepare(g)
    order = p.structure()[0]
    firsts = {p.names[u] for u in order[::2]}
    assert firsts == {"a0", "b0", "c1", "d0"}
    sym = {p.names[k]: p.names[v] for k, v in _component_symmetry(p).items()}
    assert sym == {"b0": "a0"}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2), st.integers(2, 5), st.integers(2, 4), st.sampled_from((1, 3, 10)))
def test_small_enumeration_budget_falls_back_exactly(seed, ci, n1, n2, visits):
    """The plain enumeration for small graphs hands over to the assignment-bound search when it
    runs past its budget; the distance stays the brute-force one either way."""
    import subta.scene.ged as kernel

    rng = random.Random(seed)
    g1, g2 = _random_graph(rng, n1, 0.5, "c"), _random_graph(rng, n2, 0.5, "g")
    ref = brute_force(g1, g2, COSTS[ci])
    old = kernel._SMALL_VISITS
    try:
        kernel._SMALL_VISITS = visits
        res = ged(g1, g2, COSTS[ci], cache=False)
    finally:
        kernel._SMALL_VISITS = old
    assert res.exact
    assert res.distance == pytest.approx(ref, abs=1e-9)
    assert path_cost(g1, g2, res.mapping, COSTS[ci]) == pytest.approx(ref, abs=1e-9)


def test_savings_quantum():
    """Bounds are rounded down to the savings' quantum: the largest q of which every node and
    edge saving is a multiple (0 when there is none with a small denominator: no rounding)."""
    from subta.scene.ged import _quantum, _tables

    assert _quantum([2.0, 1.0, 1.5, 0.0, -1.0]) == 0.5
    assert _quantum([0.7, 1.3, 2.0]) == pytest.approx(0.1)
    assert _quantum([2.0, math.pi]) == 0.0
    assert _quantum([]) == 0.0
    ged(LIB.get("wall-12").goals[0].graph, LIB.get("wall-12").goals[0].graph)  # registers the attributes
    assert _tables(GedCosts()).quantum == 0.5


QUANTUM_COSTS = [GedCosts(edge_subst=0.25, node_subst_support=0.75),  # quantum 0.25
                 GedCosts(edge_subst=1 / math.e, node_ins=math.sqrt(2), edge_del=0.3)]  # no quantum


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 1), st.integers(2, 5), st.integers(2, 4))
def test_rounded_bounds_equal_brute_force(seed, ci, n1, n2):
    """Random graphs under costs with a quantum of 0.25 and with none: the rounded bounds keep
    the distance exact."""
    rng = random.Random(seed)
    g1, g2 = _random_graph(rng, n1, 0.5, "c"), _random_graph(rng, n2, 0.5, "g")
    ref = brute_force(g1, g2, QUANTUM_COSTS[ci])
    res = ged(g1, g2, QUANTUM_COSTS[ci], cache=False)
    assert res.distance == pytest.approx(ref, abs=1e-9)
    assert _search_only(g1, g2, QUANTUM_COSTS[ci]) == pytest.approx(ref, abs=1e-9)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(ALL_GOALS) - 1), st.sampled_from(("partial+loose", "misplaced", "random-drop")),
       st.integers(0, 10**6), st.integers(0, 2))
def test_greedy_abandonment_keeps_the_incumbent(ti, kind, seed, ci):
    """The greedy incumbent abandons passes that cannot beat the best one so far: it must keep
    exactly the mapping of running every pass to the end (the kept incumbent is returned when
    it is optimal, so this is what keeps the planner's mappings)."""
    from subta.scene.ged import _FREE, _Solver

    task, goal = ALL_GOALS[ti]
    g1 = state_graph(task, make_case(kind, goal.poses, random.Random(seed)))
    s = _Solver(prepare(g1), prepare(goal.graph), COSTS[ci])
    order, ns, _anchor = s.g1.structure()
    nodes = order[:ns]
    phi, used = [_FREE] * s.g1.n, [False] * s.g2.n
    s._greedy_components(phi, used, nodes)
    ref_phi, ref_used = [_FREE] * s.g1.n, [False] * s.g2.n
    for comp in s._split_components(nodes):  # the plain version: every pass to the end
        lab = s.g1.l[comp[0]]
        roots = [v for v in range(s.g2.n) if not ref_used[v] and s.g2.l[v] == lab] or \
            [v for v in range(s.g2.n) if not ref_used[v]]
        best, best_val = None, -1.0
        for root in roots:
            ph, us = list(ref_phi), list(ref_used)
            s._greedy_run(ph, us, comp, root)
            val = s._value(ph)
            if val > best_val + 1e-9:
                best, best_val = (ph, us), val
        if best is None:
            for u in comp:
                ref_phi[u] = -2
        else:
            ref_phi[:], ref_used[:] = best
    assert phi == ref_phi and used == ref_used


BIG_GOALS = [(t, g) for t, g in ALL_GOALS if len(g.poses) > 7]


@pytest.mark.parametrize("budgets", [(1, 80), (1, 1), (24, 80)])
def test_proof_search_keeps_the_search_result(budgets):
    """Nearly embedded structures first get a proof search with another branching order (and a
    threshold for the search): the distance and the mapping must be exactly the search's alone.
    Small budgets force every outcome (proof, beaten incumbent, budget run out); every task over
    7 blocks, turned / moved blocks and random subsets, all three cost settings."""
    import subta.scene.ged as kernel

    rng = random.Random(7)
    seen = {"proved": 0, "threshold": 0}
    # the Python search's own property: without the C path's enumeration, which runs before it
    was = kernel.fast_path()
    kernel.fast_path(False)
    try:
        _proof_search_cases(kernel, rng, budgets, seen)
    finally:
        kernel.fast_path(was)
    assert seen["proved"] + seen["threshold"] >= 1
    if budgets == (1, 80):
        assert seen["proved"] >= 1 and seen["threshold"] >= 1


def _proof_search_cases(kernel, rng, budgets, seen) -> None:
    for k in range(90):
        task, goal = BIG_GOALS[k % len(BIG_GOALS)]
        kind = ("misplaced", "random-drop")[k % 2]
        costs = COSTS[k % 3]
        g1 = state_graph(task, make_case(kind, goal.poses, rng))
        old = kernel._PROOF_FIRST, kernel._PROOF_NODES
        try:
            kernel._PROOF_FIRST, kernel._PROOF_NODES = budgets
            s = kernel._Solver(prepare(g1), prepare(goal.graph), costs)
            dist, phi = s.solve(None)
        finally:
            kernel._PROOF_FIRST, kernel._PROOF_NODES = old
        seen["proved"] += s.proved
        seen["threshold"] += s.threshold > -math.inf
        plain = kernel._Solver(prepare(g1), prepare(goal.graph), costs)
        plain._search_or_prove = plain._search  # the search alone
        pdist, pphi = plain.solve(None)
        assert dist == pytest.approx(pdist, abs=1e-9) and phi == pphi


def test_proof_search_runs_and_proves():
    """The proof search runs on the 20-block misplaced states and proves some incumbents."""
    import subta.scene.ged as kernel

    task = LIB.get("stack-20")
    goal = task.goals[0]
    rng = random.Random(0)
    outcomes = {"proved": 0, "tried": 0}
    orig = kernel._Solver._search_or_prove

    def spy(self):
        outcomes["tried"] += self._proof_order() is not None
        orig(self)
        outcomes["proved"] += self.proved
    kernel._Solver._search_or_prove = spy
    was = kernel.fast_path()
    kernel.fast_path(False)  # the Python search's own steps (with the C path most of these end in its enumeration)
    try:
        for _ in range(30):
            g1 = state_graph(task, make_case("misplaced", goal.poses, rng))
            res = ged(g1, goal.graph, cache=False)
            assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == pytest.approx(res.distance)
    finally:
        kernel._Solver._search_or_prove = orig
        kernel.fast_path(was)
    assert outcomes["tried"] >= 3 and outcomes["proved"] >= 1


def test_star_values_equal_the_hungarian():
    """Star values (best matching of two neighbour-bundle multisets), filled shape by shape by
    enumerating the injective maps, equal the Hungarian's maximum."""
    import numpy as np

    from subta.scene.ged import _STAR_KEYS, _attr_id, _bundle_id, _hungarian_max, _star_id, _tables

    rng = random.Random(3)
    attrs = [(2, 1, 0, 2), (2, 1, 0, 1), (2, 2, 2, 0), (2, 2, 3, 0), (1, 2, 0, 2), (2, 2, 0, 1)]
    ids = [_attr_id(a) + 1 for a in attrs]
    for costs in COSTS:
        t = _tables(costs)
        stars = [_star_id(tuple(sorted(_bundle_id((rng.choice([0] + ids), rng.choice(ids)))
                                       for _ in range(rng.randint(1, 6))))) for _ in range(60)]
        ri = np.asarray([rng.choice(stars) for _ in range(200)])
        cj = np.asarray([rng.choice(stars) for _ in range(200)])
        t.star_matrix()[ri, cj] = np.nan
        t.star_fill(ri, cj)
        for i, j in zip(ri.tolist(), cj.tolist(), strict=True):
            x, y = _STAR_KEYS[i], _STAR_KEYS[j]
            w = [[t.bundle_sav(a, b) for b in y] for a in x]
            if len(x) > len(y):
                w = [list(col) for col in zip(*w, strict=True)]
            assert t.stars[i, j] == pytest.approx(_hungarian_max(w)[0], abs=1e-12)
