"""Typed commands and statuses between the processes: frozen records and their one codec.

`to_json` tags a record with its name; `from_json` and `record_decoder` read it back with the
one decoder, refusing anything else. Design: docs/design.md, "Records from tables".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from functools import cache
from typing import TYPE_CHECKING, Annotated, ClassVar, TypeVar, cast

from channel.wire import JSON, Buffer, JSONObject, Message, Reason, Rejects, decode_json
from core.modes import MAX_VEHICLES, Failsafe, Feedback
from core.records import Range, RecordError, decode, resolve
from core.vec import Vec3

if TYPE_CHECKING:
    from link.profiles import ChannelProfile

__all__ = ["RecordError", "from_json", "record_decoder", "to_json"]  # (and the records)


# -- commands ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SetCoupling:
    """New gains of the coupling (28), all three axes alike; None keeps the current one."""

    tag: ClassVar[str] = "set_coupling"
    K_N_per_m: float | None = None  # coupling stiffness K, N/m
    K1_N_per_m: float | None = None  # centring stiffness K1, N/m
    B_Ns_per_m: float | None = None  # coupling damping B, N s/m


@dataclass(frozen=True, slots=True)
class StartRecording:
    """Record the operator's hand targets (into a new file under a generated name)."""

    tag: ClassVar[str] = "start_recording"


@dataclass(frozen=True, slots=True)
class StopRecording:
    """Stop recording and save."""

    tag: ClassVar[str] = "stop_recording"


@dataclass(frozen=True, slots=True)
class Replay:
    """Replay a recording of the master's recordings directory, by the name its status lists."""

    tag: ClassVar[str] = "replay"
    name: str  # a name from MasterStatus.recordings (never a path)


@dataclass(frozen=True, slots=True)
class StopReplay:
    """Back to the browser's hand."""

    tag: ClassVar[str] = "stop_replay"


@dataclass(frozen=True, slots=True)
class ResetVehicle:
    """Vehicle back to the start point, at rest."""

    tag: ClassVar[str] = "reset_vehicle"


@dataclass(frozen=True, slots=True)
class SetAdaptation:
    """Mass adaptation (11) on or off."""

    tag: ClassVar[str] = "set_adaptation"
    on: bool


@dataclass(frozen=True, slots=True)
class SetEta:
    """New eta of (21) (taken only within condition (25) with a margin)."""

    tag: ClassVar[str] = "set_eta"
    eta_per_s: float  # VP velocity per metre of master deflection, 1/s


@dataclass(frozen=True, slots=True)
class SetProfile:
    """A new channel profile for the relay (its clock, the outages' origin, restarts)."""

    tag: ClassVar[str] = "set_profile"
    profile: ChannelProfile  # validated by link.profiles (never a trace file)
    seed: int | None = None  # a new seed for its draws (None: keep the current one)


MasterCommand = SetCoupling | StartRecording | StopRecording | Replay | StopReplay


@dataclass(frozen=True, slots=True)
class OperatorFailsafe:
    """The operator's own failsafe, kept until another: LAND (descend and land now), HOVER
    (HOLD: the virtual point comes to rest where it is), NOMINAL (release: fly again)."""

    tag: ClassVar[str] = "operator_failsafe"
    mode: Failsafe


SlaveCommand = ResetVehicle | SetAdaptation | SetEta | OperatorFailsafe
MASTER_COMMANDS: tuple[type, ...] = (SetCoupling, StartRecording, StopRecording, Replay, StopReplay)
SLAVE_COMMANDS: tuple[type, ...] = (ResetVehicle, SetAdaptation, SetEta, OperatorFailsafe)


# -- statuses ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Timing:
    """A real-time loop's tick timing (lateness after each deadline), us and counts."""

    ticks: int
    p50_us: float | None
    p99_us: float | None
    p999_us: float | None
    max_us: float | None
    late: int  # ticks later than half a period
    skipped: int  # periods skipped after stalls
    cpu_percent: float | None = None  # the loop thread's CPU, % of one core since start


@dataclass(frozen=True, slots=True)
class RoundTrip:
    """q(k) -> slave -> echo on the master's clock, ms."""

    count: int
    p50_ms: float | None
    p99_ms: float | None
    p999_ms: float | None
    max_ms: float | None


@dataclass(frozen=True, slots=True)
class Refusal:
    """The latest command a process refused, and why."""

    cmd: str
    reason: str


@dataclass(frozen=True, slots=True)
class MasterStatus:
    """The master process, at 2 Hz (and once more, `final`, as it stops)."""

    tag: ClassVar[str] = "master_status"
    t_s: float  # master time, s
    device: str  # "stylus", "omega3" or "replay"
    timing: Timing
    feedback: Feedback
    y_age_s: float | None  # age of the newest fresh y(k), s (None: none yet)
    energy_J: float  # PSPM reservoir E now, J
    reservoir_min_J: float  # its minimum, J
    operator_energy_J: float  # int f^T q' dt of the (simulated) hand, J
    operator_energy_min_J: float  # its minimum, J
    max_force_N: float  # largest hand force, N
    hand_clamped: int  # hand targets clamped to the reach
    force_limited: int  # ticks whose force (28) exceeded the actuator's limit
    force_shortfall_J: float  # energy the limited force failed to absorb, charged to PSPM, J
    feedback_stale_s: float | None  # when the feedback last went stale, master time s
    feedback_resume_s: float | None  # when it last came back from stale, master time s
    receptions: int  # y(k) taken by PSPM
    modulated: int  # of which PSPM modulated
    q_sent: int  # q(k) published
    y_received: int  # y(k) accepted by the receiver
    y_unique: int  # distinct y(k) of the followed stream
    hand_received: int  # hand targets accepted
    rejects: dict[str, dict[str, int]]  # stream -> reason -> count
    refused: Refusal | None
    refusals: int
    gains: dict[str, float]  # "K", "K1", "B" now
    gain_limits: dict[str, tuple[float, float]]  # their bounds
    recording: str | None  # the recording being written (None: not recording)
    recordings: tuple[str, ...]  # names that Replay accepts
    replay_done: bool | None  # None: no replay
    round_trip: RoundTrip
    final: bool = False


@dataclass(frozen=True, slots=True)
class SlaveStatus:
    """The slave process, at 2 Hz (and once more, `final`, as it stops)."""

    tag: ClassVar[str] = "slave_status"
    t_s: float  # slave time, s
    failsafe: Failsafe
    q_age_s: float  # age of the newest fresh q(k), s
    timing: Timing
    x_m: Vec3  # vehicle position, NED m
    v_mps: Vec3  # vehicle velocity, NED m/s
    mass_estimate_kg: float
    min_clearance_m: float | None  # None without obstacles
    rms_tracking_error_m: float | None  # None before the first tick
    failsafe_hover_s: float | None  # when the failsafe last entered hover, slave time s
    failsafe_land_s: float | None  # ... land, s
    failsafe_resume_s: float | None  # ... last resumed, s
    y_sent: int
    q_received: int
    q_unique: int
    q_rejected: int
    q_clamped: int
    q_max_m: float
    rejects: dict[str, dict[str, int]]
    refused: Refusal | None
    refusals: int
    eta_per_s: float
    eta_limits: tuple[float, float]
    operator_failsafe: Failsafe = Failsafe.NOMINAL  # the operator's LAND or HOLD, if any
    final: bool = False
    # A group (x_m, v_mps, mass_estimate_kg above are vehicles[0]'s; every vehicle's state
    # is on its own key, channel.keys.Keys.vehicle_state)
    vehicles: Annotated[int, Range(1, MAX_VEHICLES)] = 1
    vehicle_distance_min_m: float | None = None  # least distance between two vehicles, m
    formation_error_rms_m: float | None = None  # the VPs' formation error, RMS, m
    # how far the simulated vehicles are behind the clock after a stall (catching up), s,
    # and the ticks never simulated (a stall longer than the catch-up replays)
    behind_s: Annotated[float, Range(ge=0.0)] = 0.0
    ticks_dropped: Annotated[int, Range(ge=0)] = 0


@dataclass(frozen=True, slots=True)
class LinkStats:
    """One direction of the relay (q: master to slave, y: slave to master), since it was set."""

    received: int  # samples that reached the relay
    rejected: int  # of which malformed or oversized: never forwarded
    dropped: int  # of which the impairment dropped (its loss model or an outage)
    outage_dropped: int  # of which an outage dropped
    overflow: int  # of which the relay's queue limits dropped
    forwarded: int  # copies sent on (duplicates included)
    drop_rate: float | None  # dropped / received: the impairment's realised loss at the relay
    delay_mean_ms: float | None  # the drawn delays' statistics, ms
    delay_std_ms: float | None
    delay_min_ms: float | None
    delay_max_ms: float | None
    end_to_end_mean_ms: float | None  # send to forward, as the relay sees it, ms
    timer_error_p50_us: float | None  # forward time minus the drawn one, us
    timer_error_p99_us: float | None
    timer_error_max_us: float | None
    outage: bool  # this direction is down now


@dataclass(frozen=True, slots=True)
class ChannelStats:
    """The channel relay, at 2 Hz."""

    tag: ClassVar[str] = "channel_stats"
    profile_name: str
    profile: ChannelProfile | None  # the profile in force (None: too long for a message)
    seed: int
    link_time_s: float  # time on the link's clock (its outages' origin), s
    q: LinkStats
    y: LinkStats
    in_flight: int  # copies waiting for their delivery time
    rejects: dict[str, int]  # wire rejections by reason
    refused: Refusal | None  # the latest refused reconfiguration
    refusals: int


@dataclass(frozen=True, slots=True)
class MasterState:
    """The master's fast state for the UI (60 Hz)."""

    tag: ClassVar[str] = "master_state"
    t_s: float
    q_m: Vec3  # handle position, m
    hand_m: Vec3  # held hand target, m
    force_N: Vec3  # coupling force on the device, N
    hand_force_N: Vec3  # the hand's force on the device, N
    ybar_m: Vec3  # PSPM's held set position, m
    energy_J: float
    feedback: Feedback


def optional(x: float) -> float | None:
    """A monitor's time as a status carries it: None for nan (never happened)."""
    return None if math.isnan(x) else x


def nan_if_none(x: float | None) -> float:
    """The inverse of `optional`."""
    return math.nan if x is None else x


# -- the codec -----------------------------------------------------------------------------

R = TypeVar("R")


def from_json(body: object, accepted: tuple[type[R], ...]) -> R:
    """The record that `body` (a parsed JSON object) encodes, if it is one of `accepted`:
    decoded by the one decoder (`core.records.decode`, the records' own annotations), so every
    field is checked as a file's key is. RecordError (one line naming the record and the field)
    otherwise."""
    if not isinstance(body, dict):
        raise RecordError("a record must be a JSON object")
    tag = body.get("type")
    for cls in accepted:
        if _tag(cls) == tag:
            try:
                return decode(cls, body, cls.__name__, ignore=("type",))
            except NameError:  # a record that holds a profile, read for the first time
                _resolve_profile()
                return decode(cls, body, cls.__name__, ignore=("type",))
    names = ", ".join(_tag(c) for c in accepted)
    raise RecordError(f"type {str(tag)[:40]!r} is not one of {names}")


def to_json(record: object) -> JSONObject:
    """The record as one JSON object {"type": tag, field: value, ...} (non-finite: null)."""
    body: JSONObject = {"type": _tag(type(record))}
    fields = _plain(record)
    assert isinstance(fields, dict)
    body.update(fields)
    return body


def record_decoder(
    accepted: tuple[type[R], ...],
) -> Callable[[Buffer, Rejects], Message[R] | None]:
    """A decoder for `subscribe_latest`: a JSON message whose object is one of `accepted`."""

    def decode(data: Buffer, rejects: Rejects) -> Message[R] | None:
        msg = decode_json(data, rejects)
        if msg is None:
            return None
        try:
            record = from_json(msg.body, accepted)
        except RecordError:
            rejects.add(Reason.RECORD)
            return None
        return Message(msg.kind, msg.seq, msg.send_time_ns, record, msg.epoch)

    return decode


def _tag(cls: type) -> str:
    tag = getattr(cls, "tag", None)
    if not isinstance(tag, str):
        raise TypeError(f"{cls.__name__} is not a record of channel.control")
    return tag


def _plain(value: object) -> JSON:
    if type(value).__name__ == "ChannelProfile" and hasattr(value, "to_dict"):
        return cast(JSON, value.to_dict())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, IntEnum):
        return int(value)
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    raise TypeError(f"cannot encode {type(value).__name__}")


@cache
def _resolve_profile() -> None:
    # ChannelProfile is imported only where a record that holds one is read: the master and
    # slave processes never pay for link.profiles.
    from link.profiles import ChannelProfile

    resolve("ChannelProfile", ChannelProfile)
