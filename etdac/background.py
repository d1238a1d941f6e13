"""One function run in a child process beside the main work (``etdac paper``'s long-horizon run).

``etdac paper`` simulates and verifies the 12 s run, draws its figures and
then waits for the 300 s streaming-verified run; that long run used to start
only after the 12 s run's report figures were drawn, and it is the larger part
of the job.  :class:`BackgroundJob` starts it in a forked child at once, so
that the two use both cores, and hands its result back through a pipe
(pickled).  The child computes exactly what the same call computes in the
parent (the same code on the same inputs), so the results are the same bit for
bit; it writes nothing, so stopping it at any moment leaves nothing
half-written: the parent writes the results.

Signals: the child ignores SIGINT (a background job of a script starts with
SIGINT ignored and must keep it so; at a terminal Ctrl-C reaches the parent,
which stops the child), and dies on SIGTERM without cleaning up (there is
nothing to clean); the parent stops it whenever it leaves the block early
(:meth:`BackgroundJob.close`), and on Linux the child also dies with its parent.

Where ``fork`` is not available the function runs inline, in the parent, when
its result is asked for: the same result, without the overlap.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import traceback

#: Seconds :meth:`BackgroundJob.close` waits after SIGTERM before SIGKILL.
TERM_GRACE_S = 5.0


def _die_with_parent(parent: int) -> None:
    """Linux: SIGKILL this process when the parent dies (prctl PR_SET_PDEATHSIG), however it dies."""
    try:
        import ctypes
        libc = ctypes.CDLL(None)   # libc itself
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)   # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:   # the parent died before prctl took effect
        os._exit(1)


def _child(conn, parent: int, fn, args) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)   # the parent's handler raises; here nothing needs cleaning
    _die_with_parent(parent)
    try:
        result = ("ok", fn(*args))
    except BaseException as err:  # noqa: BLE001 - handed to the parent, which decides
        result = ("error", err, traceback.format_exc())
    try:
        conn.send(result)
    except Exception as err:  # noqa: BLE001 - e.g. an exception that does not pickle
        conn.send(("error", RuntimeError(f"{type(err).__name__}: {err}"), ""))
    conn.close()


def can_fork() -> bool:
    """Whether a job can start in a forked child here (POSIX, and from the main thread)."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.current_thread() is threading.main_thread()


class BackgroundJob:
    """``fn(*args)`` in a forked child process; :meth:`result` waits for it and returns it (or raises its error).

    Use as a context manager (or call :meth:`close`): leaving the block stops a
    child that is still running.
    """

    def __init__(self, fn, *args) -> None:
        self.fn, self.args = fn, args
        self.proc = self.conn = None
        self._done = False
        if can_fork():
            ctx = multiprocessing.get_context("fork")
            self.conn, send = ctx.Pipe(duplex=False)
            for stream in (sys.stdout, sys.stderr):   # else the child could write the parent's buffered text again
                stream.flush()
            self.proc = ctx.Process(target=_child, args=(send, os.getpid(), fn, args), name="etdac-background",
                                    daemon=True)
            self.proc.start()
            send.close()

    @property
    def forked(self) -> bool:
        """Whether the function runs in a child process (else it runs inline in :meth:`result`)."""
        return self.proc is not None

    def result(self):
        """The function's return value; its exception is raised here (a child that died: RuntimeError)."""
        if self._done:
            raise RuntimeError("the result of a background job is taken once")
        self._done = True
        if self.proc is None:
            return self.fn(*self.args)
        try:
            msg = self.conn.recv()
        except EOFError:
            self.proc.join()
            raise RuntimeError(f"the background process ended without a result (exit code {self.proc.exitcode})") \
                from None
        finally:
            self.conn.close()
        self.proc.join()
        if msg[0] == "ok":
            return msg[1]
        raise msg[1]

    def close(self) -> None:
        """Stop the child if it is still running (SIGTERM, then SIGKILL) and reap it."""
        if self.proc is None:
            return
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(TERM_GRACE_S)
            if self.proc.is_alive():
                self.proc.kill()
        self.proc.join()
        if not self.conn.closed:
            self.conn.close()

    def __enter__(self) -> "BackgroundJob":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
