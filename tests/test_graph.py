"""Graph helpers: Laplacian, components, algebraic connectivity."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etdac.model.graph import algebraic_connectivity, component_edges, components, laplacian

PAPER_AFTER_6S = [(0, 1), (1, 2), (2, 3), (0, 3), (4, 5), (5, 6), (6, 7), (4, 7)]
PAPER_BEFORE_6S = PAPER_AFTER_6S + [(1, 6), (3, 4)]


def path(n):
    return [(i, i + 1) for i in range(n - 1)]


def ring(n):
    return [(i, (i + 1) % n) for i in range(n)]


def complete(n):
    return list(itertools.combinations(range(n), 2))


def test_laplacian_entries():
    lap = laplacian(4, [(0, 1), (2, 1), (3, 2)])
    expected = np.array([[1, -1, 0, 0], [-1, 2, -1, 0], [0, -1, 2, -1], [0, 0, -1, 1]], dtype=float)
    np.testing.assert_array_equal(lap, expected)


@pytest.mark.parametrize("n", range(2, 11))
def test_lambda2_of_path(n):
    assert algebraic_connectivity(n, path(n)) == pytest.approx(2 * (1 - np.cos(np.pi / n)), abs=1e-12)


@pytest.mark.parametrize("n", range(3, 11))
def test_lambda2_of_ring(n):
    assert algebraic_connectivity(n, ring(n)) == pytest.approx(2 * (1 - np.cos(2 * np.pi / n)), abs=1e-12)


@pytest.mark.parametrize("n", [201, 250, 600])
def test_lambda2_of_large_ring_and_path_sparse_solver(n):
    """Above DENSE_MAX agents the sparse shift-invert solver gives the closed forms too."""
    assert algebraic_connectivity(n, ring(n)) == pytest.approx(2 * (1 - np.cos(2 * np.pi / n)), rel=1e-9)
    assert algebraic_connectivity(n, path(n)) == pytest.approx(2 * (1 - np.cos(np.pi / n)), rel=1e-9)


@pytest.mark.parametrize("n", range(2, 11))
def test_lambda2_of_complete_graph(n):
    assert algebraic_connectivity(n, complete(n)) == pytest.approx(n, abs=1e-12)


def test_lambda2_is_zero_when_disconnected_or_single():
    assert algebraic_connectivity(8, PAPER_AFTER_6S) == 0.0
    assert algebraic_connectivity(3, [(0, 1)]) == 0.0
    assert algebraic_connectivity(1, []) == 0.0
    assert algebraic_connectivity(8, PAPER_BEFORE_6S) > 0.0


def test_components_of_the_paper_graph():
    assert components(8, PAPER_AFTER_6S) == ((0, 1, 2, 3), (4, 5, 6, 7))
    assert components(8, PAPER_BEFORE_6S) == (tuple(range(8)),)


def test_components_sorted_with_singletons():
    assert components(6, [(5, 3), (1, 4)]) == ((0,), (1, 4), (2,), (3, 5))
    assert components(3, []) == ((0,), (1,), (2,))


def test_component_edges():
    edges = [(0, 1), (6, 1), (2, 3), (4, 3), (5, 4)]
    assert component_edges((3, 4, 5), edges) == ((3, 4), (4, 5))
    assert component_edges([0, 1], edges) == ((0, 1),)
    assert component_edges([2], edges) == ()


@pytest.mark.parametrize(
    ("n", "edges"),
    [(3, [(0, 0)]), (3, [(0, 3)]), (3, [(-1, 1)]), (3, [(0, 1), (1, 0)]), (0, []), (True, [])],
)
def test_bad_graphs_are_programming_errors(n, edges):
    with pytest.raises(ValueError):
        laplacian(n, edges)


def _graphs():
    def with_edges(n):
        pairs = complete(n)
        edges = st.sets(st.sampled_from(pairs)) if pairs else st.just(set())
        return st.tuples(st.just(n), edges)

    return st.integers(1, 9).flatmap(with_edges)


@settings(max_examples=60, deadline=None, database=None)
@given(_graphs())
def test_spectrum_counts_components(case):
    n, edges = case
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(edges)
    lap = laplacian(n, edges)
    np.testing.assert_array_equal(lap, nx.laplacian_matrix(graph, nodelist=range(n)).toarray())
    parts = components(n, edges)
    # the multiplicity of the eigenvalue 0 is the number of components
    assert int(np.sum(np.linalg.eigvalsh(lap) < 1e-9)) == len(parts)
    assert sorted(a for part in parts for a in part) == list(range(n))
    assert list(parts) == sorted(parts)
    assert (algebraic_connectivity(n, edges) > 0) == (len(parts) == 1 and n > 1)
    assert sum(len(component_edges(p, edges)) for p in parts) == len(edges)
    # our union-find against networkx as the independent reference
    assert set(parts) == {tuple(sorted(c)) for c in nx.connected_components(graph)}
