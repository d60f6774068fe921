"""CRC-32 of a run's ``points`` rows, kept up to date at each flush (attribute ``checksum``)."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import h5py
import numpy as np

from labrig.store import layout as L

#: rows read at a time when verifying (bounds the memory of a large table)
BLOCK_ROWS = 200_000


def crc_of_rows(ds: h5py.Dataset, n_rows: int, crc: int = 0, start: int = 0) -> int:
    """CRC-32 of rows ``start .. n_rows - 1`` of the table ``ds``, continuing ``crc``."""
    for i in range(start, n_rows, BLOCK_ROWS):
        block = np.ascontiguousarray(ds[i:min(n_rows, i + BLOCK_ROWS)])
        crc = zlib.crc32(block.tobytes(), crc)
    return crc


class PointsChecksum:
    """Keeps ``points``' ``checksum`` attribute ``[n_rows, crc32]`` current as rows are
    appended (the caller flushes); the attribute is rewritten in place, no new metadata."""

    def __init__(self, ds: h5py.Dataset, n_rows: int, crc: int | None = None):
        if crc is None:
            crc = crc_of_rows(ds, n_rows)
        self.n_rows, self.crc = n_rows, crc
        self._buf = np.array([n_rows, crc], dtype="<i8")
        if L.CHECKSUM not in ds.attrs:
            ds.attrs[L.CHECKSUM_KIND] = L.CHECKSUM_KIND_VALUE
            ds.attrs.create(L.CHECKSUM, self._buf)
        self._attr = h5py.h5a.open(ds.id, L.CHECKSUM.encode())
        self._attr.write(self._buf)

    def add(self, row_bytes: bytes) -> None:
        """Account for one appended row (its raw bytes)."""
        self.crc = zlib.crc32(row_bytes, self.crc)
        self.n_rows += 1
        self._buf[0], self._buf[1] = self.n_rows, self.crc
        self._attr.write(self._buf)


@dataclass(frozen=True)
class Verdict:
    """What a verification found: ``state`` is ``ok``, ``no checksum`` (an older archive),
    ``unverified`` (an interrupted flush; not damage) or ``mismatch`` (damage)."""

    state: str
    detail: str

    @property
    def damaged(self) -> bool:
        return self.state == "mismatch"


def verify(ds: h5py.Dataset, finished: bool) -> Verdict:
    """Check ``points`` against its ``checksum`` (``finished``: the run has a final status, so
    the checksum must cover every row)."""
    if L.CHECKSUM not in ds.attrs:
        return Verdict("no checksum", "written before checksums (not verified)")
    stored = np.asarray(ds.attrs[L.CHECKSUM])
    if stored.shape != (2,) or stored.dtype.kind not in "iu":
        return Verdict("mismatch", f"attribute {L.CHECKSUM} is {stored.dtype}{stored.shape}, "
                                   "expected int64 [n_rows, crc32]")
    m, crc = int(stored[0]), int(stored[1])
    n = int(ds.shape[0])
    if m > n or (finished and m != n) or m < n - 1 or m < 0:
        if not finished and abs(m - n) <= 1:
            return Verdict("unverified", f"the last flush did not finish (checksum of {m} "
                                         f"rows, table of {n}); resuming the run rewrites it")
        return Verdict("mismatch", f"checksum covers {m} rows but the table has {n}")
    if crc_of_rows(ds, m) != crc:
        return Verdict("mismatch", f"the points (rows 0..{m - 1}) do not match their checksum "
                                   "(flipped bytes?)")
    if m < n:
        return Verdict("unverified", f"row {m} was written by a flush that did not finish")
    return Verdict("ok", f"{m} rows verified")
