"""The status panel: the links, the failsafe, the loops' timing, what each node refused.

Pure formatting of untrusted statuses: a link's liveness (`Liveness`), every text through
`plain` (viser renders raw HTML). Design: docs/design.md, "Web UI", "Status".
"""

from __future__ import annotations

import math
import string
from collections.abc import Mapping
from dataclasses import dataclass

from core.modes import Failsafe, Feedback

STATUS_PERIOD_S = 0.5  # every process publishes its status at 2 Hz
LATE_S = 2.0 * STATUS_PERIOD_S  # one status missed: "late", not yet an alarm
# Three missed: "lost". That is the slave's own watchdog (slave.tick.HOVER_AFTER_S, 1.5 s
# without a fresh q: hover), and with the panel refreshed at 4 Hz the page says "lost" at most
# LOST_S - 0 + 0.25 s after a process dies right after a status (1.75 s: within the 2 s asked).
# It was 1.2 s (2.4 periods): an ordinary stall of this shared machine during a drag made the
# master "lost (1 s)" while it ran.
LOST_S = 3.0 * STATUS_PERIOD_S
RECOVER_STATUSES = 2  # a lost link is "up" again after this many statuses
STALE_S = LOST_S  # the vehicle's 60 Hz state: lost after as long a silence
FAILSAFE_NAMES = {int(f): f.name.lower() for f in Failsafe}  # the VehicleState codes
REASONS_SHOWN = 6  # most reasons listed per stream
_AS_IS = frozenset(string.ascii_letters + string.digits + " ,:;=/%'")
_ENTITIES = {"<": "&lt;", ">": "&gt;", "&": "&amp;"}  # HTML: never a tag, never an entity


def plain(value: object, limit: int = 60) -> str:
    """`value` as text safe in markdown, shown as written: letters, digits and spaces as they
    are, `<`, `>` and `&` as HTML entities (viser renders raw HTML), any other printable ASCII
    punctuation escaped with a backslash (CommonMark shows an escaped punctuation mark as
    itself: no emphasis, link, table cell or list); anything else (control characters,
    non-ASCII) as "?"; at most `limit` characters of `value`."""
    text = value if isinstance(value, str) else str(value)
    cut = len(text) > limit
    out = "".join(_plain_char(c) for c in text[:limit])
    return out + ("..." if cut else "")


def _plain_char(c: str) -> str:
    if c in _AS_IS:
        return c
    if c in _ENTITIES:
        return _ENTITIES[c]
    if c in string.punctuation:
        return "\\" + c
    return "?"


def _count(v: object) -> int | None:
    """A count: an int >= 0 (not a bool), else None."""
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def _number(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def reason_counts(m: object) -> tuple[int, list[tuple[str, int]]]:
    """(total, [(reason, n)] largest first) of a {reason: n} mapping; bad entries ignored."""
    if not isinstance(m, Mapping):
        return 0, []
    items = [(str(k), n) for k, v in m.items() if (n := _count(v)) and isinstance(k, str)]
    items.sort(key=lambda kv: (-kv[1], kv[0]))
    return sum(n for _, n in items), items


def counts_phrase(m: object, verb: str = "rejected") -> str | None:
    """ "3 rejected (seq_jump 2, range 1)", or None if there is nothing to count."""
    total, items = reason_counts(m)
    if not total:
        return None
    shown = ", ".join(f"{plain(k, 30)} {n}" for k, n in items[:REASONS_SHOWN])
    more = ", ..." if len(items) > REASONS_SHOWN else ""
    return f"{total} {verb} ({shown}{more})"


# Drops that loss and reordering make by design: said as information, not as rejections.
NORMAL_DROPS = {
    "stale": "stale samples dropped (normal under reordering)",
    "duplicate": "duplicates dropped (normal when the channel duplicates)",
    "stream_switches": "sender restarts followed",
}


def _streams(rejects: object) -> list[tuple[str | None, Mapping[str, object]]]:
    """Per stream ({"q": {reason: n}, ...}) or flat ({reason: n}) counts, as (stream, counts)."""
    if not isinstance(rejects, Mapping):
        return []
    flat = {k: v for k, v in rejects.items() if not isinstance(v, Mapping)}
    out: list[tuple[str | None, Mapping[str, object]]] = [(None, flat)] if flat else []
    out += [(str(k), m) for k, m in rejects.items() if isinstance(m, Mapping)]
    return out


def rejects_text(rejects: object) -> str | None:
    """What a node rejected, per stream, without the normal drops (`NORMAL_DROPS`)."""
    parts = []
    for stream, m in _streams(rejects):
        bad = {k: v for k, v in m.items() if k not in NORMAL_DROPS}
        if (phrase := counts_phrase(bad)) is not None:
            parts.append(phrase if stream is None else f"{plain(stream, 20)}: {phrase}")
    return "; ".join(parts) or None


def normal_drops_text(node: str, rejects: object) -> str | None:
    """ "master y: 9439 stale samples dropped (normal under reordering)", or None."""
    parts = []
    for stream, m in _streams(rejects):
        said = [f"{n} {NORMAL_DROPS[k]}" for k in NORMAL_DROPS if (n := _count(m.get(k)))]
        if said:
            parts.append(
                ", ".join(said) if stream is None else f"{plain(stream, 20)}: " + ", ".join(said)
            )
    return f"{node} " + "; ".join(parts) if parts else None


def feedback_line(m: Mapping[str, object]) -> str | None:
    """The master's word on the feedback stream y, prominent when it is not fresh."""
    fb = m.get("feedback")
    if fb == Feedback.STALE:
        age = _number(m.get("y_age_s"))
        return f"**FEEDBACK STALE for {age:.1f} s**" if age is not None else "**FEEDBACK STALE**"
    if fb == Feedback.NONE:
        return "**NO FEEDBACK yet** (the master has no y from the slave)"
    return None


def refused_text(node: str, body: Mapping[str, object]) -> str | None:
    """A node's latest refused command and how many it refused."""
    n = _count(body.get("refusals"))
    last = body.get("refused")
    if not n and not isinstance(last, Mapping):
        return None
    text = f"**{node} refused** {n if n is not None else '-'} commands"
    if isinstance(last, Mapping):
        cmd, reason = last.get("cmd"), last.get("reason")
        cmd_text = plain(cmd, 30) if isinstance(cmd, str) else "?"
        reason_text = plain(reason, 80) if isinstance(reason, str) else "no reason given"
        text += f", latest {cmd_text}: {reason_text}"
    return text


def node_rejects(
    node: str, body: Mapping[str, object], clamped: tuple[str, str] | None = None
) -> str | None:
    """ "**master** y: 3 rejected (...); hand targets clamped 4" """
    parts = []
    if (r := rejects_text(body.get("rejects"))) is not None:
        parts.append(r)
    if clamped is not None and (n := _count(body.get(clamped[0]))):
        parts.append(f"{clamped[1]} {n}")
    overflow = body.get("overflow")  # a count, or counts by stream
    if overflow is None:  # the relay's: per direction, in its q and y
        per = {
            d: sub.get("overflow") for d in ("q", "y") if isinstance(sub := body.get(d), Mapping)
        }
        overflow = {d: n for d, n in per.items() if _count(n)} or None
    if n := _count(overflow):
        parts.append(f"overflow {n}")
    elif (phrase := counts_phrase(overflow, "overflowed")) is not None:
        parts.append(phrase)
    return f"**{node}** " + "; ".join(parts) if parts else None


@dataclass(frozen=True, slots=True)
class Link:
    """The newest status message of one process and how old it is."""

    body: Mapping[str, object] | None  # the JSON status (None before the first)
    age_s: float  # time since it arrived, s (inf before the first)
    held_lost: bool = False  # judged lost and not back yet (`Liveness`), whatever the age

    @property
    def state(self) -> str:
        """ "up", "late", "lost", "stopped" or "not seen"."""
        if self.body is None:
            return "not seen"
        if self.body.get("final"):
            return "stopped"
        if self.held_lost or self.age_s >= LOST_S:
            return "lost"
        return "up" if self.age_s < LATE_S else "late"


class Liveness:
    """One process's link over time: lost after LOST_S of silence, and up again only once
    RECOVER_STATUSES statuses have arrived since (hysteresis: a lone late status, one a
    stalled hub held up, does not bring a dead process back)."""

    def __init__(self) -> None:
        self.lost = False
        self.version = 0  # the status slot's version last judged
        self.since_lost = 0  # statuses arrived since the link was judged lost

    def link(self, body: Mapping[str, object] | None, age_s: float, version: int) -> Link:
        """The link of the newest status (`version` counts the statuses received)."""
        arrived, self.version = max(0, version - self.version), version
        if body is None or body.get("final"):
            self.lost = False
            return Link(body, age_s)
        if age_s >= LOST_S:
            self.lost, self.since_lost = True, 0
        elif self.lost:
            self.since_lost += arrived
            self.lost = self.since_lost < RECOVER_STATUSES
        return Link(body, age_s, self.lost)


def ui_refusals(
    connections: Mapping[str, int] | None, values: Mapping[str, int] | None
) -> str | None:
    """ "**this UI refused** 3 connections (origin 2, host 1); 4 GUI values (eta (1/s) 4)" """
    parts = [
        p
        for p in (
            counts_phrase(connections or {}, "connections"),
            counts_phrase(values or {}, "GUI values"),
        )
        if p
    ]
    return "**this UI refused** " + "; ".join(parts) if parts else None


def link_cell(link: Link) -> str:
    """The link's state for the table, with the silence when it is lost."""
    s = link.state
    if s == "lost" and link.age_s < LOST_S:
        return "**lost** (a status again: up at the next)"
    if s == "lost":
        return f"**lost** ({link.age_s:.0f} s)"
    if s == "late":
        return f"up (last status {link.age_s:.1f} s ago)"
    if s == "not seen":
        return "**not seen**"
    return s


def _ms_of_us(v: object) -> str:
    x = _number(v)
    return "-" if x is None else f"{x / 1000.0:.2f} ms"


def timing_cell(status: Mapping[str, object] | None) -> str:
    """How well a loop keeps its period, in words: how late its ticks started (99 % and
    99.9 % of them, the worst) and how many missed their period, from its status' `timing`."""
    t = (status or {}).get("timing")
    if not isinstance(t, Mapping):
        return "-"
    return (
        f"ticks start within {_ms_of_us(t.get('p99_us'))} of time (99 %), "
        f"{_ms_of_us(t.get('p999_us'))} (99.9 %), worst {_ms_of_us(t.get('max_us'))}; "
        f"{_int_text(t.get('late'))} of {_int_text(t.get('ticks'))} late"
    )


def _int_text(v: object) -> str:
    n = _count(v)
    return "-" if n is None else str(n)


def _pct(v: object) -> str:
    x = _number(v)
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _ms(v: object) -> str:
    x = _number(v)
    return "-" if x is None else f"{x:.1f} ms"


def _body(link: Link) -> Mapping[str, object]:
    return link.body if isinstance(link.body, Mapping) else {}


def _sub(m: Mapping[str, object], key: str) -> Mapping[str, object]:
    v = m.get(key)
    return v if isinstance(v, Mapping) else {}


def _operator(slave: Mapping[str, object]) -> str:
    """The operator's LAND or HOLD, when one holds."""
    mode = slave.get("operator_failsafe")
    if mode == Failsafe.LAND:
        return " (**operator: LAND**)"
    if mode == Failsafe.HOVER:
        return " (**operator: HOLD**)"
    return ""


def status_markdown(
    master: Link,
    slave: Link,
    channel: Link,
    vehicle_age_s: float,
    failsafe: int | None,
    *,
    ui_refused: Mapping[str, int] | None = None,
    gui_refused: Mapping[str, int] | None = None,
) -> str:
    """The status panel's text (GitHub-flavoured markdown): the links, the failsafe, what
    went wrong in bold, the normal drops as plain information (the loops' timing and the
    channel's measures are `details_markdown`'s, in a folded folder).

    `ui_refused` counts the connections this UI refused (by reason), `gui_refused` the GUI
    values it refused (by widget)."""
    fs = "-" if failsafe is None else FAILSAFE_NAMES.get(failsafe, plain(failsafe, 10))
    if failsafe:
        fs = f"**{fs.upper()}**"
    m, s, c = _body(master), _body(slave), _body(channel)
    mode = []
    rec = m.get("recording")
    if isinstance(rec, str) and rec:
        mode.append(f"recording {plain(rec, 80)}")
    elif rec is True:
        mode.append("recording")
    if m.get("replay_done") is False:
        mode.append("replaying")
    if m.get("feedback") == Feedback.FRESH:
        mode.append("feedback fresh")
    vehicle = (
        "not seen"
        if not math.isfinite(vehicle_age_s)
        else ("up" if vehicle_age_s < STALE_S else f"**lost** ({vehicle_age_s:.0f} s)")
    )
    device = m.get("device")
    in_flight = _count(c.get("in_flight"))
    rows = [
        "| | link | |",
        "|---|---|---|",
        f"| master | {link_cell(master)} | "
        f"{plain(device, 30) if isinstance(device, str) else '-'} {', '.join(mode)} |",
        f"| slave | {link_cell(slave)} | failsafe {fs}{_operator(s)}, state {vehicle} |",
        f"| channel | {link_cell(channel)} | profile {plain(c.get('profile_name', '-'), 40)}, "
        f"{in_flight if in_flight is not None else '-'} samples held for their delay |",
    ]
    feedback = feedback_line(m)
    counts = [
        node_rejects("master", m, ("hand_clamped", "hand targets clamped")),
        refused_text("master", m),
        node_rejects("slave", s, ("q_clamped", "q clamped")),
        refused_text("slave", s),
        node_rejects("channel", c),
        ui_refusals(ui_refused, gui_refused),
        normal_drops_text("master", m.get("rejects")),
        normal_drops_text("slave", s.get("rejects")),
    ]
    lines = [
        *([feedback, ""] if feedback else []),
        *rows,
        "",
        *[x for line in counts if line for x in (line, "")],
    ]
    return "\n".join(lines).rstrip("\n")


def details_markdown(
    master: Link, slave: Link, channel: Link, browsers: int, loop_hz: float
) -> str:
    """The status's details (a folded folder): the loops' timing, the channel's measured
    loss and delay, this UI's browsers and loop rate."""
    c = _body(channel)
    q, y = _sub(c, "q"), _sub(c, "y")
    return "\n".join(
        [
            f"**master loop** {timing_cell(master.body)}",
            "",
            f"**slave loop** {timing_cell(slave.body)}",
            "",
            f"**channel since its profile was set**: to the vehicle (q) "
            f"{_pct(q.get('drop_rate'))} lost, {_ms(q.get('delay_mean_ms'))} delay; back (y) "
            f"{_pct(y.get('drop_rate'))} lost, {_ms(y.get('delay_mean_ms'))} delay",
            "",
            f"browsers {browsers}, UI loop {loop_hz:.0f} Hz",
        ]
    )


def stopped_markdown(reason: str | None) -> str:
    """What the page shows once the setup (or this UI alone) has stopped: it no longer
    updates, and why it stopped, when the launcher said."""
    if reason:
        return (
            f"**THE SETUP STOPPED**: {plain(reason, 200)}. `quadteleop run` stopped every "
            "process; this page no longer updates (start the setup again and reload)."
        )
    return "**THIS WEB UI STOPPED** (it was asked to); this page no longer updates."
