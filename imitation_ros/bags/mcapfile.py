"""Reading MCAP files with every size checked before anything is allocated for it.

The mcap library believes what a file says: a record that claims 2**40 bytes gets a buffer of
that size, a chunk is decompressed to whatever its compressed frames announce, zeroed bytes
are read as empty records of an unknown kind, 9 bytes at a time, and a message on a channel the
file never defined is a KeyError. A bag is input like any other, so :class:`McapFile` reads it
differently:

- a record's length is checked against what is left of the file (inside a chunk: of the chunk)
  before the record is read, and the record is parsed from exactly its own bytes;
- a chunk's decompressed size is checked against a limit (:func:`chunk_limit`) before it is
  decompressed, decompression stops there whatever the compressed data claims, and the result
  must have the size the chunk states and match its CRC;
- opcode 0, which MCAP reserves as invalid (and which is what zeroed bytes look like), is damage.

What cannot be read raises :class:`Damaged`, with the byte offset where it starts. The records
are mcap's own classes (:mod:`mcap.records`); the mcap library still writes every file.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Iterator

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.summary import Summary

from imitation_ros.bags.format import MAX_CHUNK_BYTES, MAX_CHUNK_BYTES_VARIABLE
from imitation_ros.errors import UserError

MAGIC = b"\x89MCAP0\r\n"
#: Opcode and length, before every record.
PREFIX = struct.Struct("<BQ")
#: A message record's fields before its data: channel id, sequence, log time, publish time.
MESSAGE_FIELDS = struct.Struct("<HIQQ")
FOOTER_SIZE = PREFIX.size + 20
#: A chunk's fields before its compression name: start and end time, uncompressed size, CRC,
#: the name's length.
CHUNK_FIELDS = struct.Struct("<QQQII")
#: The compressions MCAP names.
COMPRESSIONS = ("", "zstd", "lz4")
#: The records a chunk may hold.
CHUNK_CONTENT = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
_CHUNK_OPCODE = bytes([Opcode.CHUNK])

_PARSERS = {Opcode.HEADER: Header.read, Opcode.FOOTER: Footer.read, Opcode.SCHEMA: Schema.read,
            Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read,
            Opcode.CHUNK_INDEX: ChunkIndex.read, Opcode.ATTACHMENT: Attachment.read,
            Opcode.ATTACHMENT_INDEX: AttachmentIndex.read, Opcode.METADATA: Metadata.read,
            Opcode.METADATA_INDEX: MetadataIndex.read, Opcode.STATISTICS: Statistics.read,
            Opcode.SUMMARY_OFFSET: SummaryOffset.read, Opcode.DATA_END: DataEnd.read}


class Damaged(ValueError):
    """A part of an MCAP file that cannot be read; ``offset``: the byte where it starts."""

    def __init__(self, message: str, offset: int):
        super().__init__(message)
        self.offset = offset


class TooLarge(Damaged):
    """A chunk that would decompress to more than the limit (intact, perhaps, but not read)."""


def chunk_limit(value: int | None = None) -> int:
    """The decompressed chunk bytes a reader may hold: ``value``, else the environment variable
    ``IMITATION_ROS_MAX_CHUNK_BYTES``, else :data:`~imitation_ros.bags.format.MAX_CHUNK_BYTES`."""
    if value is None:
        text = os.environ.get(MAX_CHUNK_BYTES_VARIABLE, "")
        try:
            value = int(text) if text else MAX_CHUNK_BYTES
        except ValueError:
            value = 0
        if value < 1:
            raise UserError(f"{MAX_CHUNK_BYTES_VARIABLE} must be a positive number of bytes, "
                            f"got {text!r}")
    return value


def describe_size(size: int) -> str:
    """A size for people: ``4 GiB``, ``256 MiB``, ``812 bytes``."""
    for unit, scale in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if size >= scale:
            return f"{size / scale:.4g} {unit}"
    return f"{size} bytes"


def _kind(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"opcode {opcode:#04x}"


class _Exact:
    """Reads exactly what is asked from ``data`` or raises: a record's fields must fit in it."""

    def __init__(self, data):
        self.data, self.position = data, 0

    def read(self, size: int) -> bytes:
        if size < 0 or self.position + size > len(self.data):
            raise Damaged("its fields run past its end", 0)
        self.position += size
        return bytes(self.data[self.position - size:self.position])


def parse(opcode: int, body, offset: int):
    """The record of ``opcode`` parsed from exactly ``body`` (read at byte ``offset``); None for
    a message index (nothing here needs one) or a kind MCAP does not define."""
    if opcode == Opcode.MESSAGE:
        return message(body, offset)
    read = _PARSERS.get(opcode)
    if read is None:
        return None
    stream = ReadDataStream(_Exact(body))
    try:
        record = read(stream)
    except (McapError, ValueError, struct.error) as exc:    # UnicodeDecodeError: a ValueError
        raise Damaged(f"the {_kind(opcode)} record at byte {offset} does not parse: {exc}",
                      offset) from None
    if opcode == Opcode.ATTACHMENT and stream.count == len(body):
        (crc,) = struct.unpack_from("<I", body, len(body) - 4)
        if crc and crc != zlib.crc32(body[:-4]):
            raise Damaged(f"the attachment at byte {offset}: crc validation failed", offset)
    return record


def message(body, offset: int) -> Message:
    """A message record from its ``body``."""
    if len(body) < MESSAGE_FIELDS.size:
        raise Damaged(f"the message record at byte {offset} is shorter than its fields", offset)
    channel_id, sequence, log_time, publish_time = MESSAGE_FIELDS.unpack_from(body)
    return Message(channel_id=channel_id, log_time=log_time, publish_time=publish_time,
                   sequence=sequence, data=bytes(body[MESSAGE_FIELDS.size:]))


def chunk_data(chunk: Chunk, limit: int, offset: int):
    """The records ``chunk`` (read at byte ``offset``) holds: decompressed, never to more than
    ``limit`` bytes, and checked against its size and CRC."""
    size = chunk.uncompressed_size
    check_size(size, limit, offset)
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd":
            data = _zstd(chunk.data, size + 1)
        elif chunk.compression == "lz4":
            import lz4.frame  # (optional for the mcap library too: lz4 chunks are rare)
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
        else:
            raise Damaged(f"the chunk at byte {offset} has the unknown compression "
                          f"{chunk.compression[:40]!r}", offset)
    except (zstandard.ZstdError, RuntimeError, ImportError) as exc:
        raise Damaged(f"the chunk at byte {offset} does not decompress: {exc}", offset) from None
    if len(data) != size:
        got = f"more than {size}" if len(data) > size else f"{len(data)}"
        raise Damaged(f"the chunk at byte {offset} decompresses to {got} bytes, not the {size} "
                      "it states", offset)
    if chunk.uncompressed_crc:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise Damaged(f"the chunk at byte {offset}: crc validation failed (expected "
                          f"{chunk.uncompressed_crc}, calculated {crc})", offset)
    return data


def check_size(size: int, limit: int, offset: int) -> None:
    """TooLarge if the chunk at byte ``offset`` would decompress to more than ``limit``."""
    if size > limit:
        raise TooLarge(f"the chunk at byte {offset} holds {describe_size(size)} decompressed, "
                       f"more than the limit of {describe_size(limit)} (to read it, raise "
                       f"{MAX_CHUNK_BYTES_VARIABLE}, or the replayer's max_chunk_bytes)", offset)


def _zstd(data: bytes, most: int) -> bytearray:
    """At most ``most`` bytes of ``data`` decompressed (every frame of it), whatever sizes its
    frames announce: the one-shot decompressor allocates what a frame header says."""
    out = bytearray(most)
    view, filled = memoryview(out), 0
    reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
    while filled < most:
        count = reader.readinto(view[filled:])
        if not count:
            break
        filled += count
    view.release()
    del out[filled:]
    return out


def walk(data, offset: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, position, length) of each record in a chunk's decompressed ``data`` (the chunk
    read at byte ``offset``), each checked to lie within it and to be a kind a chunk holds."""
    position, end = 0, len(data)
    while position < end:
        if position + PREFIX.size > end:
            raise Damaged(f"the chunk at byte {offset} ends in the middle of a record", offset)
        opcode, length = PREFIX.unpack_from(data, position)
        if opcode not in CHUNK_CONTENT:
            raise Damaged(f"the chunk at byte {offset} holds a record of {_kind(opcode)}, which "
                          "no chunk holds", offset)
        if length > end - position - PREFIX.size:
            raise Damaged(f"a {_kind(opcode)} record in the chunk at byte {offset} claims "
                          f"{length} bytes, more than the {end - position - PREFIX.size} left "
                          "in the chunk", offset)
        yield opcode, position, length
        position += PREFIX.size + length


def chunk_records(data, offset: int) -> Iterator[Schema | Channel | Message]:
    """The schemas, channels and messages in a chunk's decompressed ``data``, in order."""
    view = memoryview(data)
    for opcode, position, length in walk(view, offset):
        yield parse(opcode, view[position + PREFIX.size:position + PREFIX.size + length], offset)


class McapFile:
    """One MCAP file open for reading (a context manager), its records read at byte offsets and
    checked as this module says; ``max_chunk_bytes`` bounds what a chunk may decompress to."""

    def __init__(self, path: Path | str, max_chunk_bytes: int):
        self.path = Path(path)
        self.limit = max_chunk_bytes
        self._stream = open(self.path, "rb")
        self.size = os.fstat(self._stream.fileno()).st_size

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> "McapFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def read(self, offset: int, size: int) -> bytes:
        """Exactly ``size`` bytes at ``offset``, which the caller found to be in the file."""
        self._stream.seek(offset)
        data = self._stream.read(size)
        if len(data) != size:       # the file got shorter while it was being read
            raise Damaged(f"the file ends at byte {offset + len(data)}", offset)
        return data

    def record(self, offset: int, end: int | None = None) -> tuple[int, bytes]:
        """The opcode and body of the record at ``offset``, which must end by byte ``end``
        (default: the end of the file)."""
        end = self.size if end is None else end
        if offset + PREFIX.size > end:
            raise Damaged(f"the record at byte {offset} is cut off at byte {end}", offset)
        opcode, length = PREFIX.unpack(self.read(offset, PREFIX.size))
        if opcode == 0:
            raise Damaged(f"byte {offset} starts no record (opcode 0: zeroed or overwritten)",
                          offset)
        if length > end - offset - PREFIX.size:
            left = "in the file" if end == self.size else f"before byte {end}"
            raise Damaged(f"the {_kind(opcode)} record at byte {offset} claims {length} bytes, "
                          f"more than the {max(end - offset - PREFIX.size, 0)} left {left}",
                          offset)
        return opcode, self.read(offset + PREFIX.size, length)

    def parsed(self, offset: int, end: int | None = None):
        """(opcode, record) at ``offset`` (see :meth:`record` and :func:`parse`)."""
        opcode, body = self.record(offset, end)
        return opcode, parse(opcode, body, offset)

    def header(self) -> tuple[Header, int]:
        """The header and the byte after it, where the data section starts."""
        if self.size < len(MAGIC) or self.read(0, len(MAGIC)) != MAGIC:
            raise Damaged("it does not start with the MCAP magic", 0)
        opcode, body = self.record(len(MAGIC))
        if opcode != Opcode.HEADER:
            raise Damaged(f"it starts with a {_kind(opcode)} record, not a header", len(MAGIC))
        return parse(opcode, body, len(MAGIC)), len(MAGIC) + PREFIX.size + len(body)

    def footer(self) -> tuple[int, Footer]:
        """The footer and the byte where it starts."""
        start = self.size - len(MAGIC) - FOOTER_SIZE
        if start < len(MAGIC) or self.read(self.size - len(MAGIC), len(MAGIC)) != MAGIC:
            raise Damaged("it does not end with the MCAP magic (a recording that was not "
                          "closed? imitation-ros bag repair rebuilds it)", max(start, 0))
        opcode, record = self.parsed(start, self.size - len(MAGIC))
        if opcode != Opcode.FOOTER:
            raise Damaged(f"byte {start} holds a {_kind(opcode)} record, not the footer", start)
        return start, record

    def summary(self) -> Summary | None:
        """The summary section (None if the file has none), its CRC checked and every offset it
        gives checked to lie in the data section before it."""
        end, footer = self.footer()
        start = footer.summary_start
        if start == 0:
            return None
        if not len(MAGIC) < start <= end:
            raise Damaged(f"the footer puts the summary at byte {start}, outside the file",
                          end)
        if footer.summary_crc:
            crc = zlib.crc32(self.read(end, PREFIX.size + 16), zlib.crc32(self.read(
                start, end - start)))
            if crc != footer.summary_crc:
                raise Damaged("the summary section: crc validation failed", start)
        summary = Summary()
        offset = start
        while offset < end:
            opcode, body = self.record(offset, end)
            record = parse(opcode, body, offset)
            if isinstance(record, Schema):
                summary.schemas[record.id] = record
            elif isinstance(record, Channel):
                summary.channels[record.id] = record
            elif isinstance(record, Statistics):
                summary.statistics = record
            elif isinstance(record, ChunkIndex):
                self._check_span(record.chunk_start_offset, record.chunk_length, start, "chunk")
                summary.chunk_indexes.append(record)
            elif isinstance(record, MetadataIndex):
                self._check_span(record.offset, record.length, start, "metadata record")
                summary.metadata_indexes.append(record)
            offset += PREFIX.size + len(body)
        for channel in summary.channels.values():
            if channel.schema_id and channel.schema_id not in summary.schemas:
                raise Damaged(f"channel {channel.id} ({channel.topic[:80]}) names schema "
                              f"{channel.schema_id}, which the file does not have", start)
        return summary

    @staticmethod
    def _check_span(offset: int, length: int, summary_start: int, what: str) -> None:
        if not (len(MAGIC) <= offset and offset + length <= summary_start):
            raise Damaged(f"the summary puts a {what} at bytes {offset} to {offset + length}, "
                          f"outside the data section (bytes {len(MAGIC)} to {summary_start})",
                          summary_start)

    def chunk(self, index: ChunkIndex):
        """The decompressed records of the chunk ``index`` points at (see :func:`chunk_data`)."""
        offset = index.chunk_start_offset
        check_size(index.uncompressed_size, self.limit, offset)    # before reading anything
        opcode, record = self.parsed(offset, offset + index.chunk_length)
        if opcode != Opcode.CHUNK:
            raise Damaged(f"the chunk index points at byte {offset}, which holds a "
                          f"{_kind(opcode)} record", offset)
        if record.uncompressed_size != index.uncompressed_size:
            raise Damaged(f"the chunk at byte {offset} states {record.uncompressed_size} bytes "
                          f"decompressed, its index {index.uncompressed_size}", offset)
        return chunk_data(record, self.limit, offset)

    def metadata(self, index: MetadataIndex) -> Metadata:
        opcode, record = self.parsed(index.offset, index.offset + index.length)
        if opcode != Opcode.METADATA:
            raise Damaged(f"the metadata index points at byte {index.offset}, which holds a "
                          f"{_kind(opcode)} record", index.offset)
        return record

    def find_chunk(self, start: int) -> int | None:
        """The offset of the first intact chunk at or after byte ``start`` (its fields
        consistent, its data decompressing to its stated size, CRC and records), or None:
        where reading resumes after damage."""
        position = start
        while position < self.size:
            self._stream.seek(position)
            block = self._stream.read(1 << 20)
            if not block:
                break
            found = block.find(_CHUNK_OPCODE)
            while found >= 0:
                if self._is_chunk(position + found):
                    return position + found
                found = block.find(_CHUNK_OPCODE, found + 1)
            position += len(block)
        return None

    def _is_chunk(self, offset: int) -> bool:
        # cheap checks first, before anything is read or decompressed: damage rarely has a
        # chunk's fields
        self._stream.seek(offset)
        head = self._stream.read(PREFIX.size + CHUNK_FIELDS.size)
        if len(head) < PREFIX.size + CHUNK_FIELDS.size:
            return False
        _, length = PREFIX.unpack_from(head)
        start, end, size, _, name_length = CHUNK_FIELDS.unpack_from(head, PREFIX.size)
        if not (start <= end and size <= self.limit and name_length <= 4 and
                CHUNK_FIELDS.size + name_length + 8 <= length <= self.size - offset - 9):
            return False
        try:
            _, chunk = self.parsed(offset)
            if chunk.compression not in COMPRESSIONS:
                return False
            for _ in walk(chunk_data(chunk, self.limit, offset), offset):
                pass
        except Damaged:
            return False
        return True
