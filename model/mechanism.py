"""Triggering mechanisms as data: the paper's law (eqs. (5)-(7)) as one instance of an interface.

A :class:`Mechanism` says, per agent ``i`` and in the paper's notation, when
agent ``i`` broadcasts ``x_hat_i <- x_i`` and what else it integrates.  The
input (eq. 3), the estimator (eqs. 1-2) and, unless a mechanism fixes them, the
adaptive gains (eqs. 8-9) are the paper's for every mechanism: Table 1 of the
paper compares triggering rules, not estimators.

Two kinds of law (:class:`Law`):

* ``PAPER``: eqs. (5)-(9) as written by hand in :mod:`.closed_loop` (mode
  locked, so the integrator steps onto every kink); :class:`Trigger` and
  :class:`Gains` select the paper's dynamic trigger or the static one
  ``eta_i <= 0``, adaptive or constant gains.  ``xu-dynamic`` -- the paper --
  is the default and builds the same expressions, bit for bit, as before
  mechanisms existed.
* ``GENERIC``: the mechanism declares, in the expression grammar of scenario
  files (:mod:`.expressions`, an allow-list, never ``eval``), at most one
  per-agent state with its unit, initial value, flow and reset on a
  broadcast, a guard (agent ``i`` broadcasts when it reaches ``<= 0``), and
  its parameters with units and rules.  Built-ins of this kind ship as files
  in ``etdac/data/mechanisms/`` and are read by the same code as a user's
  file (:mod:`.mechanism_file`).

A mechanism's expressions read the names of :data:`VOCABULARY` (agent ``i``'s
own quantities and what its neighbours broadcast), its state and its
parameters; the closed loop substitutes them per agent.
"""

from __future__ import annotations

import enum
import hashlib
import json
from dataclasses import dataclass, field

from .errors import ScenarioError
from .expressions import Expression

#: The names a mechanism's expressions may read for agent ``i``, with what they stand for (units: x is
#: the unit of the signals r_i; every name is agent i's own or made of what its neighbours broadcast).
VOCABULARY = {
    "t": "time [s]",
    "e": "e_i = x_hat_i - x_i, the measurement error (eq. 4) [x]",
    "x": "x_i = z_i + r_i, the estimate (eq. 1) [x]",
    "xhat": "x_hat_i, the last broadcast value [x]",
    "q": "sum_j a_ij |x_hat_i - x_hat_j|^2 / (|x_hat_i - x_hat_j| + mu), the disagreement of eq. (6) [x]",
    "d2": "sum_j a_ij (x_hat_i - x_hat_j)^2, the quadratic disagreement of the broadcast values [x^2]",
    "csum": "sum_j a_ij c_ij, the sum of agent i's gains (eq. 6) [-]",
    "mu": "mu(t) = mu1 exp(-mu2 t), eq. (3) [x]",
}

#: Names that would be global information (Table 1's "no global information"): never a parameter name.
GLOBAL_NAMES = ("lambda2", "n", "n_agents", "dmax", "max_degree", "n_edges")

#: At most this many parameters and characters of text per mechanism (files are untrusted).
MAX_PARAMETERS = 16
MAX_TEXT = 2000


class Law(enum.Enum):
    """How the closed loop is built from a mechanism."""

    PAPER = "paper"        # eqs. (5)-(9) by hand, mode locked (xu-dynamic, static, fixed-gain)
    GENERIC = "generic"    # the declared expressions (threshold, periodic, continuous, girard, user files)


class Trigger(enum.Enum):
    """The paper's trigger (``Law.PAPER`` only)."""

    DYNAMIC = "dynamic"    # eq. (5) f_i with eq. (7): broadcast when f_i <= 0
    STATIC = "static"      # broadcast when eta_i <= 0: eq. (6) without f_i


class Gains(enum.Enum):
    """The coupling gains ``c_ij``."""

    ADAPTIVE = "adaptive"  # eqs. (8)-(9)
    FIXED = "fixed"        # c_ij = c_ij(0), c_hat_ij = c_hat_ij(0): eqs. (8)-(9) switched off


class Broadcast(enum.Enum):
    """What the neighbours see of ``x_i``."""

    SAMPLED = "sampled"        # x_hat_i held between broadcasts (event-triggered)
    CONTINUOUS = "continuous"  # x_hat_i = x_i at all times, no events (continuous communication)


class Scope(enum.Enum):
    """How many values a mechanism parameter has."""

    SCALAR = "scalar"      # one value, the same at every agent (a design constant)
    AGENT = "agent"        # one value per agent


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter of a mechanism.

    Parameters
    ----------
    name : str
        As the expressions name it (not a :data:`VOCABULARY` name).
    unit : str
        E.g. ``"s"``, ``"1/s"``, ``"x"`` (the signals' unit), ``"-"``.
    scope : Scope
    default : float or None
        Used when the scenario gives no value; None: the scenario must give one.
    rules : tuple of Expression
        Comparisons in the parameter's name that every value must satisfy (e.g. ``h > 0``).
    doc : str
        One line, in the paper's notation.
    """

    name: str
    unit: str
    scope: Scope
    default: float | None
    rules: tuple = ()
    doc: str = ""


@dataclass(frozen=True)
class StateSpec:
    """The per-agent state of a mechanism (it sits in the slot of the paper's ``f_i``)."""

    name: str
    unit: str
    initial: Expression     # in the parameters' names
    flow: Expression        # d/dt of the state between broadcasts
    reset: Expression | None = None  # its value right after agent i broadcasts (None: unchanged)
    doc: str = ""


@dataclass(frozen=True)
class InvariantSpec:
    """A property the mechanism guarantees: ``expression >= 0`` along the run (``thm1.invariants``)."""

    label: str
    expression: Expression
    doc: str = ""


@dataclass(frozen=True)
class Mechanism:
    """A triggering mechanism: everything the closed loop needs besides the input and the estimator.

    Parameters
    ----------
    id : str
        Short name (``"xu-dynamic"``, ``"periodic"``).
    summary : str
        One line.
    equations : str
        The law in the paper's notation (for ``etdac mechanisms``, docs and reports).
    law, trigger, gains, broadcast
        See :class:`Law`, :class:`Trigger`, :class:`Gains`, :class:`Broadcast`.
    parameters : tuple of ParameterSpec
        ``GENERIC`` only (the paper's law reads the scenario's ``[parameters]``).
    state : StateSpec or None
    guard : Expression or None
        Agent ``i`` broadcasts when it reaches ``<= 0``; None: never (``Broadcast.CONTINUOUS``).
    invariants : tuple of InvariantSpec
    source : str
        ``"built-in"`` or the file it was read from.
    definition : dict
        The file form (what a scenario's ``[mechanism] definition`` holds), for run folders.
    """

    id: str
    summary: str
    equations: str
    law: Law
    trigger: Trigger | None = None
    gains: Gains = Gains.ADAPTIVE
    broadcast: Broadcast = Broadcast.SAMPLED
    parameters: tuple = ()
    state: StateSpec | None = None
    guard: Expression | None = None
    invariants: tuple = ()
    source: str = "built-in"
    definition: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        if self.law is Law.PAPER and self.trigger is None:
            raise ValueError("the paper's law needs a trigger")
        if self.law is Law.GENERIC and self.guard is None and self.broadcast is Broadcast.SAMPLED:
            raise ValueError("a sampled mechanism needs a guard")

    @property
    def is_paper(self) -> bool:
        """True for the paper's law itself (eqs. (1)-(9), Theorems 1 and 2 apply)."""
        return self.law is Law.PAPER and self.trigger is Trigger.DYNAMIC and self.gains is Gains.ADAPTIVE

    @property
    def digest(self) -> str:
        """SHA-256 of what the expressions depend on (:func:`~.pvector.structure_key`)."""
        data = {"id": self.id, "law": self.law.value, "definition": self.definition,
                "trigger": self.trigger.value if self.trigger else None, "gains": self.gains.value,
                "broadcast": self.broadcast.value}
        return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def parameter(self, name: str) -> ParameterSpec:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def not_applicable(self, check_id: str) -> str:
        """Why ``check_id`` does not apply to this mechanism ("" when it does).

        The proof's steps (17)-(25), the flow inequality (26), the integrated
        bound (27), V's jumps and Theorem 2's lower bound (33) are statements
        about the paper's V (eqs. 12-13) and f-bar/(eta-bar + delta): they
        belong to the paper's law only.  The limits, the minimum interval and
        its trend, the invariants and the run's completeness apply to every
        mechanism; the gains' limit only when the gains adapt.
        """
        if self.is_paper:
            return ""
        if check_id.startswith("proof.") or check_id in _PAPER_ONLY:
            return (f"belongs to the paper's law (its V, eqs. 12-13, and its dynamic trigger, eqs. 5-7); "
                    f"mechanism {self.id} is not that law")
        if check_id == "thm1.gain_convergence" and self.gains is Gains.FIXED:
            return f"mechanism {self.id} keeps the gains constant (eqs. 8-9 switched off): there is no limit to judge"
        if check_id in ("thm2.uniform_over_time", "user.min_interval") and self.broadcast is Broadcast.CONTINUOUS:
            return f"mechanism {self.id} communicates continuously: there are no events, hence no intervals"
        return ""


#: Checks about the paper's V and its bound (33); with the proof steps they apply to xu-dynamic only.
_PAPER_ONLY = ("thm1.flow_inequality", "thm1.jump_nonincrease", "thm1.integrated_bound", "thm2.min_interval_bound")


def check_parameter_values(mech: Mechanism, values: dict, n_agents: int, field_prefix: str) -> dict:
    """Values of ``mech``'s parameters, defaults filled in and every rule applied.

    ``values`` maps a name to a number or (AGENT scope) a list of one number
    per agent.  Returns name -> tuple of floats (1 or ``n_agents`` entries).
    Raises ScenarioError naming the field on a missing, unknown, non-finite or
    rule-breaking value.
    """
    import math
    import numpy as np
    known = {p.name for p in mech.parameters}
    for key in values:
        if key not in known:
            names = ", ".join(sorted(known)) or "none"
            raise ScenarioError(f"{field_prefix}.{key}", f"is not a parameter of mechanism {mech.id}",
                                f"use one of: {names}")
    out = {}
    for p in mech.parameters:
        where = f"{field_prefix}.{p.name}"
        raw = values.get(p.name, p.default)
        if raw is None:
            raise ScenarioError(where, f"is required by mechanism {mech.id} (no default)", f"give {p.name} [{p.unit}]")
        size = n_agents if p.scope is Scope.AGENT else 1
        if isinstance(raw, (list, tuple)):
            if p.scope is Scope.SCALAR or len(raw) != size:
                raise ScenarioError(where, f"expected one number{'' if size == 1 else f' or {size}, one per agent'}",
                                    "give one number")
            vals = list(raw)
        else:
            vals = [raw] * size
        floats = []
        for k, v in enumerate(vals, 1):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise ScenarioError(where if size == 1 else f"{where}[{k}]", f"expected a finite number, got {v!r}")
            if abs(float(v)) > 1e12:
                raise ScenarioError(where, f"{v!r} exceeds 1e12 in magnitude", "rescale it")
            floats.append(float(v))
        for rule in p.rules:
            ok = np.asarray(rule.evaluate({p.name: np.asarray(floats)}), dtype=bool)
            if not ok.all():
                bad = int(np.argmin(ok)) + 1
                raise ScenarioError(where if size == 1 else f"{where}[{bad}]",
                                    f"breaks mechanism {mech.id}'s rule {rule.source} (value {floats[bad - 1]!r})",
                                    f"choose {p.name} with {rule.source}")
        out[p.name] = tuple(floats)
    return out
