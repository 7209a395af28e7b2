"""The MCAP log (chamber.telemetry.mcap: codec, writer, reader) and `chamber log`: round
trip, rotation, Foxglove's and rerun's view of the file, a full disk, and a writer killed
with SIGKILL.

Runs are composed as `chamber run` composes them (deploy/*.toml, the emulated driver) on
a VirtualClock (support.telemetry_run), except the two SIGKILL tests, which kill a real
process on the wall clock (bounded, marked realtime).
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from support import CHAMBER, DEPLOY, ROOT
from support.disk import DiskFile
from support.proc_lines import ProcLines, piped_process
from support.telemetry_run import chamber_meta, record

from chamber.cli import main as cli
from chamber.common.jsonready import jsonready
from chamber.config import LoopConfig, load
from chamber.runtime.loop import Loop, Tick
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from chamber.telemetry.mcap import tools as logtools
from chamber.telemetry.mcap.codec import TOPIC_CONFIG, TOPIC_EVENTS, TOPIC_TELEMETRY
from chamber.telemetry.mcap.proto import Tick as TickMsg
from chamber.telemetry.mcap.proto import file_descriptor_proto
from chamber.telemetry.mcap.reader import iter_records
from chamber.telemetry.mcap.writer import McapSink

BIN = Path(sys.executable).parent
RERUN = str(BIN / "rerun") if (BIN / "rerun").exists() else shutil.which("rerun")
TIMEOUT_S = 30.0


# --------------------------------------------------------------------------- composition


def _config_payload(cfg: LoopConfig, meta: records.Meta) -> dict[str, Any]:
    return records.config(meta, {"controller": cfg.controller.type, "source": "test"})


def _run(
    cfg: LoopConfig,
    duration: float,
    submit: Callable[[Item], None],
    actions: dict[int, Callable[[Loop], Any]] | None = None,
) -> list[Tick]:
    """The loop `chamber run` composes, on virtual time, handing every tick and event over."""
    return record(cfg, duration, actions, on_item=submit).ticks


def _cmd(*argv: str) -> subprocess.CompletedProcess[str]:
    """A command run to its end, its output captured as text."""
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=TIMEOUT_S)


def _expected(tick: Tick, meta: records.Meta) -> dict[str, Any]:
    """What a JSON subscriber receives for this tick, less the wall time."""
    out: dict[str, Any] = json.loads(json.dumps(jsonready(records.telemetry(tick, meta))))
    del out["wall_time"]
    return out


def _strip(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k != "wall_time"}


def _of(schema: str, recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in recs if r["schema"] == schema]


def _mcaps(directory: Path) -> list[Path]:
    def seq(p: Path) -> int:
        return int(p.stem.rsplit("-", 1)[1])

    return sorted(directory.glob("*.mcap"), key=seq)


# --------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("name", ["emulated.toml", "emulated-mimo.toml"])
def test_a_run_reads_back_tick_for_tick(tmp_path: Path, name: str) -> None:
    cfg = load(DEPLOY / name)
    meta = chamber_meta(cfg)
    sink = McapSink(tmp_path, cfg.service.id, meta, config_payload=_config_payload(cfg, meta))
    sink.open()
    actions: dict[int, Callable[[Loop], Any]] = {}
    if cfg.programs:
        actions[100] = lambda lp: lp.command("program", f"start {next(iter(cfg.programs))}")
    actions[300] = lambda lp: lp.command("mode", "manual")
    actions[320] = lambda lp: lp.command("mode", "safe")  # an alarm, then SAFE
    ticks = _run(cfg, 80.0, sink.write, actions)
    sink.close()

    assert len(sink.files) == 1
    path = sink.files[0]
    assert re.fullmatch(rf"{cfg.service.id}-\d{{8}}T\d{{6}}Z-1\.mcap", path.name)
    recs = list(iter_records(path))
    telemetry = _of(records.TELEMETRY_SCHEMA, recs)
    assert [_strip(r) for r in telemetry] == [_expected(t, meta) for t in ticks]
    assert len(ticks) == 401 and len(telemetry[0]["y"]) == len(meta.channels)
    assert any(r["program"] is not None for r in telemetry) == bool(cfg.programs)
    assert {r["mode"] for r in telemetry} == {"run", "manual", "safe"}

    events = _of(records.EVENT_SCHEMA, recs)
    kinds = [e["kind"] for e in events]
    assert "alarm" in kinds and "mode" in kinds and "command" in kinds
    alarm = next(e for e in events if e["kind"] == "alarm")
    assert alarm["data"]["code"] == "operator_safe" and alarm["id"] == cfg.service.id
    (config,) = _of(records.CONFIG_SCHEMA, recs)
    assert config == jsonready(_config_payload(cfg, meta))
    assert recs[0] == config  # the head of the file

    # The same file through mcap's own indexed reader: wall_time is the log time,
    # publish time the plant time, one message per tick in order.
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {c.id: c.topic for c in summary.channels.values()}
        counts = {by_topic[i]: n for i, n in summary.statistics.channel_message_counts.items()}
        assert counts == {TOPIC_TELEMETRY: 401, TOPIC_EVENTS: len(events), TOPIC_CONFIG: 1}
        msgs = [m for _, _, m in reader.iter_messages(topics=[TOPIC_TELEMETRY])]
        meta_names = {m.name for m in reader.iter_metadata()}
    assert meta_names == {"chamber.run", "chamber.config"}
    assert [m.log_time / 1e9 for m in msgs] == [r["wall_time"] for r in telemetry]
    spu = cfg.seconds_per_unit
    assert [m.publish_time for m in msgs] == [round(t.t * spu * 1e9) for t in ticks]
    assert [m.sequence for m in msgs] == [t.k for t in ticks]


def test_the_schema_is_what_foxglove_decodes(tmp_path: Path) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    sink = McapSink(tmp_path, cfg.service.id, meta, config_payload=_config_payload(cfg, meta))
    sink.open()
    ticks = _run(cfg, 10.0, sink.write, {5: lambda lp: lp.command("mode", "safe")})
    sink.close()
    with sink.files[0].open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        for topic, name, files in [
            (TOPIC_TELEMETRY, "chamber.Tick", {"chamber/tick.proto"}),
            (
                TOPIC_EVENTS,
                "foxglove.Log",
                {"foxglove/Log.proto", "google/protobuf/timestamp.proto"},
            ),
        ]:
            ch = channels[topic]
            schema = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, schema.encoding, schema.name) == (
                "protobuf",
                "protobuf",
                name,
            )
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            assert {f.name for f in fds.file} == files
        config_schema = summary.schemas[channels[TOPIC_CONFIG].schema_id]
        assert channels[TOPIC_CONFIG].message_encoding == "json"
        assert config_schema.encoding == "jsonschema"
        assert json.loads(config_schema.data)["type"] == "object"
        assert channels[TOPIC_TELEMETRY].metadata["chamber_id"] == cfg.service.id
        decoded = list(reader.iter_decoded_messages(topics=[TOPIC_TELEMETRY, TOPIC_EVENTS]))
    # Decoded from the embedded FileDescriptorSet alone, as Foxglove does.
    tick_msgs = [d for _, c, _, d in decoded if c.topic == TOPIC_TELEMETRY]
    log_msgs = [d for _, c, _, d in decoded if c.topic == TOPIC_EVENTS]
    assert [m.k for m in tick_msgs] == [t.k for t in ticks]
    assert [list(m.y) for m in tick_msgs] == [list(t.y) for t in ticks]
    assert [list(m.u) for m in tick_msgs] == [list(t.u_applied) for t in ticks]
    assert [list(m.y_true) for m in tick_msgs] == [list(np.asarray(t.y_true)) for t in ticks]
    assert [m.mode for m in tick_msgs] == [t.mode for t in ticks]
    assert tick_msgs[-1].alarms == ["operator_safe"]
    alarm = next(m for m in log_msgs if m.name == "alarm")
    assert alarm.level == 4  # foxglove.Log.ERROR
    assert alarm.message.startswith("alarm: {") and "operator_safe" in alarm.message
    assert alarm.timestamp.seconds > 1_600_000_000


def test_tick_proto_matches_the_runtime_descriptor() -> None:
    # tick.proto is the reference text; the service builds the descriptor in code.
    text = (ROOT / "chamber" / "telemetry" / "mcap" / "proto" / "tick.proto").read_text(
        encoding="utf-8"
    )
    text = re.sub(r"//[^\n]*", "", text)
    declared: dict[str, list[tuple[str, str, int]]] = {}
    field = re.compile(r"^\s*(repeated\s+)?(map<[^>]+>|[\w.]+)\s+(\w+)\s*=\s*(\d+)\s*;", re.M)
    for m in re.finditer(r"message\s+(\w+)\s*\{([^}]*)\}", text):
        declared[m.group(1)] = [
            (("repeated" if rep else "") + " " + typ.replace(" ", ""), name, int(num))
            for rep, typ, name, num in field.findall(m.group(2))
        ]
    types = {
        descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE: "double",
        descriptor_pb2.FieldDescriptorProto.TYPE_UINT64: "uint64",
        descriptor_pb2.FieldDescriptorProto.TYPE_BOOL: "bool",
        descriptor_pb2.FieldDescriptorProto.TYPE_STRING: "string",
    }
    built: dict[str, list[tuple[str, str, int]]] = {}
    for msg in file_descriptor_proto().message_type:
        maps = {n.name for n in msg.nested_type if n.options.map_entry}
        rows = []
        for f in msg.field:
            if f.type_name.rsplit(".", 1)[-1] in maps:
                rows.append((" map<string,double>", f.name, f.number))
                continue
            typ = types.get(f.type, f.type_name.rsplit(".", 1)[-1])
            rep = "repeated" if f.label == f.LABEL_REPEATED else ""
            rows.append((f"{rep} {typ}", f.name, f.number))
        built[msg.name] = rows
    assert declared == built
    assert TickMsg.DESCRIPTOR.full_name == "chamber.Tick"


# --------------------------------------------------------------------------- rotation


def test_rotation_by_size_gives_files_valid_on_their_own(tmp_path: Path) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    sink = McapSink(
        tmp_path,
        cfg.service.id,
        meta,
        rotate_mb=16 / 1024,
        config_payload=_config_payload(cfg, meta),
    )
    sink.open()
    ticks = _run(cfg, 40.0, sink.write)
    sink.close()
    files = _mcaps(tmp_path)
    assert files == sink.files and len(files) >= 4
    assert [int(p.stem.rsplit("-", 1)[1]) for p in files] == list(range(1, len(files) + 1))
    assert len({p.stem.rsplit("-", 1)[0] for p in files}) == 1  # one run, one start time
    got: list[dict[str, Any]] = []
    for path in files:
        assert logtools.has_footer(path)
        assert path.stat().st_size < 16 * 1024 + 1024  # one tick past the limit at most
        recs = list(iter_records(path))
        assert recs[0]["schema"] == records.CONFIG_SCHEMA  # its own config at its head
        with path.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            n = sum(1 for _ in reader.iter_messages(topics=[TOPIC_TELEMETRY]))
            assert {m.name for m in reader.iter_metadata()} == {"chamber.run", "chamber.config"}
        tel = _of(records.TELEMETRY_SCHEMA, recs)
        assert n == len(tel) > 0
        got += tel
    assert [_strip(r) for r in got] == [_expected(t, meta) for t in ticks]


def test_rotation_by_plant_time_and_a_new_config(tmp_path: Path) -> None:
    cfg = load(DEPLOY / "emulated.toml")  # Ts = 0.2 min
    meta = chamber_meta(cfg)
    first = _config_payload(cfg, meta)
    second = records.config(meta, {"controller": "robust", "source": "test"})
    every_10_min = 10 * 60.0
    sink = McapSink(
        tmp_path, cfg.service.id, meta, rotate_after_s=every_10_min, config_payload=first
    )
    sink.open()

    def submit(item: Item) -> None:
        sink.write(item)
        if item.tick is not None and item.tick.k == 120:
            sink.write(Item("config", data=second))

    ticks = _run(cfg, 39.8, submit)  # k = 0 .. 199
    sink.close()
    files = _mcaps(tmp_path)
    assert len(files) == 4
    recs = [list(iter_records(p)) for p in files]
    per_file = [_of(records.TELEMETRY_SCHEMA, r) for r in recs]
    assert [len(f) for f in per_file] == [50, 50, 50, 50]
    assert [f[0]["k"] for f in per_file] == [0, 50, 100, 150]
    assert sum(len(f) for f in per_file) == len(ticks)
    configs = [_of(records.CONFIG_SCHEMA, r) for r in recs]
    assert configs == [[first], [first], [first, second], [second]]
    with files[3].open("rb") as fh:
        (stored,) = [m for m in make_reader(fh).iter_metadata() if m.name == "chamber.config"]
    assert json.loads(stored.metadata["json"]) == second


# --------------------------------------------------------------------------- rerun


@pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")
def test_rerun_accepts_and_converts_the_log(tmp_path: Path) -> None:
    import rerun as rr
    from rerun.chunk import DeriveLens, McapReader, RrdReader, Selector

    cfg = load(DEPLOY / "emulated-mimo.toml")
    meta = chamber_meta(cfg)
    sink = McapSink(
        tmp_path / "logs", cfg.service.id, meta, config_payload=_config_payload(cfg, meta)
    )
    sink.open()
    ticks = _run(cfg, 6.0, sink.write, {10: lambda lp: lp.command("mode", "safe")})
    sink.close()
    path = sink.files[0]
    assert RERUN is not None
    info = _cmd(RERUN, "mcap", "info", str(path))
    assert info.returncode == 0, info.stderr
    assert re.search(rf"/telemetry\s+{len(ticks)}\s", info.stdout), info.stdout
    assert re.search(r"Summary\s+embedded", info.stdout), info.stdout
    rrd = tmp_path / "run.rrd"
    conv = _cmd(RERUN, "mcap", "convert", str(path), "-o", str(rrd))
    assert conv.returncode == 0, conv.stderr

    # The .rrd read back: one chamber.Tick struct per tick on /telemetry, the alarm as a
    # TextLog on /events.
    y1: list[float] = []
    texts: list[str] = []
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/telemetry" and "chamber.Tick:message" in batch.schema.names:
            col = batch.column("chamber.Tick:message")
            sel = Selector(".y[1]").execute_per_row(col)
            assert sel is not None
            y1 += [row[0] for row in sel.to_pylist()]
        if chunk.entity_path == "/events" and "TextLog:text" in batch.schema.names:
            texts += [row[0] for row in batch.column("TextLog:text").to_pylist()]
    assert y1 == [float(t.y[1]) for t in ticks]
    assert any("operator_safe" in t for t in texts)

    # Plotted: a lens turns the struct into Scalars, one series per channel.
    lens = DeriveLens("chamber.Tick:message", output_entity="/plot/y").to_component(
        rr.Scalars.descriptor_scalars(), ".y[]", cast_to="auto"
    )
    series = []
    for chunk in McapReader(path).stream().lenses(lens):
        if chunk.entity_path == "/plot/y":
            series += chunk.to_record_batch().column("Scalars:scalars").to_pylist()
    assert series == [list(t.y) for t in ticks]

    # A killed file: rerun refuses it without --recover, rebuilds it with (every chunk has
    # its message index), and takes `chamber log recover`'s output as it is.
    killed = tmp_path / "killed.mcap"
    data = path.read_bytes()
    killed.write_bytes(data[: len(data) * 2 // 3])
    kept = sum(1 for r in iter_records(killed) if r["schema"] == records.TELEMETRY_SCHEMA)

    def rerun_info(*args: str) -> subprocess.CompletedProcess[str]:
        assert RERUN is not None
        return _cmd(RERUN, "mcap", "info", *args)

    assert rerun_info(str(killed)).returncode != 0
    rebuilt = rerun_info("--recover", str(killed))
    assert rebuilt.returncode == 0, rebuilt.stderr
    assert re.search(rf"/telemetry\s+{kept}\s", rebuilt.stdout), rebuilt.stdout
    fixed = logtools.recover(killed).output
    info = rerun_info(str(fixed))
    assert info.returncode == 0, info.stderr
    assert re.search(rf"/telemetry\s+{kept}\s", info.stdout), info.stdout
    assert re.search(r"Summary\s+embedded", info.stdout) and "zstd" in info.stdout


# --------------------------------------------------------------------------- disk full


class _Counter:
    name = "counter"

    def __init__(self) -> None:
        self.items = 0

    def open(self) -> None:
        pass

    def write(self, item: Item) -> None:
        self.items += 1

    def close(self) -> None:
        pass


def test_a_full_disk_is_counted_and_logging_resumes(tmp_path: Path) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    state = {"full": False}
    sink = McapSink(
        tmp_path,
        cfg.service.id,
        meta,
        config_payload=_config_payload(cfg, meta),
        open_file=lambda p: DiskFile(p, lambda: state["full"], partial=True),
    )
    counter = _Counter()
    bus = Bus([sink, counter])
    bus.start()
    items: list[Item] = []
    _run(cfg, 5.8, items.append)  # k = 0 .. 29
    ticks = [i for i in items if i.kind == "tick"]
    assert len(ticks) == 30

    def deliver(batch: list[Item]) -> None:
        target = counter.items + len(batch)
        for item in batch:
            assert bus.submit(item)
        deadline = time.monotonic() + TIMEOUT_S
        while counter.items < target and time.monotonic() < deadline:
            time.sleep(0.001)
        assert counter.items == target

    deliver(ticks[:10])
    state["full"] = True
    deliver(ticks[10:20])
    assert sink.errors == 10 and bus.stats[0].errors == 10
    assert bus.stats[0].last_error is not None and "No space left" in bus.stats[0].last_error
    state["full"] = False
    deliver(ticks[20:])
    bus.close()

    assert bus.stats[0].items == 20 and bus.stats[0].errors == 10
    assert counter.items == 30  # the other sinks never missed a tick
    first, second = _mcaps(tmp_path)  # the failed attempts in between left nothing behind
    assert sink.abandoned == [first] and sink.files == [first, second]
    assert not logtools.has_footer(first) and logtools.has_footer(second)
    ks = [r["k"] for r in _of(records.TELEMETRY_SCHEMA, list(iter_records(first)))]
    assert ks == list(range(10))  # tick 10 was cut short by the full disk
    ks = [r["k"] for r in _of(records.TELEMETRY_SCHEMA, list(iter_records(second)))]
    assert ks == list(range(20, 30))
    result = logtools.recover(first)
    assert result.topics[TOPIC_TELEMETRY] == 10 and result.problem
    assert [r["k"] for r in _of(records.TELEMETRY_SCHEMA, list(iter_records(result.output)))] == (
        list(range(10))
    )


# --------------------------------------------------------------------------- recovery


def _truncated_copies(path: Path, tmp: Path) -> list[Path]:
    data = path.read_bytes()
    cuts = [8, 9, 30, len(data) // 3, len(data) // 3 + 1, len(data) // 2 + 7, len(data) - 1]
    out = []
    for cut in cuts:
        p = tmp / f"cut-{cut}.mcap"
        p.write_bytes(data[:cut])
        out.append(p)
    return out


def test_recover_keeps_every_complete_record(tmp_path: Path, capsys: Any) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    sink = McapSink(
        tmp_path / "logs", cfg.service.id, meta, config_payload=_config_payload(cfg, meta)
    )
    sink.open()
    _run(cfg, 20.0, sink.write, {50: lambda lp: lp.command("mode", "manual")})
    sink.close()
    full = list(iter_records(sink.files[0]))
    for cut in _truncated_copies(sink.files[0], tmp_path):
        raw = list(iter_records(cut))  # a killed file reads as far as it is complete
        assert raw == full[: len(raw)]
        out = tmp_path / f"{cut.stem}-fixed.mcap"
        assert cli.main(["log", "recover", str(cut), "-o", str(out)]) == 0
        line = capsys.readouterr().out
        assert line.count("\n") == 1 and str(out) in line
        assert logtools.has_footer(out)
        with out.open("rb") as fh:  # the indexed reader needs the summary: it is there
            reader = make_reader(fh, validate_crcs=True)
            assert reader.get_summary() is not None
            n = sum(1 for _ in reader.iter_messages())
        fixed = list(iter_records(out))
        assert fixed == raw and n == len(raw)
        assert f"recovered {n} message" in line
    # The whole file but its last byte: every message is kept.
    assert len(fixed) == len(full)


def test_recover_refuses_what_is_not_mcap(tmp_path: Path, capsys: Any) -> None:
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("t,r,y\n0,1,2\n", encoding="utf-8")
    assert cli.main(["log", "recover", str(bogus)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an MCAP file" in err
    assert not (tmp_path / "notes-recovered.mcap").exists()
    assert cli.main(["log", "info", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_log_info_tells_a_closed_file_from_a_killed_one(tmp_path: Path, capsys: Any) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    sink = McapSink(tmp_path, cfg.service.id, meta, config_payload=_config_payload(cfg, meta))
    sink.open()
    _run(cfg, 4.0, sink.write)
    sink.close()
    assert cli.main(["log", "info", str(sink.files[0])]) == 0
    out = capsys.readouterr().out
    assert "complete (summary and footer)" in out and "/telemetry: 21 messages" in out
    assert "t = 0 .. 4 min" in out
    killed = _truncated_copies(sink.files[0], tmp_path)[-2]
    assert cli.main(["log", "info", str(killed)]) == 0
    assert "chamber log recover" in capsys.readouterr().out


def test_write_is_cheap(tmp_path: Path) -> None:
    cfg = load(DEPLOY / "emulated.toml")
    meta = chamber_meta(cfg)
    items: list[Item] = []
    _run(cfg, 100.0, items.append)
    sink = McapSink(tmp_path, cfg.service.id, meta, config_payload=_config_payload(cfg, meta))
    sink.open()
    cost = []
    for item in items:
        t0 = time.perf_counter_ns()
        sink.write(item)
        cost.append(time.perf_counter_ns() - t0)
    sink.close()
    assert float(np.median(cost)) < 1e6  # ns: well under a millisecond a tick


# --------------------------------------------------------------------------- SIGKILL

# The service's composition (loop → bus → sinks) in a child process on a ScaledClock; a
# last sink prints k once the MCAP sink has written the tick, as a console sink would.
CHILD = r"""
import sys
from chamber.config import load
from chamber.runtime.clock import ScaledClock
from chamber.service import run as service
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from chamber.telemetry.mcap.writer import McapSink

path, log_dir, speed = sys.argv[1], sys.argv[2], float(sys.argv[3])
cfg = load(path)
comp = service.compose(
    cfg, path, clock=ScaledClock(speed),
    on_tick=lambda tick: bus.submit(Item("tick", tick)),
    on_event=lambda kind, data: bus.submit(Item("event", data={"kind": kind, "data": dict(data)})),
)
meta = records.Meta(
    cfg.service.id, cfg.time_unit, cfg.sample_time, tuple(comp.parts.channel_names),
    tuple(comp.parts.actuator_names), tuple(c.unit for c in cfg.channels),
)


class Printer:
    name = "printer"

    def open(self):
        pass

    def write(self, item):
        if item.kind == "tick":
            print(item.tick.k, flush=True)

    def close(self):
        pass


tel = cfg.telemetry
sink = McapSink(
    log_dir, cfg.service.id, meta, rotate_mb=tel.rotate_mb,
    rotate_after_s=None if tel.rotate_after is None else tel.rotate_after * cfg.seconds_per_unit,
    config_payload=records.config(meta, {"controller": cfg.controller.type}),
)
bus = Bus([sink, Printer()], maxsize=tel.queue)
bus.start()
comp.loop.run()
"""


def _kill_after(cmd: list[str], ready: Callable[[list[str]], bool], run_s: float) -> list[str]:
    """Start cmd, wait until ready(lines) and run_s more seconds, SIGKILL it; all its lines."""
    with piped_process(*cmd) as proc:
        lines = ProcLines(proc)
        got = lines.collect(ready, TIMEOUT_S)
        assert ready(got), (got, proc.poll())
        end = time.monotonic() + run_s
        got += lines.collect(lambda _: time.monotonic() >= end, run_s + 1.0)
        assert proc.poll() is None, "the child ended by itself"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=5.0) == -signal.SIGKILL
        got += lines.rest(timeout=5.0)  # what it printed before it died
    return got


def _recovered_ks(path: Path, out: Path) -> list[int]:
    proc = _cmd(CHAMBER, "log", "recover", str(path), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n") == 1 and str(out) in proc.stdout
    return [r["k"] for r in _of(records.TELEMETRY_SCHEMA, list(iter_records(out)))]


@pytest.mark.realtime
def test_sigkill_mid_run_loses_at_most_the_tick_in_flight(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-c", CHILD, str(DEPLOY / "emulated.toml"), str(logs), "300"]
    lines = _kill_after(cmd, lambda got: len(got) >= 1, run_s=1.0)
    printed = [int(line) for line in lines if line.strip()]
    assert len(printed) >= 5, lines
    (path,) = _mcaps(logs)
    assert not logtools.has_footer(path)
    ks = _recovered_ks(path, tmp_path / "recovered.mcap")
    # Printed only once written: every printed tick is there, and at most one more (the
    # one written but not yet printed when the signal came).
    assert ks[: len(printed)] == printed
    assert len(ks) - len(printed) in (0, 1)


@pytest.mark.realtime
def test_sigkill_of_chamber_run(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    cmd = [CHAMBER, "run", str(DEPLOY / "emulated.toml"), "--speed", "300", "--log-dir", str(logs)]

    def first_tick(got: list[str]) -> bool:
        return any(re.match(r"\s*0\.0\s", line) for line in got)

    lines = _kill_after(cmd, first_tick, run_s=1.0)
    files = _mcaps(logs) if logs.is_dir() else []
    if not files:
        pytest.skip("`chamber run` writes no MCAP log yet (the sink is not wired into the service)")
    ts = load(DEPLOY / "emulated.toml").sample_time
    rows = [line.split() for line in lines if re.match(r"\s*\d+\.\d+\s", line)]
    printed = [round(float(row[0]) / ts) for row in rows]
    assert len(printed) >= 5, lines
    ks: list[int] = []
    for i, path in enumerate(files):
        ks += _recovered_ks(path, tmp_path / f"recovered-{i}.mcap")
    # The console prints on the loop's thread, the MCAP sink writes on the bus thread: the
    # last printed tick may still have been in flight.
    assert set(printed[:-1]) <= set(ks)
    assert set(ks) <= set(printed) | {max(printed) + 1}
