"""Errors raised for bad user input.

The CLI maps :class:`InputError` (and its subclasses) to exit code 2 and prints
``str(err)`` as the single line on stderr, so the message must name the field
and say how to fix it.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user: a scenario file, an option, an output folder.

    Parameters
    ----------
    field : str
        Dotted path of the offending field, e.g. ``"parameters.delta[3]"``
        (agents and edges numbered from 1, as in the file).
    problem : str
        What is wrong, naming the paper's assumption it breaks when there is one.
    fix : str, optional
        What to do instead.
    """

    def __init__(self, field: str, problem: str, fix: str = "") -> None:
        self.field = field
        self.problem = problem
        self.fix = fix
        msg = f"{field}: {problem}"
        if fix:
            msg += f" (fix: {fix})"
        super().__init__(msg)


class ScenarioError(InputError):
    """A scenario file or dictionary breaks the schema or the paper's assumptions."""


class ExpressionError(InputError):
    """A reference expression is outside the allowed grammar or too large."""
