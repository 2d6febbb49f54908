"""Session recordings in MCAP: the recorder, the reader, and what is read back from them.

`SessionRecorder` writes every stream of a running setup that it hears and decodes to one MCAP
file, with each message's send and receipt stamps; `read_session` reads one as hostile input;
`session_operator`, `session_result` and `latency_breakdown` give back the operator, the teleop
figures' series and the per-stage latencies. Format: README.md, "Session recordings (MCAP)".
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import threading
import time
import zlib
from array import array
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple, TypeGuard

import numpy as np
import zenoh

from channel.keys import VEHICLE_STATE_KEYS, Keys
from channel.security import RATE_LIMITS_HZ
from channel.transport import RateLimit
from channel.wire import JSON, JSON_MAX_BYTES, Kind, Message, Rejects, VehicleState, decode
from core.vec import Vec3
from link.profiles import ChannelProfile, profile_from_dict
from sessions.operator_csv import MAGIC, MAX_SEED, describe
from world.scenario import Scenario, scenario_from_dict, scenario_to_dict

FORMAT = 1
PROFILE = "quadteleop"  # the MCAP header's profile
META_NAME = "quadteleop"  # the metadata record's name
MAX_PENDING = 200_000  # messages heard and not yet written (about 90 s of a setup's streams)
MAX_PENDING_BYTES = 64 * 2**20  # and their bytes (JSON messages may be 64 KiB each)
FLUSH_S = 0.05  # the writer thread's period, s
TELEOP_RECORD_HZ = 4000.0  # most q, y (and echoes) recorded per key a second: twice 2 kHz
CHUNK_BYTES = 256 * 1024  # MCAP chunk size (zstd)
MAX_FILE_BYTES = 4 * 2**30  # largest MCAP file read
MAX_MESSAGES = 8_000_000  # most messages read from one file (an hour at 2200 a second; the
# reader keeps 24 to 136 bytes of each: KEEP) and most the recorder writes
MAX_RECORDS = 2 * MAX_MESSAGES  # records of any kind read, chunks' empty ones included
MAX_RECORD_BYTES = 8 * 2**20  # largest record (a chunk, compressed) read: the writer's 256 KiB
CSV_MAGIC = MAGIC.encode()  # how an operator recording (sessions/operator_csv.py) begins
MAX_CHUNK_BYTES = 32 * 2**20  # largest chunk, decompressed
MAX_UNCOMPRESSED_BYTES = 4 * 2**30  # all chunks, decompressed
MAX_SESSION_S = 1.0e6  # a stamp further than this from the recording's start is refused, s

# The keys recorded (relative to the prefix) and the wire kind each must carry.
VEC3_TOPICS = ("master/q", "relay/q", "slave/y", "relay/y", "master/hand")
JSON_TOPICS = (
    "master/state",
    "master/status",
    "slave/status",
    "channel/stats",
    "master/control",
    "slave/control",
    "channel/profile",
)
TOPICS: Mapping[str, Kind] = {
    **{k: (Kind.SLAVE_Y if "/y" in k else Kind.HAND_TARGET if "hand" in k else Kind.MASTER_Q)
       for k in VEC3_TOPICS},
    "slave/state": Kind.VEHICLE_STATE,
    **dict.fromkeys(VEHICLE_STATE_KEYS, Kind.VEHICLE_STATE),  # a group's other vehicles
    "slave/echo": Kind.ECHO,
    **{k: Kind.JSON for k in JSON_TOPICS},
}  # fmt: skip

_HEADER_PROPS = {
    "seq": {"type": "integer", "description": "the sender's sequence number"},
    "epoch": {"type": "integer", "description": "the sender's stream identity"},
    "send_s": {"type": "number", "description": "sender's stamp, s from the recording start"},
    "recv_s": {"type": "number", "description": "recorder's receipt, s from the start"},
}
_VEC = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}


def _schema(title: str, props: Mapping[str, object]) -> bytes:
    doc = {"title": title, "type": "object", "properties": {**_HEADER_PROPS, **props}}
    return json.dumps(doc).encode()


SCHEMAS: Mapping[Kind, tuple[str, bytes]] = {
    Kind.MASTER_Q: ("quadteleop.Vec3Sample", _schema("a 3-vector sample, m", {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}})),
    Kind.VEHICLE_STATE: ("quadteleop.VehicleState", _schema("the vehicle, NED world frame", {
        "p": _VEC, "v": _VEC, "vp": _VEC,
        "q_wxyz": {"type": "array", "items": {"type": "number"}},
        "mass_kg": {"type": "number"}, "thrust_N": {"type": "number"},
        "failsafe": {"type": "integer"}, "tracking_error_m": {"type": "number"}})),
    Kind.ECHO: ("quadteleop.Echo", _schema("the slave's echo of a q(k)", {
        "echo_seq": {"type": "integer"}, "echo_send_s": {"type": "number"}})),
    Kind.JSON: ("quadteleop.Record", _schema("a JSON record as sent", {
        "body": {"type": "object"}})),
}  # fmt: skip


def _schema_kind(kind: Kind) -> Kind:
    return Kind.MASTER_Q if kind in (Kind.SLAVE_Y, Kind.HAND_TARGET) else kind


@dataclass(frozen=True)
class Clock:
    """The recording's origin on the monotonic clock the stamps use and on the wall clock."""

    mono_ns: int
    wall_ns: int

    @classmethod
    def now(cls) -> Clock:
        return cls(time.monotonic_ns(), time.time_ns())

    def seconds(self, mono_ns: int) -> float:
        return (mono_ns - self.mono_ns) * 1e-9

    def wall(self, mono_ns: int) -> int:
        """A monotonic stamp on the wall clock, ns (>= 0, as MCAP's times are unsigned)."""
        return max(0, self.wall_ns + mono_ns - self.mono_ns)


def message_record(msg: Message[Any], clock: Clock, recv_ns: int) -> dict[str, JSON]:
    """The JSON object one decoded message is written as."""
    out: dict[str, JSON] = {
        "seq": msg.seq,
        "epoch": msg.epoch,
        "send_s": clock.seconds(msg.send_time_ns),
        "recv_s": clock.seconds(recv_ns),
    }
    body = msg.body
    if isinstance(body, VehicleState):
        out.update(
            p=list(body.p_world_m),
            v=list(body.v_world_mps),
            q_wxyz=list(body.q_world_body_wxyz),
            vp=list(body.vp_world_m),
            mass_kg=body.mass_estimate_kg,
            thrust_N=body.thrust_N,
            failsafe=body.failsafe,
            tracking_error_m=body.tracking_error_m,
        )
    elif msg.kind == Kind.ECHO:
        echo_seq, echo_ns = body
        out.update(echo_seq=echo_seq, echo_send_s=clock.seconds(echo_ns))
    elif msg.kind == Kind.JSON:
        out["body"] = body
    else:
        out.update(x=body[0], y=body[1], z=body[2])
    return out


class SessionWriter:
    """One MCAP file of a session: a channel per topic, registered on first use."""

    def __init__(self, stream: IO[bytes], clock: Clock, meta: Mapping[str, str]) -> None:
        from mcap.writer import CompressionType, Writer

        self.clock = clock
        # 256 KiB chunks: finishing one (compressing it, in the writing call) took 3.9 ms at
        # most against 7-11 ms for the default 1 MiB, measured (bench/bench_mcap.py)
        self._w = Writer(stream, compression=CompressionType.ZSTD, chunk_size=CHUNK_BYTES)
        self._w.start(profile=PROFILE, library="quadteleop")
        self._w.add_metadata(META_NAME, dict(meta))
        self._schemas: dict[Kind, int] = {}
        self._channels: dict[str, int] = {}
        self.written = 0

    def _channel(self, topic: str, kind: Kind) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sk = _schema_kind(kind)
            sid = self._schemas.get(sk)
            if sid is None:
                name, data = SCHEMAS[sk]
                sid = self._schemas[sk] = self._w.register_schema(name, "jsonschema", data)
            ch = self._channels[topic] = self._w.register_channel("/" + topic, "json", sid)
        return ch

    def write(self, topic: str, msg: Message[Any], recv_ns: int) -> None:
        rec = message_record(msg, self.clock, recv_ns)
        self._w.add_message(
            channel_id=self._channel(topic, msg.kind),
            log_time=self.clock.wall(recv_ns),
            data=json.dumps(rec, allow_nan=False, separators=(",", ":")).encode(),
            publish_time=self.clock.wall(msg.send_time_ns),
            sequence=msg.seq & 0xFFFFFFFF,
        )
        self.written += 1

    def finish(self) -> None:
        self._w.finish()  # type: ignore[no-untyped-call]


def session_meta(scn: Scenario, prefix: str, clock: Clock, source: str) -> dict[str, str]:
    """The metadata record: every value a string, as MCAP's metadata are."""
    return {
        "format": str(FORMAT),
        "scenario": json.dumps(scenario_to_dict(scn)),
        "operator_hz": repr(scn.rates.operator_hz),
        "prefix": prefix,
        "t0_monotonic_ns": str(clock.mono_ns),
        "t0_wall_ns": str(clock.wall_ns),
        "source": source,
    }


@dataclass
class RecorderCounts:
    """What the recorder heard and what became of it."""

    heard: int = 0
    written: int = 0
    rejected: int = 0  # payloads channel.wire.decode refused, or of another kind than the key's
    unknown_key: int = 0  # keys no process of the setup publishes (probe traffic included)
    overflow: int = 0  # dropped: the writer was MAX_PENDING behind
    over_rate: int = 0  # dropped: over the key's rate (the hub's, or TELEOP_RECORD_HZ)
    over_limit: int = 0  # dropped: the file held MAX_MESSAGES already


class SessionRecorder:
    """Records every stream of the setup under `keys` into `path` until `close()`.

    The zenoh callback only stamps and queues (bounded); a writer thread decodes and writes
    every FLUSH_S. `path` is created, never overwritten (FileExistsError).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        path: Path,
        scn: Scenario,
        source: str = "quadteleop",
    ) -> None:
        self.path = Path(path)
        self.clock = Clock.now()
        self.started_s = self.clock.mono_ns * 1e-9  # on time.monotonic()
        # Private like the operator's CSV recordings (0600; "xb" gave 0644 under the usual
        # umask): never through an existing file or a symbolic link.
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
        self._file = os.fdopen(os.open(self.path, flags, 0o600), "wb")
        self._writer = SessionWriter(
            self._file, self.clock, session_meta(scn, keys.prefix, self.clock, source)
        )
        self._cut = len(keys.prefix) + 1
        self.counts = RecorderCounts()
        self.rejects = Rejects()
        self.failed: str | None = None  # why writing stopped (a full disk), if it did
        # Per key, a token bucket at the hub's own limit (channel.security.RATE_LIMITS_HZ),
        # or TELEOP_RECORD_HZ on the teleoperation streams, which the hub does not limit: a
        # flood on one key costs a comparison, neither the file nor the other keys' messages.
        self._limits = {k: RateLimit(RATE_LIMITS_HZ.get(k, TELEOP_RECORD_HZ)) for k in TOPICS}
        self._lock = threading.Lock()
        self._pending: list[tuple[str, bytes, int]] = []
        self._bytes = 0  # of the pending payloads
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        self._sub: zenoh.Subscriber[None] | None = session.declare_subscriber(
            f"{keys.prefix}/**", self._on_sample
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        recv_ns = time.monotonic_ns()
        key = str(sample.key_expr)[self._cut :]
        with self._lock:
            self.counts.heard += 1
            if key not in TOPICS:
                self.counts.unknown_key += 1
                return
            if not self._limits[key].allow(recv_ns * 1e-9):
                self.counts.over_rate += 1
                return
            if self.counts.heard - self.counts.unknown_key - self.counts.over_rate > MAX_MESSAGES:
                self.counts.over_limit += 1  # the file is full: what a reader takes
                return
            data = sample.payload.to_bytes()
            if len(self._pending) >= MAX_PENDING or self._bytes + len(data) > MAX_PENDING_BYTES:
                self.counts.overflow += 1
                return
            self._pending.append((key, data, recv_ns))
            self._bytes += len(data)

    def _drain(self) -> None:
        with self._lock:
            batch, self._pending, self._bytes = self._pending, [], 0
        rejected = 0
        for key, data, recv_ns in batch:
            msg = decode(data, self.rejects)
            if msg is None or msg.kind != TOPICS[key]:
                rejected += 1
                continue
            if self.failed is not None:
                continue
            try:
                self._writer.write(key, msg, recv_ns)
            except (OSError, ValueError) as exc:  # a full disk, a file size limit
                self.failed = (
                    f"{self.path}: writing stopped: {exc.strerror or exc}"
                    if isinstance(exc, OSError)
                    else f"{self.path}: writing stopped: {exc}"
                )
        with self._lock:
            self.counts.rejected += rejected
            self.counts.written = self._writer.written

    def _run(self) -> None:
        while not self._stop.wait(FLUSH_S):
            self._drain()

    def close(self) -> RecorderCounts:
        """Stop listening, write what is queued, finish the file; the final counts."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        self._stop.set()
        self._thread.join()
        self._drain()
        try:
            if self.failed is None:
                self._writer.finish()
        except (OSError, ValueError) as exc:
            self.failed = f"{self.path}: finishing failed: {getattr(exc, 'strerror', None) or exc}"
        finally:
            try:
                self._file.close()
            except OSError as exc:
                self.failed = self.failed or f"{self.path}: closing failed: {exc.strerror}"
        return self.counts


SESSION_NAME_ATTEMPTS = 1000  # session-<time>.mcap, -1 ... -999: then the directory is refused


@dataclass(frozen=True)
class SessionRecording:
    """Where and of what the web UI records sessions (its "record session" button)."""

    directory: Path  # a private directory (created 0700 if missing), e.g. the recordings
    scenario: Scenario  # the setup's scenario, for the metadata


def start_session_recorder(
    session: zenoh.Session, keys: Keys, where: SessionRecording, source: str
) -> SessionRecorder:
    """A recorder into a new file `session-<local time>[-n].mcap` of `where.directory`
    (OSError, one line, for a directory that is not private or cannot be written)."""
    from sessions.operator_csv import check_private_directory

    directory = where.directory
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private_directory(directory)
    stem = time.strftime("session-%Y%m%d-%H%M%S")
    for n in range(SESSION_NAME_ATTEMPTS):
        path = directory / (f"{stem}-{n}.mcap" if n else f"{stem}.mcap")
        try:
            return SessionRecorder(session, keys, path, where.scenario, source=source)
        except FileExistsError:
            continue
    raise OSError(f"{directory}: {SESSION_NAME_ATTEMPTS} sessions named {stem}*.mcap exist")


# -- reading -------------------------------------------------------------------------------

# What reading keeps of each topic's messages besides seq, send_s and recv_s: per column its
# name, the fields it is made of (in the message's "body" on the JSON topics) and its width;
# three fields of numbers, or one field holding a list of three, make a 3-vector. The rest of
# a message is dropped as it is read, so that a file costs what its count of messages says
# (8 bytes a value kept), whatever they hold. "replaying" is a flag: replay_done is false.
KEEP: Mapping[str, tuple[tuple[str, tuple[str, ...], int], ...]] = {
    **{topic: (("xyz", ("x", "y", "z"), 3),) for topic in VEC3_TOPICS},
    **{topic: (("p", ("p",), 3), ("v", ("v",), 3), ("vp", ("vp",), 3),
               ("mass_kg", ("mass_kg",), 1)) for topic in ("slave/state", *VEHICLE_STATE_KEYS)},
    "slave/echo": (),
    "master/state": (("t_s", ("t_s",), 1), ("q_m", ("q_m",), 3), ("hand_m", ("hand_m",), 3),
                     ("force_N", ("force_N",), 3), ("ybar_m", ("ybar_m",), 3),
                     ("energy_J", ("energy_J",), 1)),
    "master/status": (("replaying", ("replay_done",), 1),),
    **{topic: () for topic in JSON_TOPICS if topic not in ("master/state", "master/status")},
}  # fmt: skip
# The longest message record read of each kind: the recorder writes a JSON body of at most
# channel.wire's 64 KiB, the other kinds in a few hundred bytes. A longer one is skipped
# unparsed, so that parsing one costs at most about 1.5 MB, and only while it is parsed.
MAX_ROW_BYTES: Mapping[Kind, int] = {
    **{kind: 1024 for kind in Kind},
    Kind.VEHICLE_STATE: 2048,
    Kind.JSON: JSON_MAX_BYTES + 1024,
}
# Most messages read on each state topic: an hour at the recorder's 240 Hz, 4.6 h of a
# setup's 60 Hz. With MAX_MESSAGES, reading keeps at most 1 M master states (17 values) and
# 1 M vehicle states (13) and 6 M samples (6): 136 + 104 + 288 = 528 MB.
MAX_STATE_MESSAGES = 1_000_000
STATE_TOPICS = ("slave/state", "master/state", *VEHICLE_STATE_KEYS)
MAX_SCENARIO_BYTES = 2**20  # the metadata's scenario (100 obstacles and 100 pads: ~30 KB)


class Stream:
    """One topic's messages in the order of receipt: the header columns and the fields its
    readers use (`KEEP`), (N,) for a number, (N, 3) for a 3-vector."""

    def __init__(
        self,
        seq: np.ndarray,  # (N,) int64
        send_s: np.ndarray,  # (N,)
        recv_s: np.ndarray,  # (N,)
        fields: Mapping[str, np.ndarray],  # by KEEP's names
    ) -> None:
        self.seq, self.send_s, self.recv_s = seq, send_s, recv_s
        self.fields = dict(fields)

    def vectors(self, name: str) -> np.ndarray:
        """(N, 3) of a 3-vector field: "xyz" for the Vec3 streams, or a named one."""
        return self.fields[name]

    def column(self, name: str) -> np.ndarray:
        """(N,) of a number field."""
        return self.fields[name]

    def __len__(self) -> int:
        return len(self.seq)


@dataclass
class SessionLog:
    """A recorded session: its metadata and its streams by topic (without the '/')."""

    path: Path
    meta: dict[str, str]
    scenario: Scenario
    streams: dict[str, Stream] = field(default_factory=dict)
    skipped: int = 0  # messages of unknown topics or malformed, not read
    damage: list[str] = field(default_factory=list)  # what a damaged file did not give
    # the profile and seed of the first channel statistics (by receipt) that carry a profile,
    # as the file has them: `session_channel` checks them
    channel_start: tuple[JSON, JSON] | None = None

    def stream(self, topic: str) -> Stream:
        s = self.streams.get(topic)
        if s is not None:
            return s
        if topic in TOPICS:
            return _Rows(topic).stream()  # (with its fields, empty)
        return Stream(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), {})


class _Rows:
    """One topic's messages while they are read: a compact array per column."""

    def __init__(self, topic: str) -> None:
        self.keep = KEEP[topic]
        self.in_body = TOPICS[topic] == Kind.JSON
        self.width = sum(w for _, _, w in self.keep)
        self.seq = array("q")
        self.send_s = array("d")
        self.recv_s = array("d")
        self.vals = array("d")  # self.width a message

    def add(self, row: object) -> bool:
        """Keep a message's JSON object if it has what its topic's readers use."""
        if not isinstance(row, dict):
            return False
        seq, send_s, recv_s = row.get("seq"), row.get("send_s"), row.get("recv_s")
        if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < 2**63:
            return False
        if not (_stamp(send_s) and _stamp(recv_s)):
            return False
        src = row.get("body") if self.in_body else row
        if not isinstance(src, dict):
            return False
        vals: list[float] = []
        for name, keys, width in self.keep:
            got: object = [src.get(k) for k in keys]
            if name == "replaying":
                got = [1.0 if src.get("replay_done") is False else 0.0]
            elif len(keys) < width:  # one field, a list
                got = src.get(keys[0])
            if not (isinstance(got, list) and len(got) == width and all(map(_finite, got))):
                return False
            vals.extend(float(x) for x in got)
        self.seq.append(seq)
        self.send_s.append(float(send_s))
        self.recv_s.append(float(recv_s))
        self.vals.extend(vals)
        return True

    def __len__(self) -> int:
        return len(self.seq)

    def stream(self) -> Stream:
        """The columns in the order of receipt (stably sorted, if the file's was not)."""
        n = len(self.seq)
        seq = np.frombuffer(self.seq, np.int64) if n else np.zeros(0, np.int64)
        send = np.frombuffer(self.send_s, float) if n else np.zeros(0)
        recv = np.frombuffer(self.recv_s, float) if n else np.zeros(0)
        vals = (np.frombuffer(self.vals, float) if n and self.width else np.zeros(0)).reshape(
            n, self.width
        )
        if n > 1 and not bool(np.all(recv[1:] >= recv[:-1])):
            order = np.argsort(recv, kind="stable")
            seq, send, recv, vals = seq[order], send[order], recv[order], vals[order]
        fields: dict[str, np.ndarray] = {}
        at = 0
        for name, _, width in self.keep:
            fields[name] = vals[:, at] if width == 1 else vals[:, at : at + width]
            at += width
        return Stream(seq, send, recv, fields)


def _stamp(v: object) -> TypeGuard[int | float]:
    return _finite(v) and abs(v) <= MAX_SESSION_S


def _finite(v: object) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _chunk_data(chunk: Any, name: str) -> bytes:
    """A chunk's records, decompressed with its declared size as a hard bound (a chunk that
    says little and expands to much is refused, never allocated)."""
    declared = chunk.uncompressed_size
    if not 0 <= declared <= MAX_CHUNK_BYTES:
        raise ValueError(f"{name}: a chunk of {declared} bytes, more than {MAX_CHUNK_BYTES}")
    if chunk.compression == "zstd":
        import zstandard

        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as r:
            data = r.read(declared + 1)
    elif chunk.compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=declared + 1)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"{name}: a chunk compressed with {describe(chunk.compression)}")
    if len(data) != declared:
        raise ValueError(f"{name}: a chunk holds {len(data)} bytes, not the {declared} it says")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError(f"{name}: a chunk's CRC does not match its records")
    return data


def _records(f: IO[bytes], name: str, damage: list[str]) -> Iterator[Any]:
    """The file's records in file order (of a chunk's, its channels and messages); chunks
    decompressed within bounds. A damaged chunk is skipped (noted in `damage`); the file's
    end, truncated (a recorder killed), ends the reading with a note."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader

    reader = StreamReader(f, emit_chunks=True, record_size_limit=MAX_RECORD_BYTES)
    it = reader.records
    total = 0
    count = 0

    def counted() -> None:
        nonlocal count
        count += 1
        if count > MAX_RECORDS:
            raise FileLimit(f"{name}: more than {MAX_RECORDS} records")

    while True:
        try:
            record = next(it)
        except StopIteration:
            return
        except (McapError, EOFError, OSError, struct.error, ValueError, MemoryError) as exc:
            if count == 0:
                raise ValueError(_unreadable(name, exc)) from None
            damage.append(f"truncated or damaged after {count} records ({_why(exc)})")
            return
        counted()
        if not isinstance(record, Chunk):
            yield record
            continue
        try:
            data = _chunk_data(record, name)
            total += len(data)
            if total > MAX_UNCOMPRESSED_BYTES:
                raise FileLimit(f"{name}: more than {MAX_UNCOMPRESSED_BYTES} bytes of records")
            channels = []
            records = 0
            for op, a, n in _chunk_records(data):  # the whole chunk framed, first
                records += 1
                if op == Opcode.CHANNEL:
                    channels.append(Channel.read(ReadDataStream(io.BytesIO(data[a : a + n]))))
        except FileLimit:
            raise
        except Exception as exc:  # the chunk's own defect, or its decompressor's or parser's
            damage.append(f"a damaged chunk skipped ({_why(exc)})")
            continue
        count += records
        if count > MAX_RECORDS:
            raise FileLimit(f"{name}: more than {MAX_RECORDS} records")
        # Whole: its records one at a time (a list of a 32 MiB chunk's messages would cost
        # some 150 MB), the channels as parsed above.
        next_channel = iter(channels)
        for op, a, n in _chunk_records(data):
            if op == Opcode.CHANNEL:
                yield next(next_channel)
            elif op == Opcode.MESSAGE:
                yield Message.read(ReadDataStream(io.BytesIO(data[a : a + n])), n)


MESSAGE_FIXED_BYTES = 22  # a message record's channel id, sequence and two times


def _chunk_records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, length) of each record in a chunk's records; a record that does not
    fit in the chunk is a ValueError (the chunk is damaged)."""
    from mcap.opcode import Opcode

    at, end = 0, len(data)
    while at < end:
        if end - at < 9:
            raise ValueError("a record's opcode and length cut off")
        opcode, length = data[at], int.from_bytes(data[at + 1 : at + 9], "little")
        at += 9
        if length > end - at:
            raise ValueError(f"a record of {length} bytes in the {end - at} left of its chunk")
        if opcode == Opcode.MESSAGE and length < MESSAGE_FIXED_BYTES:
            raise ValueError(f"a message record of {length} bytes")
        yield opcode, at, length
        at += length


class FileLimit(ValueError):
    """A file beyond what a recording may hold: the whole file is refused."""


def _why(exc: BaseException) -> str:
    text = str(exc).splitlines()[0][:80] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _unreadable(name: str, exc: BaseException) -> str:
    return f"{name}: not a readable MCAP file ({_why(exc)})"


def read_session(path: Path) -> SessionLog:
    """Read a session recording; any defect is one ValueError line naming the file. What a
    damaged or truncated file still holds is read (`SessionLog.damage` says what was not)."""
    from mcap.records import Channel, Message, Metadata

    path = Path(path)
    name = path.name
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the recording ({exc.strerror})") from None
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{name}: {size} bytes, more than a recording may hold")
    rows: dict[str, _Rows] = {}
    topics: dict[int, str] = {}  # the channels of the topics read (no other's name kept)
    meta: dict[str, str] | None = None
    skipped = 0
    damage: list[str] = []
    start: tuple[float, JSON, JSON] | None = None  # (recv_s, profile, seed): channel_start
    n = 0
    try:
        with open(path, "rb") as f:
            if f.read(len(CSV_MAGIC)) == CSV_MAGIC:
                raise ValueError(
                    f"{name}: an operator recording (CSV), not a session in MCAP: "
                    "`quadteleop replay` replays it"
                )
            f.seek(0)
            for record in _records(f, name, damage):
                if isinstance(record, Metadata):
                    if record.name == META_NAME and meta is None:  # the first one holds
                        meta = {str(k): str(v) for k, v in record.metadata.items()}
                elif isinstance(record, Channel):
                    named = str(record.topic).removeprefix("/")
                    if named in TOPICS:
                        topics[record.id] = named
                    else:
                        topics.pop(record.id, None)
                elif isinstance(record, Message):
                    n += 1
                    if n > MAX_MESSAGES:
                        raise ValueError(f"{name}: more than {MAX_MESSAGES} messages")
                    topic = topics.get(record.channel_id)
                    if topic is None or len(record.data) > MAX_ROW_BYTES[TOPICS[topic]]:
                        skipped += 1
                        continue
                    row = _parse(record.data)
                    into = rows.get(topic) or rows.setdefault(topic, _Rows(topic))
                    if not into.add(row):
                        skipped += 1
                        continue
                    if topic in STATE_TOPICS and len(into) > MAX_STATE_MESSAGES:
                        raise ValueError(
                            f"{name}: more than {MAX_STATE_MESSAGES} messages on /{topic}"
                        )
                    if topic == "channel/stats":
                        assert isinstance(row, dict)  # (add took it)
                        prof, recv_s = row["body"].get("profile"), row["recv_s"]
                        if prof is not None and (start is None or recv_s < start[0]):
                            start = (recv_s, prof, row["body"].get("seed", 0))
    except OSError as exc:
        raise ValueError(f"{name}: cannot read the recording ({exc.strerror})") from None
    if meta is None and damage:
        raise ValueError(f"{name}: cut off before its metadata ({damage[0]})")
    if meta is None:
        raise ValueError(f"{name}: not a quadteleop session (no '{META_NAME}' metadata)")
    if meta.get("format") != str(FORMAT):
        shown = describe(meta.get("format"))
        raise ValueError(f"{name}: metadata 'format' must be {FORMAT}, got {shown}")
    if len(meta.get("scenario", "")) > MAX_SCENARIO_BYTES:
        raise ValueError(f"{name}: metadata 'scenario' is over {MAX_SCENARIO_BYTES} bytes")
    try:
        scn_data = json.loads(meta["scenario"])
    except (KeyError, ValueError, RecursionError):
        raise ValueError(f"{name}: metadata 'scenario' is missing or not JSON") from None
    if not isinstance(scn_data, dict):
        raise ValueError(f"{name}: metadata 'scenario' must be a JSON object")
    scenario = scenario_from_dict(scn_data, f"{name}: metadata scenario")
    log = SessionLog(path, meta, scenario, skipped=skipped, damage=damage)
    log.channel_start = (start[1], start[2]) if start is not None else None
    for topic in list(rows):  # (a topic's columns, re-sorted, free its unsorted ones)
        log.streams[topic] = rows.pop(topic).stream()
    if damage:  # how much of the session the damaged file still gave
        read_s = max((s.recv_s[-1] for s in log.streams.values() if len(s)), default=0.0)
        damage[0] += f"; what was read covers the first {read_s:.1f} s"
    return log


def _parse(data: bytes) -> object:
    """A message's JSON (None if it is not JSON)."""
    try:
        return json.loads(data, parse_constant=_no_constant)
    except (ValueError, RecursionError, UnicodeDecodeError):
        return None


def _no_constant(text: str) -> None:
    raise ValueError(f"{text} is not JSON")


# -- the operator back out -----------------------------------------------------------------


class SessionChannel(NamedTuple):
    """The channel a session ran: the relay's profile and seed at the start."""

    profile: ChannelProfile | None  # None: not known (`unknown` says why)
    seed: int
    unknown: str = ""  # why the profile is not known, in a few words


def session_channel(log: SessionLog) -> SessionChannel:
    """The channel profile and seed in force at the start (the first channel statistics
    that carry a profile: the relay leaves out one too long for a message)."""
    if log.channel_start is not None:
        prof, seed = log.channel_start
        if not isinstance(seed, int) or isinstance(seed, bool) or abs(seed) > MAX_SEED:
            return SessionChannel(None, 0, f"its seed is not a seed ({describe(seed)})")
        if not isinstance(prof, dict):
            return SessionChannel(None, 0, f"its profile is not a table ({describe(prof)})")
        try:
            return SessionChannel(profile_from_dict(prof, "channel/stats profile"), seed)
        except ValueError as exc:
            return SessionChannel(None, 0, str(exc))
    if len(log.stream("channel/stats")):
        return SessionChannel(None, 0, "the relay's statistics never carried its profile")
    return SessionChannel(None, 0, "no channel statistics recorded")


def session_operator(log: SessionLog) -> list[tuple[float, Vec3]]:
    """The operator's hand targets at the master's hand ticks, from 0 s, as the master would
    have written them in a CSV recording: the newest web UI hand target it had received at
    each tick (the recorder's receipt standing in for the master's). A session in which the
    master replayed a recording itself (its status said so; the browser's targets were not
    the ones it used), or without /master/hand, gives the held target of its 60 Hz states."""
    from master.tick import HAND_TIMEOUT_S
    from sessions.operator_csv import MAX_RECORDING_ROWS

    name = log.path.name
    hz = log.scenario.rates.operator_hz  # (the scenario's, validated; not the metadata's copy)
    hand = log.stream("master/hand")
    replayed = bool(np.any(log.stream("master/status").column("replaying")))
    if len(hand) and not replayed:
        t, v = hand.recv_s, hand.vectors("xyz")
        # The master lets go of a browser's hand that falls silent (HAND_TIMEOUT_S): so here.
        gaps = np.nonzero(np.diff(t) > HAND_TIMEOUT_S)[0]
        t = np.insert(t, gaps + 1, t[gaps] + HAND_TIMEOUT_S)
        v = np.insert(v, gaps + 1, 0.0, axis=0)
    else:
        st = log.stream("master/state")
        if not len(st):
            return []
        t, v = st.column("t_s"), st.vectors("hand_m")
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    t0 = math.ceil(t[0] * hz) / hz  # the first hand tick holding a target
    span = (t[-1] - t0) * hz
    if not span < MAX_RECORDING_ROWS:
        raise ValueError(
            f"{name}: the operator spans {t[-1] - t0:.0f} s, more than a recording may hold"
        )
    n = math.ceil(span - 1e-9) + 1  # through the tick that takes the last
    ticks = t0 + np.arange(n) / hz
    idx = np.searchsorted(t, ticks, side="right") - 1
    rows: list[tuple[float, Vec3]] = []
    last: Vec3 | None = None
    for k, i in enumerate(idx):
        x, y, z = (float(c) for c in v[i])
        target = (x, y, z)
        if target != last:  # a CSV row per change; the target is held until the next
            rows.append((k / hz, target))
            last = target
    return rows


# -- the figures' series and the latency breakdown -----------------------------------------


ONSET_REST_S = 0.3  # a motion starts after at least this long at rest, s
STAGE_WINDOW_S = 5.0  # each stage's onset is looked for this long after the previous one
ONSET_M = 1e-4  # q, y and ybar (the master side, m): this far from rest has moved
ONSET_Q_REST_M = 1e-3  # a replay's q: a rest is within this, a motion beyond it, m
ONSET_VEHICLE_M = 1e-3  # the vehicle (world, m): this far from where it was has moved


def _onset(t: np.ndarray, v: np.ndarray, after: float, thr: float) -> float:
    """The first time >= `after` (within STAGE_WINDOW_S) at which `v` is `thr` from its value
    at `after`; nan if none. (A window, not the whole stream: linear in the motions.)"""
    if not len(t) or not math.isfinite(after):
        return math.nan
    i0 = max(0, int(np.searchsorted(t, after, side="right")) - 1)
    i1 = int(np.searchsorted(t, after + STAGE_WINDOW_S, side="right"))
    ref = v[i0]
    seg_t, seg_v = t[i0:i1], v[i0:i1]
    moved = np.nonzero((seg_t >= after) & (np.linalg.norm(seg_v - ref, axis=1) > thr))[0]
    return float(seg_t[moved[0]]) if len(moved) else math.nan


def _arrival(sent: Stream, relayed: Stream, t_send: float) -> float:
    """When the first sample sent at or after `t_send` (or a later one: the first of them may
    be lost) arrived through the relay, s; nan if none did."""
    if not math.isfinite(t_send) or not len(sent) or not len(relayed):
        return math.nan
    i = int(np.searchsorted(sent.send_s, t_send, side="left"))
    if i >= len(sent):
        return math.nan
    seq = sent.seq[i]
    # received within the window after the send (the streams are in receipt order)
    j0 = int(np.searchsorted(relayed.recv_s, t_send, side="left"))
    j1 = int(np.searchsorted(relayed.recv_s, t_send + STAGE_WINDOW_S, side="right"))
    later = np.nonzero(relayed.seq[j0:j1] >= seq)[0]
    return float(relayed.recv_s[j0 + later[0]]) if len(later) else math.nan


def rest_onsets(t: np.ndarray, v: np.ndarray, thr: float) -> list[float]:
    """When each motion from rest began: the first value more than `thr` from one that the
    stream held (within `thr`) for at least ONSET_REST_S before it."""
    out: list[float] = []
    a = 0  # the rest's first sample
    for i in range(1, len(t)):
        if np.linalg.norm(v[i] - v[a]) > thr:
            if t[i - 1] - t[a] >= ONSET_REST_S:
                out.append(float(t[i]))
            a = i
    return out


def hand_onsets(log: SessionLog) -> tuple[list[float], bool]:
    """When each motion of the operator began (send times, s), and whether they are the hand
    target's (the web UI's /master/hand: any change after a rest) or, for an operator the
    master replays itself, q's (a move of ONSET_Q_REST_M after a rest)."""
    hand = log.stream("master/hand")
    if len(hand) >= 2:
        return rest_onsets(hand.send_s, hand.vectors("xyz"), 0.0), True
    q = log.stream("master/q")
    return rest_onsets(q.send_s, q.vectors("xyz"), ONSET_Q_REST_M), False


STAGES = (
    ("hand to q", "the hand's motion to q(k) moving, as the master sent it"),
    ("q to slave", "q(k) moving, sent, to its arrival at the slave (the channel)"),
    ("slave to y", "q(k) at the slave to y(k) moving, as the slave sent it"),
    ("y to master", "y(k) moving, sent, to its arrival at the master (the channel)"),
    ("y to force", "y(k) at the master to ybar (and so the felt force) moving"),
)


def latency_breakdown(log: SessionLog) -> list[dict[str, float]]:
    """Per motion of the operator (`hand_onsets`), the latencies of its stages, s: hand -> q
    sent -> q at the slave -> y sent -> y at the master -> ybar in the master's state; and
    to the vehicle's motion (its state's send time). Each stage's onset is the first sample
    ONSET_M (the vehicle: ONSET_VEHICLE_M) from where the stage was when the previous one
    moved. Without hand targets
    (a replay inside the master) the motions start at q and "hand to q" is nan."""
    q_m, q_r = log.stream("master/q"), log.stream("relay/q")
    y_s, y_r = log.stream("slave/y"), log.stream("relay/y")
    vs, ms = log.stream("slave/state"), log.stream("master/state")
    yb_t, yb_v = ms.send_s, ms.vectors("ybar_m")
    q_vec_t, q_vec = q_m.send_s, q_m.vectors("xyz")
    y_vec, p_vec = y_s.vectors("xyz"), vs.vectors("p")
    out = []
    onsets, from_hand = hand_onsets(log)
    for t_hand in onsets:
        t_q = _onset(q_vec_t, q_vec, t_hand, ONSET_M) if from_hand else t_hand
        t_qs = _arrival(q_m, q_r, t_q)
        t_y = _onset(y_s.send_s, y_vec, t_qs, ONSET_M)
        t_ym = _arrival(y_s, y_r, t_y)
        t_f = _onset(yb_t, yb_v, t_ym, ONSET_M)
        t_vehicle = _onset(vs.send_s, p_vec, t_qs, ONSET_VEHICLE_M)
        out.append(
            {
                "t_hand_s": t_hand,
                "hand to q": t_q - t_hand if from_hand else math.nan,  # (not measured)
                "q to slave": t_qs - t_q,
                "slave to y": t_y - t_qs,
                "y to master": t_ym - t_y,
                "y to force": t_f - t_ym,
                "hand to vehicle": t_vehicle - t_hand,
                "hand to force": t_f - t_hand,
            }
        )
    return out


def transport_latencies(log: SessionLog) -> dict[str, np.ndarray]:
    """Per stream, each message's receipt minus its send stamp, s (the relayed ones: the
    whole channel's latency)."""
    return {
        topic: log.stream(topic).recv_s - log.stream(topic).send_s
        for topic in ("master/hand", "master/q", "relay/q", "slave/y", "relay/y", "slave/state")
        if len(log.stream(topic))
    }


def latency_summary(rows: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Median, 10th and 90th percentiles of each stage over the motions, ms."""
    out: dict[str, dict[str, float]] = {}
    names = [s for s, _ in STAGES] + ["hand to vehicle", "hand to force"]
    for name in names:
        vals = np.array([r[name] for r in rows], float) * 1e3
        vals = vals[np.isfinite(vals)]
        if len(vals):
            out[name] = {
                "median_ms": float(np.median(vals)),
                "p10_ms": float(np.percentile(vals, 10)),
                "p90_ms": float(np.percentile(vals, 90)),
                "motions": len(vals),
            }
    return out


def iter_topics(log: SessionLog) -> Iterator[tuple[str, int]]:
    """(topic, messages) of the recording, by name."""
    for topic in sorted(log.streams):
        yield topic, len(log.streams[topic])
