"""Reading an ``.npz`` from a run folder with every size checked before anything is allocated.

``numpy.load`` trusts the zip: a member's ``.npy`` header may claim a shape of
2^40 (``MemoryError: Unable to allocate 8.00 TiB``), the central directory may
claim any size, and a deflated member may expand a thousandfold (a 3.6 MB
``trajectory.npz`` took ``report`` to 5.1 GB before it refused; issue 19,
item 5).  :func:`read_npz` reads a member only when

* its bytes lie inside the file as it is on disk (offset + compressed size <=
  the file's length), stored members are as long as they say, and a deflated
  member claims at most :data:`_DEFLATE_MAX_RATIO` times its compressed size
  (the most deflate can expand);
* its ``.npy`` header is a plain numeric array whose size, with the header, is
  exactly the member's size;
* the sizes of all members read so far stay within the budget: at least
  :data:`MIN_BUDGET` and :data:`BUDGET_PER_FILE_BYTE` times the file's length
  (float arrays barely compress, so a real run's arrays are about as large as
  its file; a small file that expands to gigabytes is not etdac's).

The data are then decompressed into the array in 1 MiB chunks (no second
copy), and ``zipfile`` checks each member's CRC at its end.
"""

from __future__ import annotations

import math
import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .errors import InputError
from .safefs import open_regular

__all__ = ["read_npz", "MIN_BUDGET", "BUDGET_PER_FILE_BYTE"]

#: Every npz may hold at least this many bytes of arrays (the report's trajectory of a 20 s run: ~5 MB).
MIN_BUDGET = 256 << 20
#: ... and up to this many times its length on disk.
BUDGET_PER_FILE_BYTE = 16
#: Deflate's largest expansion is about 1032:1; a member claiming more is lying about its size.
_DEFLATE_MAX_RATIO = 1032
_CHUNK = 1 << 20


def _bad(where: str, problem: str) -> InputError:
    return InputError(where, problem, "re-run etdac simulate --out DIR")


def read_npz(folder: Path, name: str, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays ``keys`` (default: all) of ``folder/name``, a regular file inside ``folder``.

    Raises
    ------
    FileNotFoundError
        Absent, or not a regular file inside the folder (a link, a FIFO).
    InputError
        Not a readable npz, or a member whose sizes are inconsistent or above the budget (see the module).
    """
    where = str(folder / name)
    fd = open_regular(folder, name)
    if fd is None:
        raise FileNotFoundError(where)
    with os.fdopen(fd, "rb") as fh:
        length = os.fstat(fh.fileno()).st_size
        budget = max(MIN_BUDGET, BUDGET_PER_FILE_BYTE * length)
        try:
            with zipfile.ZipFile(fh) as zf:
                infos = [i for i in zf.infolist() if i.filename.endswith(".npy")
                         and (keys is None or i.filename[:-4] in keys)]
                out: dict[str, np.ndarray] = {}
                used = 0
                for info in infos:
                    key = info.filename[:-4]
                    if key in out:
                        raise _bad(where, f"holds the array {key!r} twice")
                    _check_member(fh, info, length, where)
                    with zf.open(info) as member:
                        shape, fortran, dtype, header = _header(member, where, key)
                        nbytes = dtype.itemsize * math.prod(shape)
                        if header + nbytes != info.file_size:
                            raise _bad(where, f"array {key} claims {dtype}{shape} in a member of "
                                       f"{info.file_size} bytes")
                        used += nbytes
                        if used > budget:
                            raise _bad(where, f"expands to more than {budget >> 20} MiB of arrays ({length} bytes "
                                       f"on disk; at most {BUDGET_PER_FILE_BYTE}x that, or {MIN_BUDGET >> 20} MiB, "
                                       "is read)")
                        out[key] = _data(member, shape, fortran, dtype, nbytes, where, key)
                return out
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, struct.error,
                NotImplementedError) as err:
            if isinstance(err, InputError):
                raise
            raise _bad(where, f"cannot be read: {type(err).__name__}: {err}") from None


def member_start(fh, info: zipfile.ZipInfo) -> int | None:
    """The file offset of ``info``'s data, read from its local header (None: no local header there).

    The central directory's offset and the local header's name and extra
    lengths together place the data; both come from the file, so the caller
    checks the result against the file's real length before reading.
    """
    fh.seek(info.header_offset)
    local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        return None
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    return info.header_offset + 30 + name_len + extra_len


def _check_member(fh, info: zipfile.ZipInfo, length: int, where: str) -> None:
    """Refuse a member whose recorded sizes do not fit the file on disk or the compression method."""
    start = member_start(fh, info)
    if start is None:
        raise _bad(where, f"member {info.filename} has no local zip header")
    if start + info.compress_size > length:
        raise _bad(where, f"member {info.filename} claims {info.compress_size} bytes from offset {start}, past the "
                   f"end of the file ({length} bytes)")
    if info.compress_type == zipfile.ZIP_STORED:
        ok = info.file_size == info.compress_size
    elif info.compress_type == zipfile.ZIP_DEFLATED:
        ok = info.file_size <= _DEFLATE_MAX_RATIO * info.compress_size + 1024
    else:
        raise _bad(where, f"member {info.filename} uses compression method {info.compress_type} (etdac writes "
                   "stored or deflated members)")
    if not ok:
        raise _bad(where, f"member {info.filename} claims {info.file_size} bytes from {info.compress_size} "
                   "compressed: more than the method can give")


def _header(member, where: str, key: str):
    fmt = np.lib.format
    version = fmt.read_magic(member)
    if version not in ((1, 0), (2, 0), (3, 0)):
        raise _bad(where, f"array {key} has .npy version {version}")
    read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
    shape, fortran, dtype = read(member, max_header_size=10000)
    if dtype.hasobject or dtype.kind not in "biufc" or dtype.fields is not None:
        raise _bad(where, f"array {key} has dtype {dtype}: not a plain numeric array")
    # read_array_header_* consumed exactly the header: the member's position is its length
    return tuple(int(n) for n in shape), bool(fortran), dtype, member.tell()


def _data(member, shape, fortran: bool, dtype, nbytes: int, where: str, key: str) -> np.ndarray:
    """Decompress ``nbytes`` into a new array in chunks (the sizes were checked, so the allocation is bounded)."""
    flat = np.empty(math.prod(shape), dtype=dtype)
    view = flat.view(np.uint8)
    pos = 0
    while pos < nbytes:
        chunk = member.read(min(_CHUNK, nbytes - pos))
        if not chunk:
            raise _bad(where, f"array {key} is truncated")
        view[pos:pos + len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
        pos += len(chunk)
    member.read(1)  # at the member's end: zipfile checks its CRC
    return flat.reshape(shape, order="F" if fortran else "C")
