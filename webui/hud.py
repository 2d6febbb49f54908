"""The operator's heads-up readout: the numbers a pilot flies by, in the panel's first folder.

Pure text from plain values; the goals are scored by the task monitor the composer hands over.
What it shows: README.md, "The web UI".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from core.vec import Vec3
from master.operator import (
    GOTO,
    LAND,
    LANDED_ALTITUDE_M,
    LANDED_SPEED_MPS,
    TOUCH,
    GoalSpec,
)
from webui.world import Obstacle

NO_VALUE = "-"
# The flight starts (the timer and the goals' times count from then) when the vehicle first
# moves this fast: hovering at the start it stays under 0.02 m/s. A goal once read "touch
# column at 203.6 s" for a flight begun minutes after the UI started.
FLIGHT_START_MPS = 0.1


def flight_started(v: Vec3) -> bool:
    """Whether a vehicle moving at `v` (m/s) has begun its flight."""
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) >= FLIGHT_START_MPS


def clearance_m(obstacles: Sequence[Obstacle], x: Vec3) -> float:
    """The distance from `x` to the nearest obstacle surface (a column: horizontally, to its
    cylinder; a sphere: to its surface), m; negative inside; inf without obstacles."""
    best = math.inf
    for ob in obstacles:
        dn, de, dd = x[0] - ob.centre_m[0], x[1] - ob.centre_m[1], x[2] - ob.centre_m[2]
        r = math.hypot(dn, de) if ob.kind == "column" else math.sqrt(dn * dn + de * de + dd * dd)
        best = min(best, r - ob.radius_m)
    return best


@dataclass(frozen=True, slots=True)
class GroupReadout:
    """A group's numbers for the readout (None: not known yet)."""

    vehicles: int
    distance_now_m: float | None  # the least distance between two vehicles now, m
    distance_least_m: float | None  # the run's least (the slave's own figure), m
    formation_rms_m: float | None  # the VPs' formation error, RMS over the run, m
    clearance_m: float | None  # the least clearance of any vehicle now, m


@dataclass(frozen=True, slots=True)
class Goal:
    """One goal of the task, as the readout shows it."""

    label: str
    reached_s: float | None  # when it was reached (since the flight's start), s
    spec: GoalSpec | None = None  # what counts as reached (the task monitor's)


def task_goals(
    labels: Sequence[str], reached_s: Sequence[float], specs: Sequence[GoalSpec] | None = None
) -> list[Goal]:
    """The task's goals with the times they were reached: the goals are reached in order,
    so the i-th time is the i-th goal's (a label can recur: the paper's task touches the
    column twice, and the second touch is not the first)."""
    return [
        Goal(g, reached_s[i] if i < len(reached_s) else None, specs[i] if specs else None)
        for i, g in enumerate(labels)
    ]


def _towards(d_north: float, d_east: float, d_up: float | None = None) -> str:
    """ "N +0.30, E -0.29" (and ", up 0.10"): the way to go, m."""
    text = f"N {d_north:+.2f}, E {d_east:+.2f}"
    if d_up is not None and abs(d_up) >= 0.005:
        text += f", {'up' if d_up > 0 else 'down'} {abs(d_up):.2f}"
    return text + " m"


def goal_line(label: str, spec: GoalSpec, x: Vec3, v: Vec3) -> str:
    """The next goal: how far, which way, what counts; for a landing off its pad, why it did
    not count ("landed 0.28 m from pad 1: needs < 0.25 m"). The conditions are the task
    monitor's (`master.operator`)."""
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    p = spec.point
    if spec.kind == LAND:
        pad = label.removeprefix("land on ")
        dn, de = p[0] - x[0], p[1] - x[1]
        dxy = math.hypot(dn, de)
        on_ground = x[2] > -LANDED_ALTITUDE_M and speed < LANDED_SPEED_MPS
        if on_ground and dxy >= spec.radius_m:
            return (
                f"**landed {dxy:.2f} m from {pad}: needs < {spec.radius_m:.2f} m** "
                f"(its centre {_towards(dn, de)}: lift off and move closer)"
            )
        if on_ground:
            return f"on {pad}, {dxy:.2f} m from its centre: counts once at rest 0.5 s"
        return (
            f"{dxy:.2f} m to {pad}'s centre ({_towards(dn, de)}); counts within "
            f"{spec.radius_m:.2f} m of it, on the ground, at rest"
        )
    if spec.kind == GOTO:
        dn, de, dd = p[0] - x[0], p[1] - x[1], p[2] - x[2]
        dist = math.sqrt(dn * dn + de * de + dd * dd)
        return (
            f"{dist:.2f} m to go ({_towards(dn, de, -dd)}); counts within "
            f"{spec.tolerance_m:.2f} m, at rest"
        )
    if spec.kind == TOUCH:
        dn, de = p[0] - x[0], p[1] - x[1]
        dd = 0.0 if spec.vertical_axis else p[2] - x[2]
        dist = math.sqrt(dn * dn + de * de + dd * dd)
        where = "axis" if spec.vertical_axis else "centre"
        return (
            f"{dist:.2f} m to its {where} ({_towards(dn, de, None if spec.vertical_axis else -dd)}"
            f"); counts when pushing into it stops the vehicle for 1 s"
        )
    return ""


def _num(v: float | None, fmt: str, unit: str) -> str:
    return NO_VALUE if v is None or not math.isfinite(v) else f"{v:{fmt}} {unit}"


def hud_markdown(
    *,
    x: Vec3 | None,
    v: Vec3 | None,
    obstacles: Sequence[Obstacle],
    force_N: Vec3 | None,
    energy_J: float | None,
    delay_ms: float | None,
    loss: float | None,
    timer_s: float | None,
    goals: Sequence[Goal] | None,
    group: GroupReadout | None = None,
) -> str:
    """The readout (markdown): the position, one line of flight numbers, one of the master
    and the link, the timer (None: the flight has not started), then the goals ticked off and
    the next one's distance (or "not tracked"). A group: `x` and `v` are the formation's
    centre's, "to obstacle" is the least of any vehicle's, and one more line gives the least
    distance between two vehicles (now and the run's least) and the formation error."""
    alt = None if x is None else -x[2]
    speed = None if v is None else math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    clear = None if x is None or not obstacles else clearance_m(obstacles, x)
    if group is not None:
        clear = group.clearance_m
    force = None if force_N is None else math.sqrt(sum(c * c for c in force_N))
    minutes, seconds = divmod(max(0.0, timer_s or 0.0), 60.0)
    timer = f"{int(minutes)}:{seconds:04.1f}"
    if timer_s is None:
        timer += " (starts when the vehicle moves)"
    where = "formation centre" if group is not None else "position"
    lines = [
        f"**{where}** N {_num(None if x is None else x[0], '+.2f', 'm')} · "
        f"E {_num(None if x is None else x[1], '+.2f', 'm')}",
        "",
        f"**altitude** {_num(alt, '.2f', 'm')} · **speed** {_num(speed, '.2f', 'm/s')} · "
        f"**to obstacle** {_num(clear, '.2f', 'm')}",
        "",
        f"**felt force** {_num(force, '.2f', 'N')} · **reservoir** {_num(energy_J, '.3f', 'J')}"
        f" · **delay** {_num(delay_ms, '.0f', 'ms')} · **loss** "
        f"{NO_VALUE if loss is None or not math.isfinite(loss) else f'{100.0 * loss:.0f} %'}",
        "",
        f"**timer** {timer}",
    ]
    if group is not None:
        rms = None if group.formation_rms_m is None else 1e3 * group.formation_rms_m
        lines[4:4] = [
            f"**group** {group.vehicles} vehicles · **closest pair** "
            f"{_num(group.distance_now_m, '.2f', 'm')} now, "
            f"{_num(group.distance_least_m, '.2f', 'm')} least · **formation error** "
            f"{_num(rms, '.0f', 'mm')} RMS",
            "",
        ]
    if goals is None:
        lines += ["", "task: not tracked (no task monitor)"]
        return "\n".join(lines)
    done = sum(g.reached_s is not None for g in goals)
    lines += ["", f"**task** {done} of {len(goals)} goals"]
    nxt = next((i for i, g in enumerate(goals) if g.reached_s is None), None)
    for i, g in enumerate(goals):
        if g.reached_s is not None:
            lines.append(f"- ✔ {g.label} at {g.reached_s:.1f} s")
        elif i == nxt:
            lines.append(f"- ▶ **{g.label}** (next)")
            if g.spec is not None and x is not None and v is not None:
                lines.append(f"  {goal_line(g.label, g.spec, x, v)}")
        else:
            lines.append(f"- ○ {g.label}")
    if nxt is None and goals:
        lines.append("")
        lines.append("**task complete**")
    return "\n".join(lines)
