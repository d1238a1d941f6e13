"""An independent NumPy model of the paper's input and gains, for the mechanism tests.

Written from the paper's equations, not from etdac's CasADi code
(model/closed_loop.py): eq. (1) ``x_i = z_i + r_i``, eq. (2) ``z_i' = -gamma z_i
+ u_i``, eq. (3) ``u_i = -sum_j a_ij c_ij (x_hat_i - x_hat_j) / (|x_hat_i -
x_hat_j| + mu)``, ``mu = mu1 exp(-mu2 t)``, eq. (6) ``eta_i``, eqs. (8)-(9)
for ``c_ij``, ``c_hat_ij``.  The references are ``r_i = A_i sin(B_i t)``,
written here in NumPy and given to etdac as formula strings, so neither
side reads the other's.

Also the small scenarios (2-4 agents, a path graph) the tests run, as
scenario mappings (the TOML schema), and the body of a periodic mechanism file
the mechanism-file tests vary.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

#: A periodic trigger as a mechanism file, without its ``id`` line: a broadcast every ``h`` seconds.
PERIODIC_BODY = '''guard = "tau"
[parameters.h]
unit = "s"
default = 0.02
rules = ["h > 0"]
[states.tau]
unit = "s"
initial = "h"
flow = "-1"
[reset]
tau = "h"
'''

AMPS = (1.0, 2.0, 3.0, 4.0)
FREQS = (0.1, 0.2, 0.3, 0.4)


def small(n: int, t_final: float, z0, *, alpha: float = 0.1, beta: float = 1.0, c0: float = 1.0,
          c_hat0: float = 1.0, mu1: float = 1.0, mu2: float = 0.01, sigma: float = 5.0, nu: float = 5.0,
          gamma: float = 1.0, cut: float | None = None) -> dict:
    """A path 1 - 2 - ... - n with ``r_i = AMPS[i] sin(FREQS[i] t)``; every value satisfies the paper's rules.

    ``cut``: the path's middle link fails at this time (a second topology phase, two components).
    """
    path = [[i, i + 1] for i in range(1, n)]
    topology = [{"from": 0.0, "edges": path}]
    if cut is not None:
        topology.append({"from": cut, "edges": [e for e in path if e != [n // 2, n // 2 + 1]]})
    return {"name": "mechanism-test", "agents": n, "t_final": t_final, "seed": 1,
            "parameters": {"gamma": gamma, "mu1": mu1, "mu2": mu2, "fbar": 10.0, "delta": 1.0, "alpha": alpha,
                           "beta": beta, "sigma": sigma, "nu": nu},
            "references": {"r": [f"{AMPS[i]!r}*sin({FREQS[i]!r}*t)" for i in range(n)]},
            "initial": {"z": [float(v) for v in z0], "c": c0, "c_hat": c_hat0},
            "topology": topology}


class PaperModel:
    """Eqs. (1)-(3), (6), (8), (9) of a :func:`small` scenario mapping, in NumPy.

    The state ``y`` is ``(z, c, c_hat)`` with the gains per directed pair
    :attr:`pairs` (both directions of every edge); ``x_hat`` is held apart.
    """

    def __init__(self, data: dict) -> None:
        p = data["parameters"]
        self.n = n = int(data["agents"])
        self.gamma, self.mu1, self.mu2 = float(p["gamma"]), float(p["mu1"]), float(p["mu2"])
        self.alpha = np.full(n, float(p["alpha"]))
        self.beta = np.full(n, float(p["beta"]))
        phases = [(float(ph["from"]), {(a - 1, b - 1) for a, b in ph["edges"]}) for ph in data["topology"]]
        edges = sorted(set().union(*(e for _, e in phases)))
        self.pairs = [pr for (i, j) in edges for pr in ((i, j), (j, i))]
        #: phase starts and a_ij per pair in each phase (1 while the link works, else 0)
        self.starts = np.array([start for start, _ in phases])
        self.a = np.array([[1.0 if (min(p), max(p)) in e else 0.0 for p in self.pairs] for _, e in phases])
        self.I = np.array([i for i, _ in self.pairs], dtype=int)
        self.J = np.array([j for _, j in self.pairs], dtype=int)
        m = len(self.pairs)
        self.sigma, self.nu = np.full(m, float(p["sigma"])), np.full(m, float(p["nu"]))
        self.z0 = np.array(data["initial"]["z"], dtype=float)
        self.c0 = np.full(m, float(data["initial"]["c"]))
        self.c_hat0 = np.full(m, float(data["initial"]["c_hat"]))
        self.A, self.B = np.array(AMPS[:n]), np.array(FREQS[:n])

    def r(self, t):
        return self.A * np.sin(self.B * t)

    def rdot(self, t):
        return self.A * self.B * np.cos(self.B * t)

    def y0(self) -> np.ndarray:
        return np.concatenate([self.z0, self.c0, self.c_hat0])

    def split(self, y):
        n, m = self.n, len(self.pairs)
        return y[:n], y[n:n + m], y[n + m:]

    def phase(self, t: float) -> int:
        """The topology phase at time t (a phase starts at its ``from``, inclusive)."""
        return int(np.searchsorted(self.starts, t, side="right")) - 1

    def _q_u(self, t, y, x_hat, k=None):
        _, c, _ = self.split(y)
        a = self.a[self.phase(t) if k is None else k]
        mu = self.mu1 * np.exp(-self.mu2 * t)
        d = x_hat[self.I] - x_hat[self.J]
        q = a * d ** 2 / (np.abs(d) + mu)                             # eqs. (6), (8)
        u = np.zeros(self.n)
        np.add.at(u, self.I, -a * c * d / (np.abs(d) + mu))           # eq. (3)
        return q, u

    def rhs(self, t, y, x_hat, k: int | None = None) -> np.ndarray:
        """d/dt (z, c, c_hat): eqs. (2), (3), (8), (9) with ``x_hat`` held (in phase ``k``, default: the one at t)."""
        z, c, ch = self.split(y)
        q, u = self._q_u(t, y, x_hat, k)
        return np.concatenate([-self.gamma * z + u, q - self.sigma * (c - ch), self.nu * (c - ch)])

    def xdot(self, t, y, x_hat) -> np.ndarray:
        """d/dt x_i = z_i' + r_i' (eq. 1), i.e. -d/dt e_i between broadcasts."""
        z = self.split(y)[0]
        return -self.gamma * z + self._q_u(t, y, x_hat)[1] + self.rdot(t)

    def eta(self, t, y, x_hat) -> np.ndarray:
        """Eq. (6): alpha_i sum_j a_ij q_ij - beta_i sum_j a_ij c_ij |e_i|."""
        z, c, _ = self.split(y)
        q, _ = self._q_u(t, y, x_hat)
        e = x_hat - (z + self.r(t))
        direct, gain = np.zeros(self.n), np.zeros(self.n)
        np.add.at(direct, self.I, q)
        np.add.at(gain, self.I, self.a[self.phase(t)] * c)
        return self.alpha * direct - self.beta * gain * np.abs(e)

    def d2(self, t: float, x_hat) -> np.ndarray:
        """sum_j a_ij (x_hat_i - x_hat_j)^2 per agent, a_ij of the phase at time t."""
        out = np.zeros(self.n)
        np.add.at(out, self.I, self.a[self.phase(t)] * (x_hat[self.I] - x_hat[self.J]) ** 2)
        return out

    def continuous(self, t_final: float, rtol: float, atol: float) -> list:
        """Continuous communication: ``x_hat = x = z + r`` substituted into eqs. (2), (3), (8), (9).

        One ``solve_ivp`` per topology phase (the flow jumps where a link fails), each
        started from the previous one's end.  Returns the solutions, phase by phase.
        """
        bounds = list(self.starts[self.starts < t_final]) + [t_final]
        out, y = [], self.y0()
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            k = self.phase(lo)

            def f(t, y, k=k):   # the phase of [lo, hi], also at t = hi where the next one starts
                return self.rhs(t, y, y[:self.n] + self.r(t), k)
            sol = solve_ivp(f, (lo, hi), y, method="DOP853", rtol=rtol, atol=atol, dense_output=True)
            out.append(sol)
            y = sol.y[:, -1]
        return out

    def static_events(self, t_final: float, rtol: float, atol: float, max_events: int = 10_000) -> list:
        """The static trigger by an event loop: agent i broadcasts when eta_i <= 0 (eq. 6 without f_i).

        Every agent broadcasts at t = 0 (``x_hat(0) = x(0)``).  Between
        broadcasts ``solve_ivp`` integrates with ``x_hat`` held and stops
        (``terminal``) at the first downward zero of some ``eta_i``; the
        agents whose ``eta_i`` is then ``<= 0`` broadcast together
        (``x_hat_i <- x_i``), and this repeats at the same time until every
        ``eta_i > 0`` (a broadcast changes its neighbours' ``eta_j``).
        Returns ``[(t, agents), ...]``, agents 0-based and ascending.  One topology phase only.
        """
        assert self.starts.size == 1, "static_events integrates one topology phase"
        t, y = 0.0, self.y0()
        x_hat = y[:self.n] + self.r(0.0)
        log: list = []
        while t < t_final and len(log) < max_events:
            fire = np.flatnonzero(self.eta(t, y, x_hat) <= 0.0)
            if fire.size:
                x_hat = x_hat.copy()
                x_hat[fire] = (y[:self.n] + self.r(t))[fire]
                log.append((t, tuple(int(i) for i in fire)))
                continue
            held = x_hat.copy()
            events = []
            for i in range(self.n):
                def ev(tt, yy, i=i):
                    return self.eta(tt, yy, held)[i]
                ev.terminal, ev.direction = True, -1
                events.append(ev)
            sol = solve_ivp(lambda tt, yy: self.rhs(tt, yy, held), (t, t_final), y, method="DOP853",
                            rtol=rtol, atol=atol, events=events)
            t, y = float(sol.t[-1]), sol.y[:, -1]
            if sol.status == 1:   # an eta_i reached 0 from above: those agents broadcast
                who = [i for i in range(self.n) if sol.t_events[i].size]
                x_hat = x_hat.copy()
                x_hat[who] = (y[:self.n] + self.r(t))[who]
                log.append((t, tuple(who)))
        return log
