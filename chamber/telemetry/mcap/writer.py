"""Writing a run to MCAP files: ``McapSink``, the telemetry bus's log sink.

Files. ``<directory>/<id>-<UTC run start, yyyymmddTHHMMSSZ>-<seq>.mcap``, seq = 1, 2, …
within a run. A file is rotated (closed with its summary, the next one started) before the
tick that finds it at ``rotate_mb`` MiB or more, or ``rotate_after_s`` seconds of plant
time past its first tick. Every file stands alone: header, schemas, channels, the config
(a metadata record and a /config message), then the data, then the summary and footer
(what each holds: chamber.telemetry.mcap.codec).

Every message is a chunk of its own followed by its message index, because rerun reads
messages only through the summary's chunk index and, for a file without a footer, only
the chunks that have a message index (docs/architecture.md §7). The summary is kept in
memory as it will be written, the chunk indexes as serialized records.

Durability. Each item is composed in memory and handed to the kernel in one write(2) on
an unbuffered file: a SIGKILL loses only the item being written, and what reached the
kernel survives the process. A power cut or a kernel crash can still lose the last
seconds, or leave the tail as zeros, which the reader stops at. ``fsync=True`` closes that
gap with a disk flush per item, paid on the bus thread, never the loop's; it is off by
default because a sync every tick wears flash storage and power loss is the rarer hazard.
Turn it on for a chamber whose supply is not to be trusted.

Errors. A write that fails (ENOSPC, EIO …) is counted (``errors``, ``last_error``) and
raised to the bus, which counts it too and carries on. The file it happened in is
abandoned without a summary (``chamber log recover`` rebuilds it), or deleted when it
held no tick or event yet; the next item starts a new file, so logging resumes by itself
once the disk has room again. ``fault`` names the failure until then (the telemetry bus
reports it to chamber.runtime.health: a warning, and a line when it clears).
"""

from __future__ import annotations

import datetime as dt
import errno
import math
import os
import struct
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from chamber.common.units import SECONDS_PER_UNIT
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.mcap.codec import (
    CHANNELS,
    CONFIG_METADATA,
    LIBRARY,
    MAGIC,
    RUN_METADATA,
    config_record,
    dumps,
    encode_event,
    encode_tick,
    event_fields,
    run_metadata,
)

MIB = 1024 * 1024

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_CHUNK = struct.Struct("<BQQQQIIQ")  # opcode, length, start, end, size, crc, "", records
_MESSAGE_INDEX = struct.Struct("<BQHIQQ")  # opcode, length, channel, 16, (log_time, 0)
# opcode, length, start, end, chunk offset, chunk length, 10, (channel, index offset),
# index length, "", compressed size, uncompressed size
_CHUNK_INDEX = struct.Struct("<BQQQQQIHQQIQQ")


class _Writer:
    """One MCAP file: every message a chunk of its own, written out at once.

    Records are composed in ``pending`` and go to the file in one write at ``commit()``.
    The summary (schemas, channels, statistics, chunk and metadata indexes) is kept as it
    will be written, the chunk indexes as serialized records.
    """

    def __init__(self, fh: BinaryIO, *, fsync: bool = False) -> None:
        self.fh = fh
        self.fsync = fsync
        self.size = 0  # bytes committed
        self.pending = bytearray()
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        self.chunk_indexes = bytearray()
        self.metadata_indexes: list[MetadataIndex] = []
        self.channel_counts: dict[int, int] = {}
        self.messages = 0
        self.start_time = 0
        self.end_time = 0
        self.summary_bytes = 400  # statistics, data end, offsets, footer, magic: about

    def _record(self, record: McapRecord) -> bytes:
        b = RecordBuilder()
        record.write(b)
        return bytes(b.end())

    def start(self, profile: str = "", library: str = LIBRARY) -> None:
        self.pending += MAGIC + self._record(Header(profile=profile, library=library))

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self.schemas) + 1, name=name, encoding=encoding, data=data)
        self.schemas.append(schema)
        rec = self._record(schema)
        self.pending += rec
        self.summary_bytes += len(rec)
        return schema.id

    def channel(
        self, topic: str, encoding: str, schema_id: int, metadata: Mapping[str, str]
    ) -> int:
        channel = Channel(
            id=len(self.channels) + 1,
            topic=topic,
            message_encoding=encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self.channels.append(channel)
        rec = self._record(channel)
        self.pending += rec
        self.summary_bytes += len(rec)
        return channel.id

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        rec = self._record(Metadata(name=name, metadata=dict(data)))
        offset = self.size + len(self.pending)
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=len(rec), name=name))
        self.pending += rec
        self.summary_bytes += 30 + len(name)

    def message(
        self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0
    ) -> None:
        msg = (
            _MESSAGE.pack(
                Opcode.MESSAGE,
                22 + len(data),
                channel_id,
                sequence & 0xFFFFFFFF,
                log_time,
                publish_time,
            )
            + data
        )
        n = len(msg)
        chunk_start = self.size + len(self.pending)
        chunk = (
            _CHUNK.pack(Opcode.CHUNK, 40 + n, log_time, log_time, n, zlib.crc32(msg), 0, n) + msg
        )
        index_start = chunk_start + len(chunk)
        index = _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 22, channel_id, 16, log_time, 0)
        self.pending += chunk
        self.pending += index
        self.chunk_indexes += _CHUNK_INDEX.pack(
            Opcode.CHUNK_INDEX,
            74,
            log_time,
            log_time,
            chunk_start,
            len(chunk),
            10,
            channel_id,
            index_start,
            len(index),
            0,
            n,
            n,
        )
        if self.messages == 0:
            self.start_time = self.end_time = log_time
        else:
            self.start_time = min(self.start_time, log_time)
            self.end_time = max(self.end_time, log_time)
        self.messages += 1
        self.channel_counts[channel_id] = self.channel_counts.get(channel_id, 0) + 1

    @property
    def projected_size(self) -> int:
        """The file's size once finished: what is committed plus its summary."""
        return self.size + len(self.chunk_indexes) + self.summary_bytes

    def commit(self) -> None:
        """Hand what is pending to the kernel (and to the disk, with fsync)."""
        if not self.pending:
            return
        view = memoryview(self.pending)
        while view:
            n = self.fh.write(view)
            if not n:
                raise OSError(errno.EIO, "the file accepted no bytes")
            view = view[n:]
        self.fh.flush()
        if self.fsync:
            os.fsync(self.fh.fileno())
        self.size += len(self.pending)
        self.pending = bytearray()

    def finish(self) -> None:
        """The data end, the summary and the footer; the file is complete after this."""
        self.pending += self._record(DataEnd(data_section_crc=0))
        summary_start = self.size + len(self.pending)
        summary = bytearray()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, body: bytes) -> None:
            if body:
                offsets.append(SummaryOffset(opcode, summary_start + len(summary), len(body)))
                summary.extend(body)

        group(Opcode.SCHEMA, b"".join(self._record(s) for s in self.schemas))
        group(Opcode.CHANNEL, b"".join(self._record(c) for c in self.channels))
        stats = Statistics(
            message_count=self.messages,
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=0,
            metadata_count=len(self.metadata_indexes),
            chunk_count=self.messages,
            message_start_time=self.start_time,
            message_end_time=self.end_time,
            channel_message_counts=dict(self.channel_counts),
        )
        group(Opcode.STATISTICS, self._record(stats))
        group(Opcode.CHUNK_INDEX, bytes(self.chunk_indexes))
        group(Opcode.METADATA_INDEX, b"".join(self._record(m) for m in self.metadata_indexes))
        summary_offset_start = summary_start + len(summary)
        for offset in offsets:
            summary.extend(self._record(offset))
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self.pending += summary
        self.pending += self._record(Footer(summary_start, summary_offset_start, crc))
        self.pending += MAGIC
        self.commit()


def _raw_open(path: Path) -> BinaryIO:
    # Unbuffered: every commit is one write(2), nothing waits in a user-space buffer.
    return open(path, "xb", buffering=0)


def file_name(chamber_id: str, start: dt.datetime, seq: int) -> str:
    return f"{chamber_id}-{start.astimezone(dt.UTC):%Y%m%dT%H%M%SZ}-{seq}.mcap"


@dataclass
class _File:
    path: Path
    fh: BinaryIO
    writer: _Writer
    telemetry: int
    events: int
    config: int
    t0_s: float | None = None  # plant time of the file's first tick
    items: int = 0  # ticks and events logged


class McapSink:
    """The Sink that logs a run to MCAP files (see the module docstring).

    ``chamber_id`` names the files; the records carry ``meta.chamber_id`` as the live
    payloads do (the service passes the same id for both).
    ``rotate_mb`` and ``rotate_after_s`` (plant seconds; None: never) bound each file;
    ``config_payload`` is records.config()'s payload (or the body it wraps), written at
    the head of every file. ``fsync`` syncs every item to the disk; ``open_file`` and
    ``now_ns`` are for tests (a file that fails, a fixed clock).
    """

    name = "mcap"

    def __init__(
        self,
        directory: str | os.PathLike[str],
        chamber_id: str,
        meta: records.Meta,
        *,
        rotate_mb: float = 64.0,
        rotate_after_s: float | None = None,
        config_payload: Mapping[str, Any] | None = None,
        fsync: bool = False,
        open_file: Callable[[Path], BinaryIO] = _raw_open,
        now_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        if not rotate_mb > 0:
            raise ValueError("rotate_mb must be > 0")
        if rotate_after_s is not None and not rotate_after_s > 0:
            raise ValueError("rotate_after_s must be > 0 or None")
        self.directory = Path(directory)
        self.chamber_id = chamber_id
        self.meta = meta
        self.rotate_bytes = int(rotate_mb * MIB)
        self.rotate_after_s = rotate_after_s
        self.fsync = fsync
        self.seconds_per_unit = float(
            meta.extra.get("seconds_per_unit", SECONDS_PER_UNIT.get(meta.time_unit, 1.0))
        )
        self._config = config_record(meta, config_payload) if config_payload is not None else None
        self._open_file = open_file
        self._now_ns = now_ns
        self.start: dt.datetime | None = None  # the run's start, named in every file
        self.seq = 0
        self.files: list[Path] = []  # every file started, in order
        self.abandoned: list[Path] = []  # files left without a summary after an error
        self.errors = 0
        self.last_error: str | None = None
        self._fault: str | None = None  # the last failure, until bytes reach a file again
        self._file: _File | None = None
        self._t_s = 0.0  # the latest plant time seen, seconds
        self._event_seq = 0
        self._closed = False

    @property
    def path(self) -> Path | None:
        """The file being written, if any."""
        return None if self._file is None else self._file.path

    @property
    def fault(self) -> str | None:
        """The last write's failure, until a later item reaches a file again (for the
        telemetry bus: an item that writes nothing, a status snapshot, proves nothing)."""
        return self._fault

    # ---------------------------------------------------------------- Sink

    def open(self) -> None:
        self._closed = False
        if self.start is None:
            self.start = dt.datetime.fromtimestamp(self._now_ns() / 1e9, dt.UTC)
        self._guarded(self._ensure_file)

    def write(self, item: Item) -> None:
        if self._closed:
            raise RuntimeError("the MCAP sink is closed")
        self._guarded(lambda: self._write(item))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._file is not None:
            self._guarded(self._finish)

    # ---------------------------------------------------------------- internals

    def _guarded(self, action: Callable[[], object]) -> None:
        before = self._file
        size = None if before is None else before.writer.size
        try:
            action()
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._fault = " ".join(str(exc).split()) or type(exc).__name__
            self._abandon()
            raise
        after = self._file
        if self._fault is not None and after is not None:
            if after is not before or after.writer.size != size:
                self._fault = None  # bytes reached a file: the disk takes them again

    def _write(self, item: Item) -> None:
        if item.kind == "tick" and item.tick is not None:
            self._tick(item)
        elif item.kind == "event":
            self._event(item.data)
        elif item.kind == "config":
            self._config = config_record(self.meta, item.data)
            f = self._ensure_file()
            self._log_config(f, self._now_ns())
            f.writer.commit()
        # Status snapshots are not logged: their mode and alarms are in every tick, and
        # the events record each change.

    def _tick(self, item: Item) -> None:
        tick = item.tick
        assert tick is not None
        t_s = tick.t * self.seconds_per_unit
        f = self._file
        if f is not None and self._due(f, t_s):
            self._finish()
        f = self._ensure_file()
        wall = item.data.get("wall_time")
        wall_ns = round(float(wall) * 1e9) if wall is not None else self._now_ns()
        payload = records.telemetry(tick, self.meta, wall_time=wall_ns / 1e9)
        self._t_s = t_s
        f.writer.message(f.telemetry, wall_ns, self._publish_ns(t_s), encode_tick(payload), tick.k)
        f.writer.commit()
        if f.t0_s is None:
            f.t0_s = t_s
        f.items += 1

    def _due(self, f: _File, t_s: float) -> bool:
        if f.writer.projected_size >= self.rotate_bytes:
            return True
        # Plant times are k·Ts: a boundary that lands a rounding error short still counts.
        return (
            self.rotate_after_s is not None
            and f.t0_s is not None
            and t_s - f.t0_s >= self.rotate_after_s - 1e-6
        )

    def _event(self, data: Mapping[str, Any]) -> None:
        kind, body, wall = event_fields(data)
        wall_ns = round(float(wall) * 1e9) if wall is not None else self._now_ns()
        t = body.get("t") if isinstance(body, Mapping) else None
        t_s = float(t) * self.seconds_per_unit if isinstance(t, int | float) else self._t_s
        f = self._ensure_file()
        self._event_seq += 1
        f.writer.message(
            f.events,
            wall_ns,
            self._publish_ns(t_s),
            encode_event(kind, body, wall_ns),
            self._event_seq,
        )
        f.writer.commit()
        f.items += 1

    def _publish_ns(self, t_s: float) -> int:
        return round(t_s * 1e9) if math.isfinite(t_s) and t_s > 0 else 0

    def _ensure_file(self) -> _File:
        if self._file is not None:
            return self._file
        if self.start is None:
            self.start = dt.datetime.fromtimestamp(self._now_ns() / 1e9, dt.UTC)
        self.directory.mkdir(parents=True, exist_ok=True)
        path, fh = self._open_next(self.start)
        try:
            f = self._start_file(path, fh)
        except BaseException:
            _close_quietly(fh)
            _unlink_quietly(path)
            self.seq -= 1  # nothing of it is left: the next file takes its number
            raise
        self._file = f
        self.files.append(path)
        return f

    def _open_next(self, start: dt.datetime) -> tuple[Path, BinaryIO]:
        """The run's next file number that is free, opened."""
        while True:
            self.seq += 1
            path = self.directory / file_name(self.chamber_id, start, self.seq)
            try:
                return path, self._open_file(path)
            except FileExistsError:
                continue
            except BaseException:
                self.seq -= 1
                raise

    def _start_file(self, path: Path, fh: BinaryIO) -> _File:
        """Header, schemas, channels, the run's metadata and the config, committed."""
        run = run_metadata(self.meta, self.start, self.seq, self.seconds_per_unit)
        w = _Writer(fh, fsync=self.fsync)
        w.start()
        schemas = [w.schema(c.schema_name, c.schema_encoding, c.schema_data) for c in CHANNELS]
        telemetry, events, config = (
            w.channel(c.topic, c.message_encoding, sid, {k: run[k] for k in c.metadata_keys})
            for c, sid in zip(CHANNELS, schemas, strict=True)
        )
        w.metadata(RUN_METADATA, run)
        f = _File(path, fh, w, telemetry, events, config)
        if self._config is not None:
            w.metadata(CONFIG_METADATA, {"json": dumps(self._config)})
            self._log_config(f, self._now_ns())
        w.commit()
        return f

    def _log_config(self, f: _File, wall_ns: int) -> None:
        assert self._config is not None
        data = dumps(self._config).encode()
        f.writer.message(f.config, wall_ns, self._publish_ns(self._t_s), data)

    def _finish(self) -> None:
        f = self._file
        assert f is not None
        f.writer.finish()
        self._file = None
        f.fh.close()

    def _abandon(self) -> None:
        """After a failed write: drop the file (kept for recovery if it logged anything)."""
        f, self._file = self._file, None
        if f is None:
            return
        _close_quietly(f.fh)
        if f.items == 0:  # only a header: nothing to recover, and its number is free
            _unlink_quietly(f.path)
            self.files.remove(f.path)
            self.seq -= 1
        else:
            self.abandoned.append(f.path)


def _close_quietly(fh: BinaryIO) -> None:
    try:
        fh.close()
    except OSError:
        pass


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


__all__ = ["MIB", "McapSink", "file_name"]
