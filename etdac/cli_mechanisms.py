"""``etdac mechanisms [FILE.toml] [--json]``: the triggering mechanisms, or the check of a mechanism file.

Without FILE: every built-in mechanism (``[mechanism] name = "ID"`` in a
scenario, ``--set 'mechanism.name="ID"'``) with its one-line summary, its law
in the paper's notation, its parameters (unit, scope, default, rules), its
state and the invariants ``etdac verify`` checks, and the checks that do not
apply to it.  With FILE: the file is read and validated as a scenario's
``[mechanism] file = "FILE"`` is (the same guards and messages), then listed.
Exit codes: 0 listed, 2 bad input (one line naming the field).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: What the paper's law reads instead of mechanism parameters (the scenario's [parameters]).
_PAPER_PARAMETERS = "the scenario's [parameters]: fbar, delta, alpha, beta (eqs. 5-6), sigma, nu (eqs. 8-9)"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``mechanisms``; returns the parser."""
    p = subparsers.add_parser("mechanisms", help="list the built-in triggering mechanisms, or check a mechanism file",
                              description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE.toml", nargs="?", default=None,
                   help="a mechanism file to validate and list (default: list the built-ins)")
    p.add_argument("--json", action="store_true", help="print JSON (one object with a list of mechanisms)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``etdac mechanisms``; returns 0 (bad input raises InputError: exit 2)."""
    from .model.mechanisms import DEFAULT_ID, builtins
    mechs = [read_file(args.file)] if args.file else list(builtins().values())
    if args.json:
        print(json.dumps({"mechanisms": [describe(m, m.id == DEFAULT_ID and not args.file) for m in mechs]},
                         indent=1))
    else:
        if args.file:
            print(f"{args.file}: a valid mechanism file")
        for m in mechs:
            print(text(describe(m, m.id == DEFAULT_ID and not args.file)))
    return 0


def read_file(name: str):
    """The mechanism of file ``name``, read and validated as a scenario's ``[mechanism] file`` is."""
    from .model.mechanism_file import mechanism_from_dict
    from .model.readfile import inline_mechanism_file
    data = {"mechanism": {"file": name}}
    inline_mechanism_file(data, Path.cwd())
    return mechanism_from_dict(data["mechanism"]["definition"], source=name, field="mechanism")


def describe(m, default: bool = False) -> dict:
    """The JSON form of one mechanism (every number with its unit)."""
    from .verification import CHECK_IDS
    params = [{"name": p.name, "unit": p.unit, "scope": p.scope.value, "default": p.default,
               "rules": [r.source for r in p.rules], "doc": p.doc} for p in m.parameters]
    state = None
    if m.state is not None:
        s = m.state
        state = {"name": s.name, "unit": s.unit, "initial": s.initial.source, "flow": s.flow.source,
                 "reset": s.reset.source if s.reset is not None else None, "doc": s.doc}
    skipped: dict = {}
    for cid in CHECK_IDS:
        why = m.not_applicable(cid)
        if why:
            skipped.setdefault(why, []).append(cid)
    return {"id": m.id, "default": default, "summary": m.summary, "equations": m.equations, "law": m.law.value,
            "gains": m.gains.value, "broadcast": m.broadcast.value, "source": m.source,
            "guard": m.guard.source if m.guard is not None else None,
            "parameters": params, "reads": _PAPER_PARAMETERS if m.law.value == "paper" else None,
            "state": state, "invariants": [{"label": i.label, "expression": i.expression.source} for i in m.invariants],
            "not_applicable": [{"checks": ids, "reason": why} for why, ids in skipped.items()]}


def text(d: dict) -> str:
    """The lines ``etdac mechanisms`` prints for one mechanism (:func:`describe`'s form)."""
    out = [f"{d['id']}{' (default)' if d['default'] else ''}: {d['summary']}",
           f"  law: {d['equations']}",
           f"  gains {d['gains']}, broadcast {d['broadcast']}" + (f"; broadcast when {d['guard']} <= 0"
                                                                  if d["guard"] else "")]
    if d["reads"]:
        out.append(f"  parameters: {d['reads']}")
    for p in d["parameters"]:
        unit = "" if p["unit"] == "-" else f" {p['unit']}"     # "-": dimensionless
        default = "no default" if p["default"] is None else f"default {p['default']:g}{unit}"
        rules = f", {', '.join(p['rules'])}" if p["rules"] else ""
        out.append(f"  parameter {p['name']} [{p['unit']}], {p['scope']}, {default}{rules}"
                   + (f": {p['doc']}" if p["doc"] else ""))
    if d["state"]:
        s = d["state"]
        reset = f", after a broadcast {s['name']} <- {s['reset']}" if s["reset"] else ""
        out.append(f"  state {s['name']} [{s['unit']}]: {s['name']}(0) = {s['initial']}, "
                   f"d{s['name']}/dt = {s['flow']}{reset}")
    for inv in d["invariants"]:
        out.append(f"  invariant {inv['label']} ({inv['expression']} >= 0, checked by thm1.invariants)")
    for na in d["not_applicable"]:
        out.append(f"  not applicable: {', '.join(na['checks'])} ({na['reason']})")
    return "\n".join(out)
