"""From a loaded run folder to the values the report template prints.

Everything is computed here (tables, summaries, the date) so that the
template only lays out; the result depends only on the run folder, the
options and ``SOURCE_DATE_EPOCH``, which makes the ``.tex`` reproducible.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from .figures import agent_ranges
from .equations import align_rows, closed_loop_equations, reference_equations, uniform
from .inputs import RunInputs
from .latex import Tex, escape, escape_code, fixed, num

__all__ = ["PAPER_TABLE2", "FigureRef", "report_date", "git_commit", "build_context",
           "table2_rows", "verification_section", "describe_where"]

# The paper's Table 2 (Section IV): low_i and min_i in 1e-4 s, total_i events.
PAPER_TABLE2 = {
    "low": (16, 36, 15, 31, 32, 32, 48, 15),
    "min": (35, 38, 32, 33, 33, 71, 59, 32),
    "total": (950, 566, 986, 609, 540, 912, 526, 946),
}


@dataclass(frozen=True)
class FigureRef:
    """A figure file of the report and its caption.

    Parameters
    ----------
    file : str
        File name inside the report's figure folder.
    caption : Tex
    label : str
    width : float
        Fraction of the text width.
    """

    file: str
    caption: Tex
    label: str
    width: float = 1.0


def report_date(summary: Mapping, environ: Mapping[str, str] | None = None) -> str:
    """ISO date of the report.

    ``SOURCE_DATE_EPOCH`` (reproducible builds) wins; then a date recorded in
    the run's summary (``date`` or ``created``); otherwise today (UTC).
    """
    environ = os.environ if environ is None else environ
    epoch = environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            return _dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc).date().isoformat()
        except (ValueError, OverflowError, OSError):
            pass  # a malformed value is ignored, as reproducible-builds.org recommends
    for key in ("date", "created"):
        value = summary.get(key)
        if isinstance(value, str) and value:
            return value[:10]
    return _dt.datetime.now(_dt.timezone.utc).date().isoformat()


def git_commit() -> str | None:
    """``git rev-parse HEAD`` of the package's checkout, or None (not a checkout, no git)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    sha = out.stdout.strip()
    return sha if len(sha) == 40 and all(c in "0123456789abcdef" for c in sha) else None


# --------------------------------------------------------------------------
# Parameter tables
# --------------------------------------------------------------------------
def _scalar_rows(inputs: RunInputs) -> list[tuple[Tex, Tex, str]]:
    sc = inputs.scenario
    p = sc.parameters
    rows = [
        (Tex(r"$n$"), num(sc.n_agents), "number of agents"),
        (Tex(r"$t_f$"), Tex(f"{num(sc.t_final)} s"), "horizon"),
        (Tex(r"$\gamma$"), num(p.gamma), "eq. (2)"),
        (Tex(r"$\mu_1$, $\mu_2$"), Tex(f"{num(p.mu1)}, {num(p.mu2)}"), r"eq. (3): mu(t) = mu1 exp(-mu2 t)"),
    ]
    for sym, key, src in ((r"$\bar f_i$", "fbar", "eq. (5)"), (r"$\delta_i$", "delta", "eq. (5)"),
                          (r"$\alpha_i$", "alpha", "eq. (6)"), (r"$\beta_i$", "beta", "eq. (6)"),
                          (r"$\sigma_{ij}$", "sigma", "eq. (8)"), (r"$\nu_{ij}$", "nu", "eq. (9)")):
        common = uniform(getattr(p, key))
        rows.append((Tex(sym), num(common) if common is not None else Tex("see below"), src))
    rows.append((Tex("seed"), num(sc.seed), "random initial values"))
    for sym, v in ((r"$\epsilon_1$", sc.bounds.eps1), (r"$\epsilon_2$", sc.bounds.eps2)):
        rows.append((Tex(sym), num(v), "Assumption 2 (bound)"))
    return rows


def _agent_rows(inputs: RunInputs) -> list[list[Tex]]:
    sc, p = inputs.scenario, inputs.scenario.parameters
    return [[num(i + 1), num(p.fbar[i]), num(p.delta[i]), num(p.alpha[i]), num(p.beta[i]), fixed(sc.z0[i], 4)]
            for i in range(sc.n_agents)]


def _edge_rows(inputs: RunInputs) -> list[list[Tex]]:
    sc, p = inputs.scenario, inputs.scenario.parameters
    rows = []
    for k, (i, j) in enumerate(sc.edges):
        phases = [str(m + 1) for m, ph in enumerate(sc.phases) if (i, j) in ph.edges]
        rows.append([Tex(f"{i + 1}--{j + 1}"), num(p.sigma[k]), num(p.nu[k]), fixed(sc.c0[k], 4),
                     fixed(sc.c_hat0[k], 4), escape(", ".join(phases))])
    return rows


def _phase_rows(inputs: RunInputs) -> list[dict]:
    sc = inputs.scenario
    out = []
    for k, ph in enumerate(sc.phases):
        start, end = sc.phase_interval(k)
        comps = sc.phase_components(k)
        out.append({
            "index": k + 1, "start": num(start), "end": num(end),
            "edges": escape(", ".join(f"{i + 1}-{j + 1}" for i, j in ph.edges)),
            "components": escape("; ".join("{" + ", ".join(str(a + 1) for a in c) + "}" for c in comps)),
            "connected": len(comps) == 1,
        })
    return out


# --------------------------------------------------------------------------
# Table 2
# --------------------------------------------------------------------------
def _low_from_entry(entry: object) -> tuple[int | None, float | None]:
    """(agent, low_i in 1e-4 s) of one verification table2 entry, defensively."""
    if not isinstance(entry, Mapping):
        return None, None
    agent = entry.get("agent")
    agent = int(agent) if isinstance(agent, (int, float)) and not isinstance(agent, bool) else None
    for key, value in entry.items():
        k = str(key).lower()
        if not k.startswith("low") or not isinstance(value, (int, float)) or isinstance(value, bool):
            continue
        if not math.isfinite(value):
            return agent, None
        # a key naming the 1e-4 s unit carries it; plain 'low'/'low_i' is in seconds like summary.json
        scaled = any(tag in k for tag in ("1e-4", "1e4", "e4", "_e-4"))
        return agent, float(value) if scaled else float(value) * 1e4
    return agent, None


def _low_values(verification: Mapping | None, n: int) -> list[float | None]:
    lows: list[float | None] = [None] * n
    table = verification.get("table2") if isinstance(verification, Mapping) else None
    entries = list(table.values()) if isinstance(table, Mapping) else table
    if not isinstance(entries, list):
        return lows
    for pos, entry in enumerate(entries):
        agent, low = _low_from_entry(entry)
        agent = agent if agent is not None else pos + 1
        if 1 <= agent <= n:
            lows[agent - 1] = low
    return lows


def table2_rows(inputs: RunInputs) -> list[dict]:
    """Per agent: low_i, min_i (1e-4 s) and total_i of this run, and the paper's when it applies.

    Notes
    -----
    ``min_i`` and ``total_i`` come from ``summary.json`` (events after
    t = 0); ``low_i = fbar_i / (eta_bar_i + delta_i)`` (the paper's eq. (33))
    from ``verification.json`` when the run was verified.
    """
    agents = inputs.summary.get("agents", [])
    lows = _low_values(inputs.verification, len(agents))
    paper = inputs.is_paper and len(agents) == len(PAPER_TABLE2["low"])
    rows = []
    for k, a in enumerate(agents):
        mn = a.get("min_interval")
        row = {"agent": int(a.get("agent", k + 1)), "low": fixed(lows[k], 2),
               "min": fixed(None if mn is None else mn * 1e4, 2), "total": num(int(a.get("events", 0)))}
        if paper:
            row.update({f"paper_{key}": num(vals[k]) for key, vals in PAPER_TABLE2.items()})
        rows.append(row)
    return rows


# --------------------------------------------------------------------------
# Verification
# --------------------------------------------------------------------------
def describe_where(where: object) -> Tex:
    """A check's location (a ``Location.to_dict()`` mapping or a string) as escaped text."""
    if where is None:
        return Tex("--")
    if not isinstance(where, Mapping):
        return escape(where)
    parts = []
    if isinstance(where.get("t"), (int, float)):
        parts.append(f"t={where['t']:.6g}")
    if where.get("j") is not None:
        parts.append(f"j={where['j']}")
    if where.get("agent") is not None:
        parts.append(f"agent {where['agent']}")
    if isinstance(where.get("edge"), Sequence) and len(where["edge"]) == 2:
        parts.append(f"edge {where['edge'][0]}-{where['edge'][1]}")
    if isinstance(where.get("component"), Sequence) and where.get("agent") is None:
        parts.append("component " + agent_ranges([a for a in where["component"] if isinstance(a, int)]))
    if where.get("phase") is not None:
        parts.append(f"phase {where['phase']}")
    if where.get("step"):
        parts.append(str(where["step"]))
    known = {"t", "j", "agent", "edge", "component", "phase", "step"}
    parts += [f"{k}={v}" for k, v in where.items() if k not in known]
    return escape(", ".join(parts) or "--")


def _margin(value: object) -> Tex:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return num(float(value), 3)
    return Tex("--")


def _check_row(check: object, k: int) -> dict:
    c = check if isinstance(check, Mapping) else {}
    status = str(c.get("status", "unknown")).lower()
    return {"id": escape_code(c.get("id", f"check {k}")), "claim": escape(c.get("claim", "")),
            "equation": escape(c.get("equation", "")), "status": status, "margin": _margin(c.get("margin")),
            "where": describe_where(c.get("where")), "points": num(c.get("points")) if c.get("points") is not None
            else Tex("--"), "reason": escape(c.get("reason", ""))}


def _constant_table(constants: object) -> tuple[list[Tex], list[tuple[Tex, list[Tex]]]]:
    """Columns (components) and rows (constant, values) of the proof's constants, whatever their nesting."""
    if isinstance(constants, Mapping):
        nested = [v for v in constants.values() if isinstance(v, list) and any(isinstance(x, Mapping) for x in v)]
        items = ([(_component_label(c, k), c) for k, c in enumerate(nested[0], 1)] if nested
                 else list(constants.items()))
    elif isinstance(constants, list):
        items = [(_component_label(c, k), c) for k, c in enumerate(constants, 1)]
    else:
        return [], []
    if items and not any(isinstance(v, Mapping) for _, v in items):
        items = [("all", dict(items))]
    columns, values = [], []
    for label, body in items:
        if not isinstance(body, Mapping):
            continue
        columns.append(escape(label))
        values.append({str(k): v for k, v in body.items() if _is_number(v) or isinstance(v, bool)})
    names = list(dict.fromkeys(name for v in values for name in v if name not in ("phase",)))
    rows = [(escape_code(name), [num(v.get(name), 4) if name in v else Tex("--") for v in values]) for name in names]
    return columns, rows


def _component_label(entry: object, k: int) -> str:
    if isinstance(entry, Mapping):
        comp = entry.get("component") or entry.get("agents")
        phase = entry.get("phase")
        if isinstance(comp, Sequence) and not isinstance(comp, str):
            text = "agents " + agent_ranges([int(a) for a in comp if isinstance(a, (int, float))])
        else:
            text = str(comp) if comp is not None else f"#{k}"
        return f"phase {phase}, {text}" if phase is not None else text
    return f"#{k}"


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _verdict(rows: list[dict]) -> Tex:
    by = {s: [r for r in rows if r["status"] == s] for s in ("pass", "fail", "inconclusive")}
    other = [r for r in rows if r["status"] not in by]
    text = (f"Of {len(rows)} checks, {len(by['pass'])} hold on this run, {len(by['fail'])} fail and "
            f"{len(by['inconclusive']) + len(other)} are inconclusive.")
    parts = [escape(text)]
    for status, label in (("fail", "Failing"), ("inconclusive", "Inconclusive")):
        items = by[status] + (other if status == "inconclusive" else [])
        if items:
            # ids and reasons are escaped already
            listed = "; ".join(f"\\texttt{{{r['id']}}}" + (f": {r['reason']}" if r["reason"] else "") for r in items)
            parts.append(Tex(f"{label}: {listed}."))
    if not by["fail"] and not by["inconclusive"] and not other and rows:
        parts.append(escape("Every checked claim of the paper holds along this trajectory, within the stated "
                            "tolerances."))
    return Tex(" ".join(parts))


def verification_section(inputs: RunInputs) -> dict:
    """The verification table, constants and summary; ``available`` False when not verified."""
    v = inputs.verification
    checks = v.get("checks") if isinstance(v, Mapping) else None
    if not isinstance(checks, list):
        why = inputs.verification_problem or ("verification.json is missing" if v is None
                                              else "verification.json has no list of checks")
        return {"available": False, "why": why, "checks": [], "columns": [], "constants": [], "verdict": Tex(""),
                "notes": []}
    rows = [_check_row(c, k) for k, c in enumerate(checks, 1)]
    columns, constants = _constant_table(v.get("constants"))
    notes = [n for n in (v.get("notes") or []) if isinstance(n, str)] if isinstance(v.get("notes"), list) else []
    return {"available": True, "why": "", "checks": rows, "columns": columns, "constants": constants,
            "verdict": _verdict(rows), "notes": notes}


# --------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------
def _kv_rows(table: object) -> list[tuple[Tex, Tex]]:
    if not isinstance(table, Mapping):
        return []
    return [(escape(str(k).replace("_", " ")), num(v) if not isinstance(v, (list, dict)) else escape(v))
            for k, v in table.items()]


def solver_section(summary: Mapping) -> dict:
    """Settings, statistics, termination and wall time of the run."""
    return {"settings": _kv_rows(summary.get("solver")), "stats": _kv_rows(summary.get("stats")),
            "termination": escape(summary.get("termination_message", summary.get("termination", "unknown"))),
            "t_end": num(summary.get("t_end")), "wall_time": fixed(summary.get("wall_time"), 2)}


# --------------------------------------------------------------------------
# Everything
# --------------------------------------------------------------------------
def build_context(inputs: RunInputs, figures: Sequence[FigureRef], figure_dir: str,
                  environ: Mapping[str, str] | None = None) -> dict:
    """The template's context for one run.

    Parameters
    ----------
    inputs : RunInputs
    figures : sequence of FigureRef
        In report order; the first is the topology figure.
    figure_dir : str
        Folder of the figure files relative to the ``.tex`` (``\\graphicspath``).
    environ : mapping, optional
        Environment for ``SOURCE_DATE_EPOCH`` (default ``os.environ``).
    """
    s, sc = inputs.summary, inputs.scenario
    versions = s.get("versions") if isinstance(s.get("versions"), Mapping) else {}
    return {
        "name": sc.name, "date": report_date(s, environ), "commit": git_commit(),
        "versions": [(escape(k), escape(v)) for k, v in versions.items()],
        "scenario_hash": escape(s.get("scenario_hash") or sc.content_hash()),
        "is_paper": inputs.is_paper, "notes": list(sc.notes),
        "equations_tex": align_rows(closed_loop_equations(sc)), "references": reference_equations(sc),
        "references_tex": align_rows(reference_equations(sc)),
        "scalars": _scalar_rows(inputs), "agent_rows": _agent_rows(inputs), "edge_rows": _edge_rows(inputs),
        "phases": _phase_rows(inputs), "n_agents": sc.n_agents,
        "figure_dir": Tex(figure_dir.rstrip("/") + "/"), "topology_figure": figures[0], "figures": list(figures[1:]),
        "table2": table2_rows(inputs), "paper_table2": inputs.is_paper and len(s.get("agents", [])) == 8,
        "verified": verification_section(inputs), "solver": solver_section(s),
    }
