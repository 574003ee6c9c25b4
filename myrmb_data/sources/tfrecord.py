"""TFRecord files and ``tf.train.Example`` protobufs, read without TensorFlow.

A TFRecord file is a sequence of records: ``uint64 length``, ``uint32 masked CRC-32C of length``,
``data``, ``uint32 masked CRC-32C of data`` (little-endian). Every CRC is checked; a short or corrupt
record is a ``TFRecordError`` with the file and the record's byte offset.

``parse_example`` decodes the protobuf wire format of ``Example -> Features -> map<string, Feature>``
where a Feature is a BytesList (field 1), FloatList (2) or Int64List (3), keeping *every* element of a
list (RLDS episodes concatenate all their steps' values into one list per key).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

import crc32c
import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import require_file

_MASK_DELTA = 0xA282EAD8


class TFRecordError(MyRMBError):
    pass


def masked_crc(data: bytes) -> int:
    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def iter_records(path: Path, start: int = 0) -> Iterator[tuple[int, bytes]]:
    """(byte offset, payload) of every record of ``path`` from the one at byte ``start`` (an offset this
    iterator gave), CRCs verified."""
    path = require_file(path, "TFRecord file")  # a FIFO named like a shard would block the reader
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        fh.seek(start)
        offset = start
        while True:
            head = fh.read(12)
            if not head:
                return
            if len(head) < 12:
                raise TFRecordError(f"{path}: truncated record header at offset {offset}")
            (length,) = struct.unpack("<Q", head[:8])
            (length_crc,) = struct.unpack("<I", head[8:])
            if masked_crc(head[:8]) != length_crc:
                raise TFRecordError(f"{path}: bad length CRC of the record at offset {offset}")
            if length > size - offset - 16:  # checked before any allocation of ``length`` bytes
                raise TFRecordError(
                    f"{path}: truncated record at offset {offset} (its length {length} runs past the "
                    f"end of the file, {size - offset - 16} bytes left)"
                )
            data = fh.read(length)
            tail = fh.read(4)
            if len(data) < length or len(tail) < 4:
                raise TFRecordError(
                    f"{path}: truncated record at offset {offset} ({len(data)} of {length} bytes)"
                )
            if masked_crc(data) != struct.unpack("<I", tail)[0]:
                raise TFRecordError(f"{path}: bad data CRC of the record at offset {offset}")
            yield offset, data
            offset += 16 + length


def write_record(fh, data: bytes) -> None:
    """Append one record (used by the benchmark's shard generator)."""
    head = struct.pack("<Q", len(data))
    fh.write(head + struct.pack("<I", masked_crc(head)) + data + struct.pack("<I", masked_crc(data)))


# --- protobuf wire format ------------------------------------------------------------------------


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result, shift = 0, 0
    while True:
        if pos >= len(buf):
            raise ValueError("truncated varint")
        b = buf[pos]
        pos += 1
        if shift == 63 and b > 1:
            raise ValueError("varint past 64 bits")
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def _fields(buf: bytes) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, value) of a message; LEN values are memoryview slices."""
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = _varint(buf, pos)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, pos = _varint(buf, pos)
        elif wire == 1:
            if pos + 8 > n:
                raise ValueError("truncated fixed64")
            val, pos = buf[pos : pos + 8], pos + 8
        elif wire == 2:
            size, pos = _varint(buf, pos)
            if pos + size > n:
                raise ValueError("length-delimited field runs past its message")
            val, pos = buf[pos : pos + size], pos + size
        elif wire == 5:
            if pos + 4 > n:
                raise ValueError("truncated fixed32")
            val, pos = buf[pos : pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        yield num, wire, val


def _feature(buf) -> tuple[str, object]:
    for num, wire, val in _fields(buf):
        if wire != 2:
            continue
        if num == 1:
            return "bytes", [bytes(v) for n, w, v in _fields(val) if n == 1 and w == 2]
        if num == 2:
            parts = []
            for n, w, v in _fields(val):
                if n == 1 and w == 2:  # packed
                    if len(v) % 4:
                        raise ValueError("packed float list of odd length")
                    parts.append(np.frombuffer(bytes(v), "<f4"))
                elif n == 1 and w == 5:
                    parts.append(np.frombuffer(bytes(v), "<f4"))
            return "float", np.concatenate(parts) if parts else np.zeros(0, np.float32)
        if num == 3:
            ints: list[int] = []
            for n, w, v in _fields(val):
                if n == 1 and w == 2:  # packed
                    p = 0
                    while p < len(v):
                        x, p = _varint(v, p)
                        ints.append(x)
                elif n == 1 and w == 0:
                    ints.append(v)
            arr = np.array(ints, dtype=np.uint64).astype(np.int64)  # two's complement int64
            return "int64", arr
    return "empty", []


def parse_example(buf: bytes) -> dict[str, tuple[str, object]]:
    """``{key: (kind, values)}`` of a serialized ``tf.train.Example``; ValueError if malformed."""
    out: dict[str, tuple[str, object]] = {}
    for num, wire, features in _fields(memoryview(buf)):
        if num != 1 or wire != 2:
            continue
        for fnum, fwire, entry in _fields(features):
            if fnum != 1 or fwire != 2:
                continue
            key, value = None, None
            for enum, ewire, v in _fields(entry):
                if enum == 1 and ewire == 2:
                    key = bytes(v).decode("utf-8")
                elif enum == 2 and ewire == 2:
                    value = v
            if key is not None:
                out[key] = _feature(value) if value is not None else ("empty", [])
    return out
