"""The closed loop of the paper, eqs. (1)-(9), typeset with a scenario's values.

A constant is substituted when it has one value for the whole network
(``gamma``, ``mu1``, ``mu2`` always; ``delta_i`` etc. when every agent has the
same); otherwise its symbol stays and the parameter tables give the values.
The references are typeset from their expressions with SymPy's printer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import sympy

from ..model.scenario import Scenario
from .latex import Tex, escape, escape_code, math_num

__all__ = ["Equation", "closed_loop_equations", "reference_equations", "uniform", "align_rows", "mechanism_summary"]

_DIFF = r"\hat x_i(t)-\hat x_j(t)"
_SUM = r"\sum_{j=1}^{n} a_{ij}(t)"


@dataclass(frozen=True)
class Equation:
    """One displayed equation.

    Parameters
    ----------
    tag : str
        The paper's number, e.g. ``"5"``; empty for an unnumbered line.
    tex : Tex
        Body for an ``align*`` row (``&`` marks the alignment point).
    what : str
        Plain-text description shown next to it.
    """

    tag: str
    tex: Tex
    what: str

    def __post_init__(self) -> None:
        if not isinstance(self.tex, Tex):
            raise TypeError("Equation.tex must be trusted Tex")


def uniform(values: Sequence[float]) -> float | None:
    """The common value of ``values``, or None if they differ (or there are none)."""
    vals = list(values)
    return vals[0] if vals and all(v == vals[0] for v in vals) else None


def _coef(value: float | None, symbol: str) -> str:
    """``symbol`` or its value as a factor: 1 -> '', 0.01 -> '0.01\\,'."""
    if value is None:
        return symbol + " "
    if value == 1:
        return ""
    return f"{math_num(value)}\\, "


def _value(value: float | None, symbol: str) -> str:
    return symbol if value is None else str(math_num(value))


def closed_loop_equations(sc: Scenario) -> list[Equation]:
    """Eqs. (1)-(9) with the scenario's uniform constants substituted.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    list of Equation
        In the paper's order; eq. (3) is followed by :math:`\\mu(t)`.
    """
    p = sc.parameters
    gamma = _coef(p.gamma, r"\gamma")
    mu = _coef(p.mu1, "") + "e^{-" + ("" if p.mu2 == 1 else str(math_num(p.mu2))) + " t}"
    delta = _value(uniform(p.delta), r"\delta_i")
    fbar = _value(uniform(p.fbar), r"\bar f_i")
    alpha = _coef(uniform(p.alpha), r"\alpha_i")
    beta = _coef(uniform(p.beta), r"\beta_i")
    sigma = _coef(uniform(p.sigma), r"\sigma_{ij}")
    nu = _coef(uniform(p.nu), r"\nu_{ij}")
    frac2 = rf"\frac{{|{_DIFF}|^{{2}}}}{{|{_DIFF}|+\mu(t)}}"
    rows = [
        ("1", r"x_i(t) &= z_i(t) + r_i(t)", "estimate of the average"),
        ("2", rf"\dot z_i(t) &= -{gamma}z_i(t) + u_i(t)", "internal state"),
        ("3", rf"u_i(t) &= -{_SUM}\, c_{{ij}}(t)\, \frac{{{_DIFF}}}{{|{_DIFF}|+\mu(t)}}", "robust adaptive input"),
        ("", rf"\mu(t) &= \mu_1 e^{{-\mu_2 t}} = {mu}", "smoothing term of eqs. (3), (6), (8)"),
        ("4", r"e_i(t) &= \hat x_i(t) - x_i(t), \qquad \hat x_i(t) = x_i(t_i^{k_i}),\ t\in[t_i^{k_i}, t_i^{k_i+1})",
         "measurement error"),
        ("5", rf"\dot f_i(t) &= \min\{{\eta_i(t), 0\}} - {delta}, \qquad f_i(t_i^{{k_i+}}) = {fbar}",
         "dynamic triggering function"),
        ("6", rf"\eta_i(t) &= {alpha}{_SUM}\, {frac2} \\ &\qquad - {beta}{_SUM}\, c_{{ij}}(t)\,|e_i(t)|",
         "internal triggering variable"),
        ("7", r"t_i^{k_i+1} &= \inf\{t > t_i^{k_i} \mid f_i(t) \leq 0\}", "triggering condition"),
        ("8", rf"\dot c_{{ij}}(t) &= a_{{ij}}(t)\, {frac2} - {sigma}\bigl(c_{{ij}}(t) - \hat c_{{ij}}(t)\bigr)",
         "composite adaptive gain"),
        ("9", rf"\dot{{\hat c}}_{{ij}}(t) &= {nu}\bigl(c_{{ij}}(t) - \hat c_{{ij}}(t)\bigr)", "compensation term"),
    ]
    return [Equation(tag, Tex(tex), what) for tag, tex, what in _mechanism_rows(sc, rows)]


def _code(text: str) -> str:
    return r"\text{\texttt{" + escape_code(text) + "}}"


def _mechanism_rows(sc: Scenario, rows: list) -> list:
    """Eqs. (1)-(9) as the run's mechanism changes them: its trigger instead of (5)-(7), constant gains
    instead of (8)-(9), ``x_hat_i = x_i`` instead of (4) for continuous communication."""
    from ..model.mechanism import Broadcast, Gains, Law, Trigger
    m = sc.mechanism
    if m.is_paper:
        return rows
    by = {r[0]: r for r in rows}
    out = [r for r in rows if r[0] in ("1", "2", "3", "")]
    if m.broadcast is Broadcast.CONTINUOUS:
        out.append(("4'", r"\hat x_i(t) &= x_i(t),\qquad e_i(t) = 0", "continuous communication: no events"))
    else:
        out.append(by["4"])
    if m.law is Law.PAPER and m.trigger is Trigger.DYNAMIC:
        out += [by["5"], by["6"], by["7"]]
    elif m.law is Law.PAPER:
        out += [by["6"], ("7'", r"t_i^{k_i+1} &= \inf\{t > t_i^{k_i} \mid \eta_i(t) \leq 0\}",
                          "static trigger (eq. 6 without f_i)")]
    else:
        if m.state is not None:
            st = m.state
            reset = rf",\qquad {_code(st.name)} \leftarrow {_code(st.reset.source)}" if st.reset is not None else ""
            out.append(("", rf"\tfrac{{d}}{{dt}}{_code(st.name)} &= {_code(st.flow.source)},\qquad "
                            rf"{_code(st.name)}(0) = {_code(st.initial.source)}{reset}",
                        f"the mechanism's state [{st.unit}]"))
        if m.guard is not None:
            out.append(("", rf"t_i^{{k_i+1}} &= \inf\{{t > t_i^{{k_i}} \mid {_code(m.guard.source)} \leq 0\}}",
                        f"mechanism {m.id}'s trigger"))
    if m.gains is Gains.FIXED:
        out.append(("8'", r"c_{ij}(t) &= c_{ij}(0),\qquad \hat c_{ij}(t) = \hat c_{ij}(0)",
                    "fixed gains: eqs. (8)-(9) switched off"))
    else:
        out += [by["8"], by["9"]]
    return out


def mechanism_summary(sc: Scenario) -> dict | None:
    """Page 1's paragraph on a run whose mechanism is not the paper's law (None for the paper's)."""
    m = sc.mechanism
    if m.is_paper:
        return None
    values = dict(sc.mechanism_values)
    params = []
    for p in m.parameters:
        v = values.get(p.name, ())
        shown = f"{v[0]:g}" if len(set(v)) == 1 else ", ".join(f"{x:g}" for x in v)
        unit = "" if p.unit == "-" else f" {p.unit}"
        params.append(escape(f"{p.name} = {shown}{unit}" + (" (every agent)" if len(v) > 1 and len(set(v)) == 1
                                                              else "") + (f": {p.doc}" if p.doc else "")))
    if m.law.value == "paper":
        params.append(escape("the scenario's fbar, delta, alpha, beta, sigma, nu (Table A1)"))
    return {"id": escape(m.id), "summary": escape(m.summary), "equations": escape_code(m.equations),
            "parameters": params, "source": escape(m.source)}


def reference_equations(sc: Scenario) -> list[Equation]:
    """:math:`r_i(t)` for every agent, typeset by ``sympy.latex``."""
    t = sympy.Symbol("t")
    out = []
    for i, ref in enumerate(sc.references, 1):
        body = sympy.latex(ref.to_sympy(t))
        out.append(Equation("", Tex(f"r_{{{i}}}(t) &= {body}"), ref.source))
    return out


def align_rows(equations: Sequence[Equation]) -> Tex:
    """Body of an ``align*``: one row per equation, the paper's number as ``\\tag``."""
    rows = [eq.tex + (f" \\tag{{{eq.tag}}}" if eq.tag else "") for eq in equations]
    return Tex(" \\\\\n".join(rows))
