"""``imitation-ros bag repair``: rebuild a valid bag from what survives of a killed recording.

A recorder killed with SIGKILL leaves an MCAP file without its summary and footer, possibly cut
in the middle of a record, and no metadata.yaml. The records before the cut are intact: repair
streams them in order and stops at the first truncated or corrupt record (a chunk is kept whole
or not at all, its CRC checked). It keeps the header's profile, the schemas, the channels with
their metadata, the messages, metadata records and attachments, and writes a new chunked,
indexed MCAP with a summary through the bag writer's
:class:`~imitation_ros.bags.writer.BagFileWriter`, and for a rosbag2 directory also
metadata.yaml (:mod:`imitation_ros.bags.format`), both from the repaired content.

The input is never changed unless ``--in-place`` is given; then each file is replaced
atomically (written beside it, then renamed over it).
"""

from __future__ import annotations

import itertools
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType

from imitation_ros import __version__
from imitation_ros.bags.format import (
    DEFAULT_CHUNK_SIZE,
    METADATA_FILE,
    ROSBAG2_RECORD,
    FileSummary,
    bagfile_information,
    metadata_yaml,
)
from imitation_ros.bags.reader import BagError, bag_metadata, mcap_files
from imitation_ros.bags.writer import BagFileWriter
from imitation_ros.errors import UserError

#: The chunk compressions MCAP names; the repaired file keeps the input's (zstd if unknown).
_COMPRESSIONS = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
#: What damaged data makes the mcap library (or its decompressors) raise.
_DAMAGE = (McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError)


@dataclass
class FileReport:
    """What survived of one MCAP file; ``content`` counts what the repaired file holds."""

    source: Path
    content: FileSummary         # named as the file is in the repaired bag
    bytes_total: int
    bytes_intact: int = 0        # every record up to this offset was read and kept
    complete: bool = False       # the footer was reached: nothing was lost
    stopped_by: str = ""         # why reading stopped early
    dropped: int = 0             # messages whose channel record did not survive

    @property
    def name(self) -> str:
        return self.content.path

    @property
    def messages(self) -> int:
        return self.content.message_count

    def summary(self) -> str:
        kept = f"{self.name}: {self.messages} messages kept"
        if self.complete:
            return f"{kept} (the file was complete)"
        dropped = f", {self.dropped} messages without a channel dropped" if self.dropped else ""
        if self.bytes_intact == self.bytes_total:
            return f"{kept}; the file ends without its summary (not closed){dropped}"
        lost = f"{self.bytes_total - self.bytes_intact} of {self.bytes_total} bytes unreadable"
        return f"{kept}; {lost} after byte {self.bytes_intact} ({self.stopped_by}){dropped}"


class _ExactReads:
    """A file that raises on a short read: the mcap reader takes a short read for data, so a
    record cut by truncation would otherwise come back silently shortened."""

    def __init__(self, stream):
        self.stream, self.position = stream, 0

    def read(self, size: int) -> bytes:
        data = self.stream.read(size)
        if len(data) < size:
            raise EndOfFile(f"truncated at byte {self.position + len(data)}")
        self.position += size
        return data


class _Rewriter:
    """Copies records into a new bag file, renumbering schemas and channels as it registers
    them."""

    def __init__(self, file: BagFileWriter, report: FileReport):
        self.file, self.report = file, report
        self.schemas: dict[int, Schema] = {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}

    def copy(self, record) -> None:
        if isinstance(record, Schema) and record.id not in self.schema_ids:
            self.schema_ids[record.id] = self.file.add_schema(record.name, record.encoding,
                                                              record.data)
            self.schemas[record.id] = record
        elif isinstance(record, Channel) and record.id not in self.channel_ids and \
                (record.schema_id == 0 or record.schema_id in self.schema_ids):
            schema = self.schemas.get(record.schema_id)
            self.channel_ids[record.id] = self.file.add_channel(
                record.topic, self.schema_ids.get(record.schema_id, 0),
                schema.name if schema else "", record.message_encoding, dict(record.metadata))
        elif isinstance(record, Message):
            if record.channel_id not in self.channel_ids:
                self.report.dropped += 1
                return
            self.file.write(self.channel_ids[record.channel_id], record.data, record.log_time,
                            record.publish_time, record.sequence)
        elif isinstance(record, Metadata) and record.name != ROSBAG2_RECORD:
            # (the rosbag2 record is rewritten from the repaired content at the end)
            self.file.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            self.file.add_attachment(record.create_time, record.log_time, record.name,
                                     record.media_type, record.data)


def repair_file(source: Path, target: Path, name: str | None = None,
                custom_data: dict | None = None) -> FileReport:
    """Write to ``target`` a valid MCAP holding every record of ``source`` that survived;
    ``custom_data`` goes into its rosbag2 record."""
    bytes_total = source.stat().st_size
    with open(source, "rb") as raw:
        stream = _ExactReads(raw)
        records = StreamReader(stream, emit_chunks=True, validate_crcs=True,
                               record_size_limit=bytes_total).records
        try:
            header = next(records)
        except (StopIteration, *_DAMAGE) as exc:
            raise UserError(f"{source}: not an MCAP file, or its header did not survive "
                            f"({exc or 'the file is empty'})") from None
        if not isinstance(header, Header):
            raise UserError(f"{source}: not an MCAP file (it does not start with a header)")
        report = FileReport(source, FileSummary(name or target.name), bytes_total)
        intact = _intact_records(records, report, stream)
        first = list(itertools.islice(intact, 1))
        compression = first[0].compression if first and isinstance(first[0], Chunk) else ""
        with open(target, "wb") as out:
            file = BagFileWriter(
                out, report.content, DEFAULT_CHUNK_SIZE,
                _COMPRESSIONS.get(compression, CompressionType.ZSTD), profile=header.profile,
                library=f"imitation_ros {__version__} bag repair of: {header.library}")
            rewriter = _Rewriter(file, report)
            for record in itertools.chain(first, intact):
                rewriter.copy(record)
            file.finish(custom_data)
            out.flush()
            os.fsync(out.fileno())
    return report


def _intact_records(records, report: FileReport, stream: _ExactReads):
    """The records up to the first damaged one (each chunk, then what it holds)."""
    while True:
        try:
            record = next(records)
            inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else []
        except StopIteration:
            report.complete, report.bytes_intact = True, stream.position
            return
        except _DAMAGE as exc:
            report.stopped_by = str(exc) or type(exc).__name__
            return
        report.bytes_intact = stream.position
        yield record
        yield from inner


def _custom_data(bag: Path) -> dict:
    """custom_data of the input's metadata.yaml, if it has a readable one."""
    try:
        info = bag_metadata(bag) or {}
        return dict(info.get("custom_data") or {})
    except (BagError, TypeError, ValueError, AttributeError):
        return {}


# -- whole bags ---------------------------------------------------------------------------------
def default_output(bag: Path) -> Path:
    if bag.is_dir():
        return bag.with_name(f"{bag.name}.repaired")
    return bag.with_name(f"{bag.stem}.repaired{bag.suffix or '.mcap'}")


def repair(source: str | Path, target: str | Path | None = None,
           in_place: bool = False) -> list[FileReport]:
    """Repair a bag directory or a bare MCAP file into ``target`` (a new path), or in place."""
    source = Path(source)
    if not source.exists():
        raise UserError(f"{source}: no such bag")
    if in_place and target is not None:
        raise UserError("give either --out or --in-place, not both")
    target = source if in_place else Path(target) if target else default_output(source)
    if not in_place and target.exists():
        raise UserError(f"{target} already exists; repair never overwrites (choose --out)")
    if source.is_dir():
        return _repair_directory(source, target, in_place)
    return [_replace_atomically(target, lambda tmp: repair_file(source, tmp, target.name))]


def _repair_directory(source: Path, target: Path, in_place: bool) -> list[FileReport]:
    files = mcap_files(source)
    if not files:
        raise UserError(f"{source}: a bag directory without .mcap files")
    if in_place:
        return _write_bag(source, files, source)
    # build the whole bag beside the target, then rename it into place
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        reports = _write_bag(source, files, staging)
        os.rename(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return reports


def _write_bag(source: Path, files: list[Path], directory: Path) -> list[FileReport]:
    # repair every file before replacing any, so that a bad file leaves an in-place bag as it was
    temporaries: list[Path] = []
    reports: list[FileReport] = []
    custom_data = _custom_data(source)
    try:
        for file in files:
            handle, name = tempfile.mkstemp(prefix=f".{file.name}.", suffix=".tmp", dir=directory)
            os.close(handle)
            temporaries.append(Path(name))
            reports.append(repair_file(file, temporaries[-1], file.name, custom_data))
        metadata = directory / f".{METADATA_FILE}.tmp"
        temporaries.append(metadata)
        info = bagfile_information([report.content for report in reports], custom_data)
        metadata.write_text(metadata_yaml(info), encoding="utf-8")
    except BaseException:
        for temporary in temporaries:
            temporary.unlink(missing_ok=True)
        raise
    for temporary, report in zip(temporaries, reports):
        os.replace(temporary, directory / report.name)
    os.replace(metadata, directory / METADATA_FILE)
    return reports


def _replace_atomically(target: Path, write) -> FileReport:
    handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(handle)
    try:
        report = write(Path(name))
        os.replace(name, target)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise
    return report
