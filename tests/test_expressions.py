"""Reference expressions: the math of the three back ends and the allow-list."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st

from etdac.model.errors import ExpressionError, InputError
from etdac.model.expressions import Expression, parse_expression

FAST = settings(max_examples=40, deadline=None, database=None)
T = sympy.Symbol("t", real=True)


def casadi_values(expr: Expression, ts: np.ndarray, kind=ca.SX) -> np.ndarray:
    t = kind.sym("t")
    f = ca.Function("f", [t], [expr.to_casadi(t)])
    return np.array(f.map(ts.size)(ts[np.newaxis, :])).ravel()


def casadi_rates(expr: Expression, ts: np.ndarray, kind=ca.SX) -> np.ndarray:
    t = kind.sym("t")
    f = ca.Function("df", [t], [ca.jacobian(expr.to_casadi(t), t)])
    return np.array(f.map(ts.size)(ts[np.newaxis, :])).ravel()


def sympy_values(expr: Expression, ts) -> np.ndarray:
    form = expr.to_sympy(T)
    return np.array([float(form.subs(T, float(v)).evalf()) for v in ts])


GRID = np.linspace(-7.3, 19.1, 97)

VALUE_CASES = [
    ("2*cos(0.2*t)", lambda t: 2 * np.cos(0.2 * t)),
    ("1*sin(0.1*t) + t**2/3 - exp(-t/5)", lambda t: np.sin(0.1 * t) + t**2 / 3 - np.exp(-t / 5)),
    ("sqrt(abs(t)) * tanh(t) - log(1 + t**2)", lambda t: np.sqrt(np.abs(t)) * np.tanh(t) - np.log(1 + t**2)),
    ("atan2(t, 2) + sinh(t/10) * cosh(t/10)", lambda t: np.arctan2(t, 2) + np.sinh(t / 10) * np.cosh(t / 10)),
    (
        "min(t, 1, -t/2) + max(sin(t), cos(t))",
        lambda t: np.minimum(np.minimum(t, 1), -t / 2) + np.maximum(np.sin(t), np.cos(t)),
    ),
    ("where(0 <= t < 6, 1, -1) * t", lambda t: np.where((t >= 0) & (t < 6), 1.0, -1.0) * t),
    ("where(t > 3, t, 3) + pi*e", lambda t: np.where(t > 3, t, 3.0) + np.pi * np.e),
    ("-t**2 + +t - -1", lambda t: -(t**2) + t + 1),
    ("t**-2 * 0 + (1 + t**2)**-1", lambda t: 1 / (1 + t**2)),
    ("tan(t/20) / 4e-1", lambda t: np.tan(t / 20) / 0.4),
    ("3", lambda t: np.full_like(t, 3.0)),
]


@pytest.mark.parametrize(("source", "expected"), VALUE_CASES, ids=[c[0] for c in VALUE_CASES])
def test_numpy_casadi_sympy_agree_with_the_formula(source, expected):
    expr = parse_expression(source)
    want = expected(GRID)
    np.testing.assert_allclose(expr(GRID), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(casadi_values(expr, GRID), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(casadi_values(expr, GRID, ca.MX), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sympy_values(expr, GRID[::8]), want[::8], rtol=1e-10, atol=1e-10)


@FAST
@given(st.lists(st.floats(-50, 50, allow_nan=False), min_size=1, max_size=30))
def test_paper_references_match_numpy_at_arbitrary_times(ts):
    ts = np.array(ts)
    for i in range(1, 9):
        func, npfunc = ("sin", np.sin) if i % 2 else ("cos", np.cos)
        expr = parse_expression(f"{i}*{func}({0.1 * i:.1f}*t)")
        np.testing.assert_allclose(expr(ts), i * npfunc(0.1 * i * ts), rtol=1e-12, atol=1e-12)


DERIVATIVE_CASES = [
    ("2*cos(0.2*t)", lambda t: -0.4 * np.sin(0.2 * t)),
    ("8*cos(0.8*t)", lambda t: -6.4 * np.sin(0.8 * t)),
    ("t**3 - 2*t", lambda t: 3 * t**2 - 2),
    ("exp(-t/5)*sin(t)", lambda t: np.exp(-t / 5) * (np.cos(t) - np.sin(t) / 5)),
    ("atan2(t, 2)", lambda t: 2 / (4 + t**2)),
    ("log(1 + t**2)", lambda t: 2 * t / (1 + t**2)),
    ("where(t < 6, t**2, 3*t)", lambda t: np.where(t < 6, 2 * t, 3.0)),
    ("abs(t - 0.5)", lambda t: np.sign(t - 0.5)),
    ("max(t, 2)", lambda t: np.where(t > 2, 1.0, 0.0)),
]


@pytest.mark.parametrize(("source", "rate"), DERIVATIVE_CASES, ids=[c[0] for c in DERIVATIVE_CASES])
@pytest.mark.parametrize("kind", [ca.SX, ca.MX], ids=["SX", "MX"])
def test_casadi_jacobian_is_the_analytic_derivative(source, rate, kind):
    expr = parse_expression(source)
    ts = np.linspace(-4.9, 13.3, 61)  # avoids the kinks at 0.5, 2 and 6
    np.testing.assert_allclose(casadi_rates(expr, ts, kind), rate(ts), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(("source", "rate"), DERIVATIVE_CASES[:6])
def test_sympy_derivative_matches_casadi(source, rate):
    expr = parse_expression(source)
    ts = np.linspace(-3.1, 9.7, 9)
    d_form = sympy.diff(expr.to_sympy(T), T)
    sym = np.array([float(d_form.subs(T, float(v)).evalf()) for v in ts])
    np.testing.assert_allclose(sym, casadi_rates(expr, ts), rtol=1e-10, atol=1e-12)


# -- random expressions of the grammar, cross-checked between back ends -------------
UNARY = {"sin": np.sin, "cos": np.cos, "tanh": np.tanh, "abs": np.abs}
BINARY = {"+": np.add, "-": np.subtract, "*": np.multiply}
EXTREME = {"min": np.minimum, "max": np.maximum}


def _constant(text):
    return text, lambda t: np.full_like(t, float(text))


def _unary(name, child):
    source, f = child
    return f"{name}({source})", lambda t: UNARY[name](f(t))


def _binary(op, left, right):
    (ls, lf), (rs, rf) = left, right
    return f"({ls} {op} {rs})", lambda t: BINARY[op](lf(t), rf(t))


def _square(child):
    source, f = child
    return f"({source})**2", lambda t: f(t) ** 2


def _extreme(name, left, right):
    (ls, lf), (rs, rf) = left, right
    return f"{name}({ls}, {rs})", lambda t: EXTREME[name](lf(t), rf(t))


def _where(cond, then, otherwise):
    (cs, cf), (ts_, tf), (os_, of) = cond, then, otherwise
    return f"where({cs} < 1, {ts_}, {os_})", lambda t: np.where(cf(t) < 1, tf(t), of(t))


def _angle(child):
    source, f = child
    return f"atan2({source}, 2)", lambda t: np.arctan2(f(t), 2)


def _combine(children):
    return st.one_of(
        st.builds(_unary, st.sampled_from(sorted(UNARY)), children),
        st.builds(_binary, st.sampled_from(sorted(BINARY)), children, children),
        st.builds(_square, children),
        st.builds(_extreme, st.sampled_from(sorted(EXTREME)), children, children),
        st.builds(_where, children, children, children),
        st.builds(_angle, children),
    )


LEAVES = st.one_of(st.just(("t", lambda t: t)), st.sampled_from(["0.5", "2", "1.5", "3"]).map(_constant))


RANDOM_EXPRESSIONS = st.recursive(LEAVES, _combine, max_leaves=8)


@FAST
@given(RANDOM_EXPRESSIONS, st.lists(st.floats(-3, 3, allow_nan=False), min_size=1, max_size=8))
def test_random_grammar_expressions_agree_across_back_ends(case, ts):
    source, reference = case
    ts = np.array(ts)
    expr = parse_expression(source)
    want = reference(ts)
    scale = 1 + np.abs(want).max()
    np.testing.assert_allclose(expr(ts), want, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(casadi_values(expr, ts), want, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(sympy_values(expr, ts[:3]), want[:3], rtol=1e-9, atol=1e-9 * scale)


def test_types_of_each_back_end():
    expr = parse_expression("where(t < 6, 2*cos(0.2*t), 1)")
    assert isinstance(expr.to_casadi(ca.SX.sym("t")), ca.SX)
    assert isinstance(expr.to_casadi(ca.MX.sym("t")), ca.MX)
    assert isinstance(expr.to_sympy(T), sympy.Piecewise)
    assert isinstance(expr(1.0), float)
    grid = np.zeros((3, 4))
    assert expr(grid).shape == (3, 4)
    # a constant formula still comes back as the symbol's type and the input's shape
    const = parse_expression("2")
    assert isinstance(const.to_casadi(ca.SX.sym("t")), ca.SX)
    assert const(np.arange(5.0)).tolist() == [2.0] * 5
    assert float(const.to_casadi(ca.DM(3.0))) == 2.0


def test_integer_literals_stay_exact_in_sympy():
    form = parse_expression("t**2/3").to_sympy(T)
    assert form == T**2 / 3
    assert sympy.latex(parse_expression("2*cos(0.2*t)").to_sympy(T)) == r"2 \cos{\left(0.2 t \right)}"


def test_domain_errors_give_ieee_values_without_warnings():
    expr = parse_expression("log(t) + 1/t")
    values = expr(np.array([-1.0, 0.0, 1.0]))
    assert np.isnan(values[0]) and np.isnan(values[1]) and values[2] == 1.0


def test_expression_is_immutable_and_hashable():
    a, b = parse_expression("sin(t)"), parse_expression("sin(t)")
    assert a == b and hash(a) == hash(b) and str(a) == "sin(t)"
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.source = "cos(t)"  # type: ignore[misc]


def test_to_casadi_needs_a_casadi_argument():
    with pytest.raises(TypeError):
        parse_expression("t").to_casadi(1.0)


# -- rejection --------------------------------------------------------------------
REJECTED = [
    ("__import__('os').system('x')", r"only named functions can be called, not attribute access"),
    ("t.__class__", r"attribute access `t\.__class__` is not allowed"),
    ("(lambda: 1)()", r"not lambda"),
    ("[1][0]", r"subscript/indexing `\[1\]\[0\]` is not allowed"),
    ("open('f')", r"function 'open' is not allowed"),
    ("x + 1", r"unknown name 'x'; allowed names are t, pi, e"),
    ("t**t", r"exponent `t` of \*\* must be a numeric literal"),
    ("t**100", r"exponent `100` of \*\* exceeds 16"),
    ("t**(1+1)", r"must be a numeric literal"),
    ("t" * 600, r"600 characters, more than the 500 allowed"),
    ("1e400", r"numeric literal `1e400` is not finite"),
    ("1e13*t", r"exceeds 1e\+12"),
    ("'a'", r"string literal `'a'` is not allowed"),
    ("sin(t, 2)", r"sin takes 1 argument, got 2"),
    ("atan2(t)", r"atan2 takes 2 arguments, got 1"),
    ("sin(x=t)", r"keyword arguments in `sin\(x=t\)` are not allowed"),
    ("min(t)", r"min needs at least 2 arguments"),
    ("where(t, 1, 2)", r"condition `t` of where\(\.\.\.\) must be a comparison"),
    ("where(t == 1, 1, 2)", r"only < <= > >= are"),
    ("where(t < 1, 1)", r"where takes 3 arguments, got 2"),
    ("t < 1", r"only allowed as the first argument of where"),
    ("f'{t}'", r"f-string"),
    ("[x for x in t]", r"comprehension"),
    ("t if t > 0 else 0", r"conditional expression"),
    ("True + t", r"literal `True` is not allowed"),
    ("2j*t", r"complex literal"),
    ("t // 2", r"operator in `t // 2` is not allowed"),
    ("t % 2", r"operator in `t % 2` is not allowed"),
    ("~t", r"unary operator"),
    ("not t", r"unary operator"),
    ("t and 1", r"boolean operator"),
    ("sin", r"function 'sin' must be called"),
    ("t(2)", r"'t' is not a function"),
    ("sin(*t)", r"starred argument"),
    ("(t := 1)", r"assignment expression"),
    ("", r"formula is empty"),
    ("1 +", r"is not a valid formula"),
    ("-" * 60 + "t", r"nests 61 levels deep, more than the 50 allowed"),
    ("t+" * 100 + "t", r"syntax nodes, more than the 200 allowed"),
]


@pytest.mark.parametrize(("source", "message"), REJECTED, ids=[r[0][:30] for r in REJECTED])
def test_rejects_outside_the_grammar_with_one_clear_line(source, message):
    with pytest.raises(ExpressionError, match=message) as info:
        parse_expression(source, field="references.r[3]")
    text = str(info.value)
    assert text.startswith("references.r[3]: ") and "\n" not in text
    assert info.value.field == "references.r[3]"
    assert isinstance(info.value, InputError)


@pytest.mark.parametrize("value", [1.0, None, b"t", ["t"]])
def test_rejects_non_string_sources(value):
    with pytest.raises(ExpressionError, match="expected a string formula"):
        parse_expression(value)  # type: ignore[arg-type]


def test_limits_are_inclusive():
    assert parse_expression("t" + " " * 499).source.startswith("t")
    assert parse_expression("t**16")(2.0) == 2.0**16
    assert parse_expression("t**-16")(2.0) == 2.0**-16
    assert parse_expression("1e12")(0.0) == 1e12
    nested = "-" * 48 + "t"  # 49 expression levels below the root
    assert parse_expression(nested)(1.0) == 1.0
    with pytest.raises(ExpressionError, match="exceeds 16"):
        parse_expression("t**16.5")
    with pytest.raises(ExpressionError, match="exceeds 1e\\+12"):
        parse_expression("1000000000001")


def test_multiline_source_gives_one_line_messages():
    with pytest.raises(ExpressionError) as info:
        parse_expression("(t +\n x)")
    assert "\n" not in str(info.value) and "unknown name 'x'" in str(info.value)
