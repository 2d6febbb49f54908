"""Operator recordings with the run they came from: a CSV file or a session's MCAP.

`read_recording` gives the scenario, channel, seed and hand targets of either, so that
`quadteleop replay` rebuilds the run. Format: README.md, "Operator recording format".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from channel.wire import JSON
from core.vec import Vec3
from link.profiles import ChannelProfile, load_profile, profile_from_dict, profile_names
from sessions.operator_csv import (
    ReplayOperator,
    describe,
    read_recording_file,
    sample_problem,
    write_recording_file,
)
from world.scenario import (
    Scenario,
    is_packaged_name,
    load_scenario,
    packaged_scenarios,
    scenario_from_dict,
    scenario_to_dict,
)

if TYPE_CHECKING:  # (mcaplog imports this module)
    from sessions.mcap import SessionLog

__all__ = ["Recording", "ReplayOperator", "read_recording", "write_recording", "recording_meta"]


@dataclass(frozen=True)
class Recording:
    scenario: Scenario  # the world, gains and rates of the recorded run
    channel: ChannelProfile  # the channel profile of the recorded run
    seed: int  # the channel's seed
    operator_hz: float  # rate of the rows, Hz
    samples: tuple[tuple[float, Vec3], ...]  # (t_s, hand target)
    notes: tuple[str, ...] = ()  # what the file did not give (a damaged session's chunks)
    channel_unknown: str = ""  # why `channel` is "none" rather than the recorded one


def recording_meta(scenario: Scenario, channel: ChannelProfile, seed: int) -> dict[str, JSON]:
    return {
        "operator_hz": scenario.rates.operator_hz,
        "seed": seed,
        "scenario": scenario_to_dict(scenario),
        "channel": channel.to_dict(),
    }


def write_recording(
    path: Path,
    scenario: Scenario,
    channel: ChannelProfile,
    seed: int,
    samples: list[tuple[float, Vec3]],
) -> None:
    write_recording_file(path, recording_meta(scenario, channel, seed), samples)


def read_recording(path: Path) -> Recording:
    """Parse a recording (a CSV one, or a session in MCAP: `.mcap`); any defect is a
    ValueError naming the file and the line (or the metadata key)."""
    path = Path(path)
    head = _head(path)
    if head == MCAP_MAGIC or (path.suffix.lower() == ".mcap" and not head.startswith(b"#")):
        return read_session_recording(path)  # (by its content first, its name second)
    meta, samples = read_recording_file(path)  # checks format, operator_hz, seed, the rows
    name = path.name
    scn_data = meta.get("scenario")
    if scn_data is None:  # missing (or null): the packaged task
        scn_data = "paper-task"
    if isinstance(scn_data, dict):
        scenario = scenario_from_dict(scn_data, f"{name}: meta.scenario")
    elif isinstance(scn_data, str) and is_packaged_name(scn_data):
        scenario = load_scenario(scn_data)
    else:
        raise ValueError(
            f"{name}: meta.scenario must be a scenario object or a packaged scenario name "
            f"({', '.join(packaged_scenarios())}), got {describe(scn_data)}"
        )
    ch = meta.get("channel")
    if ch is None:
        ch = "none"
    if isinstance(ch, dict):
        channel = profile_from_dict(ch, f"{name}: meta.channel")
    elif isinstance(ch, str) and ch in profile_names():
        channel = load_profile(ch)
    else:
        raise ValueError(
            f"{name}: meta.channel must be a channel profile object or a shipped profile name "
            f"({', '.join(profile_names())}), got {describe(ch)}"
        )
    seed = meta.get("seed", 0)
    return Recording(scenario, channel, seed, float(meta["operator_hz"]), samples)


MCAP_MAGIC = b"\x89MCAP0\r\n"  # how a session recording begins, whatever its name


def _head(path: Path) -> bytes:
    """The file's first 8 bytes (b"" when it cannot be read: its reader says why)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC))
    except OSError:
        return b""


def read_session_recording(path: Path) -> Recording:
    """The operator of a session recorded in MCAP (`sessions.mcap`), as a recording: the
    hand targets the master held at its hand ticks, the scenario of the metadata, the channel
    profile and seed the relay ran at the start (none and 0 if they are not known, and
    `channel_unknown` says why)."""
    from sessions.mcap import read_session, session_channel, session_operator

    log = read_session(path)
    rows = session_operator(log)
    if not rows:
        raise ValueError(f"{path.name}: no hand targets recorded (/master/hand, /master/state)")
    for i, (t, target) in enumerate(rows):  # the rules of a CSV recording's rows
        problem = sample_problem(t, target, rows[i - 1][0] if i else -math.inf, i)
        if problem is not None:
            raise ValueError(f"{path.name}: the operator at {t:.3f} s: {problem}")
    channel, seed, unknown = session_channel(log)
    hz = log.scenario.rates.operator_hz
    return Recording(
        log.scenario,
        channel or load_profile("none"),
        seed,
        hz,
        tuple(rows),
        notes=(*log.damage, *_mid_flight(log)),
        channel_unknown=unknown,
    )


MID_FLIGHT_M = 0.05  # a session whose vehicle is first seen this far from the start ...
MID_FLIGHT_MPS = 0.05  # ... or this fast was recorded mid-flight


def _mid_flight(log: SessionLog) -> list[str]:
    """A note when the session begins with the vehicle under way (`record` joined a running
    flight): its operator replays from the scenario's start, at rest, so the flight differs."""
    vs = log.stream("slave/state")
    if not len(vs):
        return []
    p, v = vs.vectors("p")[0], vs.vectors("v")[0]
    away = math.dist(p, log.scenario.start)
    speed = math.hypot(*v)
    if away <= MID_FLIGHT_M and speed <= MID_FLIGHT_MPS:
        return []
    return [
        f"the session starts mid-flight (the vehicle {away:.2f} m from the scenario's start, "
        f"at {speed:.2f} m/s): its operator replays from the start at rest, so the flight "
        "differs from the one recorded"
    ]
