"""`chamber log recover FILE [-o OUT]` and `chamber log info FILE`: MCAP logs after the fact
(docs/contract.md §4.9, §5.4).

A log whose writer was killed (SIGKILL, power cut, full disk) has no summary and no
footer, and may end in a record cut short; readers that go by the summary cannot use it.
``recover`` rewrites it:

1. ``RecordScanner`` (chamber.telemetry.mcap.reader) reads the file record by record from
   the magic on and stops at the first record cut short, chunk that does not check out or
   invalid opcode. Everything before is complete: the service's writer hands each message
   to the kernel in one write, so at most the message in flight is lost.
2. The complete records are written to a new file with mcap's own Writer (chunked, zstd
   when it is installed, every index): the header as it was, each schema and channel
   (renumbered in order of appearance), every message with its times and sequence, the
   metadata and attachments, plus a ``chamber.recovery`` metadata record saying where
   the source was cut and why.
3. The new file gets a summary and footer, is written beside its final name and renamed
   into place (chamber.common.outputs: an existing file that is no MCAP file is not
   replaced without ``--force``), so an interrupted recovery leaves nothing half-written.
   The source is never modified.

A clean file recovers to an equivalent clean file. A file that does not start with the
MCAP magic is refused (exit 2, one line). ``info`` says whether a file is complete, which
run it is from, and per topic its message count and its wall-time and plant-time range.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from collections import Counter
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from chamber.common import inputs, outputs
from chamber.config import ConfigError
from chamber.telemetry.mcap.codec import MAGIC, RUN_METADATA, TOPIC_EVENTS, TOPIC_TELEMETRY
from chamber.telemetry.mcap.reader import NotMcapError, RecordScanner

RECOVERY_METADATA = "chamber.recovery"
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary start, summary offset start, crc


class LogError(ValueError):
    """A log that cannot be read or written; the message is one line for the user."""


@dataclass(frozen=True)
class Recovered:
    source: Path
    output: Path
    messages: int
    topics: dict[str, int]
    valid_bytes: int
    size: int
    problem: str  # why the scan stopped early; "" for a complete data section
    footer: bool  # the source ended in a footer (it was closed)

    @property
    def dropped_bytes(self) -> int:
        return self.size - self.valid_bytes

    def line(self) -> str:
        ticks = _n(self.topics.get(TOPIC_TELEMETRY, 0), "tick")
        events = _n(self.topics.get(TOPIC_EVENTS, 0), "event")
        where = f"{_n(self.messages, 'message')} ({ticks}, {events}) into {self.output}"
        if not self.problem:
            whole = "complete" if self.footer else "complete up to its summary, which was not"
            return f"recovered {where}; the source was {whole}"
        return (
            f"recovered {where}; dropped the last {self.dropped_bytes} bytes of "
            f"{self.source}: {self.problem}"
        )


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}-recovered.mcap")


def _compression() -> CompressionType:
    # mcap compresses with zstandard when it is installed (it is an optional dependency).
    return CompressionType.ZSTD if find_spec("zstandard") is not None else CompressionType.NONE


def _check_input(path: Path) -> None:
    problem = inputs.problem(path)
    if problem is not None:
        raise LogError(f"{path}: {problem}")
    try:
        with path.open("rb") as fh:
            head = fh.read(len(MAGIC))
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise LogError(f"{path}: an empty file, not an MCAP file")
    if head != MAGIC:
        raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")


def _output(src: Path, out: str | os.PathLike[str] | None, force: bool) -> Path:
    """Where the recovered file goes, checked (chamber.common.outputs) before any work."""
    try:
        dst = outputs.target(
            default_output(src) if out is None else Path(out),
            "-o",
            force=force,
            own=outputs.starts_with(MAGIC),
        )
    except ConfigError as exc:
        raise LogError(str(exc)) from None
    if dst.exists() and dst.resolve() == src.resolve():
        raise LogError(f"{dst}: the output must not be the file being recovered")
    return dst


class _Rewriter:
    """Scanned records written again through mcap's Writer: schemas and channels renumbered
    in order of appearance, the messages counted by topic."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.started = False
        self.topics: Counter[str] = Counter()
        self._schema_ids: dict[int, int] = {}
        self._channel_ids: dict[int, int] = {}
        self._channel_topics: dict[int, str] = {}

    def start(self, header: Header | None = None) -> None:
        """The file's header, once: the source's own, or mcap's default without one."""
        if self.started:
            return
        if header is None:
            self.writer.start()
        else:
            self.writer.start(profile=header.profile, library=header.library)
        self.started = True

    def add(self, rec: object) -> None:
        if isinstance(rec, Header):
            self.start(rec)
            return
        self.start()
        w = self.writer
        if isinstance(rec, Schema):
            if rec.id not in self._schema_ids:
                self._schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in self._channel_ids:
                schema_id = self._schema_ids.get(rec.schema_id, 0)
                self._channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_id, dict(rec.metadata)
                )
                self._channel_topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            new = self._channel_ids.get(rec.channel_id)
            if new is None:  # a message before its channel: undecodable
                return
            w.add_message(new, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            self.topics[self._channel_topics[rec.channel_id]] += 1
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)


def _recovery_note(src: Path, scanner: RecordScanner) -> dict[str, str]:
    """The ``chamber.recovery`` metadata: the source, how much of it was kept, and why."""
    return {
        "source": src.name,
        "source_bytes": str(scanner.size),
        "valid_bytes": str(scanner.valid_bytes),
        "problem": "" if scanner.complete else scanner.problem,
        "recovered_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }


def recover(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    force: bool = False,
) -> Recovered:
    """Rewrite the complete records of ``path`` as a valid MCAP file (see the docstring).

    The output (``out``, by default ``FILE-recovered.mcap``) follows chamber.common.outputs: an
    existing file that is no MCAP file is replaced only with ``force``.
    """
    src = Path(path)
    _check_input(src)
    dst = _output(src, out, force)
    scanner = RecordScanner(src)
    try:
        with outputs.atomic(dst, "wb") as fh:
            rewrite = _Rewriter(Writer(fh, compression=_compression()))
            for rec in scanner:
                rewrite.add(rec)
            rewrite.start()
            rewrite.writer.add_metadata(RECOVERY_METADATA, _recovery_note(src, scanner))
            rewrite.writer.finish()
    except NotMcapError as exc:
        raise LogError(str(exc)) from None
    except OSError as exc:
        raise LogError(f"{exc.filename or dst}: {exc.strerror or exc}") from None
    topics = dict(rewrite.topics)
    problem = "" if scanner.complete else scanner.problem
    return Recovered(
        src,
        dst,
        sum(topics.values()),
        topics,
        scanner.valid_bytes,
        scanner.size,
        problem,
        has_footer(src),
    )


def _n(count: int, what: str) -> str:
    return f"{count} {what}{'' if count == 1 else 's'}"


@dataclass
class _TopicInfo:
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    first_publish_ns: int = 0
    last_publish_ns: int = 0
    encoding: str = ""
    schema: str = ""
    extra: dict[str, str] = field(default_factory=dict)


def has_footer(path: Path) -> bool:
    """Whether the file ends in a footer record and the closing magic, as a closed file does."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC) + _FOOTER_RECORD:
        return False
    with path.open("rb") as fh:
        fh.seek(size - len(MAGIC) - _FOOTER_RECORD)
        tail = fh.read()
    return tail[0] == 0x02 and tail[-len(MAGIC) :] == MAGIC


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def info(path: str | os.PathLike[str]) -> list[str]:
    """What ``chamber log info`` prints: state, run, and per topic the count and times."""
    src = Path(path)
    _check_input(src)
    scanner = RecordScanner(src)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    topics: dict[str, _TopicInfo] = {}
    run: dict[str, str] = {}
    for rec in scanner:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            schema = schemas.get(rec.schema_id)
            topics.setdefault(
                rec.topic,
                _TopicInfo(
                    encoding=rec.message_encoding, schema="" if schema is None else schema.name
                ),
            )
        elif isinstance(rec, Metadata) and rec.name == RUN_METADATA:
            run = dict(rec.metadata)
        elif isinstance(rec, Message) and rec.channel_id in channels:
            ti = topics[channels[rec.channel_id].topic]
            if ti.messages == 0:
                ti.first_ns, ti.first_publish_ns = rec.log_time, rec.publish_time
            ti.messages += 1
            ti.last_ns, ti.last_publish_ns = rec.log_time, rec.publish_time
    if has_footer(src):
        state = "complete (summary and footer)"
    elif scanner.complete:
        state = "no footer after the data end; `chamber log recover` rewrites it"
    else:
        state = (
            f"incomplete ({scanner.problem}; {scanner.size - scanner.valid_bytes} bytes "
            "unreadable at the end): the writer did not close it; `chamber log recover` "
            "rewrites it"
        )
    lines = [f"{src}: MCAP, {scanner.size} bytes, {state}"]
    if run:
        names = ", ".join(json.loads(run.get("channels", "[]")))
        lines.append(
            f"chamber {run.get('chamber_id', '?')}, run started {run.get('run_start', '?')}, "
            f"file {run.get('file_seq', '?')}, channels {names}"
        )
    spu = float(run.get("seconds_per_unit", "1") or 1)
    unit = run.get("time_unit", "s")
    for topic, ti in topics.items():
        line = f"{topic}: {ti.messages} messages ({ti.schema or '-'}, {ti.encoding})"
        if ti.messages:
            line += f", wall {_utc(ti.first_ns)} .. {_utc(ti.last_ns)}"
        if topic == TOPIC_TELEMETRY and ti.messages:
            t0 = ti.first_publish_ns / 1e9 / spu
            t1 = ti.last_publish_ns / 1e9 / spu
            line += f", t = {t0:g} .. {t1:g} {unit}"
        lines.append(line)
    return lines


__all__ = [
    "RECOVERY_METADATA",
    "LogError",
    "Recovered",
    "default_output",
    "has_footer",
    "info",
    "recover",
]
