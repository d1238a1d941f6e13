"""The README is a front door that works as written: its Python runs, its links and the docs' links resolve.

Every ```python block of the README is run as it stands in a fresh interpreter (nothing imported for
it), so a missing import or a stale name fails here; its output is checked against what the README
says the example shows.  Every relative link of the README and of docs/*.md must name an existing file.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
_BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)
_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _blocks(text: str, lang: str) -> list[str]:
    return [body for kind, body in _BLOCK.findall(text) if kind == lang]


def test_readme_is_a_front_door():
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 90
    # the first lines are the two set-up commands: the main job and the tests (CI runs the latter, .ci/run)
    first = _blocks(text, "bash")[0].splitlines()
    assert first[0].startswith("bash .ci/setup && etdac paper --out ")
    assert first[1].startswith("bash .ci/setup && python3 -m pytest -q")
    assert "python3 -m pytest -q" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_readme_python_runs_as_written(tmp_path):
    """The README's example: run in a fresh process, it prints the solution and the status of (12) on 0.5 s."""
    blocks = _blocks(README.read_text(encoding="utf-8"), "python")
    assert blocks, "the README has a Python example"
    for code in blocks:
        assert len(code.strip().splitlines()) <= 6
        proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out = proc.stdout
        # what the README says it shows: the paper scenario's first 0.5 s, V jumps at events (the check fails)
        m = re.search(r"HybridSolution\(t in \[0, 0\.5\] s, (\d+) jumps", out)
        assert m and int(m.group(1)) > 8, out     # more broadcasts than the 8 initial ones
        assert "Status.FAIL" in out


@pytest.mark.parametrize("doc", [README, *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name)
def test_links_resolve(doc):
    text = doc.read_text(encoding="utf-8")
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue   # a URL or an anchor on the same page
        path = (doc.parent / target.split("#")[0]).resolve()
        assert path.exists(), f"{doc.name}: link to {target} does not exist"
