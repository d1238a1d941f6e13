"""The compile cache against the hostile cases of issue 19 item 8.

A cache that cannot be written falls back instead of failing; a library is
loaded from the descriptor whose digest was checked; a cache below a folder
others can write to is not trusted; fallback folders do not pile up.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from etdac.integrators import cache

needs_cc = pytest.mark.skipif(cache.compiler() is None, reason="needs a C compiler")

PROBE = "long long etdac_probe(void) { return 42; }\n"
PLANTED = textwrap.dedent("""
    #include <stdlib.h>
    __attribute__((constructor)) static void planted(void) { system("touch '{marker}'"); }
    long long etdac_probe(void) { return 666; }
""")


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty cache under tmp_path, a temporary directory of its own, no fallback chosen yet."""
    monkeypatch.setenv("ETDAC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(cache.tempfile, "tempdir", None)  # re-read TMPDIR
    monkeypatch.setattr(cache, "_FALLBACK", [])
    return tmp_path


def _probe(lib: ctypes.CDLL) -> int:
    lib.etdac_probe.restype = ctypes.c_longlong
    return lib.etdac_probe()


def _build(source: str = PROBE) -> Path:
    return cache.build_library(source, "probe", ["-O0"])


@needs_cc
def test_an_unwritable_cache_falls_back_instead_of_failing(fresh, monkeypatch):
    # before: internal error: OSError: [Errno 2] ... /proc/probe_....lock
    monkeypatch.setenv("ETDAC_CACHE", "/proc")
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        so = _build()
    assert so.parent == fresh / "tmp" / f"etdac-cache-{os.getuid()}"
    assert _probe(cache.load_library(so)) == 42


@needs_cc
def test_a_read_only_private_cache_is_still_read_and_builds_fall_back(fresh):
    """The read-only HOME of the report: the libraries in it load; a missing one is built elsewhere."""
    ro = fresh / "cache"
    ro.mkdir(mode=0o700)
    built = _build()  # while it is writable
    mounted = subprocess.run(["mount", "--bind", str(ro), str(ro)], capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("cannot bind-mount here (needs CAP_SYS_ADMIN): no read-only file system to test on")
    try:
        if subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], capture_output=True).returncode != 0:
            pytest.skip("cannot remount read-only here")
        with pytest.raises(OSError):
            (ro / "probe-write").write_text("x")  # really read-only, even for root
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the existing build: no fallback, no warning
            assert _build() == built
        with pytest.warns(RuntimeWarning, match="Read-only file system"):
            other = _build(PROBE.replace("42", "43"))
        assert other.parent != ro
        assert _probe(cache.load_library(other)) == 43
    finally:
        subprocess.run(["umount", str(ro)], check=True)


@needs_cc
def test_the_library_is_loaded_from_the_checked_descriptor_not_the_name_again(fresh, monkeypatch):
    # before: load_library hashed an O_NOFOLLOW descriptor, closed it, then ctypes.CDLL(path) opened the name again
    so = _build()
    marker = fresh / "PWNED"
    planted = fresh / "planted.so"
    (fresh / "planted.c").write_text(PLANTED.replace("{marker}", str(marker)))
    subprocess.run([cache.compiler(), "-shared", "-fPIC", str(fresh / "planted.c"), "-o", str(planted)], check=True)
    checked = cache._open_authentic

    def swap_after_check(path):
        fd = checked(path)
        os.replace(planted, so)  # the attacker's moment: between the check and the load
        return fd
    monkeypatch.setattr(cache, "_open_authentic", swap_after_check)
    lib = cache.load_library(so)
    assert _probe(lib) == 42  # the file that was hashed
    assert not marker.exists()


@needs_cc
def test_two_libraries_loaded_in_turn_are_two_libraries(fresh):
    """dlopen knows a library by its name: /proc/self/fd/N must never be reused for another file."""
    a = cache.load_library(_build(PROBE))
    b = cache.load_library(_build(PROBE.replace("42", "7")))
    assert (_probe(a), _probe(b)) == (42, 7)


@pytest.mark.parametrize("parent_mode, private", [(0o777, False), (0o775, False), (0o1777, True), (0o755, True)])
def test_every_parent_of_the_cache_counts(tmp_path, parent_mode, private):
    # before: only the last component was checked, so a cache in a folder others can write to was trusted
    parent = tmp_path / "parent"
    parent.mkdir()
    parent.chmod(parent_mode)
    own = parent / "cache"
    own.mkdir(mode=0o700)
    assert cache._is_private(own) is private
    # a symlinked parent is judged by the folder it leads to
    link = tmp_path / "link"
    link.symlink_to(parent)
    assert cache._is_private(link / "cache") is private


def test_a_parent_owned_by_someone_else_is_not_trusted(tmp_path):
    if os.getuid() != 0:
        pytest.skip("needs root to give a folder to another user")
    parent = tmp_path / "theirs"
    parent.mkdir(mode=0o755)
    os.chown(parent, 12345, 12345)
    (parent / "cache").mkdir(mode=0o700)
    assert not cache._is_private(parent / "cache")


_UNTRUSTED_BUILD = textwrap.dedent("""
    import warnings
    from etdac.integrators import cache
    warnings.simplefilter("ignore")
    so = cache.build_library({src!r}, "probe", ["-O0"])
    print(so)
""")


@needs_cc
def test_fallback_folders_do_not_pile_up(fresh):
    # before: every process with an untrusted cache left a new etdac-cache-XXXX folder in the temp dir
    shared = fresh / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    env = dict(os.environ, ETDAC_CACHE=str(shared), TMPDIR=str(fresh / "tmp"))
    run = lambda: subprocess.run([sys.executable, "-c", _UNTRUSTED_BUILD.format(src=PROBE)], env=env,  # noqa: E731
                                 capture_output=True, text=True, timeout=120, check=True).stdout.strip()
    first, second = run(), run()
    assert first == second  # one per-user folder, reused: it is a cache too
    assert [p.name for p in (fresh / "tmp").iterdir()] == [f"etdac-cache-{os.getuid()}"]
    # that name taken by a folder that is not private: a folder of the process's own, removed at its exit
    (fresh / "tmp" / f"etdac-cache-{os.getuid()}").chmod(0o777)
    third = run()
    assert Path(third).parent.parent == fresh / "tmp" and Path(third).parent.name != f"etdac-cache-{os.getuid()}"
    assert not Path(third).parent.exists()
    assert sorted(p.name for p in (fresh / "tmp").iterdir()) == [f"etdac-cache-{os.getuid()}"]


def test_every_compiled_library_is_loaded_through_the_checked_loader():
    """The verification kernel used a bare ctypes.CDLL(path): no digest, a second lookup of the name."""
    import re
    root = Path(cache.__file__).resolve().parents[1]
    offenders = []
    for path in root.rglob("*.py"):
        rel = path.relative_to(root).parts
        if rel[0] in (".venv", "tests", "benchmarks", "build") or rel[0].startswith(".") or path.name == "cache.py":
            continue
        for m in re.finditer(r"ctypes\.CDLL\(([^)]*)\)", path.read_text(encoding="utf-8")):
            if m.group(1).strip() != "None":  # libc itself, not a built library
                offenders.append(f"{path.relative_to(root)}: {m.group(0)}")
    assert not offenders


def test_the_compiler_is_looked_up_again_when_the_environment_changes(monkeypatch, tmp_path):
    """compiler() is remembered per ($CC, $PATH): a CC or PATH set later is still obeyed, and a lookup
    that was made is not repeated (it stats every PATH entry, once per segment of a streamed run)."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    mine = bindir / "mycc"
    mine.write_text("#!/bin/sh\nexit 0\n")
    mine.chmod(0o755)
    monkeypatch.setenv("PATH", str(bindir))
    monkeypatch.delenv("CC", raising=False)
    assert cache.compiler() is None                       # neither gcc nor cc in this PATH
    monkeypatch.setenv("CC", "mycc")
    assert cache.compiler() == str(mine)                  # found in PATH as $CC
    calls = []
    monkeypatch.setattr(cache.shutil, "which", lambda *a, **k: calls.append(a) or None)
    assert cache.compiler() == str(mine) and calls == []  # the same environment: no new search
    monkeypatch.setenv("CC", str(tmp_path / "missing"))
    assert cache.compiler() is None and calls             # a new $CC is looked up (and not found)
