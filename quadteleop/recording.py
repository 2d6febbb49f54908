"""Operator recordings with the run they came from (format: `master/recording.py`).

`quadteleop` stores the scenario (the dict its TOML maps onto), the channel profile
(`ChannelProfile.to_dict()`) and the seed in the meta line, so that `quadteleop replay FILE`
rebuilds the same run. A file written by hand needs only `operator_hz` in the meta line and the
rows; a missing scenario means `paper-task`, a missing channel `none`, a missing seed 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from channel.profiles import ChannelProfile, load_profile, profile_from_dict
from master.recording import ReplayOperator, read_recording_file, write_recording_file
from quadteleop.scenario import Scenario, load_scenario, scenario_from_dict

__all__ = ["Recording", "ReplayOperator", "read_recording", "write_recording", "recording_meta"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Recording:
    scenario: Scenario  # the world, gains and rates of the recorded run
    channel: ChannelProfile  # the channel profile of the recorded run
    seed: int  # the channel's seed
    operator_hz: float  # rate of the rows, Hz
    samples: tuple[tuple[float, Vec3], ...]  # (t_s, hand target)


def recording_meta(scenario: Scenario, channel: ChannelProfile, seed: int) -> dict:
    return {
        "operator_hz": scenario.rates.operator_hz,
        "seed": seed,
        "scenario": asdict(scenario),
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
    """Parse a recording; any defect is a ValueError naming the file and the line."""
    meta, samples = read_recording_file(path)
    name = path.name
    scn_data = meta.get("scenario")
    scenario = (
        load_scenario("paper-task")
        if scn_data is None
        else scenario_from_dict(scn_data, f"{name}: meta.scenario")
    )
    ch = meta.get("channel")
    channel = load_profile("none") if ch is None else profile_from_dict(ch, f"{name}: meta.channel")
    seed = meta.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{name}: meta.seed must be an integer")
    return Recording(scenario, channel, seed, float(meta["operator_hz"]), samples)
