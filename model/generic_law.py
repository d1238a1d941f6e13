"""A mechanism's declared expressions, substituted per agent into the closed loop.

For agent ``i`` of one topology phase the names of
:data:`~.mechanism.VOCABULARY` are bound to CasADi expressions of the state
and ``p`` (``q_i`` and ``d2_i`` from the phase's ``a_ij``), the mechanism's
parameters to their entries of ``p`` and its state to the ``f_i`` slot of the
layout; the declared formulas are then folded with these bindings
(:meth:`~.expressions.Expression.to_casadi`), so the compiled loop, the
verification kernel and the locality analysis all see one set of expressions.
"""

from __future__ import annotations

import functools

import casadi as ca

from .mechanism import Broadcast, Mechanism, Scope


def agent_names(i: int, xs: ca.SX, lay, tm, t: ca.SX, mu: ca.SX, a_pairs, P, mech: Mechanism) -> dict:
    """The bindings of agent ``i``'s names in one phase.

    ``tm`` holds the phase's terms (:class:`~.closed_loop._Terms`); ``a_pairs``
    is ``a_ij`` per directed pair of the phase (numbers, or entries of ``p``
    with a superset).
    """
    xh, c = xs[lay.x_hat], xs[lay.c]
    own = _owned(lay)[i]
    q = ca.SX(0)
    d2 = ca.SX(0)
    csum = ca.SX(0)
    for k in own:
        j = lay.pairs[k][1]
        q = q + tm.q[k]
        d = xh[i] - xh[j]
        d2 = d2 + a_pairs[k] * d ** 2
        csum = csum + a_pairs[k] * c[k]
    names = {"t": t, "e": tm.e[i], "x": tm.x[i], "xhat": xh[i], "q": q, "d2": d2, "csum": csum, "mu": mu}
    for spec in mech.parameters:
        entries = P.mech[spec.name]
        names[spec.name] = entries[i] if spec.scope is Scope.AGENT else entries[0]
    if mech.state is not None:
        names[mech.state.name] = xs[lay.f.start + i]
    return names


@functools.lru_cache(maxsize=8)
def _owned(lay) -> tuple:
    """The directed pairs each agent owns (``(i, j)`` for agent ``i``), once per layout: not a scan per agent."""
    out = [[] for _ in range(lay.n_agents)]
    for k, (a, _) in enumerate(lay.pairs):
        out[a].append(k)
    return tuple(tuple(o) for o in out)


def _fold(expr, t: ca.SX, names: dict) -> ca.SX:
    return ca.SX(expr.to_casadi(t, variables=names))


def state_flow(mech: Mechanism, names: list, t: ca.SX, n: int) -> ca.SX:
    """d/dt of the ``f_i`` slot: the declared state's flow, or 0 when the mechanism has none."""
    if mech.state is None:
        return ca.SX.zeros(n)
    return ca.vertcat(*[_fold(mech.state.flow, t, names[i]) for i in range(n)])


def guards(mech: Mechanism, names: list, t: ca.SX, n: int) -> ca.SX:
    """Agent ``i`` broadcasts when its guard reaches ``<= 0``; a continuous mechanism never does (guard 1)."""
    if mech.broadcast is Broadcast.CONTINUOUS or mech.guard is None:
        return ca.SX.ones(n)
    return ca.vertcat(*[_fold(mech.guard, t, names[i]) for i in range(n)])


def jumps(mech: Mechanism, names: list, xs: ca.SX, x_now: ca.SX, lay, t: ca.SX) -> tuple:
    """Agent ``i``'s broadcast: ``x_hat_i <- x_i``, its state reset as declared (read before the jump)."""
    out = []
    for i in range(lay.n_agents):
        xp = ca.SX(xs)
        if mech.state is not None and mech.state.reset is not None:
            xp[lay.f.start + i] = _fold(mech.state.reset, t, names[i])
        xp[lay.x_hat.start + i] = x_now[i]
        out.append(xp)
    return tuple(out)


def initial_state(mech: Mechanism, values: dict, n: int):
    """The ``f_i`` slot at t = 0: the declared initial value in the parameters (0 without a state)."""
    import numpy as np
    if mech.state is None:
        return np.zeros(n)
    out = np.empty(n)
    for i in range(n):
        v = {k: (vals[i] if len(vals) > 1 else vals[0]) for k, vals in values.items()}
        out[i] = float(mech.state.initial.evaluate(v))
    if not np.all(np.isfinite(out)):
        raise ValueError(f"mechanism {mech.id}: the initial value {mech.state.initial.source} is not finite")
    return out


def x_hat_flow(mech: Mechanism, zdot: ca.SX, rdot: ca.SX, n: int) -> ca.SX:
    """``x_hat`` is held between broadcasts, or follows ``x`` (continuous communication: dx/dt = dz/dt + dr/dt)."""
    if mech.broadcast is Broadcast.CONTINUOUS:
        return zdot + rdot
    return ca.SX.zeros(n)
