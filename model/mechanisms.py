"""The built-in triggering mechanisms, and the one place a scenario's ``[mechanism]`` is resolved.

``xu-dynamic`` (the paper, the default), ``static`` and ``fixed-gain`` are the
paper's law with one part switched off (:class:`~.mechanism.Law.PAPER`).
``threshold``, ``periodic``, ``continuous`` and ``girard`` are files in
``etdac/data/mechanisms/``, read by the same code as a user's mechanism file.
"""

from __future__ import annotations

import functools
import tomllib
from importlib import resources

from .errors import ScenarioError
from .mechanism import Gains, Law, Mechanism, Trigger, check_parameter_values
from .mechanism_file import mechanism_from_dict

XU_DYNAMIC = Mechanism(
    "xu-dynamic", "the paper's dynamic event-triggered mechanism (the default)",
    "f_i' = min{eta_i, 0} - delta_i, f_i(0) = fbar_i (5); eta_i = alpha_i sum_j q_ij - beta_i sum_j a_ij c_ij |e_i| "
    "(6); broadcast when f_i <= 0 (7), then f_i <- fbar_i; c_ij, c_hat_ij by (8)-(9)",
    Law.PAPER, Trigger.DYNAMIC)
STATIC = Mechanism(
    "static", "the paper's input and gains; broadcast when eta_i <= 0 (eq. 6 without f_i)",
    "broadcast when eta_i(t) = alpha_i sum_j q_ij - beta_i sum_j a_ij c_ij |e_i| <= 0 (6); c_ij, c_hat_ij by (8)-(9)",
    Law.PAPER, Trigger.STATIC)
FIXED_GAIN = Mechanism(
    "fixed-gain", "the paper's dynamic trigger with constant gains c_ij = c_ij(0) (eqs. 8-9 switched off)",
    "f_i by (5)-(7) as in xu-dynamic; c_ij(t) = c_ij(0), c_hat_ij(t) = c_hat_ij(0)",
    Law.PAPER, Trigger.DYNAMIC, Gains.FIXED)

_PAPER_LAWS = {m.id: m for m in (XU_DYNAMIC, STATIC, FIXED_GAIN)}
_FILES = ("threshold", "periodic", "continuous", "girard")
DEFAULT_ID = XU_DYNAMIC.id


@functools.cache
def builtins() -> dict:
    """Every built-in mechanism by id, the paper's first."""
    out = dict(_PAPER_LAWS)
    for name in _FILES:
        text = resources.files("etdac").joinpath("data", "mechanisms", f"{name}.toml").read_text(encoding="utf-8")
        out[name] = mechanism_from_dict(tomllib.loads(text), source="built-in")
    return out


def builtin(name: object, field: str = "mechanism.name") -> Mechanism:
    """The built-in ``name``; ScenarioError naming ``field`` for anything else."""
    table = builtins()
    if not isinstance(name, str) or name not in table:
        raise ScenarioError(field, f"{name!r} is not a built-in mechanism", f"use one of: {', '.join(table)} "
                            "(or mechanism.file = \"PATH.toml\"; etdac mechanisms lists them)")
    return table[name]


def resolve(value: object, n_agents: int) -> tuple:
    """A scenario's ``[mechanism]`` table -> ``(Mechanism, parameter values)``.

    ``value`` has ``name`` (a built-in) or ``definition`` (a mechanism file's
    table; :func:`~.scenario.read_scenario_file` turns ``file`` into it), and
    optionally ``parameters``.  The values are name -> tuple of floats, rules
    applied (:func:`~.mechanism.check_parameter_values`).
    """
    if value is None:
        return XU_DYNAMIC, {}
    if not isinstance(value, dict):
        raise ScenarioError("mechanism", f"expected a table, got {type(value).__name__}",
                            'write [mechanism] name = "static"')
    for key in value:
        if key not in ("name", "file", "definition", "parameters", "source"):
            raise ScenarioError(f"mechanism.{key}", "is not a known key", "use name, file or parameters")
    if "file" in value:
        raise ScenarioError("mechanism.file", "is resolved only when the scenario is read from a file",
                            "load the scenario with load_scenario(path), or give mechanism.name")
    if ("name" in value) == ("definition" in value):
        raise ScenarioError("mechanism", "needs exactly one of name (a built-in) and file (a mechanism file)",
                            'e.g. name = "periodic"')
    if "name" in value:
        mech = builtin(value["name"])
    else:
        label = value.get("source", "file")
        if not isinstance(label, str) or len(label) > 200 or not label.isprintable():
            raise ScenarioError("mechanism.source", "expected the mechanism file's name (printable, <= 200 characters)")
        mech = mechanism_from_dict(value["definition"], source=label,
                                   field="mechanism.definition")
    params = value.get("parameters", {})
    if not isinstance(params, dict):
        raise ScenarioError("mechanism.parameters", "expected a table of name = value")
    if mech.law is Law.PAPER and params:
        raise ScenarioError("mechanism.parameters", f"mechanism {mech.id} reads the scenario's [parameters] "
                            "(fbar, delta, alpha, beta, sigma, nu)", "set those instead")
    return mech, check_parameter_values(mech, params, n_agents, "mechanism.parameters")


def to_table(mech: Mechanism, values: dict) -> dict | None:
    """The scenario file form of a mechanism choice (None for the default: files stay as they were)."""
    if mech is XU_DYNAMIC or (mech.law is Law.PAPER and mech.id == DEFAULT_ID):
        return None
    out: dict = ({"name": mech.id} if mech.source == "built-in"
                 else {"definition": mech.definition, "source": mech.source})
    if values:
        out["parameters"] = {k: (v[0] if len(v) == 1 else list(v)) for k, v in values.items()}
    return out
