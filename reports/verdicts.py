"""The report's first page: one verdict per theorem and per claim, derived from the checks' statuses.

A reviewer needs two lines, not seventeen check ids: whether Theorem 1 and
Theorem 2 survive the runs, and why.  Each theorem is split into the claims
its statement makes (:data:`CLAIMS`); a claim is judged from the statuses of
the checks that test it, over every verified run (the 20 s run and the long
one ``etdac paper`` adds):

* **contradicted** when any of its checks fails on any run;
* **holds** when none fails and every one that ran passes;
* **open** otherwise (inconclusive, e.g. a limit on a run too short to judge
  it, or not run).

A theorem is contradicted when one of its claims is.  Nothing here is
hard-coded to the paper scenario's outcome: a run on which (27) holds gets a
line that says so.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

from ..verification import Status, VerificationReport
from ..verification.ids import PROOF_STEP_IDS, CheckId
from .latex import Tex, escape, escape_code

__all__ = ["Verdict", "Claim", "CLAIMS", "ClaimVerdict", "TheoremVerdict", "EvidenceRun", "judge", "verdict_lines"]


class Verdict(enum.Enum):
    """What the runs say about a claim or a theorem."""

    CONTRADICTED = "contradicted"
    HOLDS = "holds"
    OPEN = "open"
    NOT_CHECKED = "not checked"
    #: the claim is not a statement about the run's mechanism (its defining check is "not applicable")
    NOT_APPLICABLE = "not applicable"


@dataclass(frozen=True)
class Claim:
    """One claim of a theorem and the checks that test it.

    Parameters
    ----------
    theorem : int
        1 or 2.
    name : str
        Short name for the theorem's line ("bound", "uniformity in time").
    title : Tex
        What is claimed, with the paper's equation (the claim's own line).
    checks : tuple of str
        Check ids that test it.
    fails : dict
        Check id -> what its failure means (Tex), for the theorem's line.
    anchor : str
        Label of the table that holds the evidence (``tab:checks``; ``tab:limits`` with a long run).
    over_horizon : bool
        The claim is about t -> infinity: its failure is said with the horizon of the runs that show it.
    """

    theorem: int
    name: str
    title: Tex
    checks: tuple[str, ...]
    fails: tuple[tuple[str, Tex], ...]
    anchor: str = "tab:checks"
    over_horizon: bool = False


_C = CheckId
CLAIMS = (
    Claim(1, "bound", Tex(r"Lyapunov bound: $V$ non-increasing, flow inequality (26), integrated bound (27)"),
          (_C.FLOW_INEQUALITY.value, _C.JUMP_NONINCREASE.value, _C.INTEGRATED_BOUND.value, *PROOF_STEP_IDS,
           _C.INVARIANTS.value),
          ((_C.FLOW_INEQUALITY.value, Tex("the flow inequality (26) fails")),
           (_C.JUMP_NONINCREASE.value, Tex("$V$ jumps at events")),
           (_C.INTEGRATED_BOUND.value, Tex("(27) fails")),
           *((cid, Tex(f"step ({cid[-2:]}) fails")) for cid in PROOF_STEP_IDS),
           (_C.INVARIANTS.value, Tex("an invariant fails")))),
    Claim(1, "limits", Tex(r"limits: $\tilde x_i \to 0$ and $c_{ij} - \hat c_{ij} \to 0$"),
          (_C.CONVERGENCE.value, _C.GAIN_CONVERGENCE.value),
          ((_C.CONVERGENCE.value, Tex(r"$\tilde x_i \not\to 0$")),
           (_C.GAIN_CONVERGENCE.value, Tex(r"$c_{ij} - \hat c_{ij} \not\to 0$"))),
          anchor="tab:limits", over_horizon=True),
    Claim(2, "bound", Tex(r"bound: $\mathrm{min}_i \ge \mathrm{low}_i = \bar f_i/(\bar\eta_i + \delta_i)$ (33)"),
          (_C.MIN_INTERVAL_BOUND.value,),
          ((_C.MIN_INTERVAL_BOUND.value, Tex(r"an interval is shorter than $\mathrm{low}_i$")),),
          anchor="tab:table2"),
    Claim(2, "uniformity in time", Tex(r"uniformity in time: the intervals do not shrink as $t \to \infty$"),
          (_C.UNIFORM_OVER_TIME.value,),
          ((_C.UNIFORM_OVER_TIME.value, Tex("it is not uniform in time")),),
          anchor="tab:limits", over_horizon=True),
)

#: Words for "all the limit checks fail" (the theorem's line says it once, not per check).
_ALL_FAIL = {(1, "limits"): Tex("the limits fail")}


@dataclass(frozen=True)
class EvidenceRun:
    """A verified run and its horizon label (``"20"``, ``"300"``: seconds)."""

    report: VerificationReport
    horizon: str


@dataclass(frozen=True)
class CheckOutcome:
    """One check over all runs: the combined status and the horizons of the runs that fail / pass it."""

    cid: str
    status: Status | None      # None: no run has the check
    failing: tuple[str, ...]
    passing: tuple[str, ...]


@dataclass(frozen=True)
class ClaimVerdict:
    claim: Claim
    verdict: Verdict
    outcomes: tuple[CheckOutcome, ...]

    def failing(self) -> tuple[CheckOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status is Status.FAIL)


@dataclass(frozen=True)
class TheoremVerdict:
    theorem: int
    verdict: Verdict
    claims: tuple[ClaimVerdict, ...]


def _outcome(cid: str, runs: Sequence[EvidenceRun]) -> CheckOutcome:
    seen = [(r.report.get_or_none(cid), r.horizon) for r in runs]
    seen = [(c.status, h) for c, h in seen if c is not None]
    if seen and all(s is Status.NOT_APPLICABLE for s, _ in seen):
        return CheckOutcome(cid, Status.NOT_APPLICABLE, (), ())
    seen = [(s, h) for s, h in seen if s is not Status.NOT_APPLICABLE]
    failing = tuple(h for s, h in seen if s is Status.FAIL)
    passing = tuple(h for s, h in seen if s is Status.PASS)
    # a limit inconclusive on the 20 s run ("too short") and passed on the long run passes
    status = None if not seen else Status.FAIL if failing else Status.PASS if passing else Status.INCONCLUSIVE
    return CheckOutcome(cid, status, failing, passing)


def judge(runs: Sequence[EvidenceRun]) -> tuple[TheoremVerdict, ...]:
    """The verdict on every claim of :data:`CLAIMS` and on each theorem, from the runs' statuses."""
    claims = []
    for claim in CLAIMS:
        outs = tuple(_outcome(cid, runs) for cid in claim.checks)
        ran = [o for o in outs if o.status not in (None, Status.NOT_APPLICABLE)]
        if any(o.status is Status.FAIL for o in ran):   # a failing check that applies is never hidden
            v = Verdict.CONTRADICTED
        elif outs[0].status is Status.NOT_APPLICABLE:   # the claim's own check: about another law than the run's
            v = Verdict.NOT_APPLICABLE
        elif not ran:
            v = Verdict.NOT_CHECKED
        elif all(o.status is Status.PASS for o in ran):
            v = Verdict.HOLDS
        else:
            v = Verdict.OPEN
        claims.append(ClaimVerdict(claim, v, outs))
    out = []
    for k in sorted({c.theorem for c in CLAIMS}):
        mine = tuple(c for c in claims if c.claim.theorem == k)
        vs = {c.verdict for c in mine} - {Verdict.NOT_APPLICABLE}
        v = (Verdict.NOT_APPLICABLE if not vs else Verdict.CONTRADICTED if Verdict.CONTRADICTED in vs else Verdict.NOT_CHECKED if vs == {Verdict.NOT_CHECKED}
             else Verdict.HOLDS if vs == {Verdict.HOLDS} else Verdict.OPEN)
        out.append(TheoremVerdict(k, v, mine))
    return tuple(out)


def _join(items: Sequence[str], last: str = "and") -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + f" {last} " + items[-1]


def _runs(horizons: Sequence[str]) -> str:
    hs = list(dict.fromkeys(horizons))
    return escape(_join([f"{h}" for h in hs]) + " s")


def _failure_phrase(cv: ClaimVerdict) -> Tex:
    fails = dict(cv.claim.fails)
    bad = cv.failing()
    ran = [o for o in cv.outcomes if o.status is not None]
    key = (cv.claim.theorem, cv.claim.name)
    if key in _ALL_FAIL and len(bad) == len(ran) > 1:
        words = [_ALL_FAIL[key]]
    else:
        words = [fails[o.cid] for o in bad]
    text = ", ".join(words)
    if cv.claim.over_horizon:
        text += " over " + _runs([h for o in bad for h in o.failing])
    return Tex(text)


def _ids(outs: Sequence[CheckOutcome]) -> Tex:
    """Check ids, the proof steps (17)-(25) folded into one item when all of them are listed."""
    ids = [o.cid for o in outs]
    steps = [c for c in ids if c in PROOF_STEP_IDS]
    parts = [Tex(r"\texttt{" + escape_code(c) + "}") for c in ids if c not in PROOF_STEP_IDS]
    if len(steps) == len(PROOF_STEP_IDS):
        parts.append(Tex("the proof steps (17)--(25)"))
    else:
        parts += [Tex(r"\texttt{" + escape_code(c) + "}") for c in steps]
    return Tex(_join(parts))


def _evidence(cv: ClaimVerdict) -> Tex:
    groups = []
    for status, word in ((Status.FAIL, "fail"), (Status.PASS, "hold"), (Status.INCONCLUSIVE, "inconclusive")):
        outs = [o for o in cv.outcomes if o.status is status]
        if outs:
            verb = word if len(outs) > 1 or word == "inconclusive" else {"fail": "fails", "hold": "holds"}[word]
            where = ""
            if status is Status.FAIL:
                where = " (" + _runs([h for o in outs for h in o.failing]) + ")"
            groups.append(Tex(f"{_ids(outs)} {'is ' if verb == 'inconclusive' and len(outs) == 1 else ''}"
                              f"{'are ' if verb == 'inconclusive' and len(outs) > 1 else ''}{verb}{where}"))
    missing = [o for o in cv.outcomes if o.status is None and cv.verdict is not Verdict.NOT_APPLICABLE]
    if missing:
        groups.append(Tex(f"{_ids(missing)} not run"))
    return Tex("; ".join(groups))


def _theorem_line(tv: TheoremVerdict) -> Tex:
    k = tv.theorem
    bad = [c for c in tv.claims if c.verdict is Verdict.CONTRADICTED]
    good = [c.claim.name for c in tv.claims if c.verdict is Verdict.HOLDS]
    open_ = [c.claim.name for c in tv.claims if c.verdict in (Verdict.OPEN, Verdict.NOT_CHECKED)]
    na = [c.claim.name for c in tv.claims if c.verdict is Verdict.NOT_APPLICABLE]
    tail = (f"; {_join(open_)} open" if open_ else "")
    if tv.verdict is Verdict.NOT_APPLICABLE:
        return Tex(f"\\textbf{{Theorem~{k}: not applicable}} to the run's triggering mechanism (its "
                   f"{escape(_join(na))}: see below).")
    if na:   # said once, after the verdict on the claims that apply
        return Tex(f"{_theorem_line(TheoremVerdict(k, tv.verdict, tuple(c for c in tv.claims if c.verdict is not Verdict.NOT_APPLICABLE)))} "
                   f"Its {escape(_join(na))}: not applicable to the run's mechanism (see below).")
    if tv.verdict is Verdict.NOT_CHECKED:
        return Tex(f"\\textbf{{Theorem~{k}: not checked.}}")
    if bad and good:
        verb = "holds" if len(good) == 1 else "hold"
        return Tex(f"\\textbf{{Theorem~{k}'s {escape(_join(good))} {verb}, but "
                   f"{'; '.join(_failure_phrase(c) for c in bad)}}}{escape(tail)}.")
    if bad:
        return Tex(f"\\textbf{{Theorem~{k} contradicted:}} {', '.join(_failure_phrase(c) for c in bad)}"
                   f"{escape(tail)}.")
    if tv.verdict is Verdict.HOLDS:
        return Tex(f"\\textbf{{Theorem~{k} holds on the runs}} ({escape(_join([c.claim.name for c in tv.claims]))}).")
    held = f"{_join(good)} {'holds' if len(good) == 1 else 'hold'}; " if good else ""
    return Tex(f"\\textbf{{Theorem~{k} not contradicted:}} {escape(held)}{escape(_join(open_))} open "
               f"(a finite run cannot settle a limit, or a check did not run).")


def verdict_lines(runs: Sequence[EvidenceRun], anchors: Sequence[str]) -> list[dict]:
    """The first page's lines: per theorem its verdict, then one line per claim with evidence and page.

    Parameters
    ----------
    runs : sequence of EvidenceRun
        Every verified run the report shows (none: no lines).
    anchors : sequence of str
        Labels the document defines; a claim whose table is absent points to ``tab:checks``.

    Returns
    -------
    list of dict
        ``{"theorem": Tex, "claims": [Tex, ...]}`` per theorem, and the typed verdicts under ``"verdict"``.
    """
    if not runs:
        return []
    out = []
    for tv in judge(runs):
        claims = []
        for cv in tv.claims:
            anchor = cv.claim.anchor if cv.claim.anchor in anchors else "tab:checks" if "tab:checks" in anchors \
                else None
            where = f" (Table~\\ref{{{anchor}}}, p.~\\pageref{{{anchor}}})" if anchor else ""
            word = {Verdict.CONTRADICTED: r"\textbf{contradicted}", Verdict.HOLDS: "holds",
                    Verdict.OPEN: "open", Verdict.NOT_CHECKED: "not checked",
                    Verdict.NOT_APPLICABLE: "not applicable"}[cv.verdict]
            if cv.verdict is Verdict.NOT_APPLICABLE:
                why = next(c.reason for r in runs if (c := r.report.get_or_none(cv.claim.checks[0])) is not None)
                evidence = _evidence(cv)
                claims.append(Tex(f"{cv.claim.title}: not applicable: {escape(why)}"
                                  + (f". Checked instead: {evidence}{where}." if evidence else ".")))
                continue
            claims.append(Tex(f"{cv.claim.title}: {word}. Evidence: {_evidence(cv)}{where}."))
        out.append({"theorem": _theorem_line(tv), "claims": claims, "verdict": tv})
    return out
