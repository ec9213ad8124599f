"""TFRecord framing: CRCs, indexing, corrupt and truncated files (written in tmp_path)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cgtp_data.datasets.waymo.tfrecord import (
    FOOTER_BYTES,
    HEADER_BYTES,
    crc32c,
    crc32c_python,
    index_records,
    iter_records,
    masked_crc32c,
    read_record,
    scan_records,
    write_record,
)
from cgtp_data.errors import RawDataError

RECORDS = [b"first record", b"", b"x" * 1000]


def _write(path: Path, records: list[bytes]) -> Path:
    with path.open("wb") as fh:
        for data in records:
            write_record(fh, data)
    return path


def _offsets(records: list[bytes]) -> list[int]:
    offsets, pos = [], 0
    for data in records:
        offsets.append(pos)
        pos += HEADER_BYTES + len(data) + FOOTER_BYTES
    return offsets


@pytest.mark.unit
def test_crc32c_check_value_and_python_fallback_agree() -> None:
    # The CRC-32C check value of b"123456789" (RFC 3720).
    assert crc32c(b"123456789") == 0xE3069283
    assert crc32c_python(b"123456789") == 0xE3069283
    assert crc32c_python(b"") == crc32c(b"") == 0
    blob = bytes(range(256)) * 3
    assert crc32c_python(blob) == crc32c(blob)


@pytest.mark.unit
def test_masked_crc_formula() -> None:
    crc = crc32c(b"abc")
    expected = ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF
    assert masked_crc32c(b"abc") == expected


@pytest.mark.unit
def test_write_index_read_round_trip(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.tfrecord", RECORDS)
    index = index_records(path)
    assert index == [(i, off, len(d)) for i, (off, d) in enumerate(zip(_offsets(RECORDS), RECORDS, strict=True))]
    for record_index, offset, _ in index:
        assert read_record(path, offset, record_index) == RECORDS[record_index]
    assert iter_records(path) == RECORDS


@pytest.mark.unit
def test_empty_file_has_no_records(tmp_path: Path) -> None:
    path = tmp_path / "empty.tfrecord"
    path.write_bytes(b"")
    assert index_records(path) == []


def _corrupt(path: Path, position: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[position] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.mark.unit
def test_bad_data_crc_names_file_record_and_offset(tmp_path: Path) -> None:
    path = _write(tmp_path / "bad_data.tfrecord", RECORDS)
    offset = _offsets(RECORDS)[2]
    _corrupt(path, offset + HEADER_BYTES + 10)
    # The headers are sound: indexing succeeds, reading the record fails.
    assert len(index_records(path)) == 3
    with pytest.raises(RawDataError) as err:
        read_record(path, offset, 2)
    message = str(err.value)
    assert str(path) in message and "record 2" in message and f"byte offset {offset}" in message
    assert "bad CRC of the record data" in message


@pytest.mark.unit
def test_bad_length_crc_stops_the_index_and_keeps_earlier_records(tmp_path: Path) -> None:
    path = _write(tmp_path / "bad_len.tfrecord", RECORDS)
    offset = _offsets(RECORDS)[1]
    _corrupt(path, offset + 2)  # a byte of the length field
    scan = scan_records(path)
    assert [e.record_index for e in scan.entries] == [0]
    assert scan.error_record == 1 and scan.error_offset == offset
    assert scan.error is not None and "bad CRC of the record length" in str(scan.error)
    with pytest.raises(RawDataError, match=rf"record 1 at byte offset {offset}"):
        index_records(path)
    with pytest.raises(RawDataError, match="bad CRC of the record length"):
        read_record(path, offset, 1)


@pytest.mark.unit
@pytest.mark.parametrize(
    "cut",
    [1, FOOTER_BYTES + 500, 1000 + FOOTER_BYTES + HEADER_BYTES - 5],
    ids=["footer", "data", "header"],
)
def test_truncated_file_is_reported_at_the_last_record(tmp_path: Path, cut: int) -> None:
    path = _write(tmp_path / "cut.tfrecord", RECORDS)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - cut])
    offset = _offsets(RECORDS)[2]
    scan = scan_records(path)
    assert len(scan.entries) == 2
    assert scan.error_record == 2 and scan.error_offset == offset
    assert "truncated" in str(scan.error)
    with pytest.raises(RawDataError, match=rf"{path.name}: record 2 at byte offset {offset}: truncated"):
        read_record(path, offset, 2)


@pytest.mark.unit
def test_missing_file_is_a_raw_data_error(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="cannot read"):
        index_records(tmp_path / "nope.tfrecord")


@pytest.mark.integration
def test_real_files_have_one_sound_record_each(shared_data: Path) -> None:
    for path in sorted((shared_data / "waymo").glob("*.tfrecord")):
        index = index_records(path)
        assert len(index) == 1
        assert index[0][1] == 0 and index[0][2] == path.stat().st_size - HEADER_BYTES - FOOTER_BYTES
        assert len(read_record(path, 0, 0)) == index[0][2]
