"""The MCAP log: every tick, event and config of a run, for Foxglove, rerun and replay.

Files. ``<directory>/<id>-<UTC run start, yyyymmddTHHMMSSZ>-<seq>.mcap``, seq = 1, 2, …
within a run. A file is rotated (closed with its summary, the next one started) before the
tick that finds it at ``rotate_mb`` MiB or more, or ``rotate_after_s`` seconds of plant
time past its first tick. Every file stands alone: header, schemas, channels, the config
(a metadata record and a /config message), then the data, then the summary and footer.

Topics (message encoding / schema):

    /telemetry  protobuf  chamber.Tick   every tick (proto/tick.proto): the fields of
                                          records.telemetry(), one list entry per channel
    /events     protobuf  foxglove.Log   every event and alarm: name = the event's kind,
                                          message = "<kind>: <its data as JSON>", level by kind
    /config     json      jsonschema     records.config(), once at the head of each file
                                          and again whenever a new config is submitted

Times. log_time is the wall clock (ns since the epoch) when the item is logged, or the
wall time an item carries; publish_time is plant time, ns since the run's t = 0 (so that
a viewer has a plant-time axis without decoding anything); ``t`` in the message is the
same plant time in the config's unit. Metadata record ``chamber.config`` holds the config
as JSON, ``chamber.run`` the chamber id, time unit, channels, run start and file number.

What the viewers decode (verified with rerun-sdk 0.41 and the converted .rrd read back):
- rerun's MCAP loader has the decoders attachments, foxglove, metadata, protobuf, raw,
  recording_info, ros2_reflection, ros2msg, schema, stats and urdf. A protobuf channel
  whose schema is a FileDescriptorSet is reflection-decoded: each /telemetry message
  becomes one struct component ``chamber.Tick:message`` on entity ``/telemetry``, on the
  timelines message_log_time and message_publish_time. foxglove.Log goes through the
  Foxglove lens to a TextLog (level, text) with a ``timestamp`` timeline. JSON channels
  get only the raw decoder (an ``McapMessage:data`` blob): hence protobuf for everything
  plotted. No Foxglove schema maps to rerun Scalars in 0.41 (its lenses cover images,
  video, point clouds, transforms, poses, calibration, location fixes, voxel grids and
  Log), so the series are a custom message; rerun plots a field through a selector, e.g.
  ``rerun.chunk.DeriveLens("chamber.Tick:message").to_component(rr.Scalars.
  descriptor_scalars(), ".y[]", cast_to="auto")`` (one series per channel) or a
  blueprint ``VisualizerComponentMapping(..., selector=".y[0]")``. Foxglove decodes the
  same schemas (encoding "protobuf", data a FileDescriptorSet) and plots message paths
  such as ``/telemetry.y[0]``; its Log panel shows /events.
- rerun reads messages only through the summary's chunk index: a valid unchunked file
  converts to no messages at all, and a file without a footer is refused unless
  ``--recover`` is given, whose reconstruction drops chunks that have no message index.
  So every message here is a chunk of its own followed by its message index.
- mcap 1.6's Writer can do that (chunking on, ``Writer.flush()`` after each message,
  about 17 µs a tick) but keeps a ChunkIndex object per chunk until ``finish()``: about
  600 B of memory a tick, over 100 MB for a 64 MiB file of one-channel ticks. ``_Writer``
  below writes the same records (through mcap.records for the rare ones) and keeps each
  chunk index as its serialized 83-byte record, ~15 MB for such a file.
- mcap 1.6's streaming reader (``NonSeekingReader``, ``StreamReader``) on a file whose
  writer was killed yields the complete records and then raises ``EndOfFile``, or
  ``struct.error`` when the cut falls in a record's fixed fields; with the default
  ``log_time_order=True`` it yields nothing before raising. ``RecordScanner`` reads
  record by record instead, checking each length against the file's size and each chunk's
  CRC, and stops cleanly at the first incomplete or corrupt record: ``iter_records``
  reads a killed file as it is, and ``chamber log recover`` rewrites it whole.

Durability. Each item is composed in memory and handed to the kernel in one write(2) on
an unbuffered file (then ``flush()``, for a buffered opener): a SIGKILL loses only the
item being written, and what reached the kernel survives the process. It does not survive
a power cut or a kernel crash: the kernel writes dirty pages back within some 30 s, and a
file system may leave the unwritten tail as zeros (which ``RecordScanner`` stops at).
``fsync=True`` closes that gap at the cost of a disk flush per item: measured here,
``write()`` takes a median 36 µs (p99 90 µs) without it and 260 µs (p99 450 µs) with it.
Both are far below a tick and paid on the bus thread, not the loop's; fsync is off by
default because it wears flash storage with a sync every tick and power loss is the
rarer hazard; turn it on for a chamber whose supply is not to be trusted. The price of a
chunk per message is ~195 bytes of framing and index a tick and no compression: a
one-channel tick is a 160-byte message in 355 bytes of file (``chamber log recover``
writes zstd-compressed 1 MiB chunks, about a tenth of that).

Errors. A write that fails (ENOSPC, EIO …) is counted (``errors``, ``last_error``) and
raised to the bus, which counts it too and carries on. The file it happened in is
abandoned without a summary — recoverable with ``chamber log recover`` — or deleted when
it held no tick or event yet; the next item starts a new file, so logging resumes by
itself once the disk has room again. ``fault`` names the failure until then (the
telemetry bus reports it to chamber.runtime.health: a warning, and a line when it clears).
"""

from __future__ import annotations

import datetime as dt
import errno
import io
import json
import math
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

from chamber.common.units import SECONDS_PER_UNIT
from chamber.telemetry import records
from chamber.telemetry.bus import Item
from chamber.telemetry.mcap.proto import (
    LOG_DESCRIPTOR_SET,
    LOG_SCHEMA,
    TICK_DESCRIPTOR_SET,
    TICK_SCHEMA,
    Log,
    Tick,
)

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "chamber.telemetry.mcap_sink"  # written into every file: kept as published

TOPIC_TELEMETRY = "/telemetry"
TOPIC_EVENTS = "/events"
TOPIC_CONFIG = "/config"
RUN_METADATA = "chamber.run"
CONFIG_METADATA = "chamber.config"
CONFIG_JSON_SCHEMA = {"type": "object", "title": records.CONFIG_SCHEMA}

MIB = 1024 * 1024

# foxglove.Log levels for the loop's event kinds; any other kind is INFO.
EVENT_LEVELS = {
    "alarm": Log.ERROR,
    "safe_failed": Log.FATAL,
    "bad_reading": Log.WARNING,
    "faults": Log.WARNING,  # the service's runtime faults changed (chamber.runtime.health)
}

_NAN = float("nan")


# --------------------------------------------------------------------------- JSON


def json_ready(x: Any) -> Any:
    """What a JSON payload carries: NaN and infinities null, numpy values plain Python.

    The same rule as the zenoh sink's, so that a record read back from a log equals the
    payload a live subscriber received.
    """
    if isinstance(x, Mapping):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_ready(v) for v in x]
    if isinstance(x, bool | str | int) or x is None:
        return x
    tolist = getattr(x, "tolist", None)  # numpy scalars and arrays
    if tolist is not None:
        return json_ready(tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)


def _dumps(x: Any) -> str:
    return json.dumps(json_ready(x), allow_nan=False, separators=(",", ":"))


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


# --------------------------------------------------------------------------- encoding


def _doubles(v: Sequence[float | None] | None) -> list[float]:
    return [] if v is None else [_NAN if x is None else float(x) for x in v]


def _values(v: Sequence[float]) -> list[float | None]:
    return [x if math.isfinite(x) else None for x in v]


def encode_tick(payload: Mapping[str, Any]) -> bytes:
    """records.telemetry()'s payload as a serialized chamber.Tick."""
    lat = payload["lateness"]
    program = payload.get("program")
    msg = Tick(
        k=int(payload["k"]),
        t=float(payload["t"]),
        r=_doubles(payload["r"]),
        y=_doubles(payload["y"]),
        y_true=_doubles(payload.get("y_true")),
        y_pred=_doubles(payload.get("y_pred")),
        u=_doubles(payload["u"]),
        u_req=_doubles(payload["u_req"]),
        saturated=payload["saturated"],
        mode=payload["mode"],
        alarms=payload["alarms"],
        controller=payload.get("controller") or "",
        lateness_s=float(payload["lateness_s"]),
        overruns=int(payload["overruns"]),
        program_json="" if program is None else _dumps(program),
        internals={k: _NAN if v is None else float(v) for k, v in payload["internals"].items()},
    )
    msg.lateness.mean = float(lat["mean"])
    msg.lateness.p99 = float(lat["p99"])
    msg.lateness.max = float(lat["max"])
    return bytes(msg.SerializeToString())


def decode_tick(data: bytes, chamber_id: str, time_unit: str, log_time: int) -> dict[str, Any]:
    """A chamber.Tick back as the telemetry payload, with wall_time from log_time."""
    msg = Tick.FromString(data)
    lat = msg.lateness
    return {
        "schema": records.TELEMETRY_SCHEMA,
        "id": chamber_id,
        "k": int(msg.k),
        "t": _finite(msg.t),
        "time_unit": time_unit,
        "wall_time": log_time / 1e9,
        "r": _values(msg.r),
        "y": _values(msg.y),
        "y_true": _values(msg.y_true) if len(msg.y_true) else None,
        "y_pred": _values(msg.y_pred) if len(msg.y_pred) else None,
        "u": _values(msg.u),
        "u_req": _values(msg.u_req),
        "saturated": list(msg.saturated),
        "mode": msg.mode,
        "alarms": list(msg.alarms),
        "controller": msg.controller,
        "lateness_s": _finite(msg.lateness_s),
        "lateness": {"mean": _finite(lat.mean), "p99": _finite(lat.p99), "max": _finite(lat.max)},
        "overruns": int(msg.overruns),
        "program": json.loads(msg.program_json) if msg.program_json else None,
        "internals": {k: _finite(v) for k, v in msg.internals.items()},
    }


def encode_event(kind: str, data: Any, wall_ns: int) -> bytes:
    msg = Log(level=EVENT_LEVELS.get(kind, Log.INFO), name=kind, message=f"{kind}: {_dumps(data)}")
    msg.timestamp.FromNanoseconds(wall_ns)
    return bytes(msg.SerializeToString())


def decode_event(data: bytes, chamber_id: str, log_time: int) -> dict[str, Any]:
    """A foxglove.Log of ours back as records.event()'s payload."""
    msg = Log.FromString(data)
    prefix = f"{msg.name}: "
    text = msg.message[len(prefix) :] if msg.message.startswith(prefix) else msg.message
    try:
        body = json.loads(text)
    except ValueError:
        body = {"message": msg.message}
    return {
        "schema": records.EVENT_SCHEMA,
        "id": chamber_id,
        "wall_time": log_time / 1e9,
        "kind": msg.name,
        "data": body,
    }


# --------------------------------------------------------------------------- writing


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
        self._config = self._config_record(config_payload) if config_payload is not None else None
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
            self._config = self._config_record(item.data)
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
        # An event item is records.event()'s payload, {"kind": ..., "data": {...}} or
        # {"kind": ..., **fields}, as the zenoh sink takes it.
        if data.get("schema") == records.EVENT_SCHEMA:
            kind, body, wall = (
                str(data.get("kind", "event")),
                data.get("data"),
                data.get("wall_time"),
            )
        else:
            kind, wall = str(data.get("kind", "event")), None
            inner = data.get("data")
            body = (
                inner
                if isinstance(inner, Mapping)
                else {k: v for k, v in data.items() if k != "kind"}
            )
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

    def _config_record(self, body: Mapping[str, Any]) -> dict[str, Any]:
        if body.get("schema") == records.CONFIG_SCHEMA:
            return dict(body)
        return records.config(self.meta, body)

    def _run_metadata(self) -> dict[str, str]:
        m = self.meta
        return {
            "chamber_id": m.chamber_id,
            "run_start": "" if self.start is None else self.start.isoformat(),
            "file_seq": str(self.seq),
            "time_unit": m.time_unit,
            "seconds_per_unit": repr(self.seconds_per_unit),
            "sample_time": repr(float(m.ts)),
            "channels": json.dumps(list(m.channels)),
            "actuators": json.dumps(list(m.actuators)),
            "units": json.dumps(list(m.units)),
            "telemetry_schema": records.TELEMETRY_SCHEMA,
        }

    def _ensure_file(self) -> _File:
        if self._file is not None:
            return self._file
        if self.start is None:
            self.start = dt.datetime.fromtimestamp(self._now_ns() / 1e9, dt.UTC)
        self.directory.mkdir(parents=True, exist_ok=True)
        while True:
            self.seq += 1
            path = self.directory / file_name(self.chamber_id, self.start, self.seq)
            try:
                fh = self._open_file(path)
            except FileExistsError:
                continue
            except BaseException:
                self.seq -= 1
                raise
            break
        run = self._run_metadata()
        channel_meta = {k: run[k] for k in ("chamber_id", "time_unit", "channels", "actuators")}
        w = _Writer(fh, fsync=self.fsync)
        try:
            w.start()
            tick_schema = w.schema(TICK_SCHEMA, "protobuf", TICK_DESCRIPTOR_SET)
            log_schema = w.schema(LOG_SCHEMA, "protobuf", LOG_DESCRIPTOR_SET)
            config_schema = w.schema(
                records.CONFIG_SCHEMA, "jsonschema", json.dumps(CONFIG_JSON_SCHEMA).encode()
            )
            telemetry = w.channel(TOPIC_TELEMETRY, "protobuf", tick_schema, channel_meta)
            events = w.channel(
                TOPIC_EVENTS, "protobuf", log_schema, {"chamber_id": self.meta.chamber_id}
            )
            config = w.channel(
                TOPIC_CONFIG, "json", config_schema, {"chamber_id": self.meta.chamber_id}
            )
            w.metadata(RUN_METADATA, run)
            f = _File(path, fh, w, telemetry, events, config)
            if self._config is not None:
                w.metadata(CONFIG_METADATA, {"json": _dumps(self._config)})
                self._log_config(f, self._now_ns())
            w.commit()
        except BaseException:
            _close_quietly(fh)
            _unlink_quietly(path)
            self.seq -= 1  # nothing of it is left: the next file takes its number
            raise
        self._file = f
        self.files.append(path)
        return f

    def _log_config(self, f: _File, wall_ns: int) -> None:
        assert self._config is not None
        data = _dumps(self._config).encode()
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


# --------------------------------------------------------------------------- reading


class NotMcapError(ValueError):
    """The file does not start with the MCAP magic."""


@dataclass
class RecordScanner:
    """The records of an MCAP file in file order, up to the first incomplete one.

    Iterating yields the data section's Header, Schema, Channel, Message, Metadata and
    Attachment records (those inside chunks unpacked) and stops at the DataEnd record,
    at the end of the file or at the first record that is cut short, has an invalid
    opcode or is a chunk whose CRC or contents do not check out. Afterwards ``complete``
    tells whether the data section ended properly (DataEnd seen), ``valid_bytes`` how far
    the good records reach and ``problem`` why the scan stopped early.
    """

    path: str | os.PathLike[str]
    size: int = 0
    valid_bytes: int = 0
    complete: bool = False
    problem: str = ""
    header: Header | None = None
    records_read: int = 0

    def __iter__(self) -> Iterator[McapRecord]:
        with open(self.path, "rb") as fh:
            self.size = os.fstat(fh.fileno()).st_size
            if fh.read(len(MAGIC)) != MAGIC:
                raise NotMcapError(f"{os.fspath(self.path)}: not an MCAP file (no MCAP magic)")
            pos = self.valid_bytes = len(MAGIC)
            while True:
                head = fh.read(9)
                if not head:
                    self.problem = "the file ends without a data end record"
                    return
                if len(head) < 9:
                    self.problem = f"a record header is cut short at byte {pos}"
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode == 0:
                    self.problem = f"an invalid record (opcode 0) at byte {pos}"
                    return
                if length > self.size - pos - 9:
                    self.problem = f"a record is cut short at byte {pos}"
                    return
                body = fh.read(length)
                if len(body) != length:
                    self.problem = f"a record is cut short at byte {pos}"
                    return
                try:
                    out = self._parse(opcode, body)
                except Exception as exc:
                    self.problem = f"a corrupt record at byte {pos}: {type(exc).__name__}: {exc}"
                    return
                pos += 9 + length
                self.valid_bytes = pos
                if opcode == Opcode.DATA_END or opcode == Opcode.FOOTER:
                    self.complete = True
                    return
                for rec in out:
                    self.records_read += 1
                    yield rec

    def _parse(self, opcode: int, body: bytes) -> list[McapRecord]:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.HEADER:
            self.header = Header.read(stream)
            return [self.header]
        if opcode == Opcode.SCHEMA:
            return [Schema.read(stream)]
        if opcode == Opcode.CHANNEL:
            return [Channel.read(stream)]
        if opcode == Opcode.MESSAGE:
            return [Message.read(stream, len(body))]
        if opcode == Opcode.METADATA:
            return [Metadata.read(stream)]
        if opcode == Opcode.ATTACHMENT:
            return [Attachment.read(stream)]
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if stream.count != len(body):
                raise ValueError("the chunk's records do not fill the chunk")
            if not chunk.compression and len(chunk.data) != chunk.uncompressed_size:
                raise ValueError("the chunk's records are not its stated size")
            return breakup_chunk(chunk, validate_crc=True)
        if opcode == Opcode.DATA_END:
            DataEnd.read(stream)
        # Indexes are rebuilt by whoever rewrites the file; unknown opcodes are skipped.
        return []


def iter_records(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The payloads of a log, in file order: config, telemetry and event dicts.

    Telemetry is records.telemetry()'s shape (wall_time from the message's log_time),
    events records.event()'s, the config records.config()'s; each has its ``schema``.
    Values are as a JSON subscriber receives them (``json_ready``). Works on a closed
    file, a recovered one and a killed one (up to its last complete record).
    """
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    for rec in RecordScanner(path):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            schema = schemas.get(ch.schema_id)
            name = "" if schema is None else schema.name
            chamber_id = ch.metadata.get("chamber_id", "")
            if name == TICK_SCHEMA and ch.message_encoding == "protobuf":
                unit = ch.metadata.get("time_unit", "")
                yield decode_tick(rec.data, chamber_id, unit, rec.log_time)
            elif name == LOG_SCHEMA and ch.message_encoding == "protobuf":
                yield decode_event(rec.data, chamber_id, rec.log_time)
            elif ch.topic == TOPIC_CONFIG and ch.message_encoding == "json":
                yield json.loads(rec.data)


__all__ = [
    "CONFIG_METADATA",
    "LIBRARY",
    "MAGIC",
    "RUN_METADATA",
    "TOPIC_CONFIG",
    "TOPIC_EVENTS",
    "TOPIC_TELEMETRY",
    "McapSink",
    "NotMcapError",
    "RecordScanner",
    "decode_event",
    "decode_tick",
    "encode_event",
    "encode_tick",
    "file_name",
    "iter_records",
    "json_ready",
]
