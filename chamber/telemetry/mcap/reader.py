"""Reading MCAP logs back: the records of a file, as far as they are complete.

``RecordScanner`` reads a file record by record from the magic on, checking each
record's length against the file's size and each chunk's CRC, and stops cleanly at the
first record that is cut short or corrupt. A log whose writer was killed (SIGKILL, a
power cut, a full disk) has no summary or footer and may end in half a record; mcap's own
readers either need the summary or raise at the cut, so the scanner is what
``iter_records`` (replay, tests) and ``chamber log recover`` both read with.

``iter_records`` turns the messages of our channels back into the JSON payloads a live
subscriber receives (chamber.telemetry.mcap.codec).
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from chamber.telemetry.mcap.codec import MAGIC, decode_message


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
    Values are as a JSON subscriber receives them. Works on a closed file, a recovered
    one and a killed one (up to its last complete record). NotMcapError for a file that
    does not start with the MCAP magic.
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
            payload = decode_message(ch, "" if schema is None else schema.name, rec)
            if payload is not None:
                yield payload


__all__ = ["NotMcapError", "RecordScanner", "iter_records"]
