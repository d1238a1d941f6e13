"""LaTeX rendering: escaping, number formatting and the jinja2 environment.

Render only: this module turns a context (see :mod:`etdac.reports.context`)
into LaTeX source and knows nothing about runs or files beyond the template.

Safety rule: every value written by ``\\VAR{...}`` is escaped unless it is a
:class:`Tex` instance, i.e. LaTeX that this package produced itself.  User
text (scenario names, notes, reference sources, check ids, claims, where
strings) therefore cannot inject LaTeX, and forgetting a filter over-escapes
rather than breaks the document.
"""

from __future__ import annotations

import math
import numbers
import unicodedata
from importlib import resources

import jinja2

__all__ = ["Tex", "escape", "escape_code", "num", "math_num", "environment", "render"]


class Tex(str):
    """A string of trusted LaTeX (not escaped on output)."""

    __slots__ = ()


# The ten characters with a special meaning in LaTeX text, plus those that the
# default OT1 fonts print as other glyphs (< > | " print as ¡ ¿ — ”).
_SPECIAL = {
    "\\": r"\textbackslash{}", "{": r"\{", "}": r"\}", "_": r"\_", "%": r"\%", "&": r"\&",
    "#": r"\#", "$": r"\$", "^": r"\textasciicircum{}", "~": r"\textasciitilde{}",
    "<": r"\textless{}", ">": r"\textgreater{}", "|": r"\textbar{}", '"': "''",
    # braced so that text after \item or \\ is never read as an optional argument
    "[": "{[}", "]": "{]}",
}
# Non-ASCII characters likely in a note, mapped to commands of the base fonts.
_UNICODE = {
    "\u2264": r"$\leq$", "\u2265": r"$\geq$", "\u00b1": r"$\pm$", "\u00d7": r"$\times$",
    "\u2212": "-", "\u2013": "--", "\u2014": "---", "\u2018": "`", "\u2019": "'",
    "\u201c": "``", "\u201d": "''", "\u2026": r"\ldots{}", "\u00b7": r"$\cdot$", "\u00a0": "~",
    "\u2248": r"$\approx$", "\u2260": r"$\neq$", "\u221e": r"$\infty$", "\u2192": r"$\to$", "\u00b0": r"$^\circ$",
}
_GREEK = {unicodedata.lookup(f"GREEK SMALL LETTER {n.upper()}"): n for n in (
    "alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "iota", "kappa", "lamda", "mu",
    "nu", "xi", "pi", "rho", "sigma", "tau", "upsilon", "phi", "chi", "psi", "omega")}


def _char(ch: str) -> str:
    if ch in _SPECIAL:
        return _SPECIAL[ch]
    if ch in ("\n", "\r", "\t"):
        return " "
    if " " <= ch <= "~":
        return ch
    if ch in _UNICODE:
        return _UNICODE[ch]
    if ch in _GREEK:
        name = _GREEK[ch].replace("lamda", "lambda")
        return f"$\\{name}$"
    base = unicodedata.normalize("NFD", ch)
    # Latin letters with accents are handled by pdflatex's utf8 input encoding
    if base[:1].isascii() and base[:1].isalpha() and unicodedata.category(ch).startswith("L"):
        return ch
    if unicodedata.category(ch).startswith("C"):
        return ""
    # anything else would stop pdflatex ("Unicode character not set up"): name it instead
    return f"{{[}}U+{ord(ch):04X}{{]}}"


def escape(text: object) -> Tex:
    """Escape arbitrary text for LaTeX text mode.

    Parameters
    ----------
    text : object
        Converted with ``str``.

    Returns
    -------
    Tex

    Examples
    --------
    >>> escape("a_b%c")
    'a\\\\_b\\\\%c'
    """
    text = str(text)
    # "--" and "---" are ligatures (en and em dash) in TeX's fonts: "--max-memory" must print two hyphens
    return Tex("".join(_char(ch) + ("{}" if ch == "-" and text[k + 1:k + 2] == "-" else "")
                       for k, ch in enumerate(text)))


def escape_code(text: object) -> Tex:
    """Escape a formula's source for ``\\texttt``, allowing line breaks after operators."""
    out = []
    for ch in str(text):
        out.append(_char(ch))
        if ch in "+-*/,(._":
            out.append(r"\allowbreak{}")
    return Tex("".join(out))


def _mantissa_exponent(v: float, digits: int) -> tuple[str, int]:
    text = f"{v:.{digits}e}"
    mant, exp = text.split("e")
    mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
    return mant, int(exp)


def math_num(v: object, digits: int = 6) -> Tex:
    """A number as LaTeX math (no ``$``): ``1e-12`` -> ``10^{-12}``, ``2.5e5`` -> ``2.5\\times10^{5}``."""
    if v is None:
        return Tex("\\text{--}")
    if isinstance(v, bool):
        return Tex(r"\text{%s}" % ("yes" if v else "no"))
    if isinstance(v, numbers.Integral):
        return Tex(str(int(v)))
    if not isinstance(v, numbers.Real):
        return Tex(r"\text{%s}" % escape(v))
    v = float(v)
    if not math.isfinite(v):
        return Tex(r"\infty" if v > 0 else (r"-\infty" if v < 0 else r"\text{NaN}"))
    if v == 0 or 1e-3 <= abs(v) < 1e6:
        return Tex(f"{v:.{digits}g}")
    mant, exp = _mantissa_exponent(v, digits - 1)
    if mant in ("1", "-1"):
        return Tex(f"{'-' if mant == '-1' else ''}10^{{{exp}}}")
    return Tex(f"{mant}\\times10^{{{exp}}}")


def num(v: object, digits: int = 6) -> Tex:
    """A number for text mode (wrapped in ``$...$`` when it needs a power of ten)."""
    if v is None:
        return Tex("--")
    if isinstance(v, bool):
        return Tex("yes" if v else "no")
    if isinstance(v, str):
        return escape(v)
    m = math_num(v, digits)
    return Tex(m if m.lstrip("-").replace(".", "").isdigit() else f"${m}$")


def fixed(v: object, decimals: int) -> Tex:
    """``v`` with a fixed number of decimals, ``--`` for None (table columns)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return Tex("--")
    return Tex(f"{float(v):.{decimals}f}")


def _finalize(value: object) -> str:
    if isinstance(value, Tex):
        return value
    if value is None or isinstance(value, (bool, numbers.Number)):
        return num(value)
    return escape(value)


def environment() -> jinja2.Environment:
    """The jinja2 environment with LaTeX-safe delimiters.

    Notes
    -----
    ``\\BLOCK{...}`` for statements, ``\\VAR{...}`` for values, ``\\#{...}``
    for comments, so that TeX's own ``{% ... %}``-looking text never clashes.
    Undefined names are errors (a typo must not silently print nothing).
    """
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(_load_template),
        block_start_string=r"\BLOCK{", block_end_string="}",
        variable_start_string=r"\VAR{", variable_end_string="}",
        comment_start_string=r"\#{", comment_end_string="}",
        trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
        autoescape=False, undefined=jinja2.StrictUndefined, finalize=_finalize,
    )
    env.filters.update({"e": escape, "code": escape_code, "num": num, "mnum": math_num, "fixed": fixed})
    return env


def _load_template(name: str) -> str:
    return resources.files("etdac.reports").joinpath("templates", name).read_text(encoding="utf-8")


def render(context: dict, template: str = "report.tex.j2") -> str:
    """Render ``template`` with ``context``.

    Parameters
    ----------
    context : dict
        Built by :func:`etdac.reports.context.build_context`.
    template : str
        Name in ``etdac/reports/templates``.

    Returns
    -------
    str
        LaTeX source; the same context gives the same text.
    """
    return environment().get_template(template).render(**context)
