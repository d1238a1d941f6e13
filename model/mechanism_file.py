"""Mechanism files: a generic triggering mechanism declared in TOML (the built-ins' files and users').

A file is untrusted input: every field is checked, every formula goes through
the scenario grammar (:mod:`.expressions`: an allow-list of the AST, never
``eval``), and an error names the field (exit code 2 at the CLI).  Format, in
the paper's notation (``scenarios/mechanisms/periodic.toml`` is an example)::

    id = "periodic"
    summary = "every agent broadcasts every h seconds"
    equations = "tau_i' = -1; broadcast when tau_i <= 0; tau_i <- h_i"
    guard = "tau"                 # agent i broadcasts when this reaches <= 0
    broadcast = "sampled"         # or "continuous" (x_hat_i = x_i, no guard)
    gains = "adaptive"            # or "fixed" (eqs. (8)-(9) switched off)

    [parameters.h]                # one table per parameter
    unit = "s"
    scope = "agent"               # or "scalar"
    default = 0.05                # optional
    rules = ["h > 0"]             # comparisons in the parameter's own name
    doc = "the period"

    [states.tau]                  # at most one per-agent state (the slot of the paper's f_i)
    unit = "s"
    initial = "h"                 # in the parameters
    flow = "-1"

    [reset]                       # the states' values right after agent i broadcasts
    tau = "h"

    [[invariants]]                # expression >= 0 along every run (checked as thm1.invariants)
    label = "tau_i >= 0"
    expression = "tau"

Formulas read :data:`~.mechanism.VOCABULARY`, the state and the parameters.
"""

from __future__ import annotations

import keyword
import math

from .errors import InputError, ScenarioError
from .expressions import _FUNCTIONS, parse_condition, parse_expression
from .mechanism import (GLOBAL_NAMES, MAX_PARAMETERS, MAX_TEXT, VOCABULARY, Broadcast, Gains, InvariantSpec, Law,
                        Mechanism, ParameterSpec, Scope, StateSpec)

_TOP = ("id", "summary", "equations", "guard", "broadcast", "gains", "parameters", "states", "reset", "invariants")
_PARAM_KEYS = ("unit", "scope", "default", "rules", "doc")
_STATE_KEYS = ("unit", "initial", "flow", "doc")


def mechanism_from_dict(data: object, *, source: str = "<mechanism>", field: str = "mechanism") -> Mechanism:
    """Validate a mechanism file's mapping and build its :class:`~.mechanism.Mechanism` (``Law.GENERIC``).

    Raises
    ------
    ScenarioError, ExpressionError
        One line naming the field (``mechanism.states.tau.flow``) and what is wrong.
    """
    top = _table(data, field, _TOP)
    mid = _text(top.get("id"), f"{field}.id", required=True, limit=40)
    if not all(c.isalnum() or c in "-_" for c in mid):
        raise ScenarioError(f"{field}.id", f"{mid!r} may hold only letters, digits, - and _", 'e.g. "my-trigger"')
    summary = _text(top.get("summary", ""), f"{field}.summary")
    equations = _text(top.get("equations", ""), f"{field}.equations")
    broadcast = _enum(Broadcast, top.get("broadcast", "sampled"), f"{field}.broadcast")
    gains = _enum(Gains, top.get("gains", "adaptive"), f"{field}.gains")
    params = _parameters(top.get("parameters", {}), f"{field}.parameters")
    pnames = tuple(p.name for p in params)
    state = _state(top.get("states", {}), top.get("reset", {}), pnames, field)
    names = tuple(VOCABULARY) + pnames + ((state.name,) if state else ())
    guard = None
    if broadcast is Broadcast.SAMPLED:
        if "guard" not in top:
            raise ScenarioError(f"{field}.guard", "is missing: a sampled mechanism says when agent i broadcasts",
                                'e.g. guard = "eps - abs(e)"')
        guard = _formula(top["guard"], f"{field}.guard", names, what="one formula (one scalar per agent)")
    elif "guard" in top:
        raise ScenarioError(f"{field}.guard", "a continuous mechanism never broadcasts: it has no guard", "drop it")
    if broadcast is Broadcast.CONTINUOUS and state is not None and state.reset is not None:
        raise ScenarioError(f"{field}.reset", "a continuous mechanism has no broadcasts to reset on", "drop it")
    invariants = _invariants(top.get("invariants", []), names, f"{field}.invariants")
    return Mechanism(mid, summary, equations, Law.GENERIC, None, gains, broadcast, params, state, guard, invariants,
                     source, _plain(data))


def _table(value: object, field: str, allowed) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(field, f"expected a table, got {type(value).__name__}")
    for key in value:
        if key not in allowed:
            raise ScenarioError(f"{field}.{key}", "is not a known key", f"use one of: {', '.join(allowed)}")
    return value


def _text(value: object, field: str, required: bool = False, limit: int = MAX_TEXT) -> str:
    if value is None and not required:
        return ""
    if not isinstance(value, str) or (required and not value.strip()):
        raise ScenarioError(field, "expected a non-empty string" if required else "expected a string")
    if len(value) > limit or not value.isprintable():
        raise ScenarioError(field, f"must be printable text of at most {limit} characters")
    return value


def _enum(kind, value: object, field: str):
    try:
        return kind(value)
    except ValueError:
        allowed = ", ".join(repr(k.value) for k in kind)
        raise ScenarioError(field, f"{value!r} is not one of {allowed}") from None


def _name(key: object, field: str) -> str:
    if not isinstance(key, str) or not key.isidentifier() or keyword.iskeyword(key) or len(key) > 30:
        raise ScenarioError(field, f"{key!r} is not a valid name", "use letters, digits and _")
    if key in GLOBAL_NAMES:
        raise ScenarioError(field, f"{key!r} names global information (Table 1: no global information)",
                            "use a quantity agent i knows")
    if key in VOCABULARY or key in _FUNCTIONS or key in ("pi",):
        raise ScenarioError(field, f"{key!r} is already a name of the grammar", "choose another name")
    return key


def _parameters(value: object, field: str) -> tuple:
    table = _table(value, field, tuple(value) if isinstance(value, dict) else ())
    if len(table) > MAX_PARAMETERS:
        raise ScenarioError(field, f"has {len(table)} parameters, more than {MAX_PARAMETERS}")
    out = []
    for key, spec in table.items():
        where = f"{field}.{_name(key, f'{field}.{key}')}"
        spec = _table(spec, where, _PARAM_KEYS)
        unit = _text(spec.get("unit"), f"{where}.unit", required=True, limit=20)
        scope = _enum(Scope, spec.get("scope", "agent"), f"{where}.scope")
        default = spec.get("default")
        if default is not None and (isinstance(default, bool) or not isinstance(default, (int, float))
                                    or not math.isfinite(float(default)) or abs(float(default)) > 1e12):
            raise ScenarioError(f"{where}.default", f"expected a finite number of magnitude <= 1e12, got {default!r}")
        rules = spec.get("rules", [])
        if not isinstance(rules, list) or not all(isinstance(r, str) for r in rules) or len(rules) > 8:
            raise ScenarioError(f"{where}.rules", "expected a list of at most 8 comparisons, e.g. [\"h > 0\"]")
        parsed = tuple(parse_condition(r, field=f"{where}.rules[{k}]", names=(key,)) for k, r in enumerate(rules, 1))
        out.append(ParameterSpec(key, unit, scope, None if default is None else float(default), parsed,
                                 _text(spec.get("doc", ""), f"{where}.doc")))
        if default is not None:
            for k, rule in enumerate(parsed, 1):
                if not bool(rule.evaluate({key: float(default)})):
                    raise ScenarioError(f"{where}.default", f"{default!r} breaks the rule {rule.source}")
    return tuple(out)


def _formula(value: object, field: str, names: tuple, what: str = "a formula"):
    if not isinstance(value, str):
        raise ScenarioError(field, f"expected {what}, got {type(value).__name__}", 'write e.g. "eps - abs(e)"')
    return parse_expression(value, field=field, names=names)


def _state(states: object, reset: object, pnames: tuple, field: str) -> StateSpec | None:
    states = _table(states, f"{field}.states", tuple(states) if isinstance(states, dict) else ())
    reset = _table(reset, f"{field}.reset", tuple(reset) if isinstance(reset, dict) else ())
    for key in reset:
        if key not in states:
            raise ScenarioError(f"{field}.reset.{key}", f"resets {key!r}, which is not a declared state",
                                f"declare [states.{key}] or drop the reset")
    if len(states) > 1:
        raise ScenarioError(f"{field}.states", f"declares {len(states)} states; a mechanism has at most one per "
                            "agent (the slot of the paper's f_i)", "combine them into one state")
    if not states:
        return None
    (key, spec), = states.items()
    where = f"{field}.states.{_name(key, f'{field}.states.{key}')}"
    if key in pnames:
        raise ScenarioError(where, f"{key!r} is also a parameter's name", "rename one of them")
    spec = _table(spec, where, _STATE_KEYS)
    if "flow" not in spec:
        raise ScenarioError(f"{where}.flow", "is missing: every state needs a flow (its d/dt between broadcasts)",
                            'e.g. flow = "-1"')
    if "initial" not in spec:
        raise ScenarioError(f"{where}.initial", "is missing: every state needs an initial value", 'e.g. initial = "h"')
    names = tuple(VOCABULARY) + pnames + (key,)
    initial = _formula(spec["initial"], f"{where}.initial", pnames)
    flow = _formula(spec["flow"], f"{where}.flow", names)
    after = _formula(reset[key], f"{field}.reset.{key}", names) if key in reset else None
    if after is not None and after.names & {"q", "d2", "csum"}:
        # jump maps are one per agent for the whole run; these names change with the topology phase
        raise ScenarioError(f"{field}.reset.{key}", "reads q, d2 or csum, which depend on the active edges",
                            "reset to a formula of the state, the parameters, t, e, x and xhat")
    return StateSpec(key, _text(spec.get("unit"), f"{where}.unit", required=True, limit=20), initial, flow, after,
                     _text(spec.get("doc", ""), f"{where}.doc"))


def _invariants(value: object, names: tuple, field: str) -> tuple:
    if not isinstance(value, list) or len(value) > 8:
        raise ScenarioError(field, "expected a list of at most 8 tables [[invariants]]")
    out = []
    for k, item in enumerate(value, 1):
        where = f"{field}[{k}]"
        item = _table(item, where, ("label", "expression", "doc"))
        if "expression" not in item:
            raise ScenarioError(f"{where}.expression", "is missing", 'e.g. expression = "chi" (chi >= 0)')
        out.append(InvariantSpec(_text(item.get("label"), f"{where}.label", required=True, limit=80),
                                 _formula(item["expression"], f"{where}.expression", names),
                                 _text(item.get("doc", ""), f"{where}.doc")))
    return tuple(out)


def _plain(data: dict) -> dict:
    """A JSON-able copy of the file's mapping (what a run folder embeds)."""
    import json
    try:
        return json.loads(json.dumps(data, allow_nan=False))
    except (TypeError, ValueError) as err:
        raise ScenarioError("mechanism", f"holds a value that is not plain TOML data: {err}") from None


__all__ = ["mechanism_from_dict", "InputError"]
