"""How etdac's generated libraries are compiled: no call between their own functions through the PLT.

CasADi's generated C calls its helpers (``casadi_fabs``, ``casadi_sq``,
``casadi_fmin``) hundreds of times per point of the verification kernel.  They
are global functions, and in a shared library gcc may neither inline nor call
directly a global function another library could interpose: every call went
through the PLT, and the kernel ran 1.5x slower (integrators/native.py,
``NO_INTERPOSITION``).  The dynamic relocations of a built library say whether
that is so: a ``JUMP_SLOT`` naming a function the library defines itself is
such a call.  The values are unchanged by the flag (no fast-math): the
kernel's results are compared with CasADi's virtual machine in
tests/test_stream.py, and its verification.json of the paper run was
identical before and after the change.
"""

from __future__ import annotations

import shutil
import subprocess

import pytest

from etdac.integrators import cache

pytestmark = [pytest.mark.skipif(cache.compiler() is None, reason="needs a C compiler"),
              pytest.mark.skipif(shutil.which("readelf") is None, reason="needs readelf (binutils)")]


def _self_calls_through_plt(so) -> set[str]:
    """Functions the library defines and calls through its PLT (``JUMP_SLOT`` relocations against them)."""
    def run(*args):
        return subprocess.run(["readelf", "--wide", *args, "--", str(so)], capture_output=True, text=True,
                              check=True).stdout.splitlines()
    defined = {f[7].split("@")[0] for f in (line.split() for line in run("--dyn-syms"))
               if len(f) >= 8 and f[3] == "FUNC" and f[6] != "UND"}
    slots = {f[4].split("@")[0] for f in (line.split() for line in run("--relocs"))
             if len(f) >= 5 and "JUMP_SLOT" in f[2]}
    return slots & defined


def test_the_verification_kernel_calls_its_own_helpers_directly(monkeypatch):
    monkeypatch.delenv("ETDAC_CFLAGS", raising=False)
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    from etdac.verification.kernel import check_kernel
    kernel = check_kernel(build_closed_loop(paper_scenario()))
    assert kernel.so_path is not None
    assert _self_calls_through_plt(kernel.so_path) == set()


def test_the_compiled_loop_calls_its_own_functions_directly(monkeypatch):
    monkeypatch.delenv("ETDAC_CFLAGS", raising=False)
    from etdac.integrators.compiled import compile_system
    from etdac.integrators.native import native_model
    from etdac.integrators.settings import SolverSettings
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    s = SolverSettings()
    model = native_model(compile_system(build_closed_loop(paper_scenario()).system, s.tableau, s.events.n_samples))
    assert _self_calls_through_plt(model.so_path) == set()


def _is_gcc() -> bool:
    if cache.compiler() is None:
        return False
    out = subprocess.run([cache.compiler(), "--version"], capture_output=True, text=True).stdout
    return "gcc" in out.lower() or "free software foundation" in out.lower()


@pytest.mark.skipif(not _is_gcc(), reason="gcc's rule: clang may inline an interposable function anyway")
def test_the_check_finds_plt_calls_in_a_library_built_with_interposition(tmp_path):
    """The detector itself: the same kind of source built without the flag has its helper in the PLT."""
    src = tmp_path / "s.c"
    src.write_text("double helper(double x) { return x > 0 ? x : -x; }\n"
                   "double entry(double x) { return helper(x) + helper(-x); }\n")
    for flags, expected in (([], {"helper"}), (["-fno-semantic-interposition"], set())):
        so = tmp_path / f"lib{len(flags)}.so"
        subprocess.run([cache.compiler(), "-O2", *flags, "-fPIC", "-shared", "-o", str(so), str(src)], check=True)
        assert _self_calls_through_plt(so) == expected, flags
