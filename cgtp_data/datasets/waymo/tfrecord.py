"""A small TFRecord reader that checks every CRC, with no TensorFlow.

Framing of one record (all little-endian)::

    uint64 length
    uint32 masked_crc32c(length bytes)
    byte   data[length]
    uint32 masked_crc32c(data)

``masked_crc(c) = ((c >> 15) | (c << 17)) + 0xa282ead8  (mod 2**32)``, with ``c`` the CRC-32C
(Castagnoli) of the bytes. The ``crc32c`` package computes it in C when installed; otherwise a
pure-Python table fallback is used (correct, about 80 ms per MB).

Every framing problem raises :class:`~cgtp_data.errors.RawDataError` naming the file, the record
index and its byte offset.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Final

from cgtp_data.errors import RawDataError

logger = logging.getLogger(__name__)

HEADER_BYTES: Final = 12
"""uint64 length + uint32 masked CRC of the length."""
FOOTER_BYTES: Final = 4
"""uint32 masked CRC of the data."""
_MASK_DELTA: Final = 0xA282EAD8
_U32: Final = 0xFFFFFFFF
_CASTAGNOLI_REVERSED: Final = 0x82F63B78


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ _CASTAGNOLI_REVERSED if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_TABLE: Final = _make_table()


def crc32c_python(data: bytes) -> int:
    """CRC-32C of ``data`` in pure Python (the fallback; slow on megabytes)."""
    crc = _U32
    table = _TABLE
    for byte in data:
        crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ _U32


def _load_crc32c() -> tuple[Callable[[bytes], int], str]:
    try:
        import crc32c as _crc32c_module
    except ImportError:
        logger.warning("package 'crc32c' not installed: using the slow pure-Python CRC-32C (pip install crc32c)")
        return crc32c_python, "python"
    return _crc32c_module.crc32c, "crc32c"


crc32c, CRC32C_BACKEND = _load_crc32c()
"""``crc32c(data) -> int`` and the name of the implementation in use (``crc32c`` or ``python``)."""


def masked_crc32c(data: bytes) -> int:
    """The TFRecord masked CRC-32C of ``data``."""
    crc = crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & _U32) + _MASK_DELTA) & _U32


@dataclass(frozen=True)
class RecordIndexEntry:
    """Where one record lives in a TFRecord file.

    Attributes:
        record_index: 0-based position of the record in the file.
        offset: byte offset of the record's header.
        length: number of data bytes.
    """

    record_index: int
    offset: int
    length: int


@dataclass(frozen=True)
class IndexScan:
    """Result of scanning a file's headers: the good records, then the first problem if any.

    Attributes:
        entries: the records whose header and extent are sound, in file order.
        error: the framing problem that stopped the scan, or None if the file is sound to its end.
        error_record: index of the record that could not be framed (``len(entries)``), or None.
        error_offset: byte offset of that record, or None.
    """

    entries: tuple[RecordIndexEntry, ...]
    error: RawDataError | None = None
    error_record: int | None = None
    error_offset: int | None = None


def _where(path: Path, record_index: int | str, offset: int) -> str:
    return f"{path}: record {record_index} at byte offset {offset}"


def _check_header(path: Path, header: bytes, record_index: int | str, offset: int, file_size: int) -> int:
    """Validate a 12-byte header and the record's extent; return the data length."""
    if len(header) < HEADER_BYTES:
        raise RawDataError(
            f"{_where(path, record_index, offset)}: truncated TFRecord header ({len(header)} of {HEADER_BYTES} bytes;"
            f" the file ends at {file_size}). The file is cut short: download it again."
        )
    length_bytes = header[:8]
    (length,) = struct.unpack("<Q", length_bytes)
    (length_crc,) = struct.unpack("<I", header[8:12])
    if masked_crc32c(length_bytes) != length_crc:
        raise RawDataError(
            f"{_where(path, record_index, offset)}: bad CRC of the record length (stored {length_crc:#010x},"
            f" computed {masked_crc32c(length_bytes):#010x}); the file is corrupt or not a TFRecord file."
        )
    end = offset + HEADER_BYTES + length + FOOTER_BYTES
    if end > file_size:
        raise RawDataError(
            f"{_where(path, record_index, offset)}: truncated record (needs {length} data bytes, ending at byte"
            f" {end}, but the file has {file_size}). The file is cut short: download it again."
        )
    return int(length)


def scan_records(path: Path | str) -> IndexScan:
    """Read the headers of every record in ``path``, stopping at the first framing problem.

    Only the 12-byte headers are read (the data is skipped); the length CRC is checked.

    Raises:
        RawDataError: the file cannot be opened (the framing problems go into ``IndexScan.error``).
    """
    path = Path(path)
    entries: list[RecordIndexEntry] = []
    try:
        with path.open("rb") as fh:
            file_size = os.fstat(fh.fileno()).st_size
            offset = 0
            while offset < file_size:
                record_index = len(entries)
                fh.seek(offset)
                header = fh.read(HEADER_BYTES)
                try:
                    length = _check_header(path, header, record_index, offset, file_size)
                except RawDataError as exc:
                    return IndexScan(tuple(entries), exc, record_index, offset)
                entries.append(RecordIndexEntry(record_index, offset, length))
                offset += HEADER_BYTES + length + FOOTER_BYTES
    except OSError as exc:
        raise RawDataError(f"{path}: cannot read the TFRecord file: {exc}") from exc
    return IndexScan(tuple(entries))


def index_records(path: Path | str) -> list[tuple[int, int, int]]:
    """``(record_index, offset, length)`` of every record of ``path``, reading only the headers.

    Raises:
        RawDataError: unreadable file, bad length CRC or truncated record (file, record and offset named).
    """
    scan = scan_records(path)
    if scan.error is not None:
        raise scan.error
    return [(e.record_index, e.offset, e.length) for e in scan.entries]


def read_record(path: Path | str, offset: int, record_index: int | None = None) -> bytes:
    """The data bytes of the record whose header starts at ``offset``, with both CRCs checked.

    Args:
        path: the TFRecord file.
        offset: byte offset of the record header (from :func:`index_records`).
        record_index: the record's index, used only in messages (``?`` when unknown).

    Raises:
        RawDataError: unreadable file, truncated record, bad length or data CRC.
    """
    path = Path(path)
    label: int | str = "?" if record_index is None else record_index
    try:
        with path.open("rb") as fh:
            file_size = os.fstat(fh.fileno()).st_size
            fh.seek(offset)
            header = fh.read(HEADER_BYTES)
            length = _check_header(path, header, label, offset, file_size)
            data = fh.read(length)
            footer = fh.read(FOOTER_BYTES)
    except OSError as exc:
        raise RawDataError(f"{_where(path, label, offset)}: cannot read: {exc}") from exc
    if len(data) != length or len(footer) != FOOTER_BYTES:
        raise RawDataError(f"{_where(path, label, offset)}: truncated record data")
    (data_crc,) = struct.unpack("<I", footer)
    computed = masked_crc32c(data)
    if computed != data_crc:
        raise RawDataError(
            f"{_where(path, label, offset)}: bad CRC of the record data (stored {data_crc:#010x}, computed"
            f" {computed:#010x}); the record is corrupt: download the file again."
        )
    return data


def iter_records(path: Path | str) -> list[bytes]:
    """Every record's data, checked (convenience for tools and tests; loads the whole file).

    Raises:
        RawDataError: as :func:`index_records` and :func:`read_record`.
    """
    return [read_record(path, offset, idx) for idx, offset, _ in index_records(path)]


def write_record(fh: BinaryIO, data: bytes) -> None:
    """Append one framed record to the binary file object ``fh`` (tests and tools)."""
    length_bytes = struct.pack("<Q", len(data))
    fh.write(length_bytes)
    fh.write(struct.pack("<I", masked_crc32c(length_bytes)))
    fh.write(data)
    fh.write(struct.pack("<I", masked_crc32c(data)))
