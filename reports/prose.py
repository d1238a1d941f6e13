"""Plain-text mathematics (claims, notes, reasons) typeset as LaTeX.

The verification results and the scenario notes are written once, as plain
text that reads well on a terminal (``|dr_i/dt| <= 0.1*i^2``,
``dV/dt <= -gamma ||x_tilde||^2``).  The report typesets the same text: runs
of words that are mathematics become inline math with the paper's symbols
(``\\dot r_i``, ``\\bar\\mu_1``, ``\\|\\tilde x\\|^2``), the prose around them
stays text.  Everything else is escaped, so untrusted text still cannot inject
LaTeX (:func:`etdac.reports.latex.escape`).
"""

from __future__ import annotations

import re

from .latex import Tex, escape

__all__ = ["prose_tex", "symbol_tex"]

# Names of the paper's quantities in the plain-text spelling -> LaTeX (longest first when applied).
_NAMES = {
    "x_tilde": r"\tilde x", "x~": r"\tilde x", "mu_bar1": r"\bar\mu_1", "eps_bar": r"\bar\epsilon",
    "eta_bar": r"\bar\eta", "c_bar": r"\bar c", "e_bar": r"\bar e", "fbar": r"\bar f", "c_hat": r"\hat c",
    "ch": r"\hat c", "x_hat": r"\hat x", "dx_hat": r"\Delta\hat x", "dxh": r"\Delta\hat x", "rdot": r"\dot r",
    "fdot": r"\dot f", "eps1": r"\epsilon_1", "eps2": r"\epsilon_2", "theta1": r"\theta_1",
    "theta2": r"\theta_2", "lambda2": r"\lambda_2", "mu1": r"\mu_1", "mu2": r"\mu_2", "mu": r"\mu",
    "gamma": r"\gamma", "delta": r"\delta", "alpha": r"\alpha", "beta": r"\beta", "sigma": r"\sigma",
    "nu": r"\nu", "eta": r"\eta", "theta": r"\theta", "lambda": r"\lambda", "tau": r"\tau",
    "sum": r"\sum", "int": r"\int", "exp": r"\exp", "inf": r"\inf", "sup": r"\sup",
    "V1": "V_1", "V2": "V_2", "V3": "V_3", "n_k": "n_k", "low": r"\mathrm{low}",
}
_NAME_RE = re.compile(r"(?<![A-Za-z\\])(" + "|".join(sorted(map(re.escape, _NAMES), key=len, reverse=True))
                      + r")(?![A-Za-z])")
_DERIV_RE = re.compile(r"d([A-Za-z]\w*)/dt")
_SCI_RE = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)e([-+]?\d+)(?![\w.])")
_SUB_RE = re.compile(r"_([A-Za-z0-9]{2,})")

# A token is mathematics when it has one of these marks or is one of the names.
_STRONG = re.compile(r"[_^|~]|<=|>=|->|\w\(|d\w+/dt|^[(\[]?[+-]?\d+(\.\d+)?e[-+]?\d+[)\]]?$")
_WEAK = re.compile(r"^([+\-*/=<>()\[\],]+|[(\[{]*[+-]?[A-Za-z0-9.+\-/]{1,5}[)\]}]*[,;]?)$")
_WORD = re.compile(r"[A-Za-z]{3,}")
_CODE = re.compile(r"[a-z]\.[a-z]")
#: one-letter words that are prose or units next to a formula, not symbols
_TEXT_WORDS = {"s", "ms", "CI", "A", "as", "is", "if", "of", "on", "in", "at", "to", "by", "or", "and", "the", "for"}
_TRAIL = ",;:."


def _math(token: str) -> str:
    """One run of plain-text mathematics as LaTeX math (no ``$``)."""
    s = token
    s = s.replace("||", r"\|")
    s = _DERIV_RE.sub(lambda m: "@DOT{" + _NAME_RE.sub(lambda n: _NAMES[n.group(1)], m.group(1)) + "}", s)
    s = _SCI_RE.sub(lambda m: f"{m.group(1)}\\times10^{{{int(m.group(2))}}}" if m.group(1) != "1"
                    else f"10^{{{int(m.group(2))}}}", s)
    s = s.replace("<=", r" \le ").replace(">=", r" \ge ").replace("->", r" \to ")
    s = s.replace("*", r"\,").replace("%", r"\%").replace("#", r"\#").replace("&", r"\&").replace("$", r"\$")
    s = s.replace("e^{", "e^{").replace("(t-)", "(t^-)")
    s = _NAME_RE.sub(lambda m: "{" + _NAMES[m.group(1)] + "}", s)
    s = s.replace("@DOT", r"\dot ")
    s = _SUB_RE.sub(lambda m: "_{" + m.group(1) + "}", s)
    s = re.sub(r"(?<=[A-Za-z}])'", r"^\\top ", s)
    return s


def _kind(word: str) -> int:
    """2: mathematics, 1: mathematics only next to mathematics (numbers, letters, operators), 0: prose."""
    core = word.rstrip(_TRAIL) or word
    if core.strip("()[]") in _TEXT_WORDS or _CODE.search(core) or "'s" in core:
        return 0
    if _WORD.search(_NAME_RE.sub("", core)) and not _DERIV_RE.search(core):
        return 0  # a word of prose, perhaps with a bracket: "(Table", "(uniform"
    if _STRONG.search(core) or _NAME_RE.search(core):
        return 2
    if _WEAK.match(core):
        return 1
    return 0


def prose_tex(text: object) -> Tex:
    """``text`` with its mathematics as inline LaTeX math; the rest escaped.

    Examples
    --------
    >>> prose_tex("eps1 = 8 (Assumption 2): |dr_i/dt| <= 0.1*i^2")
    '$\\\\epsilon_1 = 8$ (Assumption 2): $|\\\\dot r_i| \\\\le 0.1\\\\,i^2$'
    """
    words = str(text).split()
    kinds = [_kind(w) for w in words]
    out: list[str] = []
    k = 0
    while k < len(words):
        if kinds[k] == 0:
            out.append(escape(words[k]))
            k += 1
            continue
        end = k
        while end < len(words) and kinds[end] > 0:
            end += 1
        run = words[k:end]
        if max(kinds[k:end]) < 2:  # numbers and letters alone stay text
            out.extend(escape(w) for w in run)
        else:
            tail = ""
            if run[-1][-1:] in _TRAIL and not run[-1].endswith(")."):
                tail, run[-1] = run[-1][-1], run[-1][:-1]
            elif run[-1].endswith(")."):
                tail, run[-1] = ".", run[-1][:-1]
            out.append("$" + _math(" ".join(run)) + "$" + escape(tail))
        k = end
    return Tex(" ".join(out))


_CONSTANT_NAMES = {"theta_admissible": Tex(r"$\theta_1, \theta_2$ admissible"), "applicable": Tex("applicable")}


def symbol_tex(name: str) -> Tex:
    """A constant's plain name (``lambda2``, ``eps_bar``, ``mu_bar1``) as inline math."""
    if name in _CONSTANT_NAMES:
        return _CONSTANT_NAMES[name]
    if name in _NAMES:
        return Tex("$" + _NAMES[name] + "$")
    return prose_tex(name) if ("_" in name or any(ch.isdigit() for ch in name)) else escape(name.replace("_", " "))
