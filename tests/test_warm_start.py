"""The warm start of the compiled loop: a structure-digest alias instead of building every CasADi Function.

A warm run must give the run a cold one gives, bit for bit, without building a
Function of the step; the alias must miss whenever something that shapes the
library changes; and the cache folder is untrusted (docs/threat-model.md): an
alias that is garbage, names another library, is oversized, out of range, a
symlink or a FIFO, is ignored -- nothing is loaded from it -- and rewritten.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from etdac.integrators import cache, compiled, native
from etdac.integrators.auto import choose_backend
from etdac.integrators.compiled import CompiledSystem
from etdac.integrators.hybrid import Backend, Record, SolverSettings, time_events
from etdac.integrators.tableau import DOP853, DP5
from etdac.model.closed_loop import build_closed_loop
from etdac.model.expressions import parse_expression
from etdac.model.scenario import paper_scenario
from etdac.run import run_scenario

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")

#: Both topology phases (the links 2-7 and 4-5 fail at 6 s): the library of the default 12 s paper run.
T = 7.0

#: What the warm path must not build: every lazily built Function of a CompiledSystem.
LAZY = {"steps", "indicators", "rhs", "switch_rates", "guard_fns", "_ind_exprs"}

#: A library of this cache's prefix that is authentic (built here) but is not a model: its result layout is wrong.
IMPOSTOR = "long long etdac_result_size(void) { return 3; }\nint etdac_simulate(void) { return 0; }\n"


@dataclasses.dataclass(frozen=True)
class Warm:
    system: object
    library: Path    # the paper model's library, in the test's own cache
    folder: Path


@pytest.fixture
def warm(monkeypatch, tmp_path):
    """A private cache of its own with a copy of the paper model's library (and no alias yet).

    The library is built once per machine in the user's cache (as the other
    compiled-loop tests build it) and copied, so no test here runs gcc on it.
    """
    # a source file saved a moment before this process started turns the warm start off (on purpose:
    # test_a_file_changed_...); the tests here must not depend on how soon after an edit they run
    code_digest = native._code_digest
    code_digest.cache_clear()
    monkeypatch.setattr(native, "_process_start", lambda: 4.0e9)
    system = build_closed_loop(paper_scenario().with_t_final(T)).system
    built = native.NativeModel(CompiledSystem(system, DP5)).so_path
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    for suffix in (".so", ".sha256"):
        shutil.copy2(built.with_suffix(suffix), folder / built.with_suffix(suffix).name)
    monkeypatch.setenv("ETDAC_CACHE", str(folder))
    monkeypatch.setattr(cache, "_FALLBACK", [])
    yield Warm(system, folder / built.name, folder)
    code_digest.cache_clear()   # computed under the patched start


def _alias(w: Warm) -> Path:
    digest = native.structure_digest(CompiledSystem(w.system, DP5))
    assert digest is not None
    return cache._alias_path("etdac", digest, w.folder)


def _spy(monkeypatch) -> tuple[list, list]:
    """(libraries loaded, content keys computed) from here on."""
    loads, keyed = [], []
    real_load, real_functions = native.load_library, native._functions
    monkeypatch.setattr(native, "load_library", lambda so: loads.append(Path(so)) or real_load(so))
    monkeypatch.setattr(native, "_functions", lambda cs: keyed.append(cs) or real_functions(cs))
    return loads, keyed


def _forbid_functions(monkeypatch) -> None:
    def no(*args, **kwargs):
        raise AssertionError("a CasADi Function of the model was built on a warm start")
    monkeypatch.setattr(CompiledSystem, "_build_step", no)
    monkeypatch.setattr(native, "_functions", no)


def _same_run(a, b) -> None:
    """Equal bit for bit: every event time, bracket and firing, the end state, the samples, the step count."""
    ja, jb = a.jumps, b.jumps
    if hasattr(ja, "guards"):   # the event log
        for f in ("t", "bracket", "offsets", "guards"):
            assert getattr(ja, f).tobytes() == getattr(jb, f).tobytes(), f
    else:
        assert [(r.t, r.guards, r.bracket) for r in ja] == [(r.t, r.guards, r.bracket) for r in jb]
        assert a.G.tobytes() == b.G.tobytes() and a.y0.tobytes() == b.y0.tobytes()
    assert a.x_end.tobytes() == b.x_end.tobytes() and a.samples_x.tobytes() == b.samples_x.tobytes()
    assert a.stats.steps == b.stats.steps and a.stats.rejected_steps == b.stats.rejected_steps
    assert len(ja) > 1000   # 7 s of the paper run: thousands of events, chaotic after ~0.4 s


@pytest.mark.parametrize("record", [Record.EVENTS, Record.DENSE], ids=lambda r: r.value)
def test_a_warm_start_builds_no_function_and_gives_the_cold_run(warm, monkeypatch, record):
    settings = SolverSettings(backend=Backend.NATIVE).with_recording(record)
    cold_model = native.NativeModel(CompiledSystem(warm.system, DP5, settings.events.n_samples))
    assert cold_model.so_path == warm.library and _alias(warm).is_file()
    cold = cold_model.run(warm.system, settings, np.array(time_events(warm.system)))

    _forbid_functions(monkeypatch)
    # the whole command's path, as `etdac simulate --record events|dense` takes it: AUTO's size check, then the loop
    monkeypatch.setattr(compiled, "_COMPILED", collections.OrderedDict())
    monkeypatch.setattr(native, "_MODELS", {})
    run = run_scenario(paper_scenario().with_t_final(T), SolverSettings().with_recording(record))
    assert run.choice.backend is Backend.NATIVE
    assert [m.so_path for m in native._MODELS.values()] == [warm.library]
    assert all(not LAZY & set(cs.__dict__) for cs in compiled._COMPILED.values())
    _same_run(cold, run.solution)


def test_the_step_size_in_the_alias_is_the_measured_one(warm):
    native.NativeModel(CompiledSystem(warm.system, DP5))   # writes the alias
    cs = CompiledSystem(warm.system, DP5)
    size = native.step_instructions(cs)
    assert not LAZY & set(cs.__dict__)   # read, not measured
    assert size == CompiledSystem(warm.system, DP5).steps[0].n_instructions()
    # and it is what AUTO decides with: the choice names it
    choice = choose_backend(paper_scenario().with_t_final(T), warm.system, SolverSettings(), dense=False)
    assert choice.backend is Backend.NATIVE and f" {size:,} instructions".replace(",", " ") in choice.reason


def test_the_digest_changes_with_what_shapes_the_library_and_only_with_that(warm, monkeypatch):
    native.NativeModel(CompiledSystem(warm.system, DP5))
    digest = lambda system, tab=DP5, n=8: native.structure_digest(CompiledSystem(system, tab, n))  # noqa: E731
    base = digest(warm.system)
    sc = paper_scenario().with_t_final(T)
    # values are not structure: other gains, another horizon, other initial states share the library
    gamma2 = dataclasses.replace(sc, parameters=dataclasses.replace(sc.parameters, gamma=2.0))
    assert digest(build_closed_loop(gamma2).system) == digest(build_closed_loop(sc.with_t_final(11.0)).system) == base
    refs = (parse_expression("1*sin(0.1*t)**2"),) + sc.references[1:]
    others = {
        "one topology phase": digest(build_closed_loop(sc.with_t_final(3.0)).system),
        "another reference shape": digest(build_closed_loop(dataclasses.replace(sc, references=refs)).system),
        "DOP853": digest(warm.system, DOP853),
        "16 indicator samples": digest(warm.system, DP5, 16),
    }
    monkeypatch.setenv("ETDAC_CFLAGS", "-O0")
    others["$ETDAC_CFLAGS"] = digest(warm.system)
    monkeypatch.delenv("ETDAC_CFLAGS")
    monkeypatch.setattr(native, "_code_digest", lambda: "0" * 64)
    others["the model code"] = digest(warm.system)
    assert len(set(others.values()) | {base}) == len(others) + 1, others
    for why, other in others.items():
        assert cache.read_alias("etdac", other, native.MAX_ALIAS_INSTRUCTIONS) is None, why
    # changed code: the content key decides again (the library is content-keyed, so it is the same one here)
    loads, keyed = _spy(monkeypatch)
    assert native.NativeModel(CompiledSystem(warm.system, DP5)).so_path == warm.library and len(keyed) == 1
    # a system without a structure key has no warm start at all
    assert native.structure_digest(CompiledSystem(dataclasses.replace(warm.system, structure=""), DP5)) is None


def test_a_file_changed_after_the_process_started_turns_the_warm_start_off(monkeypatch):
    native._code_digest.cache_clear()
    try:
        monkeypatch.setattr(native, "_process_start", lambda: 4.0e9)   # after every file's mtime: as now
        assert native._code_digest() is not None
        native._code_digest.cache_clear()
        monkeypatch.setattr(native, "_process_start", lambda: 0.0)   # every file newer than the process
        assert native._code_digest() is None
    finally:
        native._code_digest.cache_clear()


def _tamper(kind: str, alias: Path, w: Warm, tmp_path: Path) -> Path | None:
    """Spoil ``alias``; returns the other library it now names, if any."""
    text = alias.read_text(encoding="ascii")
    lines = text.split("\n")
    other = None
    if kind in ("another library", "forged binding"):
        other = cache.build_library(IMPOSTOR, "etdac", ["-O0"])
        assert other.parent == w.folder and cache._authentic(other)
        lines[1] = other.name
        if kind == "forged binding":   # consistent with that library's recorded digest
            lines[2] = other.with_suffix(".sha256").read_text().strip()
    edits = {
        "garbage": lambda: alias.write_bytes(b"\x00\xffnot an alias\n" * 3),
        "huge": lambda: alias.write_text(text + " " * (1 << 20)),
        "zero instructions": lambda: lines.__setitem__(3, "0"),
        "too many instructions": lambda: lines.__setitem__(3, str(10 * native.MAX_ALIAS_INSTRUCTIONS)),
        "negative instructions": lambda: lines.__setitem__(3, "-5"),
        "path in the name": lambda: lines.__setitem__(1, "../cache/" + w.library.name),
        "missing library": lambda: lines.__setitem__(1, "etdac_" + "0" * 20 + ".so"),
        "another digest": lambda: lines.__setitem__(4, "f" * 64),
        "writable by others": lambda: alias.chmod(0o666),
    }
    if kind == "symlink":   # a valid alias, but reached through a link
        (tmp_path / "elsewhere.alias").write_text(text)
        alias.unlink()
        alias.symlink_to(tmp_path / "elsewhere.alias")
    elif kind == "fifo":   # would block a plain open() for ever
        alias.unlink()
        os.mkfifo(alias)
    elif kind in edits:
        edits[kind]()
    if kind not in ("garbage", "huge", "writable by others", "symlink", "fifo"):
        alias.write_text("\n".join(lines))
    return other


@pytest.mark.parametrize("kind", ["garbage", "another library", "forged binding", "huge", "zero instructions",
                                  "too many instructions", "negative instructions", "path in the name",
                                  "missing library", "another digest", "writable by others", "symlink", "fifo"])
def test_a_tampered_alias_is_ignored_and_rebuilt(warm, monkeypatch, tmp_path, kind):
    native.NativeModel(CompiledSystem(warm.system, DP5))
    alias = _alias(warm)
    measured = CompiledSystem(warm.system, DP5).steps[0].n_instructions()
    other = _tamper(kind, alias, warm, tmp_path)
    digest = native.structure_digest(CompiledSystem(warm.system, DP5))
    if kind != "forged binding":
        assert cache.read_alias("etdac", digest, native.MAX_ALIAS_INSTRUCTIONS) is None
        assert native.step_instructions(CompiledSystem(warm.system, DP5)) == measured
    loads, keyed = _spy(monkeypatch)
    model = native.NativeModel(CompiledSystem(warm.system, DP5))
    assert model.so_path == warm.library and len(keyed) == 1   # decided by the content key
    # nothing is loaded from a spoilt alias; a forged one is refused at its layout, then the model's library is
    assert loads == ([other] if kind == "forged binding" else []) + [warm.library]
    assert model.lib.etdac_result_size() != 3
    # rebuilt: a regular alias of this model again, with the measured size
    assert alias.is_file() and not alias.is_symlink()
    assert cache.read_alias("etdac", digest, native.MAX_ALIAS_INSTRUCTIONS) == (warm.library, measured)
