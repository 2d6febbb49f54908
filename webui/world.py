"""What the web UI draws of the world, read from a plain dict (`scenario_to_dict`'s).

The UI never imports the scenario module: the composer hands over the dict, and
`world_from_dict` reads the few keys drawn here, refusing a bad one in one line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from channel.wire import JSON
from core.modes import MAX_VEHICLES
from core.vec import Vec3

OBSTACLE_KINDS = ("column", "sphere")


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A column (vertical, infinite) or a sphere, and its potential's reach."""

    kind: str  # "column" or "sphere"
    centre_m: Vec3  # column axis (north, east; down ignored) or sphere centre, NED m
    radius_m: float  # physical radius, m
    influence_m: float  # d0: the potential acts closer than this to the axis/centre, m


@dataclass(frozen=True, slots=True)
class Pad:
    """A landing pad on the ground."""

    name: str  # shown next to the pad
    centre_m: tuple[float, float]  # (north, east) on the ground, m
    radius_m: float  # m


@dataclass(frozen=True, slots=True)
class World:
    """The scene and the initial values of the UI's controls."""

    start_m: Vec3  # start (and reset) point of the vehicle, NED m
    obstacles: tuple[Obstacle, ...]  # drawn with their influence zones
    pads: tuple[Pad, ...]  # landing pads
    workspace_radius_m: float  # the master stylus' workspace sphere, m
    K: float  # master coupling stiffness K, N/m (initial value of the control)
    K1: float  # master centring stiffness K1, N/m
    B: float  # master coupling damping B, N s/m
    eta: float  # slave VP velocity scale eta, 1/s
    adapt: bool  # slave mass adaptation on at start
    name: str = "world"  # scenario name, shown in the panel
    starts_m: tuple[Vec3, ...] = ()  # a group's vehicles' starts (start_m: their centroid)

    @property
    def vehicles(self) -> int:
        """How many vehicles fly (a group's, or the one)."""
        return max(1, len(self.starts_m))


DEFAULT_WORLD: dict[str, JSON] = {
    "name": "paper column",
    "start": (-1.5, 0.0, -1.0),
    "obstacles": [
        {
            "kind": "column",
            "centre": (0.0, 0.0, 0.0),
            "radius_m": 0.3,
            "influence_m": 0.65,
            "gain": 100.0,
        }
    ],
    "pads": [
        {"name": "pad 1", "centre": (1.3, 1.1), "radius_m": 0.25},
        {"name": "pad 2", "centre": (1.3, -1.1), "radius_m": 0.25},
    ],
    "master": {"workspace_radius_m": 0.08, "K": 150.0, "K1": 40.0, "B": 4.0},
    "slave": {"eta": 10.0, "adapt": True},
}
"""The paper's column at the origin, start (-1.5, 0, -1), pads at (1.3, +-1.1)."""


START_LIMIT_M = 1.0e4  # a group's starts lie within this of the origin, m


def _fail(where: str, what: str) -> ValueError:
    return ValueError(f"world: {where} {what}")


# What world_from_dict reads is not validated yet: values are `object` until checked.
def _table(data: object, where: str) -> Mapping[str, object]:
    if not isinstance(data, Mapping):
        raise _fail(where, f"must be a table (got {type(data).__name__})")
    return data


def _number(
    data: Mapping[str, object], key: str, where: str, default: float, positive: bool
) -> float:
    v = data.get(key, default)
    name = f"{where}{key}"
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(name, f"must be a finite number (got {v!r})")
    if positive and not v > 0:
        raise _fail(name, f"must be a number > 0 (got {v!r})")
    return float(v)


def _vector(v: object, n: int, where: str) -> tuple[float, ...]:
    if (
        not isinstance(v, Sequence)
        or isinstance(v, str)
        or len(v) != n
        or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v
        )
    ):
        raise _fail(where, f"must be a list of {n} finite numbers (got {v!r})")
    return tuple(float(x) for x in v)


def _vec3(v: object, where: str) -> Vec3:
    x, y, z = _vector(v, 3, where)
    return x, y, z


def _vec2(v: object, where: str) -> tuple[float, float]:
    x, y = _vector(v, 2, where)
    return x, y


def _obstacle(data: object, where: str) -> Obstacle:
    t = _table(data, where)
    kind = t.get("kind", "column")
    if not isinstance(kind, str) or kind not in OBSTACLE_KINDS:
        raise _fail(f"{where}.kind", f"must be one of {', '.join(OBSTACLE_KINDS)} (got {kind!r})")
    centre = _vec3(t.get("centre", (0.0, 0.0, 0.0)), f"{where}.centre")
    radius = _number(t, "radius_m", f"{where}.", 0.3, True)
    influence = _number(t, "influence_m", f"{where}.", 0.65, True)
    if not influence > radius:
        raise _fail(
            f"{where}.influence_m", f"must exceed radius_m = {radius:g} (got {influence:g})"
        )
    return Obstacle(kind, centre, radius, influence)


def _pad(data: object, where: str, index: int) -> Pad:
    t = _table(data, where)
    name = t.get("name", f"pad {index + 1}")
    if not isinstance(name, str):
        raise _fail(f"{where}.name", f"must be a string (got {name!r})")
    centre = _vec2(t.get("centre", (0.0, 0.0)), f"{where}.centre")
    return Pad(name, centre, _number(t, "radius_m", f"{where}.", 0.25, True))


def _list(data: Mapping[str, object], key: str) -> Sequence[object]:
    v = data.get(key, ())
    if not isinstance(v, Sequence) or isinstance(v, str):
        raise _fail(key, f"must be a list (got {type(v).__name__})")
    return v


def world_from_dict(data: Mapping[str, object]) -> World:
    """The `World` of a scenario dict (`scenario_to_dict(Scenario)` or `DEFAULT_WORLD`)."""
    data = _table(data, "world")
    master = _table(data.get("master", {}), "master")
    slave = _table(data.get("slave", {}), "slave")
    adapt = slave.get("adapt", True)
    if not isinstance(adapt, bool):
        raise _fail("slave.adapt", f"must be true or false (got {adapt!r})")
    name = data.get("name", "world")
    if not isinstance(name, str):
        raise _fail("name", f"must be a string (got {name!r})")
    fleet = _list(data, "vehicles")
    if len(fleet) > MAX_VEHICLES:
        raise _fail("vehicles", f"must hold at most {MAX_VEHICLES} (got {len(fleet)})")
    starts = tuple(
        _vec3(_table(v, f"vehicles[{i}]").get("start"), f"vehicles[{i}].start")
        for i, v in enumerate(fleet)
    )
    for i, s in enumerate(starts):  # (the scenario's own bound: a centroid stays finite)
        if max(abs(c) for c in s) > START_LIMIT_M:
            raise _fail(f"vehicles[{i}].start", f"must lie within {START_LIMIT_M:g} m (got {s!r})")
    start = (
        _vec3(data.get("start", (-1.5, 0.0, -1.0)), "start")
        if not starts
        else (
            sum(s[0] for s in starts) / len(starts),
            sum(s[1] for s in starts) / len(starts),
            sum(s[2] for s in starts) / len(starts),
        )
    )
    return World(
        starts_m=starts if len(starts) > 1 else (),
        start_m=start,
        obstacles=tuple(
            _obstacle(o, f"obstacles[{i}]") for i, o in enumerate(_list(data, "obstacles"))
        ),
        pads=tuple(_pad(p, f"pads[{i}]", i) for i, p in enumerate(_list(data, "pads"))),
        workspace_radius_m=_number(master, "workspace_radius_m", "master.", 0.08, True),
        K=_number(master, "K", "master.", 150.0, True),
        K1=_number(master, "K1", "master.", 40.0, True),
        B=_number(master, "B", "master.", 4.0, True),
        eta=_number(slave, "eta", "slave.", 10.0, True),
        adapt=adapt,
        name=name,
    )
