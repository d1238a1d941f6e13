"""The C loops' own limits: per-call state (two threads), one definition of the codes, one storm range."""

from __future__ import annotations

import dataclasses
import re
import threading
from importlib import resources

import pytest

from etdac.integrators import settings as settings_mod
from etdac.integrators.codes import Interrupted, LoopCode, termination_of
from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
from etdac.integrators.native import compiler
from etdac.integrators.settings import EventRules, Recording
from etdac.integrators.solution import Termination
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler: only the Python loop exists here")


def _header_defines() -> dict:
    text = resources.files("etdac.integrators").joinpath("loop_codes.h").read_text()
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^#define (\w+) (-?\d+)", text, flags=re.MULTILINE)}


def test_the_c_header_and_the_python_enum_define_the_same_codes():
    defs = _header_defines()
    codes = {k[len("LOOP_"):]: v for k, v in defs.items() if k.startswith("LOOP_")}
    assert codes == {c.name: c.value for c in LoopCode}
    assert defs["STORM_EVENTS_MAX"] == settings_mod.STORM_EVENTS_MAX == EventRules._INT["storm_events"][1]


def test_both_loops_include_the_codes_and_use_no_bare_termination_numbers():
    pkg = resources.files("etdac.integrators")
    for name in ("native_loop.c", "async_dac.c"):
        text = pkg.joinpath(name).read_text()
        assert '#include "loop_codes.h"' in text
        # every assignment of a termination is one of the named codes (or the internal "still running" -1)
        assigned = re.findall(r"\bterm(?:ination)?\s*=\s*([^;]+);", text)
        assert assigned, name
        for rhs in assigned:  # comparisons (rc == -2, S.term >= 0) are not codes
            value = re.sub(r"[<>=!]=?\s*-?\d+", "", rhs)
            assert re.findall(r"-?\b\d+\b", value) in ([], ["-1"]), (name, rhs)


@pytest.mark.parametrize("code", list(LoopCode))
def test_every_code_maps_to_a_termination_or_to_the_exception_that_names_it(code):
    if code in (LoopCode.T_FINAL, LoopCode.STORM, LoopCode.UNDERFLOW, LoopCode.MAX_STEPS, LoopCode.MEMORY_BUDGET):
        assert isinstance(termination_of(int(code), "loop"), Termination)
        return
    expected = {LoopCode.REFUSED: ValueError, LoopCode.NO_MEMORY: MemoryError, LoopCode.INTERRUPTED: Interrupted,
                LoopCode.FUNCTION_FAILED: RuntimeError}[code]
    with pytest.raises(expected) as info:
        termination_of(int(code), "loop")
    # only an allocation failure is a memory error (issue 19 item 7: interrupted and refused were)
    assert isinstance(info.value, MemoryError) == (code is LoopCode.NO_MEMORY)


@pytest.mark.parametrize("code", [8, 42, -7])
def test_an_unknown_code_is_named_and_is_not_a_memory_error(code):
    with pytest.raises(RuntimeError, match=f"unknown termination code {code}"):
        termination_of(code, "loop")


@pytest.fixture(scope="module")
def two_systems():
    """Two paper runs of one structure (one compiled library) with different initial states."""
    sc = paper_scenario().with_t_final(12.0)
    other = dataclasses.replace(sc, z0=tuple(float(z) + 0.25 * (i + 1) for i, z in enumerate(sc.z0)))
    return build_closed_loop(sc).system, build_closed_loop(other).system


def _fingerprint(sol) -> tuple:
    return (sol.termination, sol.jumps.t.tobytes() if hasattr(sol.jumps, "t") else tuple(r.t for r in sol.jumps),
            sol.x_end.tobytes(), sol.samples_x.tobytes(), sol.stats.steps)


@needs_cc
def test_two_threads_running_the_native_loop_give_the_sequential_results(two_systems):
    s = SolverSettings(backend=Backend.NATIVE, recording=Recording(Record.EVENTS, sample_dt=0.05))
    sequential = [_fingerprint(simulate(sys, s)) for sys in two_systems]
    assert sequential[0] != sequential[1]  # different runs, so a mix-up between threads would show
    for _ in range(2):
        out: dict = {}
        errors: list = []

        def run(k: int, sys) -> None:
            try:
                out[k] = _fingerprint(simulate(sys, s))
            except BaseException as err:  # noqa: BLE001 - re-raised in the main thread
                errors.append(err)
        threads = [threading.Thread(target=run, args=(k, sys)) for k, sys in enumerate(two_systems)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        assert [out[0], out[1]] == sequential  # bit for bit


@needs_cc
def test_two_threads_running_the_async_kernel_give_the_sequential_results():
    from etdac.integrators.async_dac import simulate_async

    sc = paper_scenario().with_t_final(12.0)
    scs = [sc, dataclasses.replace(sc, z0=tuple(float(z) - 0.5 for z in sc.z0))]
    s = SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.05))
    fp = lambda sol: (tuple(r.t for r in sol.jumps), sol.x_end.tobytes(), sol.samples_x.tobytes())  # noqa: E731
    sequential = [fp(simulate_async(x, s)) for x in scs]
    assert sequential[0] != sequential[1]
    out: dict = {}
    threads = [threading.Thread(target=lambda k=k: out.__setitem__(k, fp(simulate_async(scs[k], s)))) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [out.get(0), out.get(1)] == sequential


@needs_cc
@pytest.mark.parametrize("backend", ["native", "async"])
def test_c_refuses_storm_events_beyond_the_python_range_and_accepts_the_bound(monkeypatch, backend):
    """C checks the same bound Python does: one past it is refused (not an 800 MB ring), the bound runs."""
    from etdac.integrators.async_dac import simulate_async

    sc = paper_scenario().with_t_final(0.05)
    system = build_closed_loop(sc).system
    go = (lambda s: simulate(system, dataclasses.replace(s, backend=Backend.NATIVE))) if backend == "native" \
        else (lambda s: simulate_async(sc, s))
    top = settings_mod.STORM_EVENTS_MAX
    with pytest.raises(ValueError, match="storm_events"):
        EventRules(storm_events=top + 1)
    assert go(SolverSettings(events=EventRules(storm_events=top))).termination.success
    # bypass the Python check: C must refuse on its own
    monkeypatch.setattr(EventRules, "storm_limit", lambda self, n: top + 1)
    with pytest.raises(ValueError, match="refused settings outside their range"):
        go(SolverSettings())
