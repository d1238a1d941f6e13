"""How a run's scenario differs from the paper's Section IV scenario (the title and Table 2's comparison).

``etdac paper --set parameters.fbar=20`` runs a scenario still named
``paper``; its report must not compare its Table 2 with the paper's fbar = 10
numbers, and its title must say what was changed.  The difference is taken
from the scenarios themselves (value by value, named by their file keys), not from
the command line, so ``etdac report`` of any folder gets it right.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model.scenario import Scenario, paper_scenario

__all__ = ["Difference", "paper_differences", "title_changes", "COMPARABLE_KEYS"]

#: Sections of the file form whose change makes the paper's Table 2 another experiment's numbers.
#: ``seed`` and ``initial`` are not among them: the paper's own random draws are unknown, ours are our own
#: either way; ``t_final`` is not either (the paper states no horizon: the identify search put it at 12 s).
COMPARABLE_KEYS = ("agents", "parameters", "references", "topology", "bounds", "mechanism")


@dataclass(frozen=True)
class Difference:
    """One key of the file form whose value differs from the paper's.

    Parameters
    ----------
    key : str
        Dotted key (``parameters.fbar``, ``t_final``, ``topology``).
    value, paper : str
        The two values, short (a uniform per-agent list as its one value, else "per agent").
    """

    key: str
    value: str
    paper: str

    @property
    def blocks_comparison(self) -> bool:
        """True when the paper's Table 2 is not this experiment's (see :data:`COMPARABLE_KEYS`)."""
        return self.key.split(".")[0] in COMPARABLE_KEYS

    @property
    def short_key(self) -> str:
        return self.key.split(".", 1)[1] if self.key.startswith("parameters.") else self.key


def _short(v: object) -> str:
    if isinstance(v, dict):
        v = list(v.values())
    if isinstance(v, tuple):
        v = list(v)
    if isinstance(v, list):
        if v and all(not isinstance(x, (list, dict)) for x in v) and len(set(map(repr, v))) == 1:
            return _short(v[0])
        return f"{len(v)} values"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _fields(sc: Scenario, horizon: float) -> dict:
    """The scenario's values by file key, typed; the topology up to ``horizon`` (a shorter run drops the later
    phases, as ``with_t_final`` does: the same experiment, cut short)."""
    p = sc.parameters
    # the triggering mechanism (its id, and its parameters' values): the paper's Table 2 is of its own law
    mech = {"mechanism": sc.mechanism.id, **{f"mechanism.parameters.{k}": v for k, v in sc.mechanism_values}}
    out = {**mech, "agents": sc.n_agents, "t_final": sc.t_final, "seed": sc.seed,
           **{f"parameters.{k}": getattr(p, k) for k in ("gamma", "mu1", "mu2", "fbar", "delta", "alpha", "beta")},
           # per edge, keyed by the edge: another edge list is a topology difference, not a sigma one
           **{f"parameters.{k}": dict(zip(sc.edges, getattr(p, k))) for k in ("sigma", "nu")},
           "references": tuple(r.source for r in sc.references),
           "topology": tuple((ph.start, ph.edges) for ph in sc.phases if ph.start < horizon),
           "bounds": (sc.bounds.eps1, sc.bounds.eps2),
           "initial.z": sc.z0, "initial.c": dict(zip(sc.edges, sc.c0)), "initial.c_hat": dict(zip(sc.edges, sc.c_hat0))}
    return out


def paper_differences(scenario: Scenario) -> tuple[Difference, ...]:
    """Every value of ``scenario`` that differs from the paper scenario's (name and notes aside), by file key.

    With another ``seed`` the drawn initial values differ as a consequence and are not listed again.
    """
    base = paper_scenario()
    horizon = min(scenario.t_final, base.t_final)
    mine, paper = _fields(scenario, horizon), _fields(base, horizon)
    out = [Difference(k, _short(mine[k]), _short(paper[k]) if k in paper else "-") for k in mine
           if mine[k] != paper.get(k)]
    if any(d.key == "seed" for d in out):
        out = [d for d in out if not d.key.startswith("initial.")]
    return tuple(out)


def title_changes(diffs: tuple[Difference, ...], limit: int = 3) -> str:
    """``"fbar = 20, t_final = 60"`` (at most ``limit`` named, then "and N more changes")."""
    unit = {"t_final": " s"}
    named = [f"{d.short_key} = {d.value}{unit.get(d.key, '')}" if d.value and "values" not in d.value
             else f"{d.short_key} changed" for d in diffs[:limit]]
    more = len(diffs) - limit
    return ", ".join(named) + (f" and {more} more change{'s' if more > 1 else ''}" if more > 0 else "")
