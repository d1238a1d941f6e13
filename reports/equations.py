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
from .latex import Tex, math_num

__all__ = ["Equation", "closed_loop_equations", "reference_equations", "uniform", "align_rows"]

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
    return [Equation(tag, Tex(tex), what) for tag, tex, what in rows]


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
