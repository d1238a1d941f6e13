"""Undirected communication graphs (Section II-B of the paper).

Agents are numbered from 0 here; scenario files number them from 1.  An edge
is a pair ``(i, j)`` of distinct agents, in either order; the graph is
undirected, so ``a_ij = a_ji`` (Assumption 1, apart from connectivity, which
the paper's own Section IV breaks after 6 s).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["laplacian", "components", "algebraic_connectivity", "component_edges"]

Edge = tuple[int, int]


def _check(n: int, edges: Iterable[Sequence[int]]) -> list[Edge]:
    """Validate ``n`` and ``edges``; return the edges as sorted pairs.

    Raises ``ValueError``: these helpers take already-validated data, so a bad
    argument is a programming error, not a user error.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    pairs: list[Edge] = []
    seen: set[Edge] = set()
    for edge in edges:
        i, j = (int(v) for v in edge)
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"edge {tuple(edge)!r} must join two distinct agents in 0..{n - 1}")
        pair = (min(i, j), max(i, j))
        if pair in seen:
            raise ValueError(f"edge {pair!r} is given twice")
        seen.add(pair)
        pairs.append(pair)
    return pairs


def laplacian(n: int, edges: Iterable[Sequence[int]]) -> np.ndarray:
    """Graph Laplacian :math:`\\mathcal{L}` of an undirected, unweighted graph.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : iterable of pairs of int
        Undirected edges between agents ``0..n-1``, each given once.

    Returns
    -------
    numpy.ndarray
        ``(n, n)`` float array with :math:`l_{ii}=\\sum_j a_{ij}`,
        :math:`l_{ij}=-a_{ij}`.

    Notes
    -----
    Section II-B; the adjacency :math:`a_{ij}` enters eqs. (3), (6) and (8).
    """
    pairs = _check(n, edges)
    lap = np.zeros((n, n))
    for i, j in pairs:
        lap[i, j] = lap[j, i] = -1.0
        lap[i, i] += 1.0
        lap[j, j] += 1.0
    return lap


def components(n: int, edges: Iterable[Sequence[int]]) -> tuple[tuple[int, ...], ...]:
    """Connected components.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : iterable of pairs of int
        Undirected edges.

    Returns
    -------
    tuple of tuple of int
        Each component sorted, components ordered by their smallest agent;
        an isolated agent is a singleton component.

    Notes
    -----
    With a disconnected graph Assumption 1 fails and each component tracks
    its own average (Section IV after 6 s: :math:`\\bar r_1`, :math:`\\bar r_2`).
    """
    # union-find with path halving: linear in the edges, and no graph library
    # to import on every scenario load (networkx costs ~0.2 s; the tests use it as the reference)
    root = list(range(n))

    def find(a: int) -> int:
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    for i, j in _check(n, edges):
        ri, rj = find(i), find(j)
        if ri != rj:
            root[max(ri, rj)] = min(ri, rj)
    parts: dict[int, list[int]] = {}
    for a in range(n):  # ascending, so every part is sorted
        parts.setdefault(find(a), []).append(a)
    return tuple(sorted(tuple(p) for p in parts.values()))


def algebraic_connectivity(n: int, edges: Iterable[Sequence[int]]) -> float:
    """Second-smallest Laplacian eigenvalue :math:`\\lambda_2`.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : iterable of pairs of int
        Undirected edges.

    Returns
    -------
    float
        :math:`\\lambda_2(\\mathcal{L})`; exactly ``0.0`` for a disconnected
        graph and for a single agent (which has no second eigenvalue).

    Notes
    -----
    :math:`\\lambda_2 > 0` iff the graph is connected (Assumption 1).
    Above :data:`DENSE_MAX` agents the two smallest eigenvalues come from
    shift-invert Lanczos on the sparse Laplacian (``L + I`` is positive
    definite, so the eigenvalues nearest -1 are 0 and lambda_2): the dense
    solver is cubic (3 s for 1 000 agents, against 0.2 s).
    """
    pairs = _check(n, edges)
    if n == 1 or len(components(n, pairs)) > 1:
        return 0.0
    if n <= DENSE_MAX:
        return float(np.linalg.eigvalsh(laplacian(n, pairs))[1])
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh
    i, j = (np.array([p[k] for p in pairs], dtype=np.int64) for k in (0, 1))
    A = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(n, n))
    A = (A + A.T).tocsc()
    L = (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsc()
    return float(np.sort(eigsh(L, k=2, sigma=-1.0, which="LM", return_eigenvectors=False))[1])


#: Largest graph whose lambda_2 is computed with the dense eigensolver.
DENSE_MAX = 200


def component_edges(component: Iterable[int], edges: Iterable[Sequence[int]]) -> tuple[Edge, ...]:
    """Edges with both ends in ``component``, in the order given.

    Parameters
    ----------
    component : iterable of int
        Agents of one component.
    edges : iterable of pairs of int
        Undirected edges.

    Returns
    -------
    tuple of (int, int)
        Each as ``(min, max)``.
    """
    members = set(int(a) for a in component)
    kept = ((int(i), int(j)) for i, j in edges)
    return tuple((min(i, j), max(i, j)) for i, j in kept if i in members and j in members)
