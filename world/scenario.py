"""Teleoperation scenarios: a TOML file decoded onto the laws' own parameter records.

A scenario fixes the world, the gains and rates, the channel profile and the operator. This
module checks what concerns the world (rates that divide, a start and pads outside the
obstacles); the composer, what the ticks would refuse. Format: README.md, "Scenario format
(TOML)"; `world/scenarios/paper-task.toml` is its commented example.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, TypeVar

from channel.wire import JSON
from core.modes import MAX_VEHICLES
from core.rates import ticks_per
from core.records import (
    FieldError,
    Length,
    MaxLen,
    OneOf,
    Range,
    RecordError,
    Unit,
    check_fields,
    decode,
    encode,
    show,
)
from core.vec import Vec3
from link.impairment import read_text_file
from link.profiles import parse_toml
from master.coupling import CouplingParams
from master.hand import HandParams
from master.operator import OPERATORS
from master.tick import HAND_REACH_RADII, MasterParams
from slave.plant import MixedPlant, make_plant
from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle
from slave.smoothing_filter import FilterParams
from slave.tick import SlaveParams
from slave.virtual_point import VirtualPointParams

R = TypeVar("R")


MIN_RATE_HZ = 1.0  # slowest loop or stream rate, Hz
MAX_RATE_HZ = 100_000.0  # fastest loop or stream rate, Hz
MAX_DURATION_S = 3600.0  # longest run a scenario may ask for, s (virtual time)
WORLD_LIMIT_M = 1000.0  # largest |coordinate|, radius or influence distance, m
MAX_OBSTACLES = 100
MAX_PADS = 100
MAX_WAYPOINTS = 100
MAX_NAME_CHARS = 120  # longest scenario or pad name
MAX_CHANNEL_CHARS = 4096  # longest channel entry (a profile name or a file path)
MAX_SCENARIO_BYTES = 16 * 2**20  # largest scenario file, bytes

OBSTACLE_KINDS = ("column", "sphere")
PLANTS = ("mixed", "dynamic")


Obstacle = ColumnObstacle | SphereObstacle

# The slave clamps q(k) to this many workspace radii (Proposition 1's q_max): the wall lets the
# hand press the handle slightly past the radius (about 1.02 R at the default gains); the
# master's hand reach is the same.
Q_MAX_RADII = HAND_REACH_RADII
DEFAULT_MASS_INIT_KG = 0.8  # the tracker's initial mass estimate, kg


def obstacle_kind(ob: Obstacle) -> str:
    """ "column" or "sphere"."""
    return "column" if isinstance(ob, ColumnObstacle) else "sphere"


def obstacle_centre(ob: Obstacle) -> Vec3:
    """A sphere's centre, or a column's axis at z = 0, NED m."""
    if isinstance(ob, ColumnObstacle):
        return (ob.axis_xy_m[0], ob.axis_xy_m[1], 0.0)
    return ob.centre_m


def obstacle_contains(ob: Obstacle, point: tuple[float, ...]) -> bool:
    """Whether `point` (NED m; (north, east) on the ground, or 3D) lies inside the obstacle
    or on its surface."""
    p = (point[0], point[1], point[2] if len(point) > 2 else 0.0)
    return ob.clearance(p) <= 0.0


def describe_obstacle(ob: Obstacle) -> str:
    """A few words for error messages."""
    c = obstacle_centre(ob)
    if isinstance(ob, ColumnObstacle):
        return f"a column of radius {ob.radius_m:g} m about ({c[0]:g}, {c[1]:g})"
    return f"a sphere of radius {ob.radius_m:g} m about ({c[0]:g}, {c[1]:g}, {c[2]:g})"


Metres = Annotated[float, Range(ge=-WORLD_LIMIT_M, le=WORLD_LIMIT_M), Unit("m")]
Length_m = Annotated[float, Range(gt=0.0, le=WORLD_LIMIT_M), Unit("m")]
Positive = Annotated[float, Range(gt=0.0)]
Rate = Annotated[float, Range(ge=MIN_RATE_HZ, le=MAX_RATE_HZ), Unit("Hz")]
Name = Annotated[str, MaxLen(MAX_NAME_CHARS)]
Point3 = Annotated[Vec3, Length(3), Range(-WORLD_LIMIT_M, WORLD_LIMIT_M), Unit("m")]
Point2 = Annotated[tuple[float, float], Length(2), Range(-WORLD_LIMIT_M, WORLD_LIMIT_M), Unit("m")]


def _key(key: Any) -> str:
    """A key from the input, as shown in an error message (short, one line)."""
    return key if isinstance(key, str) and key.isprintable() and len(key) <= 60 else show(key)


@dataclass(frozen=True, slots=True)
class PadSpec:
    """A landing pad: [[pads]]."""

    name: Name = "pad"  # shown in the UI and the task log
    # (north, east) on the ground, m
    centre: Point2 = (0.0, 0.0)
    radius_m: Length_m = 0.25

    def __post_init__(self) -> None:
        check_fields(self)  # (a name's characters printable: the decoder's rule for text)


@dataclass(frozen=True, slots=True)
class RatesSpec:
    """The loops' and streams' rates: [rates], Hz."""

    master_hz: Rate = 2000.0  # master loop (device, coupling, PSPM)
    slave_hz: Rate = 1000.0  # slave loop (filter, VP, tracker, plant)
    q_send_hz: Rate = 500.0  # master -> slave sample rate
    y_send_hz: Rate = 500.0  # slave -> master sample rate
    operator_hz: Rate = 250.0  # operator hand-target update rate

    def __post_init__(self) -> None:
        check_fields(self)
        for name, rate, base in (
            ("q_send_hz", self.q_send_hz, self.master_hz),
            ("y_send_hz", self.y_send_hz, self.slave_hz),
            ("operator_hz", self.operator_hz, self.master_hz),
            ("slave_hz", self.slave_hz, self.master_hz),
        ):
            ticks_per(rate, base, name)


@dataclass(frozen=True, slots=True)
class OperatorSpec:
    """The scripted operator: [operator] (its kind a name of master.operator.OPERATORS)."""

    kind: str = "task"  # one of master.operator.OPERATORS
    speed_mps: Annotated[float, Range(gt=0.0), Unit("m/s")] = 0.5  # cruise speed aimed for
    gain: Annotated[float, Range(gt=0.0), Unit("1/s")] = 1.0  # position error to velocity
    cruise_altitude_m: Annotated[float, Range(gt=0.0), Unit("m")] = 1.0  # between goals
    push_deflection_m: Annotated[float, Range(gt=0.0), Unit("m")] = 0.07  # into an obstacle
    wiggle_amplitude_m: Annotated[float, Range(ge=0.0), Unit("m")] = 0.01  # hand amplitude
    wiggle_frequency_hz: Annotated[float, Range(gt=0.0), Unit("Hz")] = 0.7
    # a group's task: the formation's centre through these points in order, then onto the pads
    waypoints: Annotated[tuple[Point3, ...], MaxLen(MAX_WAYPOINTS)] = ()

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in OPERATORS:
            kinds = ", ".join(OPERATORS)
            raise FieldError("kind", f"must be one of {kinds} (got {show(self.kind)})")


@dataclass(frozen=True, slots=True)
class ObstacleTable:
    """An [[obstacles]] entry, as the file writes it; `obstacle()` is the potential's record."""

    kind: Annotated[str, OneOf(OBSTACLE_KINDS)] = "column"
    # the axis (north, east) of a column, the centre of a sphere
    centre: Point3 = (0.0, 0.0, 0.0)
    radius_m: Length_m = ColumnObstacle((0.0, 0.0)).radius_m
    influence_m: Length_m = ColumnObstacle((0.0, 0.0)).influence_m  # d0
    gain: Annotated[float, Range(gt=0.0), Unit("1/(m^2 s)")] = ColumnObstacle((0.0, 0.0)).gain

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.influence_m > self.radius_m:
            raise FieldError("influence_m", f"({self.influence_m:g}) must exceed radius_m")

    def obstacle(self) -> Obstacle:
        c, r, d0, g = self.centre, self.radius_m, self.influence_m, self.gain
        if self.kind == "column":
            return ColumnObstacle((c[0], c[1]), r, d0, g)
        return SphereObstacle((c[0], c[1], c[2]), r, d0, g)


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """A vehicle of a group: [[vehicles]] (docs/equations.md 14). Its mass and initial
    estimate default to [slave]'s."""

    start: Point3 = (-1.5, 0.0, 0.0)
    offset: Point3 = (0.0, 0.0, 0.0)  # its place in the formation (about the offsets' mean), m
    pad: Name = ""  # the pad it lands on ('': none)
    mass_kg: Annotated[float | None, Range(gt=0.0), Unit("kg")] = None
    mass_init_kg: Annotated[float | None, Range(gt=0.0), Unit("kg")] = None

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True, slots=True)
class GroupSpec:
    """The [group] table: the avoidance and the formation of a group's potential."""

    avoid_gain: Annotated[float, Range(ge=0.0, le=1e6), Unit("1/(m^2 s)")] = 0.0  # c_a
    avoid_distance_m: Annotated[float, Range(ge=0.0, le=10.0), Unit("m")] = 0.0  # d_a
    formation_gain: Annotated[float, Range(ge=0.0, le=100.0), Unit("1/s")] = 0.0  # k_f
    separation_m: Annotated[float, Range(ge=0.0, le=10.0), Unit("m")] = 0.0  # vehicles keep

    def __post_init__(self) -> None:
        check_fields(self)
        if self.avoid_gain > 0.0 and self.avoid_distance_m == 0.0:
            raise FieldError("avoid_distance_m", "must be > 0 where avoid_gain is")


_M = MasterParams()


@dataclass(frozen=True, slots=True)
class MasterTable:
    """The [master] table: the master's laws written down (the coupling alike on 3 axes)."""

    mass_kg: Annotated[Positive, Unit("kg")] = _M.stylus.mass_kg  # M
    B: Annotated[Positive, Unit("N s/m")] = _M.coupling.B[0]
    K1: Annotated[Positive, Unit("N/m")] = _M.coupling.K1[0]
    K: Annotated[Positive, Unit("N/m")] = _M.coupling.K[0]
    E0_J: Annotated[float, Unit("J")] = _M.E0_J
    Ebar_J: Annotated[Positive, Unit("J")] = _M.Ebar_J
    workspace_radius_m: Annotated[Positive, Unit("m")] = _M.stylus.radius_m
    force_limit_N: Annotated[Positive, Unit("N")] = _M.stylus.force_limit_N
    hand_stiffness: Annotated[float, Range(ge=0.0), Unit("N/m")] = _M.hand.K_h
    hand_damping: Annotated[float, Range(ge=0.0), Unit("N s/m")] = _M.hand.B_h
    method: str = _M.method  # a registered passivity method (master.methods)
    alpha_max: Annotated[float, Unit("N s/m")] = _M.alpha_max

    def __post_init__(self) -> None:
        check_fields(self)
        if not 0.0 <= self.E0_J <= self.Ebar_J:
            raise FieldError("E0_J", f"({self.E0_J:g}) must lie in [0, Ebar_J = {self.Ebar_J:g}]")

    @classmethod
    def of(cls, m: MasterParams) -> MasterTable:
        return cls(m.stylus.mass_kg, m.coupling.B[0], m.coupling.K1[0], m.coupling.K[0],
                   m.E0_J, m.Ebar_J, m.stylus.radius_m, m.stylus.force_limit_N, m.hand.K_h,
                   m.hand.B_h, m.method, m.alpha_max)  # fmt: skip

    def params(self) -> MasterParams:
        return MasterParams(
            coupling=CouplingParams(B=(self.B,) * 3, K1=(self.K1,) * 3, K=(self.K,) * 3),
            stylus=_M.stylus._replace(
                mass_kg=self.mass_kg,
                radius_m=self.workspace_radius_m,
                force_limit_N=self.force_limit_N,
            ),
            hand=HandParams(K_h=self.hand_stiffness, B_h=self.hand_damping),
            E0_J=self.E0_J,
            Ebar_J=self.Ebar_J,
            method=self.method,
            alpha_max=self.alpha_max,
        )


_S = SlaveParams()


@dataclass(frozen=True, slots=True)
class SlaveTable:
    """The [slave] table: the slave's laws written down (its obstacles are [[obstacles]])."""

    eta: Annotated[Positive, Unit("1/s")] = _S.vp.eta_per_s  # VP velocity per m of stylus
    filter_b: Annotated[Positive, Unit("1/s")] = _S.filt.b_prime_per_s  # b' of (22)
    mass_kg: Annotated[Positive, Unit("kg")] = _S.plant.mass_kg  # the simulated vehicle's
    mass_init_kg: Annotated[Positive, Unit("kg")] = DEFAULT_MASS_INIT_KG  # the estimate's
    adapt: bool = _S.tracker.adapt
    plant: Annotated[str, OneOf(PLANTS)] = "mixed"

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def of(cls, s: SlaveParams, mass_init_kg: float) -> SlaveTable:
        plant = "mixed" if isinstance(s.plant, MixedPlant) else "dynamic"
        return cls(s.vp.eta_per_s, s.filt.b_prime_per_s, s.plant.mass_kg, mass_init_kg,
                   s.tracker.adapt, plant)  # fmt: skip

    def params(self, obstacles: tuple[Obstacle, ...], radius_m: float) -> SlaveParams:
        return _S._replace(
            potential=PotentialSum(obstacles),
            vp=VirtualPointParams(eta_per_s=self.eta),
            filt=FilterParams(b_prime_per_s=self.filter_b),
            tracker=_S.tracker._replace(adapt=self.adapt),
            plant=make_plant(self.plant, self.mass_kg),
            q_max_m=Q_MAX_RADII * radius_m,
        )


@dataclass(frozen=True, slots=True)
class ScenarioTable:
    """A scenario file's document, as decoded (`scenario_from_dict` builds the Scenario)."""

    name: Name = "scenario"
    duration_max_s: Annotated[float, Range(gt=0.0, le=MAX_DURATION_S), Unit("s")] = 240.0
    start: Point3 = (-1.5, 0.0, -1.0)
    channel: Annotated[str, MaxLen(MAX_CHANNEL_CHARS)] = "none"
    obstacles: Annotated[tuple[ObstacleTable, ...], MaxLen(MAX_OBSTACLES)] = ()
    pads: Annotated[tuple[PadSpec, ...], MaxLen(MAX_PADS)] = ()
    rates: RatesSpec = RatesSpec()
    master: MasterTable = MasterTable()
    slave: SlaveTable = SlaveTable()
    operator: OperatorSpec = OperatorSpec()
    vehicles: Annotated[tuple[VehicleSpec, ...], MaxLen(MAX_VEHICLES)] = ()
    group: GroupSpec = GroupSpec()

    def __post_init__(self) -> None:
        check_fields(self)  # (a name's characters printable: the decoder's rule for text)
        if not self.channel:
            raise FieldError("channel", "must be a profile name or file, got ''")


@dataclass(frozen=True, slots=True)
class Scenario:
    """A scenario: the world, the laws of master and slave, the rates, channel and operator."""

    name: Name = "scenario"
    duration_max_s: Annotated[float, Range(gt=0.0, le=MAX_DURATION_S), Unit("s")] = 240.0
    start: Point3 = (-1.5, 0.0, -1.0)
    channel: Annotated[str, MaxLen(MAX_CHANNEL_CHARS)] = "none"  # profile name or file
    pads: Annotated[tuple[PadSpec, ...], MaxLen(MAX_PADS)] = ()
    rates: RatesSpec = RatesSpec()
    master: MasterParams = MasterParams()  # the master's laws
    slave: SlaveParams = SlaveParams()  # the slave's laws; its potential holds the obstacles
    mass_init_kg: Annotated[float, Range(gt=0.0), Unit("kg")] = DEFAULT_MASS_INIT_KG
    operator: OperatorSpec = OperatorSpec()
    # a group ([[vehicles]], [group]); none: one vehicle at `start` (then `start` is the mean of
    # the vehicles' starts, and `mass_init_kg` unused)
    vehicles: Annotated[tuple[VehicleSpec, ...], MaxLen(MAX_VEHICLES)] = ()
    group: GroupSpec = GroupSpec()

    @property
    def fleet(self) -> tuple[VehicleSpec, ...]:
        """Every vehicle, masses filled in: the [[vehicles]], or the one at `start`."""
        mass, init = self.slave.plant.mass_kg, self.mass_init_kg
        if not self.vehicles:
            return (VehicleSpec(self.start, (0.0, 0.0, 0.0), "", mass, init),)
        return tuple(
            replace(v, mass_kg=v.mass_kg or mass, mass_init_kg=v.mass_init_kg or init)
            for v in self.vehicles
        )

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles, as the slave's potential holds them."""
        return tuple(
            ob
            for ob in self.slave.potential.obstacles
            if isinstance(ob, ColumnObstacle | SphereObstacle)
        )

    def __post_init__(self) -> None:
        check_fields(self)  # (a name's characters printable: the decoder's rule for text)
        if not self.channel:
            raise FieldError("channel", "must be a profile name or file, got ''")
        if self.start[2] > 0.0:
            raise ValueError(
                f"start {_xyz(self.start)} is below the ground (z must be <= 0 in NED)"
            )
        if len(self.obstacles) > MAX_OBSTACLES:
            raise ValueError(f"obstacles: at most {MAX_OBSTACLES}, got {len(self.obstacles)}")
        if self.slave.q_max_m < self.master.stylus.radius_m:
            raise ValueError(
                f"the slave's q_max ({self.slave.q_max_m:g} m) must be at least the stylus "
                f"workspace radius ({self.master.stylus.radius_m:g} m)"
            )
        pads = [p.name for p in self.pads]
        for k, v in enumerate(self.vehicles):
            if v.start[2] > 0.0:
                raise ValueError(f"vehicles[{k}].start {_xyz(v.start)} is below the ground")
            if v.pad and v.pad not in pads:
                raise ValueError(
                    f"vehicles[{k}].pad: no pad named {show(v.pad)} (pads: {', '.join(pads)})"
                )
            first = next(i for i, w in enumerate(self.vehicles) if w.pad == v.pad)
            if v.pad and first < k:
                raise ValueError(f"vehicles[{k}].pad: {show(v.pad)} is vehicles[{first}]'s")
        starts = [("start", self.start)] if not self.vehicles else [
            (f"vehicles[{k}].start", v.start) for k, v in enumerate(self.vehicles)
        ]  # fmt: skip
        for i, ob in enumerate(self.obstacles):
            for key, start in starts:
                if obstacle_contains(ob, start):
                    raise ValueError(
                        f"{key} {_xyz(start)} lies inside (or on) obstacles[{i}], "
                        f"{describe_obstacle(ob)}"
                    )
                if ob.active(start):
                    raise ValueError(
                        f"{key} {_xyz(start)} lies within obstacles[{i}]'s influence "
                        f"(influence_m = {ob.influence_m:g}), {describe_obstacle(ob)}: its "
                        "potential would throw the vehicle away at the first tick"
                    )
            for j, pad in enumerate(self.pads):
                if obstacle_contains(ob, pad.centre):
                    raise ValueError(
                        f"pads[{j}] ({pad.name}): centre {_xyz(pad.centre)} lies inside "
                        f"(or on) obstacles[{i}], {describe_obstacle(ob)}"
                    )


# -- the TOML tables of the laws' records ---------------------------------------------------

Table = dict[str, float | bool | str | tuple[float, ...]]


def master_table(m: MasterParams) -> Table:
    """The [master] table that writes `m` down (the coupling's gains alike on the 3 axes)."""
    return encode(MasterTable.of(m))


def slave_table(s: SlaveParams, mass_init_kg: float) -> Table:
    """The [slave] table that writes `s` down (its obstacles are the [[obstacles]])."""
    return encode(SlaveTable.of(s, mass_init_kg))


def obstacle_table(ob: Obstacle) -> Table:
    """The [[obstacles]] entry that writes `ob` down."""
    c = obstacle_centre(ob)
    return encode(ObstacleTable(obstacle_kind(ob), c, ob.radius_m, ob.influence_m, ob.gain))


def scenario_to_dict(scn: Scenario) -> dict[str, JSON]:
    """The scenario as the TOML document that reads back to it (`scenario_from_dict`), with
    lists for arrays: what recordings embed and what the web UI draws."""

    def plain(t: Mapping[str, object]) -> dict[str, JSON]:
        out: dict[str, JSON] = {}
        for k, v in t.items():
            if isinstance(v, tuple | list):
                out[k] = [
                    [float(c) for c in x] if isinstance(x, tuple | list) else float(x) for x in v
                ]
            elif isinstance(v, bool | int | float | str) or v is None:
                out[k] = v
            else:
                raise TypeError(f"{k}: cannot write {type(v).__name__} into a scenario")
        return out

    start: dict[str, JSON] = {} if scn.vehicles else {"start": list(scn.start)}
    return {
        "name": scn.name,
        "duration_max_s": scn.duration_max_s,
        **start,
        "channel": scn.channel,
        "obstacles": [plain(obstacle_table(ob)) for ob in scn.obstacles],
        "pads": [plain(asdict(p)) for p in scn.pads],
        "rates": plain(asdict(scn.rates)),
        "master": plain(master_table(scn.master)),
        "slave": plain(slave_table(scn.slave, scn.mass_init_kg)),
        "operator": plain(asdict(scn.operator)),
    } | _group_tables(scn)


def _group_tables(scn: Scenario) -> dict[str, JSON]:
    """[[vehicles]] and [group], for a group (the vehicles' start replaces `start`)."""
    if not scn.vehicles:
        return {}
    vehicles: list[JSON] = []
    for v in scn.vehicles:
        table: dict[str, JSON] = {"start": list(v.start), "offset": list(v.offset), "pad": v.pad}
        if v.mass_kg is not None:
            table["mass_kg"] = v.mass_kg
        if v.mass_init_kg is not None:
            table["mass_init_kg"] = v.mass_init_kg
        vehicles.append(table)
    return {"vehicles": vehicles, "group": dict(asdict(scn.group))}


def _f(value: object) -> float:
    """A table's number (already checked to be one)."""
    assert isinstance(value, int | float) and not isinstance(value, bool)
    return float(value)


def _xyz(point: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{c:g}" for c in point) + ")"


_OLD_NAMES = {"strength": "gain"}  # [[obstacles]] keys of files written before the rename


def _older_forms(data: dict[str, Any], where: str) -> dict[str, Any]:
    """The document with the older spellings read as today's: an obstacle's `strength`
    (now `gain`) and the master's `pspm = true/false` (now `method`)."""
    out = dict(data)
    obstacles = out.get("obstacles")
    if isinstance(obstacles, list):
        items = []
        for i, item in enumerate(obstacles):
            if isinstance(item, dict) and "strength" in item:
                if "gain" in item:
                    raise RecordError(
                        f"{where}: obstacles[{i}]: gain and strength (its older name) are both "
                        "given"
                    )
                item = {_OLD_NAMES.get(k, k) if isinstance(k, str) else k: v
                        for k, v in item.items()}  # fmt: skip
            items.append(item)
        out["obstacles"] = items
    master = out.get("master")
    if isinstance(master, dict) and "pspm" in master:
        if "method" in master:
            raise RecordError(f"{where}: master: method and pspm (its older form) are both given")
        old = master["pspm"]
        if not isinstance(old, bool):
            raise RecordError(f"{where}: master.pspm: expected true or false, got {show(old)}")
        master = {k: v for k, v in master.items() if k != "pspm"}
        master["method"] = "pspm" if old else "none"
        out["master"] = master
    return out


def first_vehicles(scn: Scenario, n: int) -> Scenario:
    """The scenario with its first `n` vehicles (a sweep's axis); ValueError unless
    1 <= n <= its vehicles. A group's start is their mean."""
    fleet = scn.vehicles
    if not 1 <= n <= max(1, len(fleet)):
        raise ValueError(f"{scn.name} has {max(1, len(fleet))} vehicles: cannot fly {n}")
    if not fleet or n == len(fleet):
        return scn
    kept = fleet[:n]
    start = tuple(sum(v.start[k] for v in kept) / n for k in range(3))
    return replace(scn, vehicles=kept, start=start)  # type: ignore[arg-type]


def scenario_from_dict(data: dict[str, Any], where: str = "scenario") -> Scenario:
    """Map a parsed TOML document onto a Scenario (errors name `where` and the key)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a table (an object), got {show(data)}")
    doc = decode(ScenarioTable, _older_forms(data, where), where)
    obstacles = tuple(ob.obstacle() for ob in doc.obstacles)
    try:
        master = doc.master.params()
    except ValueError as exc:
        raise ValueError(f"{where}: master: {exc}") from None
    try:
        slave = doc.slave.params(obstacles, master.stylus.radius_m)
    except ValueError as exc:
        raise ValueError(f"{where}: slave: {exc}") from None
    start = doc.start
    if doc.vehicles:
        if "start" in data:
            raise ValueError(f"{where}: start: a group gives each vehicle's, in [[vehicles]]")
        n = len(doc.vehicles)
        start = tuple(sum(v.start[k] for v in doc.vehicles) / n for k in range(3))  # type: ignore[assignment]
    elif "group" in data:
        raise ValueError(f"{where}: group: a group needs its [[vehicles]]")
    try:
        scn = Scenario(doc.name, doc.duration_max_s, start, doc.channel, doc.pads, doc.rates,
                       master, slave, doc.slave.mass_init_kg, doc.operator, doc.vehicles,
                       doc.group)  # fmt: skip
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    return scn


def packaged_scenarios() -> list[str]:
    """Names of the scenarios shipped with quadteleop."""
    root = resources.files("world") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path, *, channel_anywhere: bool = False) -> Scenario:
    """A packaged scenario by name (e.g. `paper-task`) or a TOML file by path (its `channel`
    file found beside it: `_channel_beside`)."""
    text_name = str(name_or_path)
    packaged = resources.files("world") / "scenarios" / f"{text_name}.toml"
    if is_packaged_name(text_name):
        source, text = source_name(text_name), packaged.read_text(encoding="utf-8")
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ValueError(
                f"{_key(text_name)}: no such scenario file or packaged scenario "
                f"(packaged: {', '.join(packaged_scenarios())})"
            )
        source = source_name(path)
        text = read_text_file(path, "scenario file", MAX_SCENARIO_BYTES)
    if source.endswith(".json"):
        # The same document as JSON: how a recording's embedded scenario travels.
        try:
            data = json.loads(text)
        except RecursionError:
            raise ValueError(f"{source}: invalid JSON: nested too deeply") from None
        except ValueError as exc:
            raise ValueError(f"{source}: invalid JSON: {str(exc)[:200]}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{source}: a scenario must be a JSON object")
        return _channel_beside(scenario_from_dict(data, source), name_or_path, channel_anywhere)
    data = parse_toml(text, f"{source}: invalid TOML")
    return _channel_beside(scenario_from_dict(data, source), name_or_path, channel_anywhere)


def source_name(name_or_path: str | Path) -> str:
    """How errors name a scenario: its file's name (`paper-task.toml` for a packaged one)."""
    text = str(name_or_path)
    return f"{text}.toml" if is_packaged_name(text) else Path(text).name


CHANNEL_PATH_HINT = "--allow-trace-path permits it"


def _channel_beside(scn: Scenario, source: str | Path, anywhere: bool) -> Scenario:
    """A scenario file's `channel` file, found beside the scenario file: a TOML scenario (one
    from someone else) may name only a file in its own folder (no absolute path, no '..', no
    symlink leading out), unless `anywhere`; a JSON scenario too. `run` hands its scenario to
    its processes as JSON whose channel may lie anywhere: they load it with `anywhere`, as they
    never open its channel (they are given --channel, or need none). A packaged scenario's
    channel is a profile name."""
    from link.profiles import NAMED_PROFILES

    if scn.channel in NAMED_PROFILES or is_packaged_name(str(source)):
        return scn
    channel = Path(scn.channel)
    folder = Path(source).parent
    beside = folder / channel
    if anywhere:
        if not channel.is_absolute() and beside.is_file():
            return replace(scn, channel=str(beside))
        return scn
    if not (scn.channel.endswith(".toml") or "/" in scn.channel):
        return scn  # a profile's name (load_profile says which exist)
    name = Path(source).name
    if channel.is_absolute():
        raise ValueError(f"{name}: channel must be relative to its folder ({CHANNEL_PATH_HINT})")
    if ".." in channel.parts:
        raise ValueError(f"{name}: channel must not climb out of its folder ({CHANNEL_PATH_HINT})")
    try:
        inside = beside.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError):  # a symlink loop
        inside = False
    if not inside:
        raise ValueError(
            f"{name}: channel leads out of its folder by a symlink ({CHANNEL_PATH_HINT})"
        )
    return replace(scn, channel=str(beside))


def is_packaged_name(name: Any) -> bool:
    """Whether `name` is the name of a packaged scenario (e.g. `paper-task`), not a file."""
    if not (isinstance(name, str) and name and name.isprintable()) or name.endswith(
        (".toml", ".json")
    ):
        return False
    if "/" in name or "\\" in name or name.startswith("."):
        return False
    return (resources.files("world") / "scenarios" / f"{name}.toml").is_file()
