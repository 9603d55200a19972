"""``imitation-ros bag repair``: rebuild a valid bag from what survives of a killed recording
or a damaged file.

A recorder killed with SIGKILL leaves an MCAP file without its summary and footer, possibly cut
in the middle of a record, and no metadata.yaml. Repair reads the records in order through
:mod:`imitation_ros.bags.mcapfile` (every length checked against the file, every chunk
decompressed only up to its stated size and the chunk limit, its CRC checked): a chunk is kept
whole or not at all. Where a record cannot be read (cut off, corrupt, or a chunk larger than the
limit), reading resumes at the next intact chunk after it, so damage in the middle of a file
costs only what it hit; every unreadable byte range is reported, with the reason. Messages whose
channel record was lost are dropped (and counted), unless the file's summary survived to name
it.

It keeps the header's profile, the schemas, the channels with their metadata, the messages,
metadata records and attachments, and writes a new chunked, indexed MCAP with a summary through
the bag writer's :class:`~imitation_ros.bags.writer.BagFileWriter`, and for a rosbag2 directory
also metadata.yaml (:mod:`imitation_ros.bags.format`), both from the repaired content. It exits
0 whenever it wrote a valid bag, however little of the input survived (the report says how
much, and what was lost).

The input is never changed unless ``--in-place`` is given; then each file is replaced
atomically (written beside it, then renamed over it).
"""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.summary import Summary
from mcap.writer import CompressionType

from imitation_ros import __version__
from imitation_ros.bags.format import (
    DEFAULT_CHUNK_SIZE,
    METADATA_FILE,
    METADATA_RECORD,
    ROSBAG2_RECORD,
    RUN_CONFIG_KEY,
    FileSummary,
    bagfile_information,
    metadata_yaml,
    run_custom_data,
)
from imitation_ros.bags.mcapfile import (
    PREFIX,
    Damaged,
    McapFile,
    chunk_data,
    chunk_limit,
    chunk_records,
    parse,
)
from imitation_ros.bags.reader import BagError, bag_metadata, mcap_files, string_pairs
from imitation_ros.bags.writer import BagFileWriter
from imitation_ros.errors import UserError

#: The chunk compressions MCAP names; the repaired file keeps the input's (zstd if unknown).
_COMPRESSIONS = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
#: How many unreadable byte ranges a report names one by one.
_SHOWN_RANGES = 3


@dataclass
class FileReport:
    """What survived of one MCAP file; ``content`` counts what the repaired file holds."""

    source: Path
    content: FileSummary         # named as the file is in the repaired bag
    bytes_total: int
    #: (first byte, byte where reading resumed or the file ended, why): what could not be read
    unreadable: list[tuple[int, int, str]] = field(default_factory=list)
    complete: bool = False       # the file was closed: its summary and footer are intact
    dropped: int = 0             # messages whose channel record did not survive
    #: the repaired file's custom_data: the input metadata.yaml's, or without one the run's
    #: settings if their record survived
    custom_data: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.content.path

    @property
    def messages(self) -> int:
        return self.content.message_count

    @property
    def bytes_intact(self) -> int:
        """Every record before this offset was read and kept."""
        return self.unreadable[0][0] if self.unreadable else self.bytes_total

    @property
    def stopped_by(self) -> str:
        """Why the first unreadable range could not be read ("" if none)."""
        return self.unreadable[0][2] if self.unreadable else ""

    def summary(self) -> str:
        kept = f"{self.name}: {self.messages} messages kept"
        if self.complete and not self.unreadable and not self.dropped:
            return f"{kept} (the file was complete)"
        notes = [f"bytes {start} to {end} of {self.bytes_total} unreadable ({why})"
                 for start, end, why in self.unreadable[:_SHOWN_RANGES]]
        if len(self.unreadable) > _SHOWN_RANGES:
            lost = sum(end - start for start, end, _ in self.unreadable[_SHOWN_RANGES:])
            notes.append(f"{len(self.unreadable) - _SHOWN_RANGES} more unreadable ranges "
                         f"({lost} bytes)")
        if not self.complete:
            notes.append("the file has no readable summary (not closed)")
        if self.dropped:
            notes.append(f"{self.dropped} message{'s' * (self.dropped != 1)} without a channel "
                         "dropped")
        return "; ".join([kept, *notes])


class _Rewriter:
    """Copies records into a new bag file, renumbering schemas and channels as it registers
    them; ``known`` (the input's summary, if it survived) names channels whose own records were
    lost."""

    def __init__(self, file: BagFileWriter, report: FileReport, known: Summary | None):
        self.file, self.report = file, report
        self.known = known or Summary()
        self.schemas: dict[int, Schema] = {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.run_config = ""        # the run's settings, if their record is among the records

    def copy(self, record) -> None:
        if isinstance(record, Schema) and record.id not in self.schema_ids:
            self.schema_ids[record.id] = self.file.add_schema(record.name, record.encoding,
                                                              record.data)
            self.schemas[record.id] = record
        elif isinstance(record, Channel) and record.id not in self.channel_ids:
            if record.schema_id and record.schema_id not in self.schema_ids and \
                    record.schema_id in self.known.schemas:
                self.copy(self.known.schemas[record.schema_id])
            if record.schema_id == 0 or record.schema_id in self.schema_ids:
                schema = self.schemas.get(record.schema_id)
                self.channel_ids[record.id] = self.file.add_channel(
                    record.topic, self.schema_ids.get(record.schema_id, 0),
                    schema.name if schema else "", record.message_encoding,
                    dict(record.metadata))
        elif isinstance(record, Message):
            if record.channel_id not in self.channel_ids and \
                    record.channel_id in self.known.channels:
                self.copy(self.known.channels[record.channel_id])
            if record.channel_id not in self.channel_ids:
                self.report.dropped += 1
                return
            self.file.write(self.channel_ids[record.channel_id], record.data, record.log_time,
                            record.publish_time, record.sequence)
        elif isinstance(record, Metadata) and record.name != ROSBAG2_RECORD:
            # (the rosbag2 record is rewritten from the repaired content at the end)
            self.file.add_metadata(record.name, dict(record.metadata))
            if record.name == METADATA_RECORD:
                self.run_config = record.metadata.get(RUN_CONFIG_KEY, "")
        elif isinstance(record, Attachment):
            self.file.add_attachment(record.create_time, record.log_time, record.name,
                                     record.media_type, record.data)


def repair_file(source: Path, target: Path, name: str | None = None,
                custom_data: dict | None = None) -> FileReport:
    """Write to ``target`` a valid MCAP holding every record of ``source`` that survived;
    ``custom_data`` goes into its rosbag2 record (None: there was no metadata.yaml to take it
    from, as after a SIGKILL; it holds the run's settings, if their record survived). Chunks
    are read up to
    :func:`~imitation_ros.bags.mcapfile.chunk_limit`."""
    try:
        mcap = McapFile(source, chunk_limit())
    except OSError as exc:
        raise UserError(f"{source}: cannot be read: {exc.strerror or exc}") from None
    with mcap:
        try:
            header, data_start = mcap.header()
        except Damaged as exc:
            raise UserError(f"{source}: not an MCAP file, or its header did not survive "
                            f"({exc})") from None
        try:
            known = mcap.summary()
            data_end = mcap.footer()[1].summary_start if known else mcap.size
        except Damaged:         # a killed recording's, or damaged: the records must do
            known, data_end = None, mcap.size
        report = FileReport(source, FileSummary(name or target.name), mcap.size,
                            complete=known is not None)
        intact = _intact_records(mcap, data_start, data_end, report)
        first = list(itertools.islice(intact, 1))
        compression = first[0].compression if first and isinstance(first[0], Chunk) else ""
        with open(target, "wb") as out:
            file = BagFileWriter(
                out, report.content, DEFAULT_CHUNK_SIZE,
                _COMPRESSIONS.get(compression, CompressionType.ZSTD), profile=header.profile,
                library=f"imitation_ros {__version__} bag repair of: {header.library[:200]}")
            rewriter = _Rewriter(file, report, known)
            for record in itertools.chain(first, intact):
                rewriter.copy(record)
            report.custom_data = (string_pairs(run_custom_data(rewriter.run_config))
                                  if custom_data is None else custom_data)
            file.finish(report.custom_data)
            out.flush()
            os.fsync(out.fileno())
    return report


def _intact_records(mcap: McapFile, offset: int, data_end: int, report: FileReport):
    """The records from byte ``offset`` on that can be read (each chunk, then what it holds),
    up to the footer; each unreadable stretch goes into ``report``, and reading resumes at the
    next intact chunk after it (with none, the stretch ends at ``data_end``, where the summary
    starts if it survived)."""
    while offset < mcap.size:
        try:
            opcode, body = mcap.record(offset)
            record = parse(opcode, body, offset)
            if isinstance(record, Chunk):
                data = chunk_data(record, mcap.limit, offset)
                for _ in chunk_records(data, offset):      # the whole chunk, or none of it
                    pass
        except Damaged as exc:
            resume = mcap.find_chunk(offset + 1)
            if resume is None:
                end = data_end if offset < data_end else mcap.size
                report.unreadable.append((offset, end, str(exc)))
                return
            report.unreadable.append((offset, resume, str(exc)))
            offset = resume
            continue
        if isinstance(record, Footer):
            return
        if record is not None:
            yield record
        if isinstance(record, Chunk):
            yield from chunk_records(data, offset)
        offset += PREFIX.size + len(body)


def _custom_data(bag: Path) -> dict | None:
    """The custom_data of the input's metadata.yaml; None without a readable one."""
    try:
        info = bag_metadata(bag)
    except BagError:
        return None
    return None if info is None else string_pairs(info.get("custom_data"))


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
    if not source.is_file():        # (a FIFO would block the read, a device never end)
        raise UserError(f"{source}: not a bag directory or a file")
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
        if custom_data is None:
            custom_data = {}
            for report in reports:
                custom_data.update(report.custom_data)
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
