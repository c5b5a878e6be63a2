"""Clear the "open for write" flags a killed SWMR writer leaves in an HDF5 superblock (``h5clear -s``).

Our dataset files are written in SWMR mode, so their contents stay consistent when the writer is
killed, but the superblock keeps its write/SWMR-write status flags and HDF5 then refuses to open
the file for writing again ("file is already open for write"). The HDF5 command-line tool
``h5clear -s`` resets them; it is rarely installed, so this does the same for superblock versions
2 and 3 (the ``libver="latest"`` files we create): zero the flags byte and recompute the superblock's
Jenkins lookup3 checksum. The existing checksum is verified first, so a file this code does not
understand is left untouched.
"""
from __future__ import annotations

from pathlib import Path

SIGNATURE = b"\x89HDF\r\n\x1a\n"
_M = 0xFFFFFFFF


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & _M


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' hashlittle as HDF5's H5_checksum_lookup3 computes it (byte-wise, little endian)."""
    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & _M
    k = 0
    while length > 12:
        a = (a + int.from_bytes(data[k:k + 4], "little")) & _M
        b = (b + int.from_bytes(data[k + 4:k + 8], "little")) & _M
        c = (c + int.from_bytes(data[k + 8:k + 12], "little")) & _M
        a = (a - c) & _M; a ^= _rot(c, 4); c = (c + b) & _M  # noqa: E702 (the reference's layout)
        b = (b - a) & _M; b ^= _rot(a, 6); a = (a + c) & _M  # noqa: E702
        c = (c - b) & _M; c ^= _rot(b, 8); b = (b + a) & _M  # noqa: E702
        a = (a - c) & _M; a ^= _rot(c, 16); c = (c + b) & _M  # noqa: E702
        b = (b - a) & _M; b ^= _rot(a, 19); a = (a + c) & _M  # noqa: E702
        c = (c - b) & _M; c ^= _rot(b, 4); b = (b + a) & _M  # noqa: E702
        length -= 12
        k += 12
    if length == 0:
        return c
    tail = data[k:k + length] + bytes(12 - length)  # missing bytes count as zero
    a = (a + int.from_bytes(tail[0:4], "little")) & _M
    b = (b + int.from_bytes(tail[4:8], "little")) & _M
    c = (c + int.from_bytes(tail[8:12], "little")) & _M
    c ^= b; c = (c - _rot(b, 14)) & _M  # noqa: E702
    a ^= c; a = (a - _rot(c, 11)) & _M  # noqa: E702
    b ^= a; b = (b - _rot(a, 25)) & _M  # noqa: E702
    c ^= b; c = (c - _rot(b, 16)) & _M  # noqa: E702
    a ^= c; a = (a - _rot(c, 4)) & _M  # noqa: E702
    b ^= a; b = (b - _rot(a, 14)) & _M  # noqa: E702
    c ^= b; c = (c - _rot(b, 24)) & _M  # noqa: E702
    return c


def clear_status_flags(path: str | Path) -> bool:
    """Reset the superblock status flags; True if they were set and are now clear.

    Raises ValueError if the superblock is not a version 2/3 one at offset 0 with a valid checksum.
    """
    p = Path(path)
    with open(p, "r+b") as f:
        head = f.read(64)
        if head[:8] != SIGNATURE or len(head) < 12 or head[8] not in (2, 3):
            raise ValueError(f"{p}: not an HDF5 file with a version 2/3 superblock at offset 0")
        size_offsets = head[9]
        n = 12 + 4 * size_offsets  # bytes covered by the checksum
        if len(head) < n + 4:
            raise ValueError(f"{p}: truncated HDF5 superblock")
        stored = int.from_bytes(head[n:n + 4], "little")
        if lookup3(head[:n]) != stored:
            raise ValueError(f"{p}: HDF5 superblock checksum mismatch (corrupt file)")
        if head[11] == 0:
            return False
        block = bytearray(head[:n])
        block[11] = 0
        f.seek(11)
        f.write(b"\x00")
        f.seek(n)
        f.write(lookup3(bytes(block)).to_bytes(4, "little"))
    return True
