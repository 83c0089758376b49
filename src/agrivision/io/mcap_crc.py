"""MCAP chunk checksums: written after rosbags closes a bag, verified by ``info --check``.

rosbags writes MCAP chunks with ``uncompressed_crc = 0`` ("not computed"), so flipped bytes in
message data would read back as valid messages. :func:`fill_chunk_crcs` writes the CRC-32 of
every uncompressed chunk into its header (rosbags' reader then verifies it on every read), and
:func:`verify_chunk_crcs` finds the chunks whose data no longer match, naming the topics and
the bag-wide indices of the messages they hold.

Record layout (MCAP spec): magic ``\\x89MCAP0\\r\\n``, then records ``opcode u8 | length u64 |
body``. Channel (0x04): ``id u16, schema_id u16, topic string, ...``. Message (0x05):
``channel_id u16, sequence u32, log_time u64, publish_time u64, data``. Chunk (0x06):
``start u64, end u64, uncompressed_size u64, uncompressed_crc u32, compression string,
records (u64 length + bytes)``. Strings are ``u32 length + UTF-8``.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from agrivision.errors import BagError

MAGIC = b"\x89MCAP0\r\n"
CHANNEL, MESSAGE, CHUNK = 0x04, 0x05, 0x06
_HEADER = struct.Struct("<BQ")  # opcode, length
_CHUNK_FIXED = struct.Struct("<QQQI")  # start, end, uncompressed size, crc


@dataclass(frozen=True)
class BadChunk:
    """A chunk whose data do not match its CRC.

    Attributes:
        file: the ``.mcap`` file.
        index: chunk number in the file (0-based).
        first_message, last_message: bag-wide indices (file order, 0-based) of its messages.
        topics: the topics of its messages, each with its per-topic message indices.
    """

    file: Path
    index: int
    first_message: int
    last_message: int
    topics: dict[str, tuple[int, int]]


def _records(data: Buffer, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """``(opcode, body_offset, body_length)`` of the records in ``data[start:end]``."""
    pos = start
    while pos + _HEADER.size <= end:
        opcode, length = _HEADER.unpack_from(data, pos)
        body = pos + _HEADER.size
        if body + length > end:
            raise ValueError(f"record at byte {pos} runs past the end")
        yield opcode, body, length
        pos = body + length


Buffer = bytes | bytearray | memoryview | mmap.mmap


def _chunk_records(data: Buffer, body: int) -> tuple[int, int, int, int, str]:
    """``(crc_offset, stored_crc, records_offset, records_length, compression)`` of a chunk."""
    _, _, _, crc = _CHUNK_FIXED.unpack_from(data, body)
    pos = body + _CHUNK_FIXED.size
    (n,) = struct.unpack_from("<I", data, pos)
    compression = bytes(data[pos + 4:pos + 4 + n]).decode()
    pos += 4 + n
    (records_length,) = struct.unpack_from("<Q", data, pos)
    return body + 24, crc, pos + 8, records_length, compression


def _mcap_files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(path.glob("*.mcap"))


def fill_chunk_crcs(path: str | os.PathLike[str]) -> int:
    """Write the CRC-32 of every uncompressed chunk of an MCAP file (or of the ``.mcap`` files
    of a rosbag2 folder) into the chunk header; returns the number of chunks filled."""
    filled = 0
    for file in _mcap_files(Path(path)):
        data = bytearray(file.read_bytes())
        if not data.startswith(MAGIC):
            continue
        for opcode, body, _ in _records(data, len(MAGIC), len(data) - len(MAGIC)):
            if opcode != CHUNK:
                continue
            crc_at, _, records_at, records_length, compression = _chunk_records(data, body)
            if compression:  # compressed chunks would need decompressing first: left as written
                continue
            struct.pack_into("<I", data, crc_at, zlib.crc32(data[records_at:records_at + records_length]))
            filled += 1
        tmp = file.with_name(f".{file.name}.crc")
        tmp.write_bytes(bytes(data))
        os.replace(tmp, file)
    return filled


def verify_chunk_crcs(path: str | os.PathLike[str]) -> list[BadChunk]:
    """The chunks of an MCAP bag whose uncompressed data no longer match their stored CRC
    (chunks with CRC 0, "not computed", cannot be checked and are not listed). Message indices
    count within each ``.mcap`` file.

    Raises:
        BagError: a file is truncated or its record structure is broken.
    """
    bad: list[BadChunk] = []
    for file in _mcap_files(Path(path)):
        try:
            bad += _verify_file(file)
        except (ValueError, struct.error, IndexError) as err:
            raise BagError(f"{file}: truncated or corrupt MCAP record structure ({err})") from err
    return bad


def _verify_file(file: Path) -> list[BadChunk]:
    bad: list[BadChunk] = []
    with file.open("rb") as fh:
        if os.fstat(fh.fileno()).st_size < len(MAGIC):
            raise ValueError("shorter than the MCAP magic")
        # mmap: a 30 GB bag is not read into memory; its slices are copies (a chunk, <= 1 MiB).
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            if bytes(data[:len(MAGIC)]) != MAGIC:
                return bad
            topics: dict[int, str] = {}
            per_topic: dict[str, int] = {}
            message = 0
            chunk_index = 0
            for opcode, body, _ in _records(data, len(MAGIC), len(data) - len(MAGIC)):
                if opcode == CHANNEL:
                    cid, _ = struct.unpack_from("<HH", data, body)
                    (n,) = struct.unpack_from("<I", data, body + 4)
                    topics[cid] = bytes(data[body + 8:body + 8 + n]).decode(errors="replace")
                if opcode != CHUNK:
                    continue
                _, crc, records_at, records_length, compression = _chunk_records(data, body)
                records = data[records_at:records_at + records_length]
                first = message
                spans: dict[str, tuple[int, int]] = {}
                for inner, ibody, _ in _records(records, 0, len(records)):
                    if inner == CHANNEL:
                        cid, _ = struct.unpack_from("<HH", records, ibody)
                        (n,) = struct.unpack_from("<I", records, ibody + 4)
                        topics[cid] = bytes(records[ibody + 8:ibody + 8 + n]).decode(errors="replace")
                    elif inner == MESSAGE:
                        (cid,) = struct.unpack_from("<H", records, ibody)
                        topic = topics.get(cid, f"channel {cid}")
                        k = per_topic.get(topic, 0)
                        spans[topic] = (spans.get(topic, (k, k))[0], k)
                        per_topic[topic] = k + 1
                        message += 1
                if crc and not compression and zlib.crc32(records) != crc:
                    bad.append(BadChunk(file, chunk_index, first, message - 1, spans))
                chunk_index += 1
    return bad


__all__ = ["BadChunk", "fill_chunk_crcs", "verify_chunk_crcs"]
