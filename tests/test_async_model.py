"""The asynchronous kernel's hand-written local model equals the CasADi closed loop.

``async_dac.c`` writes eqs. (2)-(9) per agent by hand (for speed: no code
generation per scenario).  Here every function it implements -- the locked
flow of every local state component, the indicators f_i, e_i and locked eta_i,
the rates of e_i and eta_i along the flow (with d eta/dt derived by hand in the
kernel, by CasADi's jtimes in the closed loop) and the jump map -- is
evaluated at random states, modes, times and parameter values on random
topologies, and compared with the CasADi closed loop to round-off.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from etdac.integrators import native
from etdac.integrators.compiled import compile_system
from etdac.integrators.tableau import DP5
from etdac.model.closed_loop import build_closed_loop
from etdac.model.generate import GraphKind, generate_scenario
from etdac.model.scenario import scenario_from_dict

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="the kernel needs a C compiler")

from etdac.integrators.async_dac import local_model, local_state_index  # noqa: E402

EPS = np.finfo(float).eps


def random_scenario(seed: int):
    """A generated graph, a link failure, and every parameter drawn per agent / per edge."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 10))
    kind = GraphKind.RING_LATTICE if seed % 2 else GraphKind.RANDOM_GEOMETRIC
    d = generate_scenario(n, graph=kind, degree=2 if kind is GraphKind.RING_LATTICE else 3, seed=seed, t_final=5.0)
    edges = [tuple(e) for e in d["topology"][0]["edges"]]
    d["topology"].append({"from": 2.0, "edges": [list(e) for e in edges[: max(1, len(edges) - 2)]]})
    par = d["parameters"]
    par.update(gamma=float(rng.uniform(0.5, 2)), mu1=float(rng.uniform(0.5, 2)), mu2=float(rng.uniform(0.005, 0.1)))
    for key, lo, hi in (("fbar", 1, 20), ("delta", 0.1, 3), ("alpha", 0.001, 1), ("beta", 1, 200)):
        par[key] = [float(v) for v in rng.uniform(lo, hi, n)]
    for key in ("sigma", "nu"):
        par[key] = {f"{min(a, b)}-{max(a, b)}": float(rng.uniform(0.5, 10)) for a, b in edges}
    d.pop("bounds", None)
    return scenario_from_dict(d)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_kernel_local_model_equals_the_casadi_closed_loop(seed):
    sc = random_scenario(seed)
    cl = build_closed_loop(sc)
    sysm, lay, n = cl.system, sc.layout, sc.n_agents
    cs = compile_system(sysm, DP5)
    t_, x_, m_, p_ = sysm.t, sysm.x, sysm.m, sysm.p
    rhs = [ca.Function("rhs", [t_, x_, m_, p_], [ph.rhs]) for ph in sysm.phases]
    jumps = ca.Function("J", [t_, x_, p_], [ca.horzcat(*sysm.jumps)])
    rng = np.random.default_rng(100 + seed)
    for _ in range(6):
        t = float(rng.uniform(0, 5))
        x = np.concatenate([rng.uniform(-5, 5, n), rng.uniform(1, 100, 4 * lay.n_edges),
                            rng.uniform(0, 10, n), rng.uniform(-10, 10, n)])
        x[lay.x_hat.start + 1] = x[lay.x_hat.start + 2]  # equal broadcasts: the kink of |dx_hat|
        m = rng.choice([-1.0, 1.0], 2 * n)
        k = lay.phase_at(t)
        want_f = np.asarray(rhs[k](t, x, m, sysm.p_value)).reshape(-1)
        want_ind = np.asarray(cs.indicators[k](t, x, m, sysm.p_value)).reshape(-1)  # guards, e, eta
        want_rate = np.asarray(cs.switch_rates[k](t, x, m, sysm.p_value)).reshape(-1)  # de/dt, deta/dt
        want_J = np.asarray(jumps(t, x, sysm.p_value))
        scale = np.abs(x).max() * (1 + max(sc.parameters.beta)) * (1 + 4 * lay.n_edges) * 100
        for i in range(n):
            got = local_model(sc, k, i, t, x, (m[i], m[n + i]))
            idx = local_state_index(sc, i)
            checks = [(got["flow"], want_f[idx]),
                      (got["indicators"], want_ind[[i, n + i, 2 * n + i]]),
                      (got["rates"], want_rate[[i, n + i]]),
                      (got["jump"], want_J[[lay.x_hat.start + i, lay.f.start + i], i])]
            for a, b in checks:
                # round-off: tens of operations on magnitudes up to `scale`
                assert np.all(np.abs(a - b) <= 64 * EPS * (np.abs(b) + scale)), (i, a, b)
            assert np.any(got["flow"] != 0) and got["jump"][1] == sc.parameters.fbar[i]
