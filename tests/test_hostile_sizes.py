"""Small crafted run folders that used to exhaust memory (issue 19, item 5).

Every case is a folder with a manifest that matches (a forger writes it
too).  The command runs in a subprocess whose peak RSS is measured
(``getrusage(RUSAGE_CHILDREN)`` in a wrapper whose only child it is); each
must refuse in one line with exit code 2 and stay far below 1 GB.
"""

from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from cli_checks import one_line

GB = 1 << 30
#: Runs the etdac command given in argv and prints its exit code, stderr and peak RSS [KiB] as JSON.
_MEASURE = ("import json, resource, subprocess, sys\n"
            "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
            "print(json.dumps([p.returncode, p.stderr, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss]))")


def _measured(*argv: str) -> tuple[int, str, int]:
    """``etdac argv`` in a fresh process: (exit code, stderr, peak RSS in bytes)."""
    out = subprocess.run([sys.executable, "-c", _MEASURE, sys.executable, "-m", "etdac.cli", *argv],
                         capture_output=True, text=True, timeout=600)
    rc, err, kib = json.loads(out.stdout.splitlines()[-1])
    return rc, err, kib * 1024


_one_line = one_line


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario, write_outputs
    folder = tmp_path_factory.mktemp("sizes") / "run"
    write_outputs(run_scenario(paper_scenario().with_t_final(0.05)), folder, 1.0)
    assert (folder / "solution.npz").is_file()
    return folder


def _forge(base: Path, tmp_path: Path, files: dict[str, bytes]) -> Path:
    """A copy of ``base`` with ``files`` replaced and a manifest listing every file (saved solution included)."""
    from etdac.model.runfolder import RUN_FILES, finish_run
    dst = tmp_path / "forged"
    dst.mkdir()
    for f in base.iterdir():
        if f.name != "manifest.json":
            (dst / f.name).write_bytes(files.get(f.name, f.read_bytes()))
    finish_run(dst, (*RUN_FILES, "solution.npz", "solution.json"))
    return dst


def _npy_header(dtype: str, shape: tuple) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _zip(members: list[dict]) -> bytes:
    """A zip written by hand: each member ``name``, ``data`` (as stored), ``method`` (0 stored, 8 deflated),
    ``crc``, ``size`` (uncompressed), and optionally ``claim``: the (compressed, uncompressed) sizes the
    central directory states instead of the true ones (zip64 extra field above 4 GiB)."""
    body, central = bytearray(), bytearray()
    for m in members:
        name, data = m["name"].encode(), m["data"]
        offset = len(body)
        body += struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", 20, 0, m["method"], 0, 0, m["crc"], len(data),
                            m["size"], len(name), 0) + name + data
        csize, usize = m.get("claim", (len(data), m["size"]))
        extra = b""
        if max(csize, usize) >= 0xFFFFFFFF:
            extra = struct.pack("<HHQQ", 1, 16, usize, csize)
            csize = usize = 0xFFFFFFFF
        central += struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", 45, 45, 0, m["method"], 0, 0, m["crc"], csize,
                               usize, len(name), len(extra), 0, 0, 0, 0, offset) + name + extra
    eocd = struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, len(members), len(members), len(central), len(body), 0)
    return bytes(body + central + eocd)


def _stored(name: str, raw: bytes, **kw) -> dict:
    return {"name": name, "data": raw, "method": 0, "crc": zlib.crc32(raw), "size": len(raw), **kw}


def _members_of(path: Path, skip: str) -> list[dict]:
    """The members of a real npz, stored, except ``skip``."""
    out = []
    with np.load(path) as z:
        for k in z.files:
            if k != skip:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, z[k], allow_pickle=False)
                out.append(_stored(f"{k}.npy", buf.getvalue()))
    return out


def _deflate_bomb(name: str, n_mib: int) -> dict:
    """A deflated member: a float64 ``.npy`` of ``n_mib`` MiB of zeros, honest sizes and CRC (~1 KB per MiB)."""
    head = _npy_header("<f8", (n_mib << 17,))
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = c.compress(head + bytes(1 << 20)) + c.flush(zlib.Z_FULL_FLUSH)
    piece = c.compress(bytes(1 << 20)) + c.flush(zlib.Z_FULL_FLUSH)   # history reset: the same bytes again
    crc, zeros = zlib.crc32(head), bytes(1 << 24)
    for _ in range(n_mib // 16):
        crc = zlib.crc32(zeros, crc)
    return {"name": name, "data": first + piece * (n_mib - 1) + b"\x03\x00", "method": 8, "crc": crc,
            "size": len(head) + (n_mib << 20)}


def _trajectory_case(base: Path, case: str) -> bytes:
    others = _members_of(base / "trajectory.npz", "x")
    if case == "deflate bomb":   # 1.5 GiB of zeros in 1.6 MB; before: report reached 5.1 GB from 3.6 MB
        x = _deflate_bomb("x.npy", 1536)
    elif case == "header claims 2^40":   # before: MemoryError: Unable to allocate 8.00 TiB
        x = _stored("x.npy", _npy_header("<f8", (1 << 40,)) + bytes(8))
    else:   # the central directory lies: 2 TiB stored in a few bytes
        raw = _npy_header("<f8", (1 << 38,)) + bytes(8)
        x = _stored("x.npy", raw, claim=((1 << 41) + 128, (1 << 41) + 128))
    return _zip([x, *others])


@pytest.mark.parametrize("case", ["deflate bomb", "header claims 2^40", "central directory lies"])
def test_crafted_trajectory_is_refused_within_the_memory_budget(base, tmp_path, case):
    folder = _forge(base, tmp_path, {"trajectory.npz": _trajectory_case(base, case)})
    rc, err, rss = _measured("report", str(folder), "--tex-only")
    assert rc == 2 and "trajectory.npz" in _one_line(err), err
    assert rss < GB, f"peak RSS {rss / 2**20:.0f} MiB"
    assert not (folder / "report.tex").exists()


def test_solution_whose_central_directory_lies_is_refused(base, tmp_path):
    # before: "internal error: MemoryError: Unable to allocate 2.00 TiB" (sizes "checked before allocation")
    import hashlib
    steps = 1 << 38
    raw = _npy_header("<f8", (steps,)) + bytes(8)
    t0 = _stored("t0.npy", raw, claim=(len(raw) - 8 + 8 * steps,) * 2)
    npz = _zip([t0, *_members_of(base / "solution.npz", "t0")])
    meta = json.loads((base / "solution.json").read_text())
    meta["counts"]["steps"] = steps
    meta["npz_sha256"] = hashlib.sha256(npz).hexdigest()
    folder = _forge(base, tmp_path, {"solution.npz": npz, "solution.json": json.dumps(meta).encode()})
    rc, err, rss = _measured("verify", str(folder))
    line = _one_line(err)
    assert rc == 2 and "solution.npz" in line and "t0" in line, err
    assert rss < GB, f"peak RSS {rss / 2**20:.0f} MiB"


def test_large_events_csv_is_streamed(base, tmp_path):
    # before: an 18 MB events.csv cost 883 MB in verify (a dict per row)
    text = (base / "events.csv").read_text()
    extra = "".join(f"{1 + k % 8},{0.05 + k * 1e-9!r}\n" for k in range(1_050_000))
    big = (text + extra).encode()
    assert len(big) > 18_000_000   # 18 MB, as in the issue
    folder = _forge(base, tmp_path, {"events.csv": big})
    rc_plain, err_plain, rss_plain = _measured("verify", str(base), "--out", str(tmp_path / "plain"))
    assert rc_plain == 0, err_plain
    rc, err, rss = _measured("verify", str(folder), "--out", str(tmp_path / "v"))
    assert rc == 2 and "events.csv" in _one_line(err), err   # the replay does not reproduce those events
    # 10^6 rows as two typed arrays are 16 MB; as dicts they were ~0.8 GB
    assert rss < rss_plain + (100 << 20), f"peak RSS {rss / 2**20:.0f} MiB against {rss_plain / 2**20:.0f} MiB"
