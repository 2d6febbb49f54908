"""Compact, versioned binary messages of the zenoh streams, and their validating decoders.

A 24-byte header (magic, version, kind, the sender's random epoch, sequence number, send time)
and a payload whose layout the kind fixes. A decoder never raises: on bad input it returns None
and counts the reason. A change of any layout bumps VERSION. Layouts: docs/design.md, "Keys and
wire format".
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any, Generic, NamedTuple, TypeAlias, TypeVar

from channel.messages import Sample
from core.vec import Vec3

T = TypeVar("T")
Quat = tuple[float, float, float, float]  # (w, x, y, z)
Buffer: TypeAlias = bytes | bytearray | memoryview  # what the decoders accept
# A JSON value as this code builds one to send or write (read-only views, so that a
# list[dict[str, float]] is one): what json.dumps(allow_nan=False) turns into JSON.
JSON: TypeAlias = "None | bool | int | float | str | Sequence[JSON] | Mapping[str, JSON]"
# A JSON message's object as parsed, before anyone validated it: its values are Any on
# purpose (a true boundary), and each consumer checks the fields it reads.
JSONObject: TypeAlias = dict[str, Any]

MAGIC = b"QT"
# The slave's failsafe states on the wire (channel.control.Failsafe: nominal, hover, land).
FAILSAFE_CODES = (0, 1, 2)
VERSION = 2

TELEOP_MAX_NORM_M = 10.0  # bound on |q|, |y| and the hand target (m)
POSITION_MAX_M = 1.0e4  # bound on |component| of vehicle and VP positions (m)
VELOCITY_MAX_MPS = 1.0e3  # bound on |component| of the vehicle velocity (m/s)
QUATERNION_NORM_TOL = 1.0e-3  # accepted | |quaternion| - 1 |
MASS_MAX_KG = 1.0e3  # mass estimate in (0, MASS_MAX_KG] (kg)
THRUST_MAX_N = 1.0e4  # thrust in [0, THRUST_MAX_N] (N)
JSON_MAX_BYTES = 64 * 1024  # JSON payload size limit (bytes, after the header)

_SEQ_END = 1 << 63  # first sequence number a receiver rejects
_EPOCH_END = 1 << 32
_U64_END = 1 << 64
_TELEOP_MAX_NORM2 = TELEOP_MAX_NORM_M * TELEOP_MAX_NORM_M


class Kind(IntEnum):
    """Message kind, byte 3 of the header."""

    MASTER_Q = 1  # stylus position q(k), master -> slave
    SLAVE_Y = 2  # haptic feedback y(k), slave -> master
    VEHICLE_STATE = 3  # vehicle state for the UI, ~60 Hz
    HAND_TARGET = 4  # operator's hand target, web UI -> master
    JSON = 5  # low-rate control and status: profile reconfiguration, statistics
    ECHO = 6  # the slave returns a q(k)'s seq and send time: round-trip measurement
    PROBE_PING = 7  # `quadteleop probe`: a ping (layout and decoder in channel.echo)
    PROBE_PONG = 8  # an echo's answer to a ping (channel.echo)


VEC3_KINDS = frozenset({Kind.MASTER_Q, Kind.SLAVE_Y, Kind.HAND_TARGET})
_KINDS = frozenset(int(k) for k in Kind)
_BYTES_LIKE = (bytes, bytearray, memoryview)


class Reason(StrEnum):
    """Why a decoder rejected a message."""

    TYPE = "type"  # payload not bytes-like
    SHORT = "short"  # shorter than the header
    MAGIC = "magic"  # first two bytes are not MAGIC
    VERSION = "version"  # a format version this code does not speak
    KIND = "kind"  # unknown kind byte
    WRONG_KIND = "wrong_kind"  # a valid kind, not the one expected on this stream
    LENGTH = "length"  # wrong total length for the kind
    SEQ = "seq"  # sequence number >= 2**63 (negative as int64)
    TIME = "time"  # negative send time
    NONFINITE = "nonfinite"  # NaN or infinity in a float field
    RANGE = "range"  # a finite value outside its bound
    QUATERNION = "quaternion"  # quaternion norm far from 1
    JSON_SIZE = "json_size"  # JSON payload over JSON_MAX_BYTES
    JSON = "json"  # not UTF-8 JSON (NaN/Infinity included), or nested too deep
    JSON_TYPE = "json_type"  # valid JSON whose top level is not an object
    RATE = "rate"  # over the stream's rate limit: dropped before decoding
    SIZE = "size"  # longer than any valid message: dropped before decoding
    RECORD = "record"  # a JSON object that is not a valid record of the stream's types


class Rejects:
    """Counts of rejected messages by `Reason`.

    Meant to be written by one thread (the zenoh callback that decodes); reading the counts
    from another thread gives a slightly stale but consistent-enough snapshot for statistics.
    """

    __slots__ = ("_counts",)

    def __init__(self) -> None:
        self._counts: dict[Reason, int] = {}

    def add(self, reason: Reason) -> None:
        """Count one rejection."""
        self._counts[reason] = self._counts.get(reason, 0) + 1

    def __getitem__(self, reason: Reason) -> int:
        return self._counts.get(reason, 0)

    @property
    def total(self) -> int:
        """Rejections of every reason."""
        return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        """Non-zero counts by reason name (for status JSON and logs)."""
        return {str(r): n for r, n in sorted(self._counts.items()) if n}

    def __repr__(self) -> str:
        return f"Rejects({self.as_dict()})"


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the UI draws of the slave, at about 60 Hz (NED world frame, SI units)."""

    p_world_m: Vec3  # vehicle position x (m)
    v_world_mps: Vec3  # vehicle velocity (m/s)
    q_world_body_wxyz: Quat  # attitude R_world_body as a unit quaternion, scalar first
    vp_world_m: Vec3  # virtual point p = x_d (m)
    mass_estimate_kg: float  # adaptive mass estimate mhat (kg)
    thrust_N: float  # collective thrust lambda (N)
    failsafe: int  # the slave's Failsafe (0 nominal, 1 hover, 2 land)
    tracking_error_m: float  # |x - x_d| (m)


@dataclass(frozen=True, slots=True)
class Message(Generic[T]):
    """A decoded message of any kind: header fields and the decoded payload."""

    kind: Kind  # message kind
    seq: int  # sender's sequence number, 0 <= seq < 2**63
    send_time_ns: int  # sender's time.monotonic_ns() at send time (ns)
    body: T  # Vec3 kinds: tuple of 3 floats; VEHICLE_STATE: VehicleState; JSON: dict
    epoch: int = 0  # sender's stream identity, 0 <= epoch < 2**32


HEADER = struct.Struct("<2sBBIQq")
VEC3_MESSAGE = struct.Struct("<2sBBIQq3d")
VEHICLE_STATE_MESSAGE = struct.Struct("<2sBBIQq3d3d4d3dddBd")
HEADER_SIZE = HEADER.size  # 24
VEC3_MESSAGE_SIZE = VEC3_MESSAGE.size  # 48
VEHICLE_STATE_MESSAGE_SIZE = VEHICLE_STATE_MESSAGE.size  # 153
ECHO_MESSAGE = struct.Struct("<2sBBIQqQq")
ECHO_MESSAGE_SIZE = ECHO_MESSAGE.size  # 40
MAX_MESSAGE_BYTES = HEADER_SIZE + JSON_MAX_BYTES  # no valid message is longer


def _check_header_ints(seq: int, send_time_ns: int, epoch: int = 0) -> None:
    if not 0 <= epoch < _EPOCH_END:
        raise ValueError(f"epoch must be in [0, 2**32), got {epoch}")
    if not 0 <= seq < _SEQ_END:
        raise ValueError(f"seq must be in [0, 2**63), got {seq}")
    if not 0 <= send_time_ns < _SEQ_END:
        raise ValueError(f"send_time_ns must be in [0, 2**63), got {send_time_ns}")


def encode_vec3(
    kind: Kind, seq: int, send_time_ns: int, v: Vec3 | tuple[float, ...], epoch: int = 0
) -> bytes:
    """One MASTER_Q, SLAVE_Y or HAND_TARGET message (48 bytes)."""
    if kind not in VEC3_KINDS:
        raise ValueError(f"{kind!r} does not carry a 3-vector")
    _check_header_ints(seq, send_time_ns, epoch)
    x, y, z = v
    return VEC3_MESSAGE.pack(MAGIC, VERSION, kind, epoch, seq, send_time_ns, x, y, z)


def encode_master_q(seq: int, send_time_ns: int, q_m: Vec3 | tuple[float, ...]) -> bytes:
    """MASTER_Q: the stylus position q(k) (m)."""
    return encode_vec3(Kind.MASTER_Q, seq, send_time_ns, q_m)


def encode_slave_y(seq: int, send_time_ns: int, y_m: Vec3 | tuple[float, ...]) -> bytes:
    """SLAVE_Y: the haptic feedback y(k) (m)."""
    return encode_vec3(Kind.SLAVE_Y, seq, send_time_ns, y_m)


def encode_hand_target(seq: int, send_time_ns: int, p_m: Vec3 | tuple[float, ...]) -> bytes:
    """HAND_TARGET: the operator's hand target from the web UI (m)."""
    return encode_vec3(Kind.HAND_TARGET, seq, send_time_ns, p_m)


def encode_vehicle_state(seq: int, send_time_ns: int, s: VehicleState, epoch: int = 0) -> bytes:
    """VEHICLE_STATE (153 bytes)."""
    _check_header_ints(seq, send_time_ns, epoch)
    if s.failsafe not in FAILSAFE_CODES:
        raise ValueError(f"failsafe must be a Failsafe code {FAILSAFE_CODES}, got {s.failsafe}")
    return VEHICLE_STATE_MESSAGE.pack(
        MAGIC,
        VERSION,
        Kind.VEHICLE_STATE,
        epoch,
        seq,
        send_time_ns,
        *s.p_world_m,
        *s.v_world_mps,
        *s.q_world_body_wxyz,
        *s.vp_world_m,
        s.mass_estimate_kg,
        s.thrust_N,
        s.failsafe,
        s.tracking_error_m,
    )


def encode_json(seq: int, send_time_ns: int, obj: Mapping[str, JSON], epoch: int = 0) -> bytes:
    """JSON: a JSON object (no NaN or infinities), at most JSON_MAX_BYTES once encoded."""
    if not isinstance(obj, Mapping):
        raise TypeError(f"a JSON message carries an object, got {type(obj).__name__}")
    _check_header_ints(seq, send_time_ns, epoch)
    text = json.dumps(dict(obj), allow_nan=False, separators=(",", ":"), ensure_ascii=False)
    payload = text.encode("utf-8")
    if len(payload) > JSON_MAX_BYTES:
        raise ValueError(f"JSON payload of {len(payload)} bytes exceeds {JSON_MAX_BYTES}")
    return HEADER.pack(MAGIC, VERSION, Kind.JSON, epoch, seq, send_time_ns) + payload


class _Header(NamedTuple):
    data: Buffer  # the whole message, now known to be bytes-like
    kind: int
    seq: int
    send_time_ns: int
    epoch: int


def read_header(data: object, rejects: Rejects) -> _Header | None:
    """The fields of a well-formed header, else None (the reason counted): for decoders of
    the kinds whose layout lives elsewhere (channel.echo)."""
    return _header(data, rejects)


def _header(data: object, rejects: Rejects) -> _Header | None:
    """The fields of a well-formed header, else None (reason counted)."""
    if not isinstance(data, _BYTES_LIKE):
        rejects.add(Reason.TYPE)
        return None
    if len(data) < HEADER_SIZE:
        rejects.add(Reason.SHORT)
        return None
    magic, version, kind, epoch, seq, t_ns = HEADER.unpack_from(data)
    if magic != MAGIC:
        rejects.add(Reason.MAGIC)
    elif version != VERSION:
        rejects.add(Reason.VERSION)
    elif kind not in _KINDS:
        rejects.add(Reason.KIND)
    elif seq >= _SEQ_END:
        rejects.add(Reason.SEQ)
    elif t_ns < 0:
        rejects.add(Reason.TIME)
    else:
        return _Header(data, kind, seq, t_ns, epoch)
    return None


def decode_sample(data: Buffer, kind: Kind, rejects: Rejects) -> Sample | None:
    """A 3-vector stream message of the expected `kind` as a `Sample`, or None (counted).

    The hot path of the 1-2 kHz teleoperation loops: a good message costs one unpack and one
    comparison chain; only a bad one pays for finding out why.
    """
    if type(data) is bytes and len(data) == VEC3_MESSAGE_SIZE:
        magic, version, k, epoch, seq, t_ns, x, y, z = VEC3_MESSAGE.unpack(data)
        # NaN fails every comparison and inf squares to inf: one test passes every good vector.
        if (
            k == kind
            and magic == MAGIC
            and version == VERSION
            and seq < _SEQ_END
            and t_ns >= 0
            and x * x + y * y + z * z <= _TELEOP_MAX_NORM2
        ):
            return Sample(seq, t_ns * 1e-9, (x, y, z), epoch)
    return _reject_vec3(data, kind, rejects)


def _reject_vec3(data: object, kind: Kind, rejects: Rejects) -> Sample | None:
    """The careful path of `decode_sample`: each check in order, the first failure counted."""
    h = _header(data, rejects)
    if h is None:
        return None
    buf, k, seq, t_ns, epoch = h
    if k != kind:
        rejects.add(Reason.WRONG_KIND)
        return None
    if len(buf) != VEC3_MESSAGE_SIZE:
        rejects.add(Reason.LENGTH)
        return None
    x, y, z = VEC3_MESSAGE.unpack_from(buf)[6:]
    if not x * x + y * y + z * z <= _TELEOP_MAX_NORM2:
        finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
        rejects.add(Reason.RANGE if finite else Reason.NONFINITE)
        return None
    return Sample(seq, t_ns * 1e-9, (x, y, z), epoch)  # a bytearray or memoryview that was valid


def _vehicle_state(values: tuple[Any, ...], rejects: Rejects) -> VehicleState | None:
    # `values`: struct.unpack_from's fields after the header (Any in typeshed), 16 float64s
    # and one uint8 (failsafe, index 15).
    floats = values[:15] + values[16:]
    if not all(map(math.isfinite, floats)):
        rejects.add(Reason.NONFINITE)
        return None
    p, v, q, vp = values[0:3], values[3:6], values[6:10], values[10:13]
    mass, thrust, failsafe, err = values[13:17]
    w, qx, qy, qz = q
    in_range = (
        all(abs(c) <= POSITION_MAX_M for c in p)
        and all(abs(c) <= POSITION_MAX_M for c in vp)
        and all(abs(c) <= VELOCITY_MAX_MPS for c in v)
        and 0.0 < mass <= MASS_MAX_KG
        and 0.0 <= thrust <= THRUST_MAX_N
        and 0.0 <= err <= 2.0 * POSITION_MAX_M
        and failsafe in FAILSAFE_CODES
    )
    if not in_range:
        rejects.add(Reason.RANGE)
        return None
    if not abs(math.sqrt(w * w + qx * qx + qy * qy + qz * qz) - 1.0) <= QUATERNION_NORM_TOL:
        rejects.add(Reason.QUATERNION)
        return None
    return VehicleState(p, v, q, vp, mass, thrust, failsafe, err)


def decode_vehicle_state(data: Buffer, rejects: Rejects) -> Message[VehicleState] | None:
    """A VEHICLE_STATE message, or None (reason counted)."""
    h = _header(data, rejects)
    if h is None:
        return None
    if h.kind != Kind.VEHICLE_STATE:
        rejects.add(Reason.WRONG_KIND)
        return None
    return _decode_vehicle_state_body(h.data, h.seq, h.send_time_ns, rejects, h.epoch)


def _decode_vehicle_state_body(
    data: Buffer, seq: int, t_ns: int, rejects: Rejects, epoch: int = 0
) -> Message[VehicleState] | None:
    if len(data) != VEHICLE_STATE_MESSAGE_SIZE:
        rejects.add(Reason.LENGTH)
        return None
    state = _vehicle_state(VEHICLE_STATE_MESSAGE.unpack_from(data)[6:], rejects)
    if state is None:
        return None
    return Message(Kind.VEHICLE_STATE, seq, t_ns, state, epoch)


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):  # 1e999 parses to inf without passing through parse_constant
        raise ValueError(f"{text} overflows a float")
    return x


def _decode_json_body(
    data: Buffer, seq: int, t_ns: int, rejects: Rejects, epoch: int = 0
) -> Message[JSONObject] | None:
    if len(data) - HEADER_SIZE > JSON_MAX_BYTES:
        rejects.add(Reason.JSON_SIZE)
        return None
    try:
        text = bytes(data[HEADER_SIZE:]).decode("utf-8")
        obj = json.loads(
            text,
            parse_constant=_reject_constant,
            parse_float=_finite_float,
            object_pairs_hook=_unique_keys,
        )
    except (ValueError, RecursionError):  # JSONDecodeError and UnicodeDecodeError included
        rejects.add(Reason.JSON)
        return None
    if not isinstance(obj, dict):
        rejects.add(Reason.JSON_TYPE)
        return None
    return Message(Kind.JSON, seq, t_ns, obj, epoch)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """An object with every key once: a repeated key (two "type"s, say) is not JSON we take."""
    obj = dict(pairs)
    if len(obj) != len(pairs):
        raise ValueError("a key is repeated")
    return obj


def decode_json(data: Buffer, rejects: Rejects) -> Message[JSONObject] | None:
    """A JSON message (its object as a dict), or None (reason counted)."""
    h = _header(data, rejects)
    if h is None:
        return None
    if h.kind != Kind.JSON:
        rejects.add(Reason.WRONG_KIND)
        return None
    return _decode_json_body(h.data, h.seq, h.send_time_ns, rejects, h.epoch)


def encode_echo(
    seq: int, send_time_ns: int, echo_seq: int, echo_send_time_ns: int, epoch: int = 0
) -> bytes:
    """ECHO: the sequence number and send time of the q(k) it answers."""
    _check_header_ints(seq, send_time_ns, epoch)
    _check_header_ints(echo_seq, echo_send_time_ns)
    return ECHO_MESSAGE.pack(
        MAGIC, VERSION, Kind.ECHO, epoch, seq, send_time_ns, echo_seq, echo_send_time_ns
    )


def decode_echo(data: Buffer, rejects: Rejects) -> Message[tuple[int, int]] | None:
    """An ECHO as Message(body=(echoed seq, echoed send time ns)), or None (counted)."""
    h = _header(data, rejects)
    if h is None:
        return None
    if h.kind != Kind.ECHO:
        rejects.add(Reason.WRONG_KIND)
        return None
    return _decode_echo_body(h.data, h.seq, h.send_time_ns, rejects, h.epoch)


def _decode_echo_body(
    data: Buffer, seq: int, t_ns: int, rejects: Rejects, epoch: int = 0
) -> Message[tuple[int, int]] | None:
    if len(data) != ECHO_MESSAGE_SIZE:
        rejects.add(Reason.LENGTH)
        return None
    echo_seq: int
    echo_t: int
    echo_seq, echo_t = ECHO_MESSAGE.unpack_from(data)[6:]
    if echo_seq >= _SEQ_END:
        rejects.add(Reason.SEQ)
        return None
    if echo_t < 0:
        rejects.add(Reason.TIME)
        return None
    return Message(Kind.ECHO, seq, t_ns, (echo_seq, echo_t), epoch)


AnyMessage: TypeAlias = (
    Message[Vec3] | Message[VehicleState] | Message[JSONObject] | Message[tuple[int, int]]
)


def decode(data: Buffer, rejects: Rejects) -> AnyMessage | None:
    """Any message, its kind read from the header (for relays, recorders, tools)."""
    h = _header(data, rejects)
    if h is None:
        return None
    buf, kind, seq, t_ns, epoch = h
    if kind == Kind.VEHICLE_STATE:
        return _decode_vehicle_state_body(buf, seq, t_ns, rejects, epoch)
    if kind == Kind.JSON:
        return _decode_json_body(buf, seq, t_ns, rejects, epoch)
    if kind == Kind.ECHO:
        return _decode_echo_body(buf, seq, t_ns, rejects, epoch)
    if kind in (Kind.PROBE_PING, Kind.PROBE_PONG):  # channel.echo decodes these
        rejects.add(Reason.WRONG_KIND)
        return None
    sample = decode_sample(buf, Kind(kind), rejects)
    if sample is None:
        return None
    x, y, z = sample.values  # a 3-vector kind: decode_sample checked the length
    return Message(Kind(kind), seq, t_ns, (x, y, z), epoch)
