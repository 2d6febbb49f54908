"""Operator recordings: the hand targets of a run, replayable bit for bit.

The format is a text file (CSV with a JSON header), one row per operator update:

    # quadteleop operator recording
    # meta: {"format": 1, "operator_hz": 250.0, "seed": 0, "scenario": {...}, "channel": {...}}
    t_s,hand_north_m,hand_east_m,hand_down_m
    0.0,0.0,0.0,0.0
    0.004,0.0001,-2.5e-05,0.0
    ...

`t_s` is the time of the update (the operator holds the target until the next row); the
hand target is the position the operator's hand aims the stylus at, in the master device frame
(NED-aligned, metres about the workspace centre). The header carries the scenario and channel
profile (as the dicts their TOML files map onto) and the seed, so `quadteleop replay FILE`
rebuilds the same run; values are written with `repr`, so floats round-trip exactly.
A file written by hand needs only the `meta` line's `operator_hz` and the rows; a missing
scenario means `paper-task`, a missing channel `none`, a missing seed 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from channel.profiles import ChannelProfile, load_profile, profile_from_dict
from master.operator import OperatorView
from quadteleop.scenario import Scenario, load_scenario, scenario_from_dict

Vec3 = tuple[float, float, float]
MAGIC = "# quadteleop operator recording"
COLUMNS = "t_s,hand_north_m,hand_east_m,hand_down_m"
FORMAT = 1


@dataclass(frozen=True)
class Recording:
    scenario: Scenario  # the world, gains and rates of the recorded run
    channel: ChannelProfile  # the channel profile of the recorded run
    seed: int  # the channel's seed
    operator_hz: float  # rate of the rows, Hz
    samples: tuple[tuple[float, Vec3], ...]  # (t_s, hand target)


def write_recording(
    path: Path,
    scenario: Scenario,
    channel: ChannelProfile,
    seed: int,
    samples: list[tuple[float, Vec3]],
) -> None:
    meta = {
        "format": FORMAT,
        "operator_hz": scenario.rates.operator_hz,
        "seed": seed,
        "scenario": asdict(scenario),
        "channel": channel.to_dict(),
    }
    lines = [MAGIC, "# meta: " + json.dumps(meta, separators=(",", ":")), COLUMNS]
    lines += [f"{t!r},{h[0]!r},{h[1]!r},{h[2]!r}" for t, h in samples]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def read_recording(path: Path) -> Recording:
    """Parse a recording; any defect is a ValueError naming the file and the line."""
    name = path.name
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    lines = path.read_text().splitlines()
    if not lines or lines[0].strip() != MAGIC:
        raise ValueError(
            f"{name}: not a quadteleop operator recording (first line must be {MAGIC!r})"
        )
    meta: dict = {}
    row0 = 1
    for row0 in range(1, len(lines)):
        line = lines[row0]
        if line.startswith("# meta:"):
            try:
                meta = json.loads(line[len("# meta:") :])
            except json.JSONDecodeError as exc:
                raise ValueError(f"{name}:{row0 + 1}: meta is not valid JSON: {exc}") from None
        elif not line.startswith("#"):
            break
    if not isinstance(meta, dict) or meta.get("format", FORMAT) != FORMAT:
        raise ValueError(f"{name}: unsupported recording format {meta.get('format')!r}")
    if lines[row0].strip() != COLUMNS:
        raise ValueError(f"{name}:{row0 + 1}: expected the header {COLUMNS!r}")
    rate = meta.get("operator_hz")
    if not isinstance(rate, int | float) or not rate > 0:
        raise ValueError(f"{name}: meta.operator_hz must be a number > 0")
    scn_data = meta.get("scenario")
    scenario = (
        load_scenario("paper-task")
        if scn_data is None
        else scenario_from_dict(scn_data, f"{name}: meta.scenario")
    )
    ch = meta.get("channel")
    channel = load_profile("none") if ch is None else profile_from_dict(ch, f"{name}: meta.channel")
    seed = meta.get("seed", 0)
    if not isinstance(seed, int):
        raise ValueError(f"{name}: meta.seed must be an integer")
    samples: list[tuple[float, Vec3]] = []
    last_t = -math.inf
    for n, line in enumerate(lines[row0 + 1 :], start=row0 + 2):
        if not line.strip():
            continue
        parts = line.split(",")
        try:
            t, hx, hy, hz = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"{name}:{n}: expected 4 numbers, got {line!r}") from None
        if not all(math.isfinite(v) for v in (t, hx, hy, hz)):
            raise ValueError(f"{name}:{n}: values must be finite")
        if t <= last_t:
            raise ValueError(f"{name}:{n}: times must increase")
        if max(abs(hx), abs(hy), abs(hz)) > 1.0:
            raise ValueError(f"{name}:{n}: hand target beyond 1 m of the workspace centre")
        samples.append((t, (hx, hy, hz)))
        last_t = t
    if not samples:
        raise ValueError(f"{name}: no samples")
    return Recording(scenario, channel, seed, float(rate), tuple(samples))


class ReplayOperator:
    """Plays the recorded hand targets back, each held until the next row's time."""

    def __init__(self, samples: tuple[tuple[float, Vec3], ...]) -> None:
        self.samples = samples
        self.index = -1

    def hand_target(self, view: OperatorView) -> Vec3:
        s = self.samples
        while self.index + 1 < len(s) and s[self.index + 1][0] <= view.t_s + 1e-12:
            self.index += 1
        return s[self.index][1] if self.index >= 0 else (0.0, 0.0, 0.0)

    @property
    def done(self) -> bool:
        return self.index + 1 >= len(self.samples)

    @property
    def duration_s(self) -> float:
        return self.samples[-1][0]
