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

import numpy as np

from ..integrators.settings import Backend, SolverSettings
from ..verification.report import VerificationReport
from ..verification.result import CheckResult, Location, Status
from .figures import agent_ranges
from .equations import align_rows, closed_loop_equations, mechanism_summary, reference_equations, uniform
from .inputs import RunInputs
from .latex import Tex, escape, fixed, math_num, num
from .paper_diff import paper_differences, title_changes
from .prose import prose_tex, symbol_tex
from .tables import CAP_ROWS, CappedTable, cap_rows

__all__ = ["PAPER_TABLE2", "FigureRef", "report_date", "git_commit", "build_context",
           "table2_rows", "table2_section", "paper_comparison", "verification_section", "describe_where"]

# The paper's Table 2 (Section IV): low_i and min_i in 1e-4 s (shown in ms), total_i events.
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
        (Tex(r"$\mu_1$, $\mu_2$"), Tex(f"{num(p.mu1)}, {num(p.mu2)}"), Tex(r"eq. (3): $\mu(t) = \mu_1 e^{-\mu_2 t}$")),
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


def _min_intervals(inputs: RunInputs) -> list[float | None]:
    """min_i per agent [s] from ``summary.json`` (None where an agent did not broadcast twice)."""
    agents = inputs.summary.get("agents", [])
    out: list[float | None] = [None] * inputs.scenario.n_agents
    for k, a in enumerate(agents):
        i = int(a.get("agent", k + 1)) - 1
        if 0 <= i < len(out) and isinstance(a.get("min_interval"), (int, float)):
            out[i] = float(a["min_interval"])
    return out


def _agent_table(inputs: RunInputs) -> CappedTable:
    sc, p = inputs.scenario, inputs.scenario.parameters
    rows = [[num(i + 1), num(p.fbar[i]), num(p.delta[i]), num(p.alpha[i]), num(p.beta[i]), fixed(sc.z0[i], 4)]
            for i in range(sc.n_agents)]
    mins = _min_intervals(inputs)
    return cap_rows(rows, [p.fbar, p.delta, p.alpha, p.beta, sc.z0], [None if m is None else -m for m in mins],
                    "agents", "agents with the shortest min_i (as in Table 2)")


def _edge_table(inputs: RunInputs) -> CappedTable:
    """Per-edge parameters; a large network lists the edges whose gain grew most (max_t c_ij, last column).

    A superset edge that no phase uses (a_ij = 0 throughout) is left out: its gains feed nothing.
    """
    sc, p = inputs.scenario, inputs.scenario.parameters
    c, pairs = np.asarray(inputs.trajectory["c"]), np.asarray(inputs.trajectory["pairs"]).reshape(-1, 2)
    col = {(int(i) - 1, int(j) - 1): k for k, (i, j) in enumerate(pairs)}
    used = [(k, e) for k, e in enumerate(sc.edges) if any(e in ph.edges for ph in sc.phases)]
    cmax = [float(np.max(c[:, col[e]])) if e in col and c.shape[0] else None for _, e in used]
    capped = len(used) > CAP_ROWS
    rows = []
    for m, (k, (i, j)) in enumerate(used):
        phases = [str(q + 1) for q, ph in enumerate(sc.phases) if (i, j) in ph.edges]
        rows.append([Tex(f"{i + 1}--{j + 1}"), num(p.sigma[k]), num(p.nu[k]), fixed(sc.c0[k], 4),
                     fixed(sc.c_hat0[k], 4), escape(", ".join(phases))]
                    + ([fixed(cmax[m], 2)] if capped else []))
    pick = lambda a: [a[k] for k, _ in used]  # noqa: E731 - the columns of the rows kept
    return cap_rows(rows, [pick(p.sigma), pick(p.nu), pick(sc.c0), pick(sc.c_hat0), [None] * len(rows), cmax], cmax,
                    "edges", "edges whose gain c_ij grew largest over the run (max_t c_ij, last column)")


def _superset_note(sc) -> Tex | None:
    """What a declared superset means for this run (docs/graph-as-data.md), or None."""
    if sc.superset is None:
        return None
    unused = len(sc.superset) - len({e for ph in sc.phases for e in ph.edges})
    return Tex(escape(f"The scenario declares a superset of {len(sc.superset)} edges (") + r"\texttt{[graph] superset}"
               + escape("): the weights ") + "$a_{ij}$" + escape(" of each phase are inputs of the compiled model, so "
               "any graph inside it runs on the same library. The gains of the superset's ") + f"{unused}"
               + escape(" edges that no phase uses are simulated but feed nothing (") + "$a_{ij} = 0$"
               + escape(" in eqs. (3), (6), (8)); the tables and figures leave them out."))


def _phase_rows(inputs: RunInputs) -> list[dict]:
    sc = inputs.scenario
    out = []
    for k, ph in enumerate(sc.phases):
        start, end = sc.phase_interval(k)
        comps = sc.phase_components(k)
        out.append({
            "index": k + 1, "start": num(start), "end": num(end), "edges_shown": len(ph.edges) <= 40,
            "n_edges": len(ph.edges), "n_components": len(comps),
            "edges": escape(", ".join(f"{i + 1}-{j + 1}" for i, j in ph.edges)),
            "components": escape("; ".join("{" + ", ".join(str(a + 1) for a in c) + "}" for c in comps)),
            "connected": len(comps) == 1,
        })
    return out


# --------------------------------------------------------------------------
# Table 2 (every interval in ms: the unit of the CLI tables too)
# --------------------------------------------------------------------------
def paper_comparison(inputs: RunInputs) -> tuple[bool, Tex]:
    """Whether the paper's Table 2 is shown next to this run's, and if not, why (``""`` when it is).

    Only a run of the paper's Section IV scenario with the paper's parameters, references and topology is
    compared: ``etdac paper --set parameters.fbar=20`` is another experiment (:mod:`.paper_diff`).
    """
    if not inputs.is_paper:
        return False, escape(f"The scenario {inputs.scenario.name!r} is not the paper's Section IV scenario, "
                             "so there are no paper values to compare with.")
    blocking = [d for d in paper_differences(inputs.scenario) if d.blocks_comparison]
    mech = inputs.scenario.mechanism
    if not mech.is_paper:
        return False, escape(f"The paper's values are not shown: this run uses the triggering mechanism {mech.id} "
                             f"({mech.summary}), not the paper's law (eqs. (5)-(9)), so the paper's Table 2 is the "
                             "result of another experiment; and the bound low_i of eq. (33) is the paper's law's, "
                             "so only the observed columns are shown.")
    if blocking:
        listed = "; ".join(f"{d.key} = {d.value} (paper: {d.paper})" for d in blocking[:4])
        more = f" and {len(blocking) - 4} more" if len(blocking) > 4 else ""
        return False, escape(f"The paper's values are not shown: this scenario differs from the paper's Section IV "
                             f"in {listed}{more}, so the paper's Table 2 is the result of another experiment.")
    return True, Tex("")


def table2_rows(inputs: RunInputs, compare: bool | None = None) -> list[dict]:
    """Per agent: low_i, min_i (ms) and total_i of this run, and the paper's when compared.

    Notes
    -----
    ``min_i`` and ``total_i`` come from ``summary.json`` (events after
    t = 0); ``low_i = fbar_i / (eta_bar_i + delta_i)`` (the paper's eq. (33))
    from the verification report when the run was verified.  ``compare``
    defaults to :func:`paper_comparison`.
    """
    agents = inputs.summary.get("agents", [])
    v = inputs.verification
    # low_i is the paper's law's bound (33): none for another mechanism
    lows = {r.agent: r.low for r in v.table2} if v is not None and v.paper_bounds else {}
    compare = paper_comparison(inputs)[0] if compare is None else compare
    paper = compare and len(agents) == len(PAPER_TABLE2["low"])
    rows = []
    for k, a in enumerate(agents):
        agent = int(a.get("agent", k + 1))
        mn = a.get("min_interval")
        low = lows.get(agent)
        row = {"agent": agent, "low": fixed(None if low is None else low * 1e3, 3),
               "min": fixed(None if mn is None else mn * 1e3, 3), "total": num(int(a.get("events", 0)))}
        if paper:
            row.update({"paper_low": fixed(PAPER_TABLE2["low"][k] / 10, 1),
                        "paper_min": fixed(PAPER_TABLE2["min"][k] / 10, 1),
                        "paper_total": num(PAPER_TABLE2["total"][k])})
        rows.append(row)
    return rows


def totals_ratio(inputs: RunInputs, compare: bool = True) -> tuple[float, float] | None:
    """Smallest and largest total_i (this run) / total_i (paper), for a compared 20 s run."""
    agents = inputs.summary.get("agents", [])
    if not (compare and inputs.is_paper and len(agents) == 8 and inputs.t_end == 20.0):
        return None
    r = [int(a.get("events", 0)) / p for a, p in zip(agents, PAPER_TABLE2["total"])]
    return min(r), max(r)


def table2_section(inputs: RunInputs) -> dict:
    """The Table 2 section's values: the rows, whether the paper's are beside them, and the sentences around.

    ``notes`` is a list of Tex paragraphs printed after the table's introduction; a later stage can
    append one (e.g. which network a comparison used) without touching the template.
    """
    compare, why_not = paper_comparison(inputs)
    compare = compare and len(inputs.summary.get("agents", [])) == len(PAPER_TABLE2["low"])
    v = inputs.verification
    lows = {r.agent - 1: r.low for r in v.table2} if v is not None and v.paper_bounds else {}
    mins = _min_intervals(inputs)
    # worst first: the smallest margin min_i - low_i of the bound (33), else the shortest min_i
    bad = [None if m is None else -(m - lows[i]) if i in lows else -m for i, m in enumerate(mins)]
    agents = inputs.summary.get("agents", [])
    table = cap_rows(table2_rows(inputs, compare), [[lows.get(i) and lows[i] * 1e3 for i in range(len(mins))],
                                                    [m and m * 1e3 for m in mins],
                                                    [int(a.get("events", 0)) for a in agents]], bad, "agents",
                     "agents with the smallest margin min_i - low_i" if lows else "agents with the shortest min_i")
    return {"rows": table.rows, "table": table, "compare": compare, "why_not": why_not,
            "totals_ratio": totals_ratio(inputs, compare), "notes": []}


# --------------------------------------------------------------------------
# Verification (read through the typed VerificationReport only)
# --------------------------------------------------------------------------
def describe_where(where: Location | None) -> Tex:
    """Where a margin is attained: time (and hybrid index), agent / edge / component, phase."""
    if where is None:
        return Tex("--")
    parts = []
    if where.t is not None:
        parts.append(f"$t = {math_num(where.t, 4)}$~s" + (f" ($j = {where.j}$)" if where.j is not None else ""))
    if where.agent is not None:
        parts.append(f"agent {where.agent}")
    if where.edge is not None:
        parts.append(f"edge {where.edge[0]}--{where.edge[1]}")
    if where.component is not None and where.agent is None:
        parts.append("agents " + escape(agent_ranges(list(where.component))))
    if where.phase is not None:
        parts.append(f"phase {where.phase}")
    return Tex(", ".join(parts) or "--")


def margin_tex(value: float | None) -> Tex:
    """Every margin in one format: three significant digits, scientific (siunitx)."""
    if value is None or not math.isfinite(value):
        return Tex("--")
    if value == 0:
        return Tex(r"\num{0}")
    mant, exp = f"{value:.2e}".split("e")
    return Tex(r"\margin{%se%d}" % (mant, int(exp)))


def _tolerance(c: CheckResult) -> Tex:
    rtol, atol = c.rtol, c.atol
    parts = []
    if rtol is not None and rtol > 0:
        parts.append(f"${math_num(rtol, 2)}$ rel.")
    if atol is not None and atol > 0:
        parts.append(f"${math_num(atol, 2)}$ abs.")
    return Tex(" + ".join(parts) or "exact")


def _status(c: CheckResult) -> Tex:
    if c.status is Status.FAIL:
        return Tex(r"\textbf{fail}")
    if c.status is Status.INCONCLUSIVE:
        return Tex("inconclusive")
    if c.status is Status.NOT_APPLICABLE:
        return Tex("not applicable")
    if c.margin is not None and c.margin < 0:
        return Tex("pass, within tolerance")
    return Tex("pass")


def _check_row(c: CheckResult) -> dict:
    return {"id": Tex(r"\texttt{" + escape(c.id).replace(".", r".\allowbreak{}") + "}"),
            "claim": prose_tex(c.claim), "equation": escape(c.equation), "status": _status(c),
            "failed": c.status is Status.FAIL, "margin": margin_tex(c.margin),
            "tolerance": Tex("-") if c.status is Status.NOT_APPLICABLE else _tolerance(c),
            "where": describe_where(c.where), "reason": prose_tex(c.reason)}


#: The rows of the constants table: the symbol's name (for :func:`symbol_tex`) and the field of
#: :class:`~etdac.verification.constants.ComponentConstants` it shows, in the order of the proofs.
_CONSTANT_ROWS = (("n_k", lambda c: c.n), ("lambda2", lambda c: c.lambda2), ("eps1", lambda c: c.eps1),
                  ("eps2", lambda c: c.eps2), ("eps_bar", lambda c: c.eps_bar), ("theta1", lambda c: c.theta1),
                  ("theta2", lambda c: c.theta2), ("theta_admissible", lambda c: c.theta_admissible),
                  ("mu_bar1", lambda c: c.mu_bar1), ("applicable", lambda c: c.applicable))


def _constant_cell(x) -> Tex:
    if isinstance(x, bool):
        return Tex("yes" if x else "no")
    if isinstance(x, int):
        return Tex(r"\num{%d}" % x)
    return Tex(r"\num[round-mode=figures,round-precision=4]{%.6g}" % x)


def _constant_table(v: VerificationReport) -> tuple[list[Tex], list[tuple[Tex, list[Tex]]]]:
    """Columns (phase, component) and rows (constant symbol, values) of the proofs' constants."""
    comps = [c for phase in v.constants for c in phase]
    # the numbering of the paper: phases and agents from 1
    columns = [Tex(f"phase {c.phase + 1}, agents {escape(agent_ranges([a + 1 for a in c.agents]))}") for c in comps]
    rows = [(symbol_tex(name), [_constant_cell(field(c)) for c in comps]) for name, field in _CONSTANT_ROWS] \
        if comps else []
    return columns, rows


def _plural(k: int, one: str, many: str) -> str:
    return f"{k} {one if k == 1 else many}"


def _verdict(rows: list[dict], v: VerificationReport) -> Tex:
    n = {s: sum(c.status is s for c in v.checks) for s in Status}
    within = sum(c.status is Status.PASS and c.margin is not None and c.margin < 0 for c in v.checks)
    text = (f"Of {len(v.checks)} checks, {n[Status.PASS]} hold on this run"
            + (f" ({within} of them within the tolerance: a negative margin smaller than the allowed round-off)"
               if within else "")
            + f", {n[Status.FAIL]} {'fails' if n[Status.FAIL] == 1 else 'fail'} and "
            + f"{n[Status.INCONCLUSIVE]} {'is' if n[Status.INCONCLUSIVE] == 1 else 'are'} inconclusive"
            + (f"; {n[Status.NOT_APPLICABLE]} do not apply to the run's mechanism" if n[Status.NOT_APPLICABLE]
               else "") + ".")
    parts = [escape(text)]
    for status, label in ((Status.FAIL, "Failing"), (Status.INCONCLUSIVE, "Inconclusive"),
                          (Status.NOT_APPLICABLE, "Not applicable")):
        by_reason: dict[str, list[str]] = {}   # checks that share a reason ("not run: ...") are named once
        for r, c in zip(rows, v.checks):
            if c.status is status:
                by_reason.setdefault(r["reason"], []).append(r["id"])
        if by_reason:
            listed = "; ".join(f"{', '.join(ids)}: {reason}" for reason, ids in by_reason.items())
            parts.append(Tex(f"\\emph{{{label}:}} {listed}."))
    return Tex(" ".join(parts))


def verification_section(inputs: RunInputs) -> dict:
    """The verification table, constants and summary; ``available`` False when not verified."""
    v = inputs.verification
    if v is None:
        settings = inputs.solver
        if not settings.recording.dense:
            how = (escape("the asynchronous per-agent integrator") if settings.backend is Backend.ASYNC
                   else Tex(r"\texttt{-{}-record events}"))   # -{}-: not an en dash
            why = Tex(escape("this run was simulated with ") + how + escape(
                ", which keeps the event log and grid samples, not the dense output the checks evaluate, and it "
                "has not been verified"))
            if settings.backend is Backend.ASYNC:
                fix = (r"run \texttt{etdac verify DIR}: it replays the run with the asynchronous integrator and "
                       r"runs the checks that need only the event log and the samples (the others say why they "
                       r"were not run); \texttt{etdac paper SCENARIO} checks every claim")
            else:
                fix = (r"run \texttt{etdac verify DIR}: it replays the run bit for bit with its dense output "
                       r"(segment by segment, as it runs) and checks every claim; then rebuild the report")
        else:
            why = escape(inputs.verification_problem or "verification.json is missing")
            fix = r"run \texttt{etdac verify DIR} on the run folder and rebuild the report to check the paper's claims"
        return {"available": False, "why": why, "fix": Tex(fix), "checks": [], "columns": [],
                "constants": [], "verdict": Tex(""), "notes": []}
    rows = [_check_row(c) for c in v.checks]
    # the proofs' constants belong to the paper's law: not shown when its checks do not apply
    columns, constants = _constant_table(v) if v.paper_bounds else ([], [])
    return {"available": True, "why": Tex(""), "fix": Tex(""), "checks": rows, "columns": columns,
            "constants": constants, "verdict": _verdict(rows, v), "notes": [prose_tex(n) for n in v.notes]}


# --------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------
#: Units of the settings and statistics that have one.
_UNITS = {"root_tol": "s", "simultaneity": "s", "storm_window": "s", "max_step": "s", "first_step": "s",
          "sample_dt": "s", "max_root_bracket": "s", "wall_time": "s", "max_memory": "B"}
_LABELS = {"wall_time": "event loop wall time"}


def bytes_text(n: float) -> str:
    """A size for people: ``4294967296`` -> ``4 GiB``, ``268435456`` -> ``256 MiB`` (three significant digits)."""
    for unit, size in (("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:g} B"


def _kv_rows(table: object) -> list[tuple[Tex, Tex]]:
    if not isinstance(table, Mapping):
        return []
    rows = []
    for k, v in table.items():
        label = _LABELS.get(str(k), str(k).replace("_", " "))
        unit = _UNITS.get(str(k))
        value = num(v) if not isinstance(v, (list, dict)) else escape(v)
        if unit == "B" and isinstance(v, (int, float)) and not isinstance(v, bool):
            value = Tex(f"{num(bytes_text(v))}")
        elif unit and isinstance(v, (int, float)) and not isinstance(v, bool):
            value = Tex(f"{value}~{unit}")
        rows.append((escape(label), value))
    return rows


def _samples_note(solver: SolverSettings) -> Tex:
    """What the figures are drawn from when the run kept no dense output ('' otherwise)."""
    if solver.recording.dense:
        return Tex("")
    how = "the asynchronous per-agent integrator" if solver.backend is Backend.ASYNC else "the event log only"
    dt = solver.recording.sample_dt
    grid = f"every ${math_num(dt)}$~s" if dt is not None else "on a grid"
    return Tex(f"This run used {escape(how)}: it kept the complete event log and the state sampled {grid}, "
               "not every step's dense output, so the curves are drawn through those samples.")


def settings_rows(solver: SolverSettings) -> list[tuple[Tex, Tex]]:
    """The solver settings as (label, value with its unit) rows, for the run and the sweep reports."""
    return _kv_rows(dict(solver.table_rows()))


def solver_section(summary: Mapping, solver: SolverSettings, t_final: float | None = None) -> dict:
    """Settings, statistics, termination and wall times of the run (each with its definition)."""
    stats = summary.get("stats") if isinstance(summary.get("stats"), Mapping) else {}
    return {"settings": settings_rows(solver), "stats": _kv_rows(stats),
            "termination": escape(summary.get("termination_message", summary.get("termination", "unknown"))),
            "t_end": num(summary.get("t_end")), "t_final": num(t_final),
            # reached t_final: the summary says so, or the run ends where the scenario does
            "complete": summary.get("termination") in (None, "REACHED_T_FINAL"), "wall_time": fixed(summary.get("wall_time"), 2),
            "loop_time": fixed(stats.get("wall_time"), 2)}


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
        "name": sc.name, "changes": title_changes(paper_differences(sc)) if inputs.is_paper else "", "date": report_date(s, environ), "commit": git_commit(),
        "versions": [(escape(k), escape(v)) for k, v in versions.items()],
        "scenario_hash": escape(s.get("scenario_hash") or sc.content_hash()),
        "is_paper": inputs.is_paper, "notes": list(sc.notes),
        "equations_tex": align_rows(closed_loop_equations(sc)), "references": reference_equations(sc),
        "references_tex": align_rows(reference_equations(sc)),
        "scalars": _scalar_rows(inputs), "agents": _agent_table(inputs), "edges": _edge_table(inputs),
        "phases": _phase_rows(inputs), "n_agents": sc.n_agents, "superset_note": _superset_note(sc),
        "figure_dir": Tex(figure_dir.rstrip("/") + "/"), "topology_figure": figures[0], "figures": list(figures[1:]),
        "table2": table2_section(inputs), "long_table": sc.n_agents > 30,
        "network_note": next((prose_tex(n) for n in sc.notes if "identified" in n or "Fig. 2" in n), None),
        "notes_tex": [prose_tex(n) for n in sc.notes], "extra_sections": [], "samples_note": _samples_note(inputs.solver),
        "verified": verification_section(inputs), "solver": solver_section(s, inputs.solver, sc.t_final),
        "mechanism": mechanism_summary(sc),
    }
