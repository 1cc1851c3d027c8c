"""Read k0, fs and N of a serialized nanopos frame without deserializing it.

ReferenceFrame, StageMeasurementFrame and ActuationFrame all start with
`std_msgs/Header header; uint64 first_sample; float64 sample_rate_hz; float64[] <first array>`,
so the CDR bytes hold k0, fs and the frame length N at offsets fixed by the header's frame_id
length. The bridge peeks at them to skip (without deserializing) the frames that hold no
displayed sample — most frames when the stride is larger than the frame. The bridge checks the
peek against a full deserialization of the first frame and stops peeking if they differ.
"""
from __future__ import annotations

import struct

_U32 = struct.Struct("<I")
_BE_U32 = struct.Struct(">I")
# Encapsulation ids (first two bytes, big-endian): CDR_BE 0, CDR_LE 1 (XCDR1: 8-byte alignment of
# 64-bit values); PL_CDR 2/3; CDR2_BE 6, CDR2_LE 7, D_CDR2 8/9, PL_CDR2 10/11 (XCDR2: at most 4).
_ALIGN_8 = {0x0000: False, 0x0001: True}
_ALIGN_4 = {0x0006: False, 0x0007: True, 0x0008: False, 0x0009: True}


def _align(offset: int, to: int) -> int:
    return (offset + to - 1) // to * to


def peek_frame(data: bytes) -> tuple[int, float, int] | None:
    """(first_sample, sample_rate_hz, N) of a serialized frame message, or None if the bytes do
    not look like one (unknown encapsulation, too short)."""
    if len(data) < 16:
        return None
    kind = int.from_bytes(data[0:2], "big")
    if kind in _ALIGN_8:
        little, align64 = _ALIGN_8[kind], 8
    elif kind in _ALIGN_4:
        little, align64 = _ALIGN_4[kind], 4
    else:
        return None
    if kind in (0x0008, 0x0009):  # delimited: a uint32 size precedes the struct
        return None
    u32 = _U32 if little else _BE_U32
    end = "<" if little else ">"
    body = data[4:]
    offset = 8  # stamp: int32 sec, uint32 nanosec
    if len(body) < offset + 4:
        return None
    (length,) = u32.unpack_from(body, offset)
    offset = _align(offset + 4 + length, align64)
    if len(body) < offset + 20:
        return None
    first_sample, sample_rate_hz = struct.unpack_from(end + "Qd", body, offset)
    (n,) = u32.unpack_from(body, offset + 16)
    return int(first_sample), float(sample_rate_hz), int(n)
