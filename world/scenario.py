"""Teleoperation scenarios: a TOML file mapped onto the laws' own parameter records.

A scenario fixes the world (obstacles, landing pads, start point), the gains and rates of
master and slave, the channel profile and the operator. It holds the laws' own records, built
once here: `master` is the master's `MasterParams` (coupling, stylus, hand, reservoir),
`slave` the slave's `SlaveParams` (its potential holds the obstacles, as `ColumnObstacle` and
`SphereObstacle`; its q_max is Q_MAX_RADII workspace radii), so every default lives in one
place, the record, and every quantity has the record's one name and unit. The TOML tables
below are how those records are written down (`scenario_to_dict` writes them back, for
recordings and the web UI). Every table and key is optional (defaults: the records'; README.md,
"Scenario format (TOML)"); unknown keys and out-of-range values are rejected with one line
naming the file and the key. The format (all lengths in metres, NED: z down, so an altitude
of 1 m is z = -1):

    name = "paper-task"
    duration_max_s = 240.0          # the run stops here if the task is not done
    start = [-1.5, 0.0, -1.0]       # start point, the vehicle starts there at rest (NED)
    channel = "paper-35ms"          # a profile name or a TOML file (see link/profiles.py)

    [[obstacles]]                   # any number; their potentials add
    kind = "column"                 # "column" (vertical, infinite) or "sphere"
    centre = [0.0, 0.0, 0.0]        # axis (north, east) for a column, centre for a sphere
    radius_m = 0.3
    influence_m = 0.65              # d0: the potential acts closer than this to the centre/axis
    gain = 100.0                    # c in phi = (c/4)(d0 - d)^4, 1/(m^2 s) ("strength" in
                                    # files written before this name, still read)

    [[pads]]
    name = "pad 1"
    centre = [1.2, 1.2]             # (north, east) on the ground
    radius_m = 0.25

    [rates]                         # Hz
    master_hz = 2000.0
    slave_hz = 1000.0
    q_send_hz = 500.0               # master -> slave
    y_send_hz = 500.0               # slave -> master
    operator_hz = 250.0             # the operator updates its hand target at this rate

    [master]                        # device, coupling (28), PSPM and hand
    mass_kg = 0.25                  # M
    B = 4.0                         # N s/m
    K1 = 40.0                       # N/m
    K = 150.0                       # N/m
    E0_J = 0.05
    Ebar_J = 0.1
    workspace_radius_m = 0.08
    force_limit_N = 12.0
    hand_stiffness = 200.0          # N/m
    hand_damping = 4.0              # N s/m
    method = "pspm"                 # none (y used directly: unsafe), pspm (the paper) or tdpa
    alpha_max = 30.0                # tdpa: the most damping its controller adds, N s/m

    [slave]
    eta = 10.0                      # 1/s: VP velocity per metre of stylus deflection
    filter_b = 10.0                 # b' of the critically damped filter (22); k' = b'^2
    mass_kg = 0.8                   # true mass of the simulated vehicle
    mass_init_kg = 0.8              # initial estimate (in the air near obstacles: within 1 %)
    adapt = true
    plant = "mixed"                 # or "dynamic"

    [operator]
    kind = "task"                   # "task" (the paper's task), "wiggle", "idle"
    speed_mps = 0.5                 # cruise speed the operator aims for
    gain = 1.0                      # 1/s: position error to commanded velocity
    cruise_altitude_m = 1.0
    push_deflection_m = 0.07        # how far the stylus is pushed into an obstacle
    wiggle_amplitude_m = 0.01       # "wiggle": a sinusoidal hand motion along north
    wiggle_frequency_hz = 0.7

Bounds beyond each field's own: every number finite; each rate in [MIN_RATE_HZ, MAX_RATE_HZ]
and dividing the rate it is derived from; duration_max_s at most MAX_DURATION_S; coordinates,
radii and influence within WORLD_LIMIT_M; at most MAX_OBSTACLES obstacles and MAX_PADS pads;
names at most MAX_NAME_CHARS printable characters. The start must lie above (or on) the
ground and outside every obstacle (not on its surface either); no pad's centre may lie
inside an obstacle. A start in the air near obstacles needs mass_init_kg within
LIFTOFF_TOLERANCE (1 %) of mass_kg: only a lift-off measures the mass (slave.leash). A file
that is not UTF-8, not TOML (or JSON) or larger than MAX_SCENARIO_BYTES is refused in one line
naming it.
"""

from __future__ import annotations

import functools
import json
import math
import reprlib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, TypeGuard, TypeVar

from channel.wire import JSON
from core.rates import ticks_per
from core.vec import Vec3
from link.impairment import read_text_file
from link.profiles import parse_toml
from master.coupling import CouplingParams
from master.hand import HandParams
from master.tick import HAND_REACH_RADII, MasterParams, master_tick_params
from slave.leash import LIFTOFF_TOLERANCE
from slave.plant import MixedPlant, make_plant
from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle
from slave.smoothing_filter import FilterParams
from slave.tick import SlaveParams, slave_tick_params
from slave.virtual_point import VirtualPointParams

R = TypeVar("R")


MIN_RATE_HZ = 1.0  # slowest loop or stream rate, Hz
MAX_RATE_HZ = 100_000.0  # fastest loop or stream rate, Hz
MAX_DURATION_S = 3600.0  # longest run a scenario may ask for, s (virtual time)
WORLD_LIMIT_M = 1000.0  # largest |coordinate|, radius or influence distance, m
MAX_OBSTACLES = 100
MAX_PADS = 100
MAX_NAME_CHARS = 120  # longest scenario or pad name
MAX_CHANNEL_CHARS = 4096  # longest channel entry (a profile name or a file path)
MAX_SCENARIO_BYTES = 16 * 2**20  # largest scenario file, bytes

OBSTACLE_KINDS = ("column", "sphere")
OPERATOR_KINDS = ("task", "wiggle", "idle")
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


@dataclass(frozen=True, slots=True)
class PadSpec:
    name: str = "pad"  # shown in the UI and the task log
    centre: tuple[float, float] = (0.0, 0.0)  # (north, east) on the ground, m
    radius_m: float = 0.25  # m

    def __post_init__(self) -> None:
        _name("name", self.name)
        _point("centre", self.centre, 2)
        _positive("radius_m", self.radius_m, WORLD_LIMIT_M)


@dataclass(frozen=True, slots=True)
class RatesSpec:
    master_hz: float = 2000.0  # master loop (device, coupling, PSPM), Hz
    slave_hz: float = 1000.0  # slave loop (filter, VP, tracker, plant), Hz
    q_send_hz: float = 500.0  # master -> slave sample rate, Hz
    y_send_hz: float = 500.0  # slave -> master sample rate, Hz
    operator_hz: float = 250.0  # operator hand-target update rate, Hz

    def __post_init__(self) -> None:
        for f in fields(self):
            rate = getattr(self, f.name)
            if not (_is_number(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
                raise ValueError(
                    f"{f.name} must lie in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {_show(rate)}"
                )
        for name, rate, base in (
            ("q_send_hz", self.q_send_hz, self.master_hz),
            ("y_send_hz", self.y_send_hz, self.slave_hz),
            ("operator_hz", self.operator_hz, self.master_hz),
            ("slave_hz", self.slave_hz, self.master_hz),
        ):
            ticks_per(rate, base, name)


@dataclass(frozen=True, slots=True)
class OperatorSpec:
    kind: str = "task"  # "task", "wiggle" or "idle"
    speed_mps: float = 0.5  # cruise speed aimed for, m/s
    gain: float = 1.0  # position error to commanded velocity, 1/s
    cruise_altitude_m: float = 1.0  # altitude between goals, m
    push_deflection_m: float = 0.07  # stylus deflection pushed into an obstacle, m
    wiggle_amplitude_m: float = 0.01  # wiggle: hand-target amplitude, m
    wiggle_frequency_hz: float = 0.7  # wiggle: frequency, Hz

    def __post_init__(self) -> None:
        _choice("kind", self.kind, OPERATOR_KINDS)
        for name in ("speed_mps", "gain", "cruise_altitude_m", "push_deflection_m"):
            _positive(name, getattr(self, name))
        if not self.wiggle_amplitude_m >= 0.0:
            raise ValueError("wiggle_amplitude_m must be >= 0")
        _positive("wiggle_frequency_hz", self.wiggle_frequency_hz)


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str = "scenario"
    duration_max_s: float = 240.0  # stop here if the task is not done, s
    start: Vec3 = (-1.5, 0.0, -1.0)  # start point, NED m
    channel: str = "none"  # channel profile name or file
    pads: tuple[PadSpec, ...] = ()
    rates: RatesSpec = field(default_factory=RatesSpec)
    master: MasterParams = MasterParams()  # the master's laws
    slave: SlaveParams = SlaveParams()  # the slave's laws; its potential holds the obstacles
    mass_init_kg: float = DEFAULT_MASS_INIT_KG  # the tracker's initial mass estimate, kg
    operator: OperatorSpec = field(default_factory=OperatorSpec)

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles, as the slave's potential holds them."""
        return tuple(
            ob
            for ob in self.slave.potential.obstacles
            if isinstance(ob, ColumnObstacle | SphereObstacle)
        )

    def __post_init__(self) -> None:
        _name("name", self.name)
        _positive("duration_max_s", self.duration_max_s, MAX_DURATION_S)
        if not (isinstance(self.channel, str) and 0 < len(self.channel) <= MAX_CHANNEL_CHARS):
            raise ValueError(f"channel must be a profile name or file, got {_show(self.channel)}")
        _point("start", self.start, 3)
        _positive("mass_init_kg", self.mass_init_kg)
        if self.start[2] > 0.0:
            raise ValueError(
                f"start {_xyz(self.start)} is below the ground (z must be <= 0 in NED)"
            )
        if len(self.obstacles) > MAX_OBSTACLES:
            raise ValueError(f"obstacles: at most {MAX_OBSTACLES}, got {len(self.obstacles)}")
        if len(self.pads) > MAX_PADS:
            raise ValueError(f"pads: at most {MAX_PADS}, got {len(self.pads)}")
        if self.slave.q_max_m < self.master.stylus.radius_m:
            raise ValueError(
                f"the slave's q_max ({self.slave.q_max_m:g} m) must be at least the stylus "
                f"workspace radius ({self.master.stylus.radius_m:g} m)"
            )
        for i, ob in enumerate(self.obstacles):
            if obstacle_contains(ob, self.start):
                raise ValueError(
                    f"start {_xyz(self.start)} lies inside (or on) obstacles[{i}], "
                    f"{describe_obstacle(ob)}"
                )
            if ob.active(self.start):
                raise ValueError(
                    f"start {_xyz(self.start)} lies within obstacles[{i}]'s influence "
                    f"(influence_m = {ob.influence_m:g}), {describe_obstacle(ob)}: its potential "
                    "would throw the vehicle away at the first tick"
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
    return {
        "mass_kg": m.stylus.mass_kg,
        "B": m.coupling.B[0],
        "K1": m.coupling.K1[0],
        "K": m.coupling.K[0],
        "E0_J": m.E0_J,
        "Ebar_J": m.Ebar_J,
        "workspace_radius_m": m.stylus.radius_m,
        "force_limit_N": m.stylus.force_limit_N,
        "hand_stiffness": m.hand.K_h,
        "hand_damping": m.hand.B_h,
        "method": m.method,
        "alpha_max": m.alpha_max,
    }


def _master_record(t: Table) -> MasterParams:
    for name in ("mass_kg", "B", "K1", "K", "Ebar_J", "workspace_radius_m", "force_limit_N"):
        _positive(name, t[name])
    if not 0.0 <= _f(t["E0_J"]) <= _f(t["Ebar_J"]):
        raise ValueError(f"E0_J ({t['E0_J']}) must lie in [0, Ebar_J = {t['Ebar_J']}]")
    for name in ("hand_stiffness", "hand_damping"):
        if not _f(t[name]) >= 0.0:
            raise ValueError(f"{name} must be >= 0")
    default = MasterParams()
    return MasterParams(
        coupling=CouplingParams(B=(_f(t["B"]),) * 3, K1=(_f(t["K1"]),) * 3, K=(_f(t["K"]),) * 3),
        stylus=default.stylus._replace(
            mass_kg=_f(t["mass_kg"]),
            radius_m=_f(t["workspace_radius_m"]),
            force_limit_N=_f(t["force_limit_N"]),
        ),
        hand=HandParams(K_h=_f(t["hand_stiffness"]), B_h=_f(t["hand_damping"])),
        E0_J=_f(t["E0_J"]),
        Ebar_J=_f(t["Ebar_J"]),
        method=str(t["method"]),
        alpha_max=_f(t["alpha_max"]),
    )


def slave_table(s: SlaveParams, mass_init_kg: float) -> Table:
    """The [slave] table that writes `s` down (its obstacles are the [[obstacles]])."""
    return {
        "eta": s.vp.eta_per_s,
        "filter_b": s.filt.b_prime_per_s,
        "mass_kg": s.plant.mass_kg,
        "mass_init_kg": mass_init_kg,
        "adapt": s.tracker.adapt,
        "plant": "mixed" if isinstance(s.plant, MixedPlant) else "dynamic",
    }


def _slave_record(t: Table, obstacles: tuple[Obstacle, ...], radius_m: float) -> SlaveParams:
    for name in ("eta", "filter_b", "mass_kg", "mass_init_kg"):
        _positive(name, t[name])
    _choice("plant", str(t["plant"]), PLANTS)
    default = SlaveParams()
    return default._replace(
        potential=PotentialSum(obstacles),
        vp=VirtualPointParams(eta_per_s=_f(t["eta"])),
        filt=FilterParams(b_prime_per_s=_f(t["filter_b"])),
        tracker=default.tracker._replace(adapt=bool(t["adapt"])),
        plant=make_plant(str(t["plant"]), _f(t["mass_kg"])),
        q_max_m=Q_MAX_RADII * radius_m,
    )


def obstacle_table(ob: Obstacle) -> Table:
    """The [[obstacles]] entry that writes `ob` down."""
    return {
        "kind": obstacle_kind(ob),
        "centre": obstacle_centre(ob),
        "radius_m": ob.radius_m,
        "influence_m": ob.influence_m,
        "gain": ob.gain,
    }


def _obstacle_record(t: Table) -> Obstacle:
    _choice("kind", str(t["kind"]), OBSTACLE_KINDS)
    centre = t["centre"]
    assert isinstance(centre, tuple)
    _point("centre", centre, 3)
    _positive("radius_m", t["radius_m"], WORLD_LIMIT_M)
    _positive("gain", t["gain"])
    _positive("influence_m", t["influence_m"], WORLD_LIMIT_M)
    r, d0, c = _f(t["radius_m"]), _f(t["influence_m"]), _f(t["gain"])
    if not d0 > r:
        raise ValueError(f"influence_m ({d0}) must exceed radius_m")
    if t["kind"] == "column":
        return ColumnObstacle((centre[0], centre[1]), r, d0, c)
    return SphereObstacle((centre[0], centre[1], centre[2]), r, d0, c)


def scenario_to_dict(scn: Scenario) -> dict[str, JSON]:
    """The scenario as the TOML document that reads back to it (`scenario_from_dict`), with
    lists for arrays: what recordings embed and what the web UI draws."""

    def plain(t: Mapping[str, object]) -> dict[str, JSON]:
        out: dict[str, JSON] = {}
        for k, v in t.items():
            if isinstance(v, tuple):
                out[k] = [float(x) for x in v]
            elif isinstance(v, bool | int | float | str) or v is None:
                out[k] = v
            else:
                raise TypeError(f"{k}: cannot write {type(v).__name__} into a scenario")
        return out

    return {
        "name": scn.name,
        "duration_max_s": scn.duration_max_s,
        "start": list(scn.start),
        "channel": scn.channel,
        "obstacles": [plain(obstacle_table(ob)) for ob in scn.obstacles],
        "pads": [plain(asdict(p)) for p in scn.pads],
        "rates": plain(asdict(scn.rates)),
        "master": plain(master_table(scn.master)),
        "slave": plain(slave_table(scn.slave, scn.mass_init_kg)),
        "operator": plain(asdict(scn.operator)),
    }


def _f(value: object) -> float:
    """A table's number (already checked to be one)."""
    assert isinstance(value, int | float) and not isinstance(value, bool)
    return float(value)


_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_repr.maxlist = _repr.maxdict = 6


def _show(value: Any) -> str:
    """A short one-line repr of a value from the input, for error messages."""
    return _repr.repr(value)


def _xyz(point: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{c:g}" for c in point) + ")"


def _is_number(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive(name: str, value: object, limit: float = math.inf) -> None:
    if not (_is_number(value) and 0 < value <= limit):
        bound = "> 0" if limit == math.inf else f"in (0, {limit:g}]"
        raise ValueError(f"{name} must be a finite number {bound}, got {_show(value)}")


def _point(name: str, value: Any, n: int) -> None:
    if not (
        isinstance(value, tuple)
        and len(value) == n
        and all(_is_number(c) and abs(c) <= WORLD_LIMIT_M for c in value)
    ):
        raise ValueError(
            f"{name} must be {n} finite numbers within +-{WORLD_LIMIT_M:g} m, got {_show(value)}"
        )


def _name(name: str, value: Any) -> None:
    if not (isinstance(value, str) and len(value) <= MAX_NAME_CHARS and value.isprintable()):
        raise ValueError(
            f"{name} must be at most {MAX_NAME_CHARS} printable characters, got {_show(value)}"
        )


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {_show(value)}")


def _coerce(where: str, default: Any, value: Any) -> Any:
    """Check `value` against the type of the field's default and convert lists to tuples."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {_show(value)}")
        return value
    if isinstance(default, float | int):
        number = _float(value)
        if number is None:
            raise ValueError(f"{where} must be a finite number, got {_show(value)}")
        return number
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {_show(value)}")
        return value
    if isinstance(default, tuple):
        coords = [_float(c) for c in value] if isinstance(value, list) else []
        if len(coords) != len(default) or None in coords:
            raise ValueError(
                f"{where} must be a list of {len(default)} finite numbers, got {_show(value)}"
            )
        return tuple(coords)
    raise ValueError(f"{where}: unsupported value {_show(value)}")


def _float(value: Any) -> float | None:
    """float(value) for a finite int or float (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the float range
        return None
    return number if math.isfinite(number) else None


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    defaults = cls()
    known = {f.name for f in fields(cls)}
    kwargs = {}
    for key, value in table.items():
        if key not in known:
            raise ValueError(
                f"{where}.{_key(key)}: unknown key (known: {', '.join(sorted(known))})"
            )
        kwargs[key] = _coerce(f"{where}.{key}", getattr(defaults, key), value)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _key(key: Any) -> str:
    """A key from the input, as shown in an error message (short, one line)."""
    return key if isinstance(key, str) and key.isprintable() and len(key) <= 60 else _show(key)


def _build_table(defaults: Table, table: Any, where: str, aliases: Mapping[str, str]) -> Table:
    """`defaults` updated by `table`'s keys, each checked against its default's type."""
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    values = dict(defaults)
    known = sorted(defaults)
    for key, value in table.items():
        name = aliases.get(key, key) if isinstance(key, str) else key
        if name not in defaults:
            raise ValueError(f"{where}.{_key(key)}: unknown key (known: {', '.join(known)})")
        values[name] = _coerce(f"{where}.{key}", defaults[name], value)
    return values


def _record(build: Callable[[], R], where: str) -> R:
    try:
        return build()
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


_TABLES = {"rates": RatesSpec, "operator": OperatorSpec}
_LAWS = ("master", "slave")
_OLD_NAMES = {"strength": "gain"}  # [[obstacles]] keys of files written before the rename


def scenario_from_dict(data: dict[str, Any], where: str = "scenario") -> Scenario:
    """Map a parsed TOML document onto a Scenario (errors name `where` and the key)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a table (an object), got {_show(data)}")
    defaults = Scenario()
    kwargs: dict[str, Any] = {}
    tables: dict[str, Any] = {}
    obstacles: tuple[Obstacle, ...] = ()
    for key, value in data.items():
        if key in _TABLES:
            kwargs[key] = _build(_TABLES[key], value, f"{where}: {key}")
        elif key in _LAWS:
            tables[key] = value
        elif key in ("obstacles", "pads"):
            if not isinstance(value, list):
                raise ValueError(f"{where}: {key} must be an array of tables ([[{key}]])")
            limit = MAX_OBSTACLES if key == "obstacles" else MAX_PADS
            if len(value) > limit:
                raise ValueError(f"{where}: {key}: at most {limit}, got {len(value)}")
            if key == "pads":
                kwargs[key] = tuple(
                    _build(PadSpec, item, f"{where}: {key}[{i}]") for i, item in enumerate(value)
                )
                continue
            default_ob = obstacle_table(ColumnObstacle((0.0, 0.0)))
            items = []
            for i, item in enumerate(value):
                at = f"{where}: {key}[{i}]"
                if isinstance(item, dict) and {"gain", "strength"} <= set(item):
                    raise ValueError(f"{at}: gain and strength (its older name) are both given")
                t = _build_table(default_ob, item, at, _OLD_NAMES)
                items.append(_record(functools.partial(_obstacle_record, t), at))
            obstacles = tuple(items)
        elif key in ("name", "duration_max_s", "start", "channel"):
            kwargs[key] = _coerce(f"{where}: {key}", getattr(defaults, key), value)
        else:
            raise ValueError(f"{where}: {_key(key)}: unknown key")
    at = f"{where}: master"
    mtable = tables.get("master", {})
    if isinstance(mtable, dict) and "pspm" in mtable:  # the older form of `method`
        if "method" in mtable:
            raise ValueError(f"{at}: method and pspm (its older form) are both given")
        old = mtable["pspm"]
        if not isinstance(old, bool):
            raise ValueError(f"{at}.pspm: expected true or false, got {_show(old)}")
        mtable = {k: v for k, v in mtable.items() if k != "pspm"}
        mtable["method"] = "pspm" if old else "none"
    mt = _build_table(master_table(defaults.master), mtable, at, {})
    master = _record(lambda: _master_record(mt), at)
    at = f"{where}: slave"
    st = _build_table(
        slave_table(defaults.slave, defaults.mass_init_kg), tables.get("slave", {}), at, {}
    )
    radius = master.stylus.radius_m
    slave = _record(lambda: _slave_record(st, obstacles, radius), at)
    try:
        scn = Scenario(**kwargs, master=master, slave=slave, mass_init_kg=_f(st["mass_init_kg"]))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    _check_runs(scn, where)
    return scn


def _check_runs(scn: Scenario, where: str) -> None:
    """What the ticks will check, checked now, naming the file and the table: the coupling's
    sampled damping at master_hz, the slave's laws (eta, Proposition 1 for the workspace, the
    tracker, the filter at slave_hz) and the initial mass estimate."""
    r = scn.rates
    try:
        master_tick_params(
            scn.master, rate_hz=r.master_hz, q_send_hz=r.q_send_hz, hand_hz=r.operator_hz
        )
    except ValueError as exc:
        raise ValueError(f"{where}: master: {exc}") from None
    lo, hi = scn.slave.limits.mass_bounds_kg
    if not lo <= scn.mass_init_kg <= hi:
        raise ValueError(
            f"{where}: slave.mass_init_kg = {scn.mass_init_kg:g} is outside the tracker's "
            f"mass bounds [{lo:g}, {hi:g}] kg"
        )
    m = scn.slave.plant.mass_kg
    if (
        scn.slave.potential.obstacles
        and scn.start[2] < 0.0
        and abs(scn.mass_init_kg - m) > LIFTOFF_TOLERANCE * m * (1.0 + 1e-9)
    ):
        raise ValueError(
            f"{where}: slave.mass_init_kg = {scn.mass_init_kg:g} kg is more than "
            f"{100 * LIFTOFF_TOLERANCE:g} % off the vehicle's {m:g} kg for a start in the air "
            "near obstacles (the tracker's transient from it is not bounded by the leash): "
            "start on the ground (start z = 0), where the lift-off measures the mass"
        )
    try:
        slave_tick_params(scn.slave, rate_hz=r.slave_hz, y_send_hz=r.y_send_hz)
    except ValueError as exc:
        raise ValueError(f"{where}: slave: {exc}") from None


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
        source, text = f"{text_name}.toml", packaged.read_text(encoding="utf-8")
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ValueError(
                f"{_key(text_name)}: no such scenario file or packaged scenario "
                f"(packaged: {', '.join(packaged_scenarios())})"
            )
        source = path.name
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
