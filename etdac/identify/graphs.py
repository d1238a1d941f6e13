"""Connected labelled graphs on a set of agents: the candidate networks of one subgroup.

A graph on the vertices ``V`` is a subset of the allowed pairs (by default
every pair of ``V``); it is *connected* when every vertex is reached from the
first one.  The graphs are enumerated by bit mask over the allowed pairs in
lexicographic order (bit ``k`` = pair ``k``), so the order -- and hence the
first ``N`` candidates of ``--max-candidates`` -- is fixed by the pairs alone.
On the complete pair set the counts are OEIS A001187: 1, 1, 4, 38, 728, 26 704
for n = 1..6.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence

#: above this many allowed pairs the 2^pairs subsets are too many to walk (n = 7 has 21 pairs)
MAX_PAIRS = 21


def all_pairs(vertices: Sequence[int]) -> tuple:
    """Every unordered pair ``(a, b)``, ``a < b``, of ``vertices``, in lexicographic order."""
    return tuple(itertools.combinations(sorted(vertices), 2))


def connected(vertices: Sequence[int], edges: Sequence[tuple]) -> bool:
    """Whether the graph ``(vertices, edges)`` is connected (a single vertex is)."""
    vs = list(vertices)
    if not vs:
        return False
    adj: dict = {v: set() for v in vs}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    seen, stack = {vs[0]}, [vs[0]]
    while stack:
        for w in adj[stack.pop()]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    return len(seen) == len(vs)


def connected_graphs(vertices: Sequence[int], pairs: Sequence[tuple] | None = None,
                     forced: Sequence[tuple] = ()) -> Iterator[tuple[int, tuple]]:
    """``(mask, edges)`` of every connected graph on ``vertices`` using only ``pairs`` and containing ``forced``.

    ``mask`` has bit ``k`` set when ``pairs[k]`` is an edge; the graphs come
    in increasing mask order.
    """
    pairs = tuple(all_pairs(vertices) if pairs is None else pairs)
    if len(pairs) > MAX_PAIRS:
        raise ValueError(f"{len(pairs)} allowed pairs give 2^{len(pairs)} subsets, more than can be enumerated")
    need = 0
    for e in forced:
        need |= 1 << pairs.index(tuple(e))
    for mask in range(1 << len(pairs)):
        if mask & need != need:
            continue
        edges = tuple(p for k, p in enumerate(pairs) if mask >> k & 1)
        if connected(vertices, edges):
            yield mask, edges
