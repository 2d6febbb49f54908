"""Teleoperation scenarios: a TOML file mapped onto frozen dataclasses.

A scenario fixes the world (obstacles, landing pads, start point), the gains and rates of
master and slave, the channel profile and the operator. Every table and key is optional
(defaults as in README.md, "Scenario format (TOML)"); unknown keys and out-of-range values
are rejected with one line naming the file and the key. The format (all lengths in metres,
NED: z down, so an altitude of 1 m is z = -1):

    name = "paper-task"
    duration_max_s = 240.0          # the run stops here if the task is not done
    start = [-1.5, 0.0, -1.0]       # start point, the vehicle starts there at rest (NED)
    channel = "paper-35ms"          # a profile name or a TOML file (see channel/profiles.py)

    [[obstacles]]                   # any number; their potentials add
    kind = "column"                 # "column" (vertical, infinite) or "sphere"
    centre = [0.0, 0.0, 0.0]        # axis (north, east) for a column, centre for a sphere
    radius_m = 0.3
    influence_m = 0.65              # d0: the potential acts closer than this to the centre/axis
    strength = 100.0                # c in phi = (c/4)(d0 - d)^4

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
    pspm = true                     # false: y is used directly (unsafe; for comparison)

    [slave]
    eta = 10.0                      # 1/s: VP velocity per metre of stylus deflection
    filter_b = 10.0                 # b' of the critically damped filter (22); k' = b'^2
    mass_kg = 0.8                   # true mass of the simulated vehicle
    mass_init_kg = 0.8              # initial estimate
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
inside an obstacle. A file that is not UTF-8, not TOML (or JSON) or larger than
MAX_SCENARIO_BYTES is refused in one line naming it.
"""

from __future__ import annotations

import json
import math
import reprlib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from channel.impairment import read_text_file
from channel.profiles import parse_toml

Vec3 = tuple[float, float, float]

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


@dataclass(frozen=True, slots=True)
class ObstacleSpec:
    kind: str = "column"  # "column" or "sphere"
    centre: Vec3 = (0.0, 0.0, 0.0)  # column axis (x, y) or sphere centre, NED m
    radius_m: float = 0.3  # physical radius, m
    influence_m: float = 0.65  # d0, from the centre/axis, m
    strength: float = 100.0  # c of phi = (c/4)(d0 - d)^4, N/m^3

    def __post_init__(self) -> None:
        _choice("kind", self.kind, OBSTACLE_KINDS)
        _point("centre", self.centre, 3)
        _positive("radius_m", self.radius_m, WORLD_LIMIT_M)
        _positive("strength", self.strength)
        _positive("influence_m", self.influence_m, WORLD_LIMIT_M)
        if not self.influence_m > self.radius_m:
            raise ValueError(f"influence_m ({self.influence_m}) must exceed radius_m")

    def contains(self, point: tuple[float, ...]) -> bool:
        """Whether `point` (NED m; (north, east) or 3D) lies inside the obstacle or on its
        surface: within radius_m of a column's axis, horizontally, or of a sphere's centre."""
        dx, dy = point[0] - self.centre[0], point[1] - self.centre[1]
        dz = (
            0.0 if self.kind == "column" else (point[2] if len(point) > 2 else 0.0) - self.centre[2]
        )
        return math.sqrt(dx * dx + dy * dy + dz * dz) <= self.radius_m

    def describe(self) -> str:
        """A few words for error messages."""
        c = self.centre
        if self.kind == "column":
            return f"a column of radius {self.radius_m:g} m about ({c[0]:g}, {c[1]:g})"
        return f"a sphere of radius {self.radius_m:g} m about ({c[0]:g}, {c[1]:g}, {c[2]:g})"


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
            ratio = base / rate
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{name} ({rate}) must divide {base} Hz")


@dataclass(frozen=True, slots=True)
class MasterSpec:
    mass_kg: float = 0.25  # device moving mass M, kg
    B: float = 4.0  # coupling damping, N s/m
    K1: float = 40.0  # spring to the device centre, N/m
    K: float = 150.0  # spring to the modulated set position, N/m
    E0_J: float = 0.05  # initial reservoir E(0), J
    Ebar_J: float = 0.1  # reservoir cap, J
    workspace_radius_m: float = 0.08  # stylus workspace sphere, m
    force_limit_N: float = 12.0  # actuator force limit, N
    hand_stiffness: float = 200.0  # operator grip stiffness, N/m
    hand_damping: float = 4.0  # operator grip damping, N s/m
    pspm: bool = True  # modulate y by PSPM; false: ybar = y (for comparison only)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "B", "K1", "K", "Ebar_J", "workspace_radius_m", "force_limit_N"):
            _positive(name, getattr(self, name))
        if not 0.0 <= self.E0_J <= self.Ebar_J:
            raise ValueError(f"E0_J ({self.E0_J}) must lie in [0, Ebar_J = {self.Ebar_J}]")
        for name in ("hand_stiffness", "hand_damping"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0")


@dataclass(frozen=True, slots=True)
class SlaveSpec:
    eta: float = 10.0  # VP velocity scale of (21), 1/s
    filter_b: float = 10.0  # b' of (22); k' = b'^2 (critical damping)
    mass_kg: float = 0.8  # true vehicle mass, kg
    mass_init_kg: float = 0.8  # initial mass estimate, kg
    adapt: bool = True  # mass adaptation (11)
    plant: str = "mixed"  # "mixed" or "dynamic"

    def __post_init__(self) -> None:
        for name in ("eta", "filter_b", "mass_kg", "mass_init_kg"):
            _positive(name, getattr(self, name))
        _choice("plant", self.plant, PLANTS)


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
    obstacles: tuple[ObstacleSpec, ...] = ()
    pads: tuple[PadSpec, ...] = ()
    rates: RatesSpec = field(default_factory=RatesSpec)
    master: MasterSpec = field(default_factory=MasterSpec)
    slave: SlaveSpec = field(default_factory=SlaveSpec)
    operator: OperatorSpec = field(default_factory=OperatorSpec)

    def __post_init__(self) -> None:
        _name("name", self.name)
        _positive("duration_max_s", self.duration_max_s, MAX_DURATION_S)
        if not (isinstance(self.channel, str) and 0 < len(self.channel) <= MAX_CHANNEL_CHARS):
            raise ValueError(f"channel must be a profile name or file, got {_show(self.channel)}")
        _point("start", self.start, 3)
        if self.start[2] > 0.0:
            raise ValueError(
                f"start {_xyz(self.start)} is below the ground (z must be <= 0 in NED)"
            )
        if len(self.obstacles) > MAX_OBSTACLES:
            raise ValueError(f"obstacles: at most {MAX_OBSTACLES}, got {len(self.obstacles)}")
        if len(self.pads) > MAX_PADS:
            raise ValueError(f"pads: at most {MAX_PADS}, got {len(self.pads)}")
        for i, ob in enumerate(self.obstacles):
            if ob.contains(self.start):
                raise ValueError(
                    f"start {_xyz(self.start)} lies inside (or on) obstacles[{i}], {ob.describe()}"
                )
            for j, pad in enumerate(self.pads):
                if ob.contains(pad.centre):
                    raise ValueError(
                        f"pads[{j}] ({pad.name}): centre {_xyz(pad.centre)} lies inside "
                        f"(or on) obstacles[{i}], {ob.describe()}"
                    )


_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_repr.maxlist = _repr.maxdict = 6


def _show(value: Any) -> str:
    """A short one-line repr of a value from the input, for error messages."""
    return _repr.repr(value)


def _xyz(point: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{c:g}" for c in point) + ")"


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive(name: str, value: float, limit: float = math.inf) -> None:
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


_TABLES = {"rates": RatesSpec, "master": MasterSpec, "slave": SlaveSpec, "operator": OperatorSpec}
_LISTS = {"obstacles": ObstacleSpec, "pads": PadSpec}


def scenario_from_dict(data: dict[str, Any], where: str = "scenario") -> Scenario:
    """Map a parsed TOML document onto a Scenario (errors name `where` and the key)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a table (an object), got {_show(data)}")
    defaults = Scenario()
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key in _TABLES:
            kwargs[key] = _build(_TABLES[key], value, f"{where}: {key}")
        elif key in _LISTS:
            if not isinstance(value, list):
                raise ValueError(f"{where}: {key} must be an array of tables ([[{key}]])")
            limit = MAX_OBSTACLES if key == "obstacles" else MAX_PADS
            if len(value) > limit:
                raise ValueError(f"{where}: {key}: at most {limit}, got {len(value)}")
            kwargs[key] = tuple(
                _build(_LISTS[key], item, f"{where}: {key}[{i}]") for i, item in enumerate(value)
            )
        elif key in ("name", "duration_max_s", "start", "channel"):
            kwargs[key] = _coerce(f"{where}: {key}", getattr(defaults, key), value)
        else:
            raise ValueError(f"{where}: {_key(key)}: unknown key")
    try:
        return Scenario(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def packaged_scenarios() -> list[str]:
    """Names of the scenarios shipped with quadteleop."""
    root = resources.files("quadteleop") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A packaged scenario by name (e.g. `paper-task`) or a TOML file by path."""
    text_name = str(name_or_path)
    packaged = resources.files("quadteleop") / "scenarios" / f"{text_name}.toml"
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
        return scenario_from_dict(data, source)
    data = parse_toml(text, f"{source}: invalid TOML")
    return scenario_from_dict(data, source)


def is_packaged_name(name: Any) -> bool:
    """Whether `name` is the name of a packaged scenario (e.g. `paper-task`), not a file."""
    if not (isinstance(name, str) and name and name.isprintable()) or name.endswith(
        (".toml", ".json")
    ):
        return False
    if "/" in name or "\\" in name or name.startswith("."):
        return False
    return (resources.files("quadteleop") / "scenarios" / f"{name}.toml").is_file()
