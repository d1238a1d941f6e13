"""The compile cache: private folders, authentic libraries, one build per machine.

A shared library in the cache is code this process will run, so it is used
only from a folder no one else can write to (:func:`private_cache_dir`),
only when its SHA-256 matches the digest recorded beside it at build time
(:func:`_authentic`), and it is loaded from the very descriptor whose
content was checked (:func:`load_library`).  A cache that cannot be written
(read-only HOME, ``ETDAC_CACHE=/proc``, a full disk) is not an error: the
build goes to one private per-user folder in the temporary directory
instead (:func:`fallback_dir`), reused by later processes.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import fcntl
import hashlib
import hmac
import os
import re
import shutil
import stat
import subprocess
import tempfile
import warnings
from importlib import resources
from pathlib import Path


#: ``compiler()``'s answer per ``($CC, $PATH, working folder)``: the kernel and backend checks ask for every
#: segment of a streamed run, and each search stats every PATH entry (5 400 stats per 100 s segments).
_COMPILERS: dict = {}


def compiler() -> str | None:
    """The C compiler to use (``$CC`` or gcc/cc on PATH), or None.

    Looked up once per environment: a changed ``$CC`` or ``$PATH`` (or, for a
    relative ``$CC``, working folder) is looked up again; a compiler installed
    into an unchanged ``$PATH`` while the process runs is not seen.
    """
    try:
        here = os.getcwd()
    except OSError:   # a removed working folder: relative names resolve nowhere, as shutil.which finds
        here = None
    key = (os.environ.get("CC"), os.environ.get("PATH"), here)
    if key not in _COMPILERS:
        _COMPILERS[key] = next((shutil.which(c) for c in key[:1] + ("gcc", "cc") if c and shutil.which(c)), None)
    return _COMPILERS[key]


def cache_dir() -> Path:
    """``$ETDAC_CACHE``, else ``$XDG_CACHE_HOME/etdac``, else ``~/.cache/etdac``.

    This is where libraries are looked for; :func:`private_cache_dir` decides
    whether it may be used.
    """
    if os.environ.get("ETDAC_CACHE"):
        return Path(os.environ["ETDAC_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "etdac"


def _trusted_dir(st: os.stat_result) -> bool:
    """A folder whose entries only this user or root can replace (sticky world-writable ones included)."""
    owner_ok = st.st_uid in (0, os.getuid())
    return stat.S_ISDIR(st.st_mode) and owner_ok and (not st.st_mode & 0o022 or bool(st.st_mode & stat.S_ISVTX))


def _is_private(path: Path) -> bool:
    """A real folder (not a symlink) owned by this user that nobody else can write to, nor swap.

    Every folder above it counts too: ``/home/eve/shared/me/.cache`` is not
    private if eve can rename ``me``.  So each component of the path as
    written is a folder owned by this user or root and writable by no one
    else (or sticky, as ``/tmp``), or a symlink owned by this user or root
    (its folder is checked as the component before it); and so is each
    component of the resolved path, which is where the kernel goes.
    """
    try:
        st = os.lstat(path)
        if not (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022):
            return False
        written = Path(os.path.abspath(path)).parents
        resolved = Path(os.path.realpath(Path(os.path.abspath(path)).parent))
        for comp in written:
            cst = os.lstat(comp)
            if stat.S_ISLNK(cst.st_mode) and cst.st_uid in (0, os.getuid()):
                continue
            if not _trusted_dir(cst):
                return False
        return all(_trusted_dir(os.lstat(comp)) for comp in (resolved, *resolved.parents))
    except OSError:
        return False


def _writable(path: Path) -> str | None:
    """None when a file can be created in ``path``, else the reason (``Read-only file system``, ...)."""
    probe = path / f".etdac-probe-{os.getpid()}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600))
        os.unlink(probe)
    except OSError as err:
        return err.strerror or str(err)
    return None


_FALLBACK: list[Path] = []  # this process's fallback folder, once chosen


def fallback_dir(reason: str, path: Path) -> Path:
    """The private folder libraries are built in when ``path`` (the cache) cannot be used, for ``reason``.

    ``<tmp>/etdac-cache-<uid>``, mode 0700, reused by every process of this
    user (so the fallback is a cache too and nothing piles up); if that
    name is taken by someone else or is not private, a fresh ``mkdtemp``
    folder that is removed when this process exits.  Warns once per process.
    """
    if _FALLBACK:
        return _FALLBACK[0]
    shared = Path(tempfile.gettempdir()) / f"etdac-cache-{os.getuid()}"
    try:
        shared.mkdir(mode=0o700, exist_ok=True)
        usable = _is_private(shared) and _writable(shared) is None
    except OSError:
        usable = False
    if usable:
        folder = shared
    else:
        folder = Path(tempfile.mkdtemp(prefix="etdac-cache-"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
    _FALLBACK.append(folder)
    warnings.warn(f"compile cache {str(path)!r} {reason}; building in the private folder {str(folder)!r} "
                  "instead (set ETDAC_CACHE to a folder of your own)", RuntimeWarning, stacklevel=4)
    return folder


def private_cache_dir() -> Path:
    """The cache folder if it is this user's own, else the fallback (:func:`fallback_dir`).

    The cache folder must be one only this user can write to (:func:`_is_private`);
    it is created with mode 0700.  Otherwise (someone else's folder, a
    permissive mode, a parent others can write to, a HOME where it cannot be
    created) the libraries are looked for and built in the fallback folder,
    and a warning names the reason.  A private cache that cannot be written
    is still read: :func:`obtain_library` falls back only to build.
    """
    path = cache_dir()
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        reason = None if _is_private(path) else "is not a folder owned by you and writable only by you"
    except OSError as err:
        reason = f"cannot be created ({err.strerror})"
    return path if reason is None else fallback_dir(reason, path)


def expand_includes(source: str) -> str:
    """Insert the package's own headers (``#include "x.h"`` lines) into ``source``, recursively.

    Each header is inserted once, where it is first included (the headers
    have no include guards: the build hash covers the expanded text).
    """
    pkg = resources.files("etdac.integrators")
    seen: set = set()

    def insert(m: re.Match) -> str:
        name = m.group(1)
        if name in seen:
            return ""
        seen.add(name)
        return expand(pkg.joinpath(name).read_text())

    def expand(text: str) -> str:
        return re.sub(r'^#include "([a-z_]+\.h)"$', insert, text, flags=re.MULTILINE)
    return expand(source)


def _file_digest(fd: int) -> str:
    h = hashlib.sha256()
    while chunk := os.read(fd, 1 << 20):
        h.update(chunk)
    return h.hexdigest()


def _open_authentic(so: Path) -> int | None:
    """An open descriptor of ``so`` when it is this user's file matching the digest recorded beside it, else None.

    Catches a planted library (no or wrong digest file), a truncated or
    corrupted one (which would crash with SIGBUS or fail to load forever) and a
    file owned by someone else.  The cache folder itself is private
    (:func:`private_cache_dir`), so the digest file has the same protection.
    """
    try:
        recorded = so.with_suffix(".sha256").read_text(encoding="ascii").strip()
        fd = os.open(so, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except (OSError, UnicodeDecodeError):
        return None
    try:
        st = os.fstat(fd)
        good = (stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022
                and hmac.compare_digest(_file_digest(fd), recorded))
    except OSError:
        good = False
    if not good:
        os.close(fd)
        return None
    return fd


def _authentic(so: Path) -> bool:
    """True when ``so`` is this user's file matching its recorded digest (:func:`_open_authentic`)."""
    fd = _open_authentic(so)
    if fd is None:
        return False
    os.close(fd)
    return True


#: Descriptors of the loaded libraries, kept open for the process: dlopen knows a library by the name
#: it was opened under (``/proc/self/fd/N``), so N must never name another file in this process.
_LOADED: dict = {}


def load_library(so: Path) -> ctypes.CDLL:
    """``ctypes.CDLL`` of a library returned by :func:`build_library`, from the descriptor whose digest was checked.

    Checking the file and then opening it by name again would let the name
    change in between; the dynamic loader reads ``/proc/self/fd/N`` instead,
    the very file that was hashed.
    """
    fd = _open_authentic(so)
    if fd is None:
        raise RuntimeError(f"{so} changed after it was built; refusing to load it")
    st = os.fstat(fd)
    ident = (st.st_dev, st.st_ino)
    if ident in _LOADED:  # the same file: dlopen would return the loaded copy anyway
        os.close(fd)
        return _LOADED[ident][1]
    lib = ctypes.CDLL(f"/proc/self/fd/{fd}")
    _LOADED[ident] = (fd, lib)
    return lib


def _library_path(prefix: str, key: str, folder: Path | None = None) -> Path:
    name = f"{prefix}_{hashlib.sha256(key.encode()).hexdigest()[:20]}.so"
    return (folder if folder is not None else private_cache_dir()) / name


def cached_library(prefix: str, key: str) -> Path | None:
    """The authentic library :func:`build_library` built under ``key``, or None."""
    so = _library_path(prefix, key)
    return so if _authentic(so) else None


@contextlib.contextmanager
def _build_lock(so: Path):
    """Hold an exclusive ``flock`` on ``<library>.lock`` beside ``so`` (in the private cache folder).

    Two processes that need the same missing library (two sweep workers
    starting on the same model) would otherwise both run the code generator
    and gcc; with the lock the second one waits and then finds the first
    one's authentic build.  The lock file is never removed: unlinking it
    while another process waits on the old inode would let a third process
    lock a new file and build beside the first.  ``flock`` locks are released
    by the kernel when the holder dies, so a killed builder blocks nobody.
    """
    fd = os.open(so.with_suffix(".lock"), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _build(so: Path, make) -> Path:
    with _build_lock(so):
        if _authentic(so):  # another process built it while this one waited
            return so
        source, cflags = make()
        _compile(expand_includes(source), cflags, so)
    return so


def obtain_library(prefix: str, key: str, make) -> Path:
    """The library cached under ``key``, built once per machine: ``make() -> (source, cflags)``.

    ``make`` runs only when no authentic build exists, and only while this
    process holds the build lock of ``key`` (:func:`_build_lock`); a process
    that waited for the lock first looks again and finds the library the
    holder built, so concurrent processes call the compiler once in all.  A
    cache that cannot be written (the lock or the build fails with an OS
    error: read-only file system, /proc, no space) is read but not built in:
    the build goes to :func:`fallback_dir`.
    """
    so = _library_path(prefix, key)
    if _authentic(so):
        return so
    try:
        return _build(so, make)
    except OSError as err:
        alt = _library_path(prefix, key, fallback_dir(f"cannot be written ({err.strerror or err})", so.parent))
        if alt == so:
            raise
        return alt if _authentic(alt) else _build(alt, make)


def build_library(source: str, prefix: str, cflags: list[str], key: str | None = None) -> Path:
    """Compile ``source`` into a shared library in the cache, once per content and flags.

    The name carries a hash of ``key`` (default: the expanded source and the flags), so a
    second run of the same model loads in milliseconds and a changed model or
    kernel never picks up a stale build.  A cached library is used only when
    it is authentic (:func:`_authentic`: the SHA-256 of the file recorded
    beside it at build time); anything else in its place is rebuilt, under the
    build lock (:func:`obtain_library`).
    """
    source = expand_includes(source)
    # ``key``: the caller names what determines the source and the flags (NativeModel)
    return obtain_library(prefix, key if key is not None else source + " ".join(cflags), lambda: (source, cflags))


def _compile(source: str, cflags: list[str], so: Path) -> None:
    """gcc ``source`` into ``so`` with its digest beside it (called with the build lock held)."""
    out_dir = so.parent
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC or install gcc)")
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        Path(tmp, "source.c").write_text(source)
        # relative names and cwd=tmp: the library's bytes do not depend on the folder
        cmd = [cc, *cflags, "-fPIC", "-shared", "./source.c", "-o", "./library.so", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0:
            raise RuntimeError(f"C compilation failed: {proc.stderr.strip()[:2000]}")
        tmp_so = Path(tmp, "library.so")
        os.chmod(tmp_so, 0o700)
        fd = os.open(tmp_so, os.O_RDONLY)
        try:
            Path(tmp, "library.sha256").write_text(_file_digest(fd) + "\n", encoding="ascii")
        finally:
            os.close(fd)
        # digest first, library second (both atomic renames): a reader sees a
        # matching pair or a mismatch, which only costs a rebuild
        os.replace(Path(tmp, "library.sha256"), so.with_suffix(".sha256"))
        os.replace(tmp_so, so)


# --- warm-start aliases ----------------------------------------------------------------------------------------
# A library's content key (the serialised CasADi Functions, NativeModel) costs building every Function of the
# model; an alias maps a cheap key of what determines those Functions (native.structure_digest) to the library
# built under the content key, plus one number measured while building it.  It is trusted no more than the
# digest files beside the libraries: read only from a private folder, from a regular file of this user's
# (never through a symlink), bounded and parsed strictly; it is bound to the very build it names (the SHA-256
# recorded beside the library, so a rebuilt or replaced library orphans it); and the library still goes through
# load_library.  Anything else -- garbage, a foreign name, a value out of range, a stale binding -- is a miss.

#: An alias is five short lines (~200 bytes); a larger file is not one.
_ALIAS_MAX_BYTES = 512
_ALIAS_FORMAT = re.compile(r"etdac-alias 1\n([a-z]+_[0-9a-f]{20}\.so)\n([0-9a-f]{64})\n([0-9]{1,12})\n([0-9a-f]{64})\n")
_DIGEST = re.compile(r"[0-9a-f]{64}")


def _alias_path(prefix: str, digest: str, folder: Path) -> Path:
    return folder / f"{prefix}_warm_{digest[:32]}.alias"


def _read_small(path: Path, limit: int) -> str | None:
    """The ASCII text of ``path`` if it is this user's regular file of at most ``limit`` bytes, else None.

    No symlink is followed (``O_NOFOLLOW``) and a planted FIFO or device does not block the open (``O_NONBLOCK``).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not (stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022
                and st.st_size <= limit):
            return None
        data = os.read(fd, limit + 1)
    except OSError:
        return None
    finally:
        os.close(fd)
    try:
        return data.decode("ascii") if len(data) <= limit else None
    except UnicodeDecodeError:
        return None


def _recorded_digest(so: Path) -> str | None:
    """The SHA-256 recorded beside ``so`` when it was built (:func:`_compile`), or None."""
    text = _read_small(so.with_suffix(".sha256"), 128)
    digest = text.strip() if text is not None else ""
    return digest if _DIGEST.fullmatch(digest) else None


def read_alias(prefix: str, digest: str, max_value: int) -> tuple[Path, int] | None:
    """The library and the value :func:`write_alias` recorded under ``digest``, or None (a miss).

    A hit names a library of ``prefix`` in the private cache folder whose recorded SHA-256 is the one the alias
    was written for, and a value in ``1..max_value``.  The library's own content is not hashed here: the caller
    loads it with :func:`load_library`, which does, and treats a refusal as a miss too.  Only the private
    cache folder is looked in: an alias written beside a library that a read-only cache sent to
    :func:`fallback_dir` is not found (those runs take the content key, as before aliases).
    """
    if not _DIGEST.fullmatch(digest):
        return None
    path = _alias_path(prefix, digest, private_cache_dir())
    text = _read_small(path, _ALIAS_MAX_BYTES)
    m = _ALIAS_FORMAT.fullmatch(text) if text is not None else None
    if m is None or not hmac.compare_digest(m.group(4), digest) or not m.group(1).startswith(prefix + "_"):
        return None
    so, value = path.parent / m.group(1), int(m.group(3))
    recorded = _recorded_digest(so)
    if not 1 <= value <= max_value or recorded is None or not hmac.compare_digest(recorded, m.group(2)):
        return None
    return so, value


def write_alias(prefix: str, digest: str, so: Path, value: int) -> None:
    """Record ``digest -> (so, value)`` beside ``so`` (an authentic library), atomically; never fails.

    A folder that cannot be written only costs the next process the full key again.
    """
    recorded = _recorded_digest(so)
    if recorded is None or not _DIGEST.fullmatch(digest) or not re.fullmatch(r"[a-z]+_[0-9a-f]{20}\.so", so.name):
        return
    text = f"etdac-alias 1\n{so.name}\n{recorded}\n{int(value)}\n{digest}\n"
    try:
        fd, tmp = tempfile.mkstemp(dir=so.parent, prefix=".alias-")
        try:
            with os.fdopen(fd, "w", encoding="ascii") as fh:
                fh.write(text)
            os.replace(tmp, _alias_path(prefix, digest, so.parent))
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError:
        return
