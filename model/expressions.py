"""Safe reference expressions :math:`r_i(t)`.

A scenario file gives every agent's reference signal as a formula in ``t``
(Section II-C of the paper; Section IV uses ``i*sin(0.1*i*t)`` and
``i*cos(0.1*i*t)``).  The formula is parsed with :func:`ast.parse` and checked
against an allow-list, never evaluated by Python, then converted to a small
immutable tree that can be turned into a CasADi expression (for the closed
loop), a SymPy expression (for LaTeX) or evaluated with NumPy (for tests and
plots).

Grammar
-------
* numbers (``int``/``float`` literals, finite, ``|value| <= 1e12``), the time
  ``t`` and the constants ``pi`` and ``e``;
* unary ``+``/``-`` and binary ``+ - * / **``; the exponent of ``**`` must be
  a (signed) numeric literal with ``|value| <= 16``;
* calls of ``sin cos tan exp log sqrt abs tanh sinh cosh`` (one argument),
  ``atan2(y, x)``, ``min``/``max`` (two or more arguments);
* ``where(cond, a, b)`` where ``cond`` is a comparison ``<, <=, >, >=``
  between expressions; chained comparisons such as ``0 <= t < 6`` mean the
  conjunction of the links.

Limits: at most 500 characters, 200 AST nodes and nesting depth 50.
"""

from __future__ import annotations

import ast
import functools
import math
import warnings
from collections.abc import Callable, Mapping
import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .errors import ExpressionError
from .expr_tree import (_NODE_TYPES, BinOp, Call, Compare, Const, NamedConst, Neg, Node, Pow, Time,  # noqa: F401
                        Var, Where, _Backend, _fold, _shape, _walk)

if TYPE_CHECKING:
    import sympy

__all__ = [
    "MAX_SOURCE_LENGTH",
    "MAX_NODES",
    "MAX_DEPTH",
    "MAX_EXPONENT",
    "MAX_LITERAL",
    "Const",
    "NamedConst",
    "Time",
    "Neg",
    "BinOp",
    "Pow",
    "Call",
    "Compare",
    "Where",
    "Node",
    "Expression",
    "parse_expression",
    "parse_condition",
    "Var",
]

MAX_SOURCE_LENGTH = 500
MAX_NODES = 200
MAX_DEPTH = 50
MAX_EXPONENT = 16
MAX_LITERAL = 1e12

_UNARY_FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "sinh", "cosh")
_FUNCTIONS = _UNARY_FUNCTIONS + ("atan2", "min", "max", "where")
_NAMED_CONSTANTS = ("pi", "e")
_BINARY_OPS: Mapping[type, str] = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_COMPARE_OPS: Mapping[type, str] = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}

_FIX = (
    "use only t, numbers, pi, e, + - * / **, where(cond, a, b) and "
    + " ".join(_FUNCTIONS[:-1])
)


def _casadi_backend(lift: Callable[[float], Any]) -> _Backend:
    return _Backend(
        const=lambda v: lift(float(v)),
        named={"pi": lift(math.pi), "e": lift(math.e)},
        functions={
            "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "exp": ca.exp, "log": ca.log,
            "sqrt": ca.sqrt, "abs": ca.fabs, "tanh": ca.tanh, "sinh": ca.sinh,
            "cosh": ca.cosh, "atan2": ca.atan2, "min": ca.fmin, "max": ca.fmax,
        },
        # a plain float exponent lets CasADi specialise (t**2 -> sq(t))
        power=lambda x, p: x ** float(p),
        conjunction=ca.logic_and,
        where=ca.if_else,
    )


@functools.lru_cache(maxsize=None)
def _sympy_backend() -> _Backend:
    """SymPy only for typesetting (reports): imported here, not on every scenario load (0.3-0.5 s)."""
    import sympy
    return _Backend(
        const=lambda v: sympy.Integer(v) if isinstance(v, int) else sympy.Float(v),
        named={"pi": sympy.pi, "e": sympy.E},
        functions={
            "sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "exp": sympy.exp,
            "log": sympy.log, "sqrt": sympy.sqrt, "abs": sympy.Abs, "tanh": sympy.tanh,
            "sinh": sympy.sinh, "cosh": sympy.cosh, "atan2": sympy.atan2,
            "min": sympy.Min, "max": sympy.Max,
        },
        power=lambda x, p: sympy.Pow(x, sympy.Integer(p) if isinstance(p, int) else sympy.Float(p)),
        conjunction=sympy.And,
        where=lambda c, a, b: sympy.Piecewise((a, c), (b, True)),
    )


_NUMPY_BACKEND = _Backend(
    const=lambda v: np.float64(v),
    named={"pi": np.float64(np.pi), "e": np.float64(np.e)},
    functions={
        "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
        "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh, "sinh": np.sinh,
        "cosh": np.cosh, "atan2": np.arctan2, "min": np.minimum, "max": np.maximum,
    },
    power=lambda x, p: np.power(x, float(p)),
    conjunction=np.logical_and,
    where=np.where,
)


@dataclass(frozen=True)
class Expression:
    """A parsed, validated reference signal :math:`r_i(t)`.

    Build one with :func:`parse_expression`; the constructor only checks types.

    Parameters
    ----------
    source : str
        The formula as written in the scenario file.
    tree : Node
        The validated expression tree.

    Notes
    -----
    The paper (Section II-C, Assumption 2) needs :math:`r_i` continuously
    differentiable with bounded :math:`r_i` and :math:`\\dot r_i`.  The grammar
    cannot guarantee that: ``where``, ``abs``, ``min`` and ``max`` may create
    kinks or jumps, and ``1/t`` or ``log(t)`` are unbounded near 0.
    """

    source: str
    tree: Node

    def __post_init__(self) -> None:
        if not isinstance(self.source, str):
            raise TypeError(f"Expression.source must be a str, got {type(self.source).__name__}")
        if not isinstance(self.tree, _NODE_TYPES):
            raise TypeError(f"Expression.tree must be an expression node, got {self.tree!r}")

    def __str__(self) -> str:
        return self.source

    @functools.cached_property
    def constants(self) -> tuple[float, ...]:
        """The numeric literals of the formula, in the order :meth:`to_casadi` uses them.

        Exponents are not among them: ``t**2`` and ``t**3`` are different
        structures (see :attr:`shape`), the ``1`` and ``0.1`` of
        ``1*sin(0.1*t)`` are values of one structure.
        """
        return tuple(float(n.value) for n in _walk(self.tree) if isinstance(n, Const))

    @functools.cached_property
    def shape(self) -> str:
        """The formula with every literal replaced by ``#``: what compiled code depends on."""
        return _shape(self.tree)

    def to_casadi(self, t: ca.SX | ca.MX | ca.DM, constants=None, variables=None) -> ca.SX | ca.MX | ca.DM:
        """Build the CasADi expression :math:`r_i(t)`.

        Parameters
        ----------
        t : casadi.SX, casadi.MX or casadi.DM
            The time (typically a scalar symbol).
        constants : sequence of casadi.SX, optional
            Stand-ins for :attr:`constants`, one each and in that order (e.g.
            entries of a parameter vector), so that the expression's structure
            is independent of the values; default: the literals themselves.
        variables : mapping of str to casadi.SX, optional
            Values of the formula's :class:`Var` names (mechanism expressions).

        Returns
        -------
        casadi.SX, casadi.MX or casadi.DM
            Same type as ``t``; ``where`` becomes ``if_else``, ``abs`` ``fabs``,
            ``min``/``max`` folded ``fmin``/``fmax``.

        Notes
        -----
        Used in eq. (1), :math:`x_i = z_i + r_i(t)`; its Jacobian gives
        :math:`\\dot r_i` for Assumption 2.
        """
        if not isinstance(t, (ca.SX, ca.MX, ca.DM)):
            raise TypeError(f"to_casadi needs a casadi SX/MX/DM, got {type(t).__name__}")
        # constants are lifted to t's type so that constant-only sub-trees
        # (e.g. where(1 < 2, ...)) stay casadi objects rather than Python bools
        backend = _casadi_backend(type(t))
        if constants is not None:
            if len(constants) != len(self.constants):
                raise ValueError(f"{self.source!r} has {len(self.constants)} constants, got {len(constants)}")
            stand_ins = iter(constants)
            backend = dataclasses.replace(backend, const=lambda v: next(stand_ins))
        return type(t)(_fold(self.tree, t, backend, variables))

    def to_sympy(self, t_symbol: sympy.Symbol) -> sympy.Expr:
        """Build the SymPy expression :math:`r_i(t)` (``where`` becomes ``Piecewise``).

        Parameters
        ----------
        t_symbol : sympy.Symbol
            Symbol standing for the time.

        Returns
        -------
        sympy.Expr

        Notes
        -----
        For typesetting the references of Section IV in reports.
        """
        return _fold(self.tree, t_symbol, _sympy_backend())

    @functools.cached_property
    def names(self) -> frozenset:
        """The :class:`Var` names the formula reads."""
        return frozenset(n.name for n in _walk(self.tree) if isinstance(n, Var))

    def evaluate(self, variables: Mapping, t=0.0):
        """Evaluate with NumPy, ``variables`` giving the values of the :class:`Var` names (floats or arrays)."""
        with np.errstate(all="ignore"):
            return _fold(self.tree, np.asarray(t, dtype=float), _NUMPY_BACKEND, variables)

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        """Evaluate :math:`r_i(t)` with NumPy.

        Parameters
        ----------
        t : float or numpy.ndarray
            Time(s).

        Returns
        -------
        float or numpy.ndarray
            ``float`` for a scalar ``t``, otherwise an array shaped like ``t``.
            Domain errors give ``nan``/``inf`` silently, as IEEE arithmetic does.
        """
        times = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            value = _fold(self.tree, times, _NUMPY_BACKEND)
        value = np.array(np.broadcast_to(value, times.shape), dtype=float)
        return float(value) if value.ndim == 0 else value


# --------------------------------------------------------------------------
# Parsing and validation
# --------------------------------------------------------------------------
_CONSTRUCT_NAMES: Mapping[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscript/indexing",
    ast.Lambda: "lambda",
    ast.List: "list",
    ast.Tuple: "tuple",
    ast.Dict: "dict",
    ast.Set: "set",
    ast.ListComp: "comprehension",
    ast.SetComp: "comprehension",
    ast.DictComp: "comprehension",
    ast.GeneratorExp: "generator expression",
    ast.JoinedStr: "f-string",
    ast.FormattedValue: "f-string",
    ast.BoolOp: "boolean operator (and/or)",
    ast.IfExp: "conditional expression (use where(cond, a, b))",
    ast.NamedExpr: "assignment expression (:=)",
    ast.Await: "await",
    ast.Yield: "yield",
    ast.YieldFrom: "yield",
    ast.Starred: "starred argument",
    ast.Slice: "slice",
}


def _one_line(text: str, limit: int = 40) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Converter:
    """Walks a Python AST, rejecting everything outside the grammar."""

    def __init__(self, source: str, field: str, names: tuple = ()) -> None:
        self.source = source
        self.field = field
        self.names = tuple(names)

    def fail(self, problem: str, fix: str = _FIX) -> ExpressionError:
        return ExpressionError(self.field, problem, fix)

    def snippet(self, node: ast.AST) -> str:
        segment = ast.get_source_segment(self.source, node) or ast.unparse(node)
        return "`" + _one_line(segment) + "`"

    def convert(self, node: ast.AST) -> Node:
        if isinstance(node, ast.Constant):
            return Const(self.literal(node))
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            return self.unary(node)
        if isinstance(node, ast.BinOp):
            return self.binary(node)
        if isinstance(node, ast.Call):
            return self.call(node)
        if isinstance(node, ast.Compare):
            raise self.fail(
                f"comparison {self.snippet(node)} is only allowed as the first argument of where(...)",
                "use where(cond, a, b)",
            )
        kind = _CONSTRUCT_NAMES.get(type(node), type(node).__name__)
        raise self.fail(f"{kind} {self.snippet(node)} is not allowed")

    def literal(self, node: ast.Constant) -> int | float:
        value = node.value
        if isinstance(value, bool) or value is None or value is Ellipsis:
            raise self.fail(f"literal {self.snippet(node)} is not allowed; only numbers are")
        if isinstance(value, (str, bytes)):
            raise self.fail(f"string literal {self.snippet(node)} is not allowed; only numbers are")
        if isinstance(value, complex):
            raise self.fail(f"complex literal {self.snippet(node)} is not allowed; r_i(t) is real")
        if not isinstance(value, (int, float)):
            raise self.fail(f"literal {self.snippet(node)} is not allowed")
        if isinstance(value, int) and abs(value) > MAX_LITERAL:  # before float(): 10**400 overflows it
            raise self.fail(
                f"numeric literal {self.snippet(node)} exceeds {MAX_LITERAL:g} in magnitude",
                "rescale the formula",
            )
        if not math.isfinite(value):
            raise self.fail(
                f"numeric literal {self.snippet(node)} is not finite",
                f"use a number with magnitude at most {MAX_LITERAL:g}",
            )
        if abs(value) > MAX_LITERAL:
            raise self.fail(
                f"numeric literal {self.snippet(node)} exceeds {MAX_LITERAL:g} in magnitude",
                "rescale the formula",
            )
        return value

    def name(self, node: ast.Name) -> Node:
        if node.id == "t":
            return Time()
        if node.id in self.names:
            # a vocabulary name shadows a constant: in a mechanism, e is e_i of eq. (4), Euler's number exp(1)
            return Var(node.id)
        if node.id in _NAMED_CONSTANTS:
            return NamedConst(node.id)
        if node.id in _FUNCTIONS:
            raise self.fail(f"function '{node.id}' must be called, e.g. {node.id}(t)")
        allowed = ", ".join(dict.fromkeys(("t", *self.names, "pi", "e")))
        raise self.fail(f"unknown name '{_one_line(node.id)}'; allowed names are {allowed}", f"use only {allowed}")

    def unary(self, node: ast.UnaryOp) -> Node:
        if isinstance(node.op, ast.USub):
            return Neg(self.convert(node.operand))
        if isinstance(node.op, ast.UAdd):
            return self.convert(node.operand)
        raise self.fail(f"unary operator in {self.snippet(node)} is not allowed; only + and - are")

    def binary(self, node: ast.BinOp) -> Node:
        if isinstance(node.op, ast.Pow):
            return Pow(self.convert(node.left), self.exponent(node.right))
        op = _BINARY_OPS.get(type(node.op))
        if op is None:
            raise self.fail(f"operator in {self.snippet(node)} is not allowed; only + - * / ** are")
        return BinOp(op, self.convert(node.left), self.convert(node.right))

    def exponent(self, node: ast.expr) -> int | float:
        sign, inner = 1, node
        # a signed literal such as t**-2 arrives as UnaryOp(USub, Constant)
        while isinstance(inner, ast.UnaryOp) and isinstance(inner.op, (ast.USub, ast.UAdd)):
            sign = -sign if isinstance(inner.op, ast.USub) else sign
            inner = inner.operand
        if not isinstance(inner, ast.Constant):
            raise self.fail(
                f"the exponent {self.snippet(node)} of ** must be a numeric literal",
                f"write e.g. t**2, or exp(y*log(x)) for a variable exponent; |exponent| <= {MAX_EXPONENT}",
            )
        value = sign * self.literal(inner)
        if abs(value) > MAX_EXPONENT:
            raise self.fail(
                f"the exponent {self.snippet(node)} of ** exceeds {MAX_EXPONENT} in magnitude",
                f"use an exponent with |value| <= {MAX_EXPONENT}",
            )
        return value

    def call(self, node: ast.Call) -> Node:
        if not isinstance(node.func, ast.Name):
            kind = _CONSTRUCT_NAMES.get(type(node.func), type(node.func).__name__)
            raise self.fail(f"only named functions can be called, not {kind} {self.snippet(node.func)}")
        name = node.func.id
        if name in ("t", *_NAMED_CONSTANTS):
            raise self.fail(f"'{name}' is not a function; write a product as {name}*(...)")
        if name not in _FUNCTIONS:
            raise self.fail(f"function '{_one_line(name)}' is not allowed")
        if node.keywords:
            raise self.fail(f"keyword arguments in {self.snippet(node)} are not allowed", "pass arguments by position")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail(f"starred argument in {self.snippet(node)} is not allowed")
        self.check_arity(name, len(node.args), node)
        if name == "where":
            cond, then, otherwise = node.args
            return Where(self.condition(cond), self.convert(then), self.convert(otherwise))
        return Call(name, tuple(self.convert(a) for a in node.args))

    def check_arity(self, name: str, count: int, node: ast.Call) -> None:
        expected = {"atan2": 2, "where": 3}.get(name, 1)
        if name in ("min", "max"):
            if count < 2:
                raise self.fail(f"{name} needs at least 2 arguments, got {count} in {self.snippet(node)}")
        elif count != expected:
            plural = "argument" if expected == 1 else "arguments"
            raise self.fail(f"{name} takes {expected} {plural}, got {count} in {self.snippet(node)}")

    def condition(self, node: ast.expr) -> Compare:
        if not isinstance(node, ast.Compare):
            raise self.fail(
                f"the condition {self.snippet(node)} of where(...) must be a comparison",
                "write e.g. where(t < 6, a, b)",
            )
        ops = []
        for op in node.ops:
            symbol = _COMPARE_OPS.get(type(op))
            if symbol is None:
                raise self.fail(
                    f"comparison operator in {self.snippet(node)} is not allowed; only < <= > >= are",
                    "compare with < or > (equality of floats is fragile)",
                )
            ops.append(symbol)
        operands = (node.left, *node.comparators)
        return Compare(tuple(ops), tuple(self.convert(o) for o in operands))


def _depth(tree: ast.AST) -> int:
    """Nesting depth counting expression nodes only (iterative: no recursion limit)."""
    deepest, stack = 0, [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        depth += isinstance(node, ast.expr)
        deepest = max(deepest, depth)
        stack.extend((child, depth) for child in ast.iter_child_nodes(node))
    return deepest


def _parse_tree(source: str, field: str) -> ast.Expression:
    if not isinstance(source, str):
        raise ExpressionError(
            field, f"expected a string formula in t, got {type(source).__name__}", 'quote it, e.g. "2*cos(0.2*t)"'
        )
    if len(source) > MAX_SOURCE_LENGTH:
        raise ExpressionError(
            field, f"formula has {len(source)} characters, more than the {MAX_SOURCE_LENGTH} allowed", "shorten it"
        )
    if not source.strip():
        raise ExpressionError(field, "formula is empty", 'write a formula in t, e.g. "0" or "sin(t)"')
    try:
        # the parser warns about e.g. bad string escapes; the walker rejects those anyway
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ast.parse(source, mode="eval")
    except SyntaxError as err:
        where = f" at column {err.offset}" if err.offset else ""
        raise ExpressionError(field, f"is not a valid formula: {_one_line(str(err.msg), 80)}{where}", _FIX) from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(field, f"is not a valid formula: {_one_line(str(err), 80)}", _FIX) from None


def parse_expression(source: str, *, field: str = "expression", names: tuple = ()) -> Expression:
    """Parse and validate a reference formula :math:`r_i(t)`.

    Parameters
    ----------
    source : str
        Formula in ``t`` (see the module docstring for the grammar).
    field : str, optional
        Name of the field the formula came from, used in error messages,
        e.g. ``"references.r[3]"``.
    names : tuple of str, optional
        Further variable names allowed besides ``t`` (a mechanism's
        vocabulary, :mod:`.mechanism`); they become :class:`Var` nodes.

    Returns
    -------
    Expression

    Raises
    ------
    ExpressionError
        If ``source`` is not a string, too long or too large, not valid
        syntax, or uses anything outside the grammar; the message names the
        offending construct.

    Notes
    -----
    The formula defines :math:`r_i(t)` in eq. (1), :math:`x_i = z_i + r_i`.
    Python never evaluates it: only the allow-listed AST is converted.
    """
    tree = _checked_tree(source, field)
    return Expression(source, _Converter(source, field, names).convert(tree.body))


def parse_condition(source: str, *, field: str, names: tuple = ()) -> Expression:
    """Parse a comparison such as ``"h > 0"`` or ``"0 < alpha <= 1"`` (a mechanism's parameter rule).

    Raises
    ------
    ExpressionError
        If ``source`` is outside the grammar or its top level is not a comparison.
    """
    tree = _checked_tree(source, field)
    conv = _Converter(source, field, names)
    if not isinstance(tree.body, ast.Compare):
        raise conv.fail(f"{conv.snippet(tree.body)} is not a comparison", "write a rule such as h > 0")
    return Expression(source, conv.condition(tree.body))


def _checked_tree(source: str, field: str) -> ast.Expression:
    tree = _parse_tree(source, field)
    count = sum(1 for _ in ast.walk(tree))
    if count > MAX_NODES:
        problem = f"formula has {count} syntax nodes, more than the {MAX_NODES} allowed"
        raise ExpressionError(field, problem, "simplify it")
    depth = _depth(tree)
    if depth > MAX_DEPTH:
        problem = f"formula nests {depth} levels deep, more than the {MAX_DEPTH} allowed"
        raise ExpressionError(field, problem, "simplify it")
    return tree
