"""The GED kernel's pair bound and local improvement (subta.scene.ged, session 23).

The pair bound is only used to stop early: if it is ever below the optimum the kernel
returns a wrong distance. So it is checked against brute force and the kernel's exact
search (itself checked against networkx in test_ged.py) on scene states of every task and
on random graphs, under three cost settings.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import networkx as nx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from subta.scene import ged as kernel
from subta.scene.ged import GedCosts, _max_matching, _Solver, ged, prepare
from subta.scene.graph import scene_graph
from subta.tasks.library import GOAL_GRAPH_PARAMS, TaskLibrary

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ged import COSTS, _random_forest, _random_graph, _search_only, brute_force, path_cost  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins"))
from subta_planning.states import CASE_TYPES, make_case, with_loose_rest  # noqa: E402

LIB = TaskLibrary()
ALL_GOALS = [(t, g) for t in LIB.all() for g in t.goals]


def _lower_bound(g1, g2, costs) -> float:
    s = _Solver(prepare(g1), prepare(g2), costs)
    return s.const - s.pair_bound()


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 14), st.floats(0.05, 0.7))
def test_matching_programme_equals_networkx(seed, n, p):
    rng = random.Random(seed)
    g = nx.gnp_random_graph(n, p, seed=seed)
    gain: dict[int, dict[int, float]] = {}
    for u, v in g.edges:
        w = rng.choice((0.5, 1.0, 1.5, 2.0, 3.5))
        g.edges[u, v]["weight"] = w
        gain.setdefault(u, {})[v] = w
        gain.setdefault(v, {})[u] = w
    ref = sum(g.edges[e]["weight"] for e in nx.max_weight_matching(g))
    assert _max_matching(gain, 10**6) == pytest.approx(ref, abs=1e-9)


def test_matching_programme_gives_up_on_dense_graphs():
    g = nx.complete_graph(16)
    gain = {u: {v: 1.0 for v in g[u]} for u in g}
    assert _max_matching(gain, 64) is None
    assert _max_matching(gain, 10**6) == pytest.approx(8.0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2), st.integers(1, 4), st.integers(1, 4), st.booleans())
def test_pair_bound_is_below_brute_force(seed, ci, n1, n2, forest):
    rng = random.Random(seed)
    g1 = _random_forest(rng, n1, "c") if forest else _random_graph(rng, n1, 0.5, "c")
    g2 = _random_graph(rng, n2, 0.4, "g")
    assert _lower_bound(g1, g2, COSTS[ci]) <= brute_force(g1, g2, COSTS[ci]) + 1e-9


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(ALL_GOALS) - 1), st.sampled_from(CASE_TYPES), st.integers(0, 10**6), st.integers(0, 2))
def test_pair_bound_is_below_the_distance_on_every_task(ti, kind, seed, ci):
    """Scene states of every task: the bound never exceeds the exact distance (the kernel's, or
    for 12 and 20 blocks with many loose ones, the plain branch and bound's where it is quick)."""
    task, goal = ALL_GOALS[ti]
    rng = random.Random(seed)
    poses = make_case(kind, goal.poses, rng)
    if kind == "partial+loose" and len(goal.poses) > 5:
        poses = with_loose_rest(goal.poses, rng, len(goal.poses) - rng.randint(0, 4))
    g1 = scene_graph(poses, task.size_m, GOAL_GRAPH_PARAMS)
    exact = ged(g1, prepare(goal.graph), COSTS[ci], cache=False)
    assert exact.exact
    assert _lower_bound(g1, goal.graph, COSTS[ci]) <= exact.distance + 1e-9



def _stack20_loose_band_states():
    """bench_ged.py's stack-20 partial+loose states (seed 0, drawn as a full run draws them):
    (the goal variant, its prepared graph, the 20 current graphs)."""
    task = LIB.get("stack-20")
    goal = task.goals[0]
    rng = random.Random(0)
    states = []
    for kind in CASE_TYPES:
        for _ in range(20):
            poses = make_case(kind, goal.poses, rng)
            if kind == "partial+loose":
                states.append(scene_graph(poses, task.size_m, GOAL_GRAPH_PARAMS))
    return goal, prepare(goal.graph), states

def test_pair_bound_proves_loose_band_states_the_search_could_not():
    """bench_ged.py's stack-20 partial+loose states (seed 0): on several of them the search
    alone stops at 500 expansions unproven; with the local improvement and the pair bound the
    kernel proves its answer, and the answer costs what it says. (A budget-stopped search's
    answer can depend on the order labels and attributes were first seen in the process, so
    the counts below leave a margin.)"""
    goal, p2, states = _stack20_loose_band_states()
    proved_now = proved_before = spent_now = spent_before = 0
    for g1 in states:
        res = ged(g1, p2, cache=False, max_expansions=500)
        assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == pytest.approx(res.distance)
        proved_now += res.exact
        spent_now += res.expanded
        kernel.pair_steps(False)
        try:
            old = ged(g1, p2, cache=False, max_expansions=500)
        finally:
            kernel.pair_steps(True)
        proved_before += old.exact
        spent_before += old.expanded
        assert res.distance <= old.distance + 1e-9  # the incumbent only gets better
    assert proved_now >= proved_before + 2
    assert spent_now < spent_before


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(0, 2))
def test_proved_answers_equal_the_plain_search(seed, ci):
    """wall-12 with up to 7 loose blocks: the answer, proved by the pair bound or not, is the
    plain branch and bound's distance, on both kernel paths."""
    task = LIB.get("wall-12")
    goal = task.goals[0]
    rng = random.Random(seed)
    g1 = scene_graph(with_loose_rest(goal.poses, rng, rng.randint(5, 12)), task.size_m, GOAL_GRAPH_PARAMS)
    ref = _search_only(g1, goal.graph, COSTS[ci])
    for fast in (True, False):
        kernel.fast_path(fast)
        try:
            res = ged(g1, prepare(goal.graph), COSTS[ci], cache=False)
        finally:
            kernel.fast_path(True)
        assert res.exact
        assert res.distance == pytest.approx(ref, abs=1e-9)


@pytest.mark.skipif(kernel._C_BUILT is None, reason="the C extension is not built")
@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 30), st.floats(0.05, 0.6), st.sampled_from((8, 64, 4096)))
def test_matching_programme_in_c_equals_python(seed, n, p, max_states):
    """The C port gives the same figure, and gives up (None) on the same graphs."""
    rng = random.Random(seed)
    g = nx.gnp_random_graph(n, p, seed=seed)
    edges = [(u, v, rng.choice((0.25, 0.5, 1.0, 1.5, 3.5))) for u, v in g.edges]
    gain: dict[int, dict[int, float]] = {}
    for u, v, w in edges:
        gain.setdefault(u, {})[v] = w
        gain.setdefault(v, {})[u] = w
    ref = _max_matching(gain, max_states)
    try:
        got = kernel._C_BUILT.max_matching(edges, max_states)
    except OverflowError:  # a step past the C table: pair_bound runs the Python programme then
        assert n > 12
        return
    assert got == ref


@pytest.mark.skipif(kernel._C_BUILT is None, reason="the C extension is not built")
def test_pair_bound_is_the_same_on_both_paths():
    """Dense and sparse current graphs: the same bound with and without the C path (where the C
    table overflows, the Python programme runs)."""
    rng = random.Random(3)
    for n1 in (6, 12, 30):
        for p in (0.1, 0.5, 0.9):
            g1, g2 = _random_graph(rng, n1, p, "c"), _random_graph(rng, 20, 0.2, "g")
            vals = []
            for fast in (True, False):
                kernel.fast_path(fast)
                try:
                    vals.append(_Solver(prepare(g1), prepare(g2), GedCosts()).pair_bound())
                finally:
                    kernel.fast_path(True)
            assert vals[0] == vals[1]


def test_enumeration_visits_changes_speed_not_exactness():
    """``ged(enumeration_visits=...)``: without a search budget the distance stays exact whatever the
    enumeration's visits (wall-12 states with loose blocks, against the plain branch and bound);
    with a budget every answer costs what it says and is never below a proved optimum; a
    negative or boolean value is refused."""
    task = LIB.get("wall-12")
    goal = task.goals[0]
    p2 = prepare(goal.graph)
    rng = random.Random(5)
    for _ in range(4):
        g1 = scene_graph(with_loose_rest(goal.poses, rng, rng.randint(5, 9)), task.size_m, GOAL_GRAPH_PARAMS)
        ref = _search_only(g1, goal.graph, GedCosts())
        for visits in (0, 1, 500, None):
            res = ged(g1, p2, cache=False, enumeration_visits=visits)
            assert res.exact and res.distance == pytest.approx(ref, abs=1e-9)
    task = LIB.get("stack-20")
    goal = task.goals[0]
    p2 = prepare(goal.graph)
    rng = random.Random(1)
    stopped = 0
    for _ in range(6):
        g1 = scene_graph(with_loose_rest(goal.poses, rng, rng.randint(0, 6)), task.size_m, GOAL_GRAPH_PARAMS)
        full = ged(g1, p2, cache=False, max_expansions=500)
        for visits in (0, 2000):
            res = ged(g1, p2, cache=False, max_expansions=20, enumeration_visits=visits)
            assert path_cost(g1, goal.graph, res.mapping, GedCosts()) == pytest.approx(res.distance)
            if full.exact:
                assert res.distance >= full.distance - 1e-9
            stopped += not res.exact
    assert stopped > 0  # the small budgets did stop some searches: the checks above saw budget-stopped answers
    for bad in (-1, True):
        with pytest.raises(ValueError, match="enumeration_visits"):
            ged(g1, p2, cache=False, enumeration_visits=bad)


def test_pair_moves_and_polish_better_budget_stopped_answers(monkeypatch):
    """The local improvement's pair moves (two linked blocks moved together onto two linked goal
    nodes) and its second round after a budget-stopped search (``_POLISH``): on bench_ged.py's
    stack-20 partial+loose states (seed 0) under a 500-expansion budget, no answer is worse than
    without them, several are better, one more is proved optimal, and every answer costs what it
    says."""
    goal, p2, states = _stack20_loose_band_states()
    now = [ged(g1, p2, cache=False, max_expansions=500) for g1 in states]
    with monkeypatch.context() as m:
        m.setattr(_Solver, "_pair_moves", lambda self, *a: 0.0)
        m.setattr(kernel, "_POLISH", False)
        before = [ged(g1, p2, cache=False, max_expansions=500) for g1 in states]
    better = 0
    for g1, a, b in zip(states, now, before, strict=True):
        assert path_cost(g1, goal.graph, a.mapping, GedCosts()) == pytest.approx(a.distance)
        assert a.distance <= b.distance + 1e-9
        if b.exact:
            assert a.exact and a.distance == pytest.approx(b.distance)
        better += a.distance < b.distance - 1e-9
    assert better >= 3
    assert sum(r.exact for r in now) >= sum(r.exact for r in before) + 1
