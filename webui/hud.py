"""The operator's heads-up readout: the numbers a pilot flies by, in the panel's first folder.

Altitude, speed, the distance from the vehicle to the nearest obstacle surface, the felt
force, the reservoir, the channel's measured delay and loss, a timer, and the task's goals
ticked off with the time each was reached. The goals are scored from the vehicle's published
state by the task monitor the composer hands over (`quadteleop` builds it from the
scenario: the UI never imports the scenario module); without one, the readout says the task
is not tracked. Pure text from plain values: the UI loop calls `hud_markdown` at the status
rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from channel.vec import Vec3
from webui.world import Obstacle

NO_VALUE = "-"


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
class Goal:
    """One goal of the task, as the readout shows it."""

    label: str
    reached_s: float | None  # when it was reached (UI time since the timer started), s


def task_goals(labels: Sequence[str], reached_s: Sequence[float]) -> list[Goal]:
    """The task's goals with the times they were reached: the goals are reached in order,
    so the i-th time is the i-th goal's (a label can recur: the paper's task touches the
    column twice, and the second touch is not the first)."""
    return [Goal(g, reached_s[i] if i < len(reached_s) else None) for i, g in enumerate(labels)]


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
    timer_s: float,
    goals: Sequence[Goal] | None,
) -> str:
    """The readout (markdown): one line of flight numbers, one of the master and the link,
    then the goals ticked off (or "not tracked")."""
    alt = None if x is None else -x[2]
    speed = None if v is None else math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    clear = None if x is None or not obstacles else clearance_m(obstacles, x)
    force = None if force_N is None else math.sqrt(sum(c * c for c in force_N))
    minutes, seconds = divmod(max(0.0, timer_s), 60.0)
    lines = [
        f"**altitude** {_num(alt, '.2f', 'm')} · **speed** {_num(speed, '.2f', 'm/s')} · "
        f"**to obstacle** {_num(clear, '.2f', 'm')}",
        "",
        f"**felt force** {_num(force, '.2f', 'N')} · **reservoir** {_num(energy_J, '.3f', 'J')}"
        f" · **delay** {_num(delay_ms, '.0f', 'ms')} · **loss** "
        f"{NO_VALUE if loss is None or not math.isfinite(loss) else f'{100.0 * loss:.0f} %'}",
        "",
        f"**timer** {int(minutes)}:{seconds:04.1f}",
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
        else:
            lines.append(f"- ○ {g.label}")
    if nxt is None and goals:
        lines.append("")
        lines.append("**task complete**")
    return "\n".join(lines)
