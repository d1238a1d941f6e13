"""One writer per run folder (issue 19, item 3).

Before: writer A paused right after ``trajectory.npz`` (a slow disk), writer
B ran to the end, then A finished; both exited 0 and ``manifest.json``
vouched for a folder whose ``summary.json`` and ``events.csv`` said 13 991
events and ``trajectory.npz`` 15 450.  Now the second writer is refused in
one line while the first holds the folder's lock, and the folder the first
leaves is one run.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cli_checks import one_line

from etdac.model.errors import InputError
from etdac.model.safefs import LOCK_NAME, folder_lock


_one_line = one_line


#: Writer A: simulate, pausing after trajectory.npz until the file argv[3] appears.
_SLOW_DISK = """
import sys, time
from pathlib import Path
import etdac.run as run
real = run.atomic_write
def slow(path, data):
    real(path, data)
    if path.name == "trajectory.npz":
        Path(sys.argv[2]).touch()
        t0 = time.monotonic()
        while not Path(sys.argv[3]).exists() and time.monotonic() - t0 < 300:
            time.sleep(0.05)
run.atomic_write = slow
from etdac.cli import main
sys.exit(main(["simulate", "--out", sys.argv[1], "--t-final", "0.06", "--quiet"]))
"""


def _events(folder: Path) -> tuple[int, int, int]:
    """Broadcasts after t = 0 by summary.json, events.csv and trajectory.npz."""
    summ = json.loads((folder / "summary.json").read_text())
    with open(folder / "events.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with np.load(folder / "trajectory.npz") as z:
        n_traj = int(z["event_agent"].size)
    n = len(summ["agents"])
    return sum(a["events"] for a in summ["agents"]), len(rows) - n, n_traj - n


def test_a_second_writer_is_refused_while_the_first_writes(tmp_path, capsys):
    from etdac.cli import main
    out, paused, go, err = tmp_path / "run", tmp_path / "paused", tmp_path / "go", tmp_path / "a.err"
    with open(err, "w") as fh:
        a = subprocess.Popen([sys.executable, "-c", _SLOW_DISK, str(out), str(paused), str(go)],
                             stdout=subprocess.DEVNULL, stderr=fh)
    try:
        t0 = time.monotonic()
        while not paused.exists() and a.poll() is None and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        assert paused.exists(), err.read_text() or "writer A never wrote trajectory.npz"
        for argv in (["simulate", "--out", str(out), "--t-final", "0.04", "--quiet", "--force"],
                     ["verify", str(out)], ["report", str(out), "--tex-only"],
                     ["report", str(out), "--tex-only", "--out", str(tmp_path / "elsewhere.pdf")]):   # a reader
            assert main(argv) == 2
            line = _one_line(capsys.readouterr().err)
            assert "another etdac" in line and f"process {a.pid}" in line, line
    finally:
        go.touch()
        rc = a.wait(timeout=120)
    assert rc == 0, err.read_text()
    by_summary, by_csv, by_trajectory = _events(out)
    assert by_summary == by_csv == by_trajectory > 0   # one run, not two
    assert not (out / LOCK_NAME).exists()
    assert main(["verify", str(out), "--require", "thm1.invariants"]) == 0


def test_the_lock_is_per_writer_not_per_process(tmp_path):
    # two threads of one process are two writers; the same thread may nest (simulate -> write_outputs)
    held, release, refused = threading.Event(), threading.Event(), []

    def first():
        with folder_lock(tmp_path):
            with folder_lock(tmp_path):   # nested in the same thread: goes on
                held.set()
                release.wait(30)
    t = threading.Thread(target=first)
    t.start()
    try:
        assert held.wait(30)
        with pytest.raises(InputError, match="another etdac"):
            with folder_lock(tmp_path):
                refused.append(False)
    finally:
        release.set()
        t.join(30)
    assert refused == []
    with folder_lock(tmp_path):   # free again once the first writer is done
        assert (tmp_path / LOCK_NAME).is_file()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_planted_lock_link_is_not_followed(tmp_path, capsys):
    from etdac.cli import main
    out = tmp_path / "run"
    out.mkdir()
    victim = tmp_path / "victim"
    os.symlink(str(victim), out / LOCK_NAME)   # dangling: O_CREAT would create the victim through it
    assert main(["simulate", "--out", str(out), "--t-final", "0.05", "--quiet"]) == 2
    assert "symbolic link" in _one_line(capsys.readouterr().err)
    assert not victim.exists()


def test_readers_share_the_lock_and_exclude_a_writer(tmp_path):
    # a report reading the folder while simulate replaces it would draw one run beside the other's table
    held, release = threading.Event(), threading.Event()

    def reader():
        with folder_lock(tmp_path, shared=True):
            held.set()
            release.wait(30)
    t = threading.Thread(target=reader)
    t.start()
    try:
        assert held.wait(30)
        with folder_lock(tmp_path, shared=True):   # a second reader goes on
            pass
        assert (tmp_path / LOCK_NAME).exists()   # still held by the first reader
        with pytest.raises(InputError, match="another etdac"):
            with folder_lock(tmp_path):
                pass
    finally:
        release.set()
        t.join(30)
    assert not (tmp_path / LOCK_NAME).exists()   # the last holder removes it


def test_a_read_only_folder_is_read_without_a_lock(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if os.access(folder, os.W_OK):
            pytest.skip("running as a user who can write any folder (root)")
        with folder_lock(folder, shared=True):
            pass
        with pytest.raises(InputError, match="cannot be created"):
            with folder_lock(folder):
                pass
    finally:
        folder.chmod(0o755)
