"""The byte-level integrity of an episode file, checked on the raw bytes without decompressing or
decoding anything: the MCAP magic at both ends, the footer, the summary-section CRC, the data-section
CRC and a record's own CRC. :class:`datagen.dataset.reader.EpisodeReader` runs :func:`check_structure`
when it opens a file; a failed check is an :class:`EpisodeFormatError` that names the file."""

from __future__ import annotations

import os
import struct
import zlib

from datagen.dataset.schema import EpisodeFormatError

MAGIC = b"\x89MCAP0\r\n"
FOOTER = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
DATA_END = 1 + 8 + 4  # opcode, length, data_section_crc


def crc_range(f, start: int, stop: int) -> int:
    """The CRC-32 of bytes ``[start, stop)`` of the open file ``f``."""
    f.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        b = f.read(min(left, 1 << 22))
        if not b:
            raise EOFError
        crc = zlib.crc32(b, crc)
        left -= len(b)
    return crc


def check_structure(f, name: str) -> None:
    """Check the magic at both ends, the footer, the DataEnd record and the summary and data CRCs of the
    open file ``f`` (named ``name`` in the error)."""

    def fail(msg: str) -> EpisodeFormatError:
        return EpisodeFormatError(f"{name}: {msg}")

    size = os.fstat(f.fileno()).st_size
    head = f.read(8)
    if head != MAGIC:
        raise fail("not an MCAP file (bad magic); expected a parksim episode (.mcap)")
    if size < 2 * 8 + FOOTER + DATA_END:
        raise fail("truncated: too short to be a finished MCAP file")
    f.seek(size - 8)
    if f.read(8) != MAGIC:
        raise fail("truncated or unfinished (no MCAP footer magic); regenerate this episode")
    f.seek(size - 8 - FOOTER)
    foot = f.read(FOOTER)
    if foot[0] != 0x02 or struct.unpack("<Q", foot[1:9])[0] != FOOTER - 9:
        raise fail("corrupt MCAP footer")
    summary_start, _, summary_crc = struct.unpack("<QQI", foot[9:])
    if not 8 + DATA_END <= summary_start <= size - 8 - FOOTER:
        raise fail("no summary section: truncated or not written by the parksim writer")
    if summary_crc != 0 and crc_range(f, summary_start, size - 8 - 4) != summary_crc:
        raise fail("corrupt: summary section CRC mismatch")
    f.seek(summary_start - DATA_END)
    de = f.read(DATA_END)
    if de[0] != 0x0F or struct.unpack("<Q", de[1:9])[0] != 4:
        raise fail("corrupt: no DataEnd record before the summary")
    data_crc = struct.unpack("<I", de[9:])[0]
    if data_crc != 0 and crc_range(f, 0, summary_start - DATA_END) != data_crc:
        raise fail("corrupt: data section CRC mismatch")


def attachment_crc_ok(f, offset: int, length: int) -> bool:
    """Whether the attachment record at ``offset`` (``length`` bytes) of the open file ``f`` matches its CRC
    (a CRC of 0 is not checked)."""
    f.seek(offset)
    rec = f.read(length)
    (crc,) = struct.unpack("<I", rec[-4:])
    return crc == 0 or zlib.crc32(rec[9:-4]) == crc
