"""The GED kernel's C path (subta/scene/_gedfast.c) against its pure-Python solver.

The C path is an exact port of the Python solver's steps for the graphs it takes, so a call
on a graph of up to 7 connected blocks (every study task's) must give the same distance, the
same mapping (every tie broken the same way), the same edit path and the same count of visited
search nodes with it on and off. These tests hold that on random partial, misplaced,
over-complete, loose and dropped states of every task, for three cost settings, with and without
a hint, from networkx graphs and from prepared ones. On larger graphs the C path runs the plain
enumeration before the search (_ENUM_VISITS): the same distance, maybe another optimal mapping.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import networkx as nx
import pytest

import subta.scene.ged as kernel
from subta.scene.ged import GedCosts, clear_cache, ged, mapping_cost, prepare
from subta.scene.graph import scene_graph
from subta.tasks.library import GOAL_GRAPH_PARAMS, TaskLibrary

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins"))
from subta_planning.states import CASE_TYPES, make_case  # noqa: E402

pytestmark = pytest.mark.skipif(not kernel.fast_path(), reason="the C extension subta.scene._gedfast is not built here")

LIB = TaskLibrary()
COSTS = [GedCosts(), GedCosts(edge_subst_mode="flat", edge_subst=1.5, node_subst_support=0.5),
         GedCosts(node_ins=2.0, node_del=0.5, edge_ins=0.7, edge_del=1.3, edge_subst=0.2, node_subst_orientation=3.0)]


def _both(current, goal, costs, **kw):
    """(pure Python result, C path result) of one call; the result cache is cleared before each."""
    out = []
    for fast in (False, True):
        kernel.fast_path(fast)
        clear_cache()
        try:
            out.append(ged(current, goal, costs, **kw))
        finally:
            kernel.fast_path(True)
    return out


def _same(a, b) -> bool:
    return (a.distance, a.mapping, a.edit_path, a.inserted, a.exact, a.expanded) == (
        b.distance, b.mapping, b.edit_path, b.inserted, b.exact, b.expanded)


def _cases(task, goal, n: int, seed: int):
    rng = random.Random(seed)
    for kind in CASE_TYPES:
        for _ in range(n):
            yield kind, scene_graph(make_case(kind, goal.poses, rng), task.size_m, GOAL_GRAPH_PARAMS)


@pytest.mark.parametrize("costs", COSTS, ids=["default", "flat", "uneven"])
def test_the_c_path_gives_the_python_solvers_answer_on_every_task(costs):
    taken = total = 0
    for task in LIB.all():
        for goal in task.goals:
            small = len(goal.poses) <= 6
            prepared = prepare(goal.graph)
            for kind, g1 in _cases(task, goal, 12 if small else 3, seed=len(goal.poses)):
                budget = None if small else 20000
                a, b = _both(g1, prepared, costs, cache=False, max_expansions=budget)
                # from a prepared current graph, with the result cache on (the planner's call)
                a2, b2 = _both(prepare(g1), prepared, costs, max_expansions=budget)
                if prepare(g1).structure()[1] <= kernel._SMALL_NODES:
                    # the Python solver ends in its embedding or its plain enumeration: the port's answer
                    assert _same(a, b), (task.name, goal.name, kind, a, b)
                    assert _same(a2, b2), (task.name, goal.name, kind, a2, b2)
                else:
                    # more connected blocks: the C path also enumerates them first (_ENUM_VISITS), so it
                    # can meet another of the optimal mappings; the distance is the same where both are exact
                    for x, y in ((a, b), (a2, b2)):
                        if x.exact and y.exact:
                            assert x.distance == y.distance, (task.name, goal.name, kind, x, y)
                        elif y.exact:
                            assert y.distance <= x.distance + 1e-9, (task.name, goal.name, kind, x, y)
                        assert mapping_cost(g1, goal.graph, y.mapping, costs) == pytest.approx(y.distance)
                total += 1
                taken += kernel._C.solve_nx(g1._node, g1._adj, kernel._LABELS, kernel._ATTRS,
                                            *kernel._c_args(prepared, costs)) is not None
    # the point of the port: it takes nearly every call (not the large unembedded ones)
    assert taken >= 0.8 * total, (taken, total)


def test_the_c_path_follows_a_hint_as_the_python_solver_does():
    """With a hint (the previous call's mapping, also a wrong or partial one) the incumbent and so
    the mapping can depend on it: both paths must still agree."""
    rng = random.Random(7)
    for name in ("horse", "bridge", "pyramid", "tuningfork-ly"):
        task = LIB.get(name)
        goal = task.goals[0]
        prepared = prepare(goal.graph)
        nodes2 = list(goal.graph)
        for kind, g1 in _cases(task, goal, 8, seed=3):
            names1 = list(g1)
            hints = [ged(g1, prepared).mapping,  # the optimum itself
                     {u: rng.choice([*nodes2, None]) for u in names1},  # anything, clashes included
                     {u: rng.choice(nodes2) for u in names1[: len(names1) // 2]},  # a part
                     {"not-a-block": nodes2[0]}, {u: "not-a-goal-node" for u in names1}]
            for hint in hints:
                a, b = _both(prepare(g1), prepared, GedCosts(), hint=hint)
                assert _same(a, b), (name, kind, hint, a, b)


def test_graphs_the_c_path_does_not_take_go_to_the_python_solver():
    goal = LIB.get("horse").goals[0]
    prepared = prepare(goal.graph)
    args = kernel._c_args(prepared, GedCosts())
    # a label no graph has had yet: not registered, so the C path leaves it to Python, which registers it
    g = nx.DiGraph()
    g.add_node("a", orientation=7, support="moon")
    assert kernel._C.solve_nx(g._node, g._adj, kernel._LABELS, kernel._ATTRS, *args) is None
    a, b = _both(g, prepared, GedCosts(), cache=False)
    assert _same(a, b) and a.distance == pytest.approx(1.0 + len(goal.graph) + goal.graph.number_of_edges())
    # a self-loop is still the Python path's error
    g = nx.DiGraph()
    g.add_node("a", orientation=1, support="table")
    g.add_edge("a", "a", attr=(0, 0, 0, 0))
    with pytest.raises(ValueError, match="self-loops"):
        ged(g, prepared, cache=False)
    # a node without its fields: the Python path's KeyError, not a crash
    g = nx.DiGraph()
    g.add_node("a")
    with pytest.raises(KeyError):
        ged(g, prepared, cache=False)


def test_a_result_from_the_c_path_keeps_the_graph_as_it_was():
    """The mapping and edit path of a C-path result are built later, from what the call took, so a
    graph changed after the call does not change them."""
    task = LIB.get("horse")
    goal = task.goals[0]
    rng = random.Random(2)
    g1 = scene_graph(make_case("misplaced", goal.poses, rng), task.size_m, GOAL_GRAPH_PARAMS)
    ref = ged(g1.copy(), goal.graph, cache=False)
    kernel.fast_path(False)
    try:
        want = ged(g1.copy(), goal.graph, cache=False)
    finally:
        kernel.fast_path(True)
    res = ged(g1, goal.graph, cache=False)
    g1.remove_node(next(iter(g1)))
    assert (res.mapping, res.edit_path) == (want.mapping, want.edit_path) == (ref.mapping, ref.edit_path)
    assert sum(op["cost"] for op in res.edit_path) == pytest.approx(res.distance)


def test_fast_path_turns_the_c_path_off_and_on():
    assert kernel.fast_path() is True
    try:
        assert kernel.fast_path(False) is False
        assert kernel._C is None
    finally:
        assert kernel.fast_path(True) is True


def test_node_names_that_are_equal_but_not_the_same_object_are_one_node():
    """The C path finds a neighbour's index by identity first; a graph whose edges name a node by an
    equal but other object (a string built at run time) must still read as the same graph."""
    task = LIB.get("horse")
    goal = task.goals[0]
    rng = random.Random(5)
    g0 = scene_graph(make_case("misplaced", goal.poses, rng), task.size_m, GOAL_GRAPH_PARAMS)
    g = nx.DiGraph()
    for n, d in g0.nodes(data=True):
        g.add_node(n, **d)
    for a, b, d in g0.edges(data=True):
        g.add_edge("".join(list(a)), "".join(list(b)), **d)  # equal names, new string objects
    some = next(iter(g.edges))
    assert some[0] is not next(n for n in g.nodes if n == some[0]) or some[1] is not next(n for n in g.nodes if n == some[1])
    a, b = _both(g, prepare(goal.graph), GedCosts(), cache=False)
    assert _same(a, b)
    assert a.distance == ged(g0, goal.graph, cache=False).distance
