"""What the tests of bad input expect of a command's stderr (one place, not a copy per test file)."""

from __future__ import annotations


def one_line(stderr: str) -> str:
    """The single non-empty line of ``stderr``: no traceback, no internal error (bad input is exit 2, one line)."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr and "internal error" not in stderr
    return lines[0]
