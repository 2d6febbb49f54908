"""The status panel: links to master, slave and channel, the failsafe, the loops' timing.

Each process publishes a JSON status at 2 Hz; a link is "up" while its newest status is less
than `STALE_S` old, "stopped" after a status marked final, "lost" after silence, "not seen"
before the first. Pure formatting: the UI loop passes what it holds and shows the text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

STALE_S = 1.5  # a 2 Hz status older than this: the link is lost
FAILSAFE_NAMES = {0: "nominal", 1: "hover", 2: "land"}  # the slave's VehicleState codes


@dataclass(frozen=True, slots=True)
class Link:
    """The newest status message of one process and how old it is."""

    body: Mapping[str, Any] | None  # the JSON status (None before the first)
    age_s: float  # time since it arrived, s (inf before the first)

    @property
    def state(self) -> str:
        """ "up", "stopped", "lost" or "not seen"."""
        if self.body is None:
            return "not seen"
        if self.body.get("final"):
            return "stopped"
        return "up" if self.age_s < STALE_S else "lost"


def link_cell(link: Link) -> str:
    """The link's state for the table, with the silence when it is lost."""
    s = link.state
    if s == "lost":
        return f"**lost** ({link.age_s:.0f} s)"
    if s == "not seen":
        return "**not seen**"
    return s


def _us(v: Any) -> str:
    return "-" if not isinstance(v, int | float) or not math.isfinite(v) else f"{v:.0f}"


def timing_cell(status: Mapping[str, Any] | None) -> str:
    """A loop's period error percentiles (us) and late ticks, from its status' `timing`."""
    t = (status or {}).get("timing")
    if not isinstance(t, Mapping):
        return "-"
    return (
        f"p50 {_us(t.get('p50_us'))} / p99 {_us(t.get('p99_us'))} / "
        f"p99.9 {_us(t.get('p999_us'))} / max {_us(t.get('max_us'))} us, "
        f"late {t.get('late', '-')} of {t.get('ticks', '-')}"
    )


def _pct(v: Any) -> str:
    return "-" if not isinstance(v, int | float) else f"{100.0 * v:.1f} %"


def _ms(v: Any) -> str:
    return "-" if not isinstance(v, int | float) else f"{v:.1f} ms"


def status_markdown(
    master: Link,
    slave: Link,
    channel: Link,
    vehicle_age_s: float,
    failsafe: int | None,
    browsers: int,
    loop_hz: float,
) -> str:
    """The status panel's text (GitHub-flavoured markdown)."""
    fs = "-" if failsafe is None else FAILSAFE_NAMES.get(failsafe, str(failsafe))
    if failsafe:
        fs = f"**{fs.upper()}**"
    m = master.body or {}
    c = channel.body or {}
    profile = c.get("profile") if isinstance(c.get("profile"), Mapping) else {}
    q = c.get("q") if isinstance(c.get("q"), Mapping) else {}
    y = c.get("y") if isinstance(c.get("y"), Mapping) else {}
    mode = []
    if m.get("recording"):
        mode.append("recording")
    if m.get("replay_done") is False:
        mode.append("replaying")
    vehicle = (
        "not seen"
        if not math.isfinite(vehicle_age_s)
        else ("up" if vehicle_age_s < STALE_S else f"**lost** ({vehicle_age_s:.0f} s)")
    )
    rows = [
        "| | link | |",
        "|---|---|---|",
        f"| master | {link_cell(master)} | {m.get('device', '-')} {' '.join(mode)} |",
        f"| slave | {link_cell(slave)} | failsafe {fs}, state {vehicle} |",
        f"| channel | {link_cell(channel)} | {profile.get('name', '-')}, "
        f"{c.get('in_flight', '-')} in flight |",
    ]
    lines = [
        *rows,
        "",
        f"**master loop** {timing_cell(master.body)}",
        "",
        f"**slave loop** {timing_cell(slave.body)}",
        "",
        f"**channel since set** q: loss {_pct(q.get('loss_rate'))}, delay "
        f"{_ms(q.get('delay_mean_ms'))}; y: loss {_pct(y.get('loss_rate'))}, delay "
        f"{_ms(y.get('delay_mean_ms'))}",
        "",
        f"browsers {browsers}, UI loop {loop_hz:.0f} Hz",
    ]
    return "\n".join(lines)
