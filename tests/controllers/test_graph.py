"""Graph conventions, Assumption 1 and Lemma 1."""
import numpy as np
import pytest

from controllers import paper as pp
from controllers.errors import GraphError
from controllers.graph import ContainmentGraph


def test_paper_graph_partition(graph):
    L = graph.laplacian
    assert graph.names == ("1", "2", "3", "4", "5", "6", "7", "8")
    np.testing.assert_allclose(L.sum(axis=1), 0.0)
    np.testing.assert_allclose(L[6:], 0.0)  # eq. (2): leaders' rows are zero
    np.testing.assert_allclose(graph.L1, graph.L1.T)
    assert graph.lambda_min_L1 > 0
    # 7 -> 1: follower 1 receives from 7, i.e. a_{1,7} = 1
    assert graph.adjacency[graph.index("1"), graph.index("7")] == 1.0
    assert graph.adjacency[graph.index("7"), graph.index("1")] == 0.0
    assert graph.in_neighbors("1") == [("2", 1.0), ("6", 1.0), ("7", 1.0)]
    assert graph.in_neighbors("7") == []


def test_lemma1_hull_weights(graph):
    H = graph.hull_weights
    assert H.shape == (6, 2)
    assert np.all(H >= 0)
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-12)
    # the paper graph is deliberately asymmetric: all weights distinct (indexing mistakes show)
    assert len(np.unique(np.round(H.ravel(), 10))) == H.size
    np.testing.assert_allclose(H, -np.linalg.solve(graph.L1, graph.L2))


def test_missing_reverse_edge_message():
    with pytest.raises(GraphError) as ei:
        ContainmentGraph(["1", "2", "3"], ["4"], [("1", "2"), ("2", "1"), ("2", "3"), ("4", "1")])
    assert ("follower edge 2 -> 3 has no reverse edge 3 -> 2; Assumption 1 needs the followers' "
            "subgraph undirected") in ei.value.problems


def test_unreachable_follower_message():
    with pytest.raises(GraphError) as ei:
        ContainmentGraph(["1", "2", "3"], ["4"], [("1", "2"), ("2", "1"), ("4", "1")])
    probs = ei.value.problems
    assert len(probs) == 1 and probs[0].startswith("follower 3 is reached by no leader")


def test_leader_with_in_neighbour_message():
    with pytest.raises(GraphError) as ei:
        ContainmentGraph(["1"], ["2"], [("2", "1"), ("1", "2")])
    assert any(p.startswith("leader 2 has in-neighbour 1") for p in ei.value.problems)


def test_all_problems_collected():
    with pytest.raises(GraphError) as ei:
        ContainmentGraph(["1", "2", "1"], ["9"], [("1", "1"), ("x", "2"), ("2", "9"), ("9", "1"), ("9", "1")])
    probs = ei.value.problems
    text = "\n".join(probs)
    assert "given twice" in text and "self loop" in text and "unknown agent 'x'" in text
    assert "leader 9 has in-neighbour 2" in text
    assert len(probs) >= 5
    assert str(len(probs)) in str(ei.value)


def test_check_false_and_weights():
    g = ContainmentGraph(["1", "2"], ["3"], [("1", "2", 2.0), ("2", "1", 2.0), ("3", "1")], check=True)
    np.testing.assert_allclose(g.L1, [[3.0, -2.0], [-2.0, 2.0]])
    bad = ContainmentGraph(["1", "2"], ["3"], [("1", "2")], check=False)
    assert len(bad.problems()) == 3  # missing reverse edge + followers 1 and 2 unreachable
    asym = ContainmentGraph(["1", "2"], ["3"], [("1", "2", 2.0), ("2", "1"), ("3", "1")], check=False)
    assert any("differ" in p for p in asym.problems())
