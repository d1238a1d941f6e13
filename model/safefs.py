"""Files inside a run folder, reached without following links; one writer per folder.

A run folder may come from elsewhere (issue 19): it can hold links
(``up -> ../..``, ``p -> /proc/self``), FIFOs, aliases of one name
(``.//././solution.npz``) and leftovers of a killed writer.  Everything etdac
reads, hashes, replaces or deletes *inside* a folder goes through this module:

* a name is a plain relative path (:func:`canonical`: no ``..``, ``.``, empty or
  absolute components), so two spellings never name one file;
* every component is opened with ``O_NOFOLLOW`` relative to the descriptor of
  the one before (``openat``), so no link inside the folder is followed, and
  only a regular file is read (a FIFO or a device is never opened for reading:
  ``O_NONBLOCK`` on the open, ``S_ISREG`` on the descriptor);
* a file is deleted only when its content still has the SHA-256 etdac recorded,
  by ``unlinkat`` on the descriptor of the folder that holds it;
* :func:`folder_lock` is an exclusive ``flock`` on ``.etdac.lock`` in the folder
  (opened ``O_NOFOLLOW``, removed again when the writer is done): a second
  writer is refused in one line.

The folder itself is the user's choice and may be reached through a link of
their own (``out -> /scratch/out``); what is promised is about what lies inside.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError

__all__ = ["canonical", "open_regular", "sha256_in", "read_limited", "remove_if_matches", "real_subdir",
           "remove_stale_temps", "folder_lock", "LOCK_NAME"]

LOCK_NAME = ".etdac.lock"
_DIR = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
#: Names ``tempfile.mkstemp(prefix=".<name>.", suffix=".tmp")`` gives the files etdac writes atomically
#: (8 characters from mkstemp's alphabet): the only names :func:`remove_stale_temps` removes.
_TEMP = re.compile(r"\.(?:summary\.json|events\.csv|trajectory\.npz|solution\.npz|solution\.json|manifest\.json|"
                   r"verification\.json|windows\.npz)\.[a-z0-9_]{8}\.tmp")


def canonical(name: object) -> str | None:
    """``name`` if it is a plain relative path of at most 64 components (``a/b.npz``), else None.

    A name with ``..``, ``.`` or empty components, a leading ``/``, a
    backslash or a NUL is not one: etdac never writes such names, so a
    manifest that lists one was not written by etdac (and ``.//x`` cannot
    alias ``x``).
    """
    if not isinstance(name, str) or not name or len(name) > 4096 or "\\" in name or "\0" in name:
        return None
    parts = name.split("/")
    if len(parts) > 64 or any(p in ("", ".", "..") for p in parts):
        return None
    return name


@contextlib.contextmanager
def _dir_fd(folder: Path, parts: tuple[str, ...] = ()) -> Iterator[int]:
    """A descriptor of ``folder/parts...``: the folder as given, each part below it without following a link."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for part in parts:
            nxt = os.open(part, _DIR, dir_fd=fd)
            os.close(fd)
            fd = nxt
        yield fd
    finally:
        os.close(fd)


def open_regular(folder: Path, name: str) -> int | None:
    """A read-only descriptor of the regular file ``folder/name``, or None (absent, a link anywhere
    below ``folder``, not a regular file, or not a :func:`canonical` name).  The caller closes it."""
    if canonical(name) is None:
        return None
    *dirs, last = name.split("/")
    try:
        with _dir_fd(folder, tuple(dirs)) as dfd:
            fd = os.open(last, _FILE, dir_fd=dfd)
    except OSError:  # ELOOP (a link), ENOTDIR, ENOENT, EACCES: not a file of this folder
        return None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        return None
    os.set_blocking(fd, True)
    return fd


def _sha256_fd(fd: int) -> str:
    with os.fdopen(os.dup(fd), "rb") as fh:
        fh.seek(0)
        return hashlib.file_digest(fh, "sha256").hexdigest()


def sha256_in(folder: Path, name: str) -> str | None:
    """SHA-256 of the regular file ``folder/name`` (see :func:`open_regular`), None when it is not one."""
    fd = open_regular(folder, name)
    if fd is None:
        return None
    try:
        return _sha256_fd(fd)
    except OSError:
        return None
    finally:
        os.close(fd)


def read_limited(folder: Path, name: str, limit: int) -> bytes:
    """The bytes of the regular file ``folder/name``, refused (InputError) above ``limit`` bytes.

    Raises
    ------
    FileNotFoundError
        Absent, or not a regular file inside the folder (a link, a FIFO).
    InputError
        Larger than ``limit``: such a file is not etdac's, and is not read into memory.
    """
    fd = open_regular(folder, name)
    if fd is None:
        raise FileNotFoundError(errno.ENOENT, "not a regular file inside the folder", str(folder / name))
    with os.fdopen(fd, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size > limit:
            raise InputError(str(folder / name), f"is {size} bytes, above the {limit >> 20} MiB an etdac "
                             "file of this kind can have", "re-run etdac simulate --out DIR")
        return fh.read(limit + 1)[:limit]


def remove_if_matches(folder: Path, name: str, digest: object) -> bool:
    """Delete the regular file ``folder/name`` when its SHA-256 is ``digest``; then its emptied parent
    folders up to ``folder``.  Nothing is followed through a link; returns whether it was deleted."""
    if canonical(name) is None or not isinstance(digest, str):
        return False
    *dirs, last = name.split("/")
    try:
        with _dir_fd(folder, tuple(dirs)) as dfd:
            fd = os.open(last, _FILE, dir_fd=dfd)
            try:
                st = os.fstat(fd)
                if not stat.S_ISREG(st.st_mode) or _sha256_fd(fd) != digest:
                    return False
            finally:
                os.close(fd)
            now = os.stat(last, dir_fd=dfd, follow_symlinks=False)
            if (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
                return False  # replaced since it was hashed
            os.unlink(last, dir_fd=dfd)
    except OSError:
        return False
    for k in range(len(dirs), 0, -1):  # the emptied folders, deepest first, each from its parent's descriptor
        try:
            with _dir_fd(folder, tuple(dirs[:k - 1])) as pfd:
                os.rmdir(dirs[k - 1], dir_fd=pfd)
        except OSError:  # not empty (or not ours to remove): stop
            break
    return True


def real_subdir(folder: Path, name: str, create: bool = True, option: str = "--out") -> Path:
    """``folder/name`` as a real folder (created when ``create``), refused when it is a link or a file.

    Raises
    ------
    InputError
        ``folder/name`` is a symbolic link (writing through it would write
        outside ``folder``) or something other than a folder.
    """
    path = folder / name
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if create:
            with _dir_fd(folder) as dfd:
                with contextlib.suppress(FileExistsError):
                    os.mkdir(name, dir_fd=dfd)
            return real_subdir(folder, name, create=False, option=option)
        return path
    if stat.S_ISLNK(st.st_mode):
        raise InputError(option, f"{str(path)!r} is a symbolic link; etdac writes nothing outside the folder "
                         "through a link", "remove the link or choose another --out")
    if not stat.S_ISDIR(st.st_mode):
        raise InputError(option, f"{str(path)!r} exists and is not a folder", "remove it or choose another --out")
    return path


def remove_stale_temps(folder: Path) -> list[str]:
    """Remove the temporary files a killed etdac left in ``folder`` (names of :data:`_TEMP` only, regular
    files only, never through a link).  Call it holding :func:`folder_lock`: no etdac is writing them."""
    removed = []
    try:
        with _dir_fd(folder) as dfd:
            for entry in os.scandir(dfd):
                if _TEMP.fullmatch(entry.name) and entry.is_file(follow_symlinks=False):
                    with contextlib.suppress(OSError):
                        os.unlink(entry.name, dir_fd=dfd)
                        removed.append(entry.name)
    except OSError:
        pass
    return removed


#: Folders this thread holds the lock of, by (device, inode): a nested writer in the same thread
#: (``write_outputs`` inside ``simulate``) goes on; another thread or process is refused.
_held = threading.local()


def _holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(os.pread(fd, 32, 0).decode("ascii").strip() or "0")
        if pid > 0:
            try:
                os.kill(pid, 0)
            except PermissionError:
                pass
            except OSError:
                return ""   # the pid of a writer that has died: a reader holds the lock now
            return f" (process {pid} holds its lock {LOCK_NAME})"
    return ""


@contextlib.contextmanager
def folder_lock(folder: Path, option: str = "--out", shared: bool = False) -> Iterator[None]:
    """Hold the folder's lock for the block: one writer per folder, and no reader while it writes.

    A writer (the default) holds it exclusively; a reader (``shared``) shares
    it with other readers, so a folder is never read while it is being
    replaced.  A reader of a folder where the lock file cannot be created (a
    read-only folder) goes on without it.  The same thread may nest either.

    Raises
    ------
    InputError
        Another process (or thread) holds the lock in a mode that excludes
        this one, or (for a writer) the lock file cannot be created there, or
        it is a link.
    """
    try:
        dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as err:
        raise InputError(option, f"{str(folder)!r} cannot be opened as a folder ({err.strerror})",
                         "give a folder etdac can write") from None
    held = _held.__dict__.setdefault("folders", {})
    st = os.fstat(dfd)
    key = (st.st_dev, st.st_ino)
    if key in held:
        os.close(dfd)
        held[key] += 1
        try:
            yield
        finally:
            held[key] -= 1
        return
    fd = None
    try:
        fd = _acquire(folder, dfd, option, shared)
        held[key] = 1
        yield
    finally:
        held.pop(key, None)
        if fd is not None:
            with contextlib.suppress(OSError):   # the folder is left as it was: the last holder removes the file
                if shared:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # another reader still holds it: keep it
                now = os.stat(LOCK_NAME, dir_fd=dfd, follow_symlinks=False)
                mine = os.fstat(fd)
                if (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino):
                    os.unlink(LOCK_NAME, dir_fd=dfd)   # one waiting on this inode re-checks it and retries
            os.close(fd)  # releases the flock
        os.close(dfd)


def _open_lock(folder: Path, dfd: int, option: str, shared: bool) -> int | None:
    flags = os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(LOCK_NAME, flags | os.O_RDWR | os.O_CREAT, 0o666, dir_fd=dfd)
    except OSError as err:
        if shared and err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            try:   # a folder this user cannot write: lock it if the file exists, else read it unlocked
                fd = os.open(LOCK_NAME, flags | os.O_RDONLY, dir_fd=dfd)
            except OSError:
                return None
        else:
            what = "is a symbolic link" if err.errno == errno.ELOOP else f"cannot be created ({err.strerror})"
            raise InputError(option, f"the lock file {str(folder / LOCK_NAME)!r} {what}",
                             "give a folder etdac can write") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise InputError(option, f"{str(folder / LOCK_NAME)!r} is not a regular file", "remove it")
    return fd


def _acquire(folder: Path, dfd: int, option: str, shared: bool) -> int | None:
    while True:
        fd = _open_lock(folder, dfd, option, shared)
        if fd is None:
            return None
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _holder(fd)
            os.close(fd)
            raise InputError(option, f"{str(folder)!r} is being written or read by another etdac{who}; one "
                             "writer per folder", "wait for it to finish or choose another folder") from None
        try:  # the lock file may have been replaced between open and flock: lock the one in the folder
            now = os.stat(LOCK_NAME, dir_fd=dfd, follow_symlinks=False)
            mine = os.fstat(fd)
            if (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino):
                if not shared:
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)
