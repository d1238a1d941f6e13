"""The expression tree of a reference formula, and one fold over it.

The node types :func:`~etdac.model.expressions.parse_expression` builds, the
fold that evaluates a tree with a set of primitives (CasADi, SymPy, NumPy:
:mod:`.expressions` supplies them), the walk in evaluation order (so a
formula's literals can be listed and replaced by parameters in the same
order) and the formula's shape with the literals blanked out.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Union


# --------------------------------------------------------------------------
# Expression tree
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Const:
    """A numeric literal (kept as ``int`` when written as one, for LaTeX)."""

    value: int | float


@dataclass(frozen=True)
class NamedConst:
    """The constant ``pi`` or ``e``."""

    name: str


@dataclass(frozen=True)
class Time:
    """The independent variable ``t``."""


@dataclass(frozen=True)
class Var:
    """A named variable other than ``t`` (a mechanism's ``e``, its states and parameters, :mod:`.mechanism`)."""

    name: str


@dataclass(frozen=True)
class Neg:
    """Unary minus."""

    operand: Node


@dataclass(frozen=True)
class BinOp:
    """``left op right`` for ``op`` in ``+ - * /``."""

    op: str
    left: Node
    right: Node


@dataclass(frozen=True)
class Pow:
    """``base ** exponent`` with a literal exponent."""

    base: Node
    exponent: int | float


@dataclass(frozen=True)
class Call:
    """A call of one of the allowed functions (``where`` excluded)."""

    func: str
    args: tuple[Node, ...]


@dataclass(frozen=True)
class Compare:
    """A (possibly chained) comparison ``a op0 b op1 c ...``."""

    ops: tuple[str, ...]
    operands: tuple[Node, ...]


@dataclass(frozen=True)
class Where:
    """``where(cond, then, otherwise)``."""

    cond: Compare
    then: Node
    otherwise: Node


Node = Union[Const, NamedConst, Time, Var, Neg, BinOp, Pow, Call, Compare, Where]
_NODE_TYPES = (Const, NamedConst, Time, Var, Neg, BinOp, Pow, Call, Compare, Where)


# --------------------------------------------------------------------------
# Back ends: one fold over the tree, three sets of primitives
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Backend:
    const: Callable[[int | float], Any]
    named: Mapping[str, Any]
    functions: Mapping[str, Callable[..., Any]]
    power: Callable[[Any, int | float], Any]
    conjunction: Callable[[Any, Any], Any]
    where: Callable[[Any, Any, Any], Any]


_ARITHMETIC: Mapping[str, Callable[[Any, Any], Any]] = {
    "+": operator.add,
    "-": operator.sub,
    "*": operator.mul,
    "/": operator.truediv,
}
_COMPARISONS: Mapping[str, Callable[[Any, Any], Any]] = {
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
}


def _fold(node: Node, time: Any, backend: _Backend, variables: Mapping[str, Any] | None = None) -> Any:
    """Evaluate ``node`` bottom-up with the primitives of ``backend`` (``variables``: the values of :class:`Var`)."""

    def go(n: Node) -> Any:
        if isinstance(n, Var):
            return variables[n.name]
        if isinstance(n, Const):
            return backend.const(n.value)
        if isinstance(n, NamedConst):
            return backend.named[n.name]
        if isinstance(n, Time):
            return time
        if isinstance(n, Neg):
            return -go(n.operand)
        if isinstance(n, BinOp):
            return _ARITHMETIC[n.op](go(n.left), go(n.right))
        if isinstance(n, Pow):
            return backend.power(go(n.base), n.exponent)
        if isinstance(n, Call):
            args = [go(a) for a in n.args]
            func = backend.functions[n.func]
            # min/max of k arguments fold the binary primitive
            return functools.reduce(func, args) if n.func in ("min", "max") else func(*args)
        if isinstance(n, Compare):
            values = [go(a) for a in n.operands]
            links = [_COMPARISONS[op](a, b) for op, a, b in zip(n.ops, values, values[1:])]
            return functools.reduce(backend.conjunction, links)
        if isinstance(n, Where):
            return backend.where(go(n.cond), go(n.then), go(n.otherwise))
        raise TypeError(f"not an expression node: {n!r}")

    return go(node)


def _walk(node: Node):
    """Every node of the tree, in the order :func:`_fold` evaluates them (left to right)."""
    yield node
    children: tuple = ()
    if isinstance(node, Neg):
        children = (node.operand,)
    elif isinstance(node, BinOp):
        children = (node.left, node.right)
    elif isinstance(node, Pow):
        children = (node.base,)
    elif isinstance(node, Call):
        children = node.args
    elif isinstance(node, Compare):
        children = node.operands
    elif isinstance(node, Where):
        children = (node.cond, node.then, node.otherwise)
    for child in children:
        yield from _walk(child)


def _shape(node: Node) -> str:
    if isinstance(node, Const):
        return "#"
    if isinstance(node, NamedConst):
        return node.name
    if isinstance(node, Time):
        return "t"
    if isinstance(node, Var):
        return node.name
    if isinstance(node, Neg):
        return f"(-{_shape(node.operand)})"
    if isinstance(node, BinOp):
        return f"({_shape(node.left)}{node.op}{_shape(node.right)})"
    if isinstance(node, Pow):
        return f"({_shape(node.base)}**{node.exponent!r})"
    if isinstance(node, Call):
        return f"{node.func}({','.join(_shape(a) for a in node.args)})"
    if isinstance(node, Compare):
        parts = [_shape(node.operands[0])]
        for op, operand in zip(node.ops, node.operands[1:]):
            parts += [op, _shape(operand)]
        return f"({''.join(parts)})"
    if isinstance(node, Where):
        return f"where({_shape(node.cond)},{_shape(node.then)},{_shape(node.otherwise)})"
    raise TypeError(f"not an expression node: {node!r}")
