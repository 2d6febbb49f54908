"""Operator recordings: the hand targets of a run, replayable bit for bit.

The format is a text file (CSV with a JSON header), one row per operator update:

    # quadteleop operator recording
    # meta: {"format": 1, "operator_hz": 250.0, "seed": 0, "scenario": {...}, "channel": {...}}
    t_s,hand_north_m,hand_east_m,hand_down_m
    0.0,0.0,0.0,0.0
    0.004,0.0001,-2.5e-05,0.0

`t_s` is the time of the update, from the start of the run (the target is held until the next
row); the hand target is where the operator's hand aims the stylus, in the master frame
(NED-aligned, metres about the workspace centre). Floats are written with `repr`, so they
round-trip exactly. The meta line is a JSON object: `operator_hz` (required) and whatever the
composer adds (`quadteleop` stores the scenario, the channel profile and the seed so that a
replay rebuilds the same run).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from master.operator import OperatorView

Vec3 = tuple[float, float, float]
MAGIC = "# quadteleop operator recording"
COLUMNS = "t_s,hand_north_m,hand_east_m,hand_down_m"
FORMAT = 1
MAX_HAND_M = 1.0  # a hand target farther than this from the workspace centre is a bad file


def format_recording(meta: dict, samples: list[tuple[float, Vec3]]) -> str:
    """The file's text."""
    meta = {"format": FORMAT, **meta}
    lines = [MAGIC, "# meta: " + json.dumps(meta, separators=(",", ":")), COLUMNS]
    lines += [f"{t!r},{h[0]!r},{h[1]!r},{h[2]!r}" for t, h in samples]
    return "\n".join(lines) + "\n"


def write_recording_file(path: Path, meta: dict, samples: list[tuple[float, Vec3]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_recording(meta, samples))


def read_recording_file(path: Path) -> tuple[dict, tuple[tuple[float, Vec3], ...]]:
    """(meta, samples); any defect is a ValueError naming the file and the line."""
    name = path.name
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    lines = path.read_text().splitlines()
    if not lines or lines[0].strip() != MAGIC:
        raise ValueError(
            f"{name}: not a quadteleop operator recording (first line must be {MAGIC!r})"
        )
    meta: object = {}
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
    if not isinstance(meta, dict):
        raise ValueError(f"{name}: meta must be a JSON object")
    if meta.get("format", FORMAT) != FORMAT:
        raise ValueError(f"{name}: unsupported recording format {meta.get('format')!r}")
    if row0 >= len(lines) or lines[row0].strip() != COLUMNS:
        raise ValueError(f"{name}:{row0 + 1}: expected the header {COLUMNS!r}")
    rate = meta.get("operator_hz")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise ValueError(f"{name}: meta.operator_hz must be a number > 0")
    samples: list[tuple[float, Vec3]] = []
    last_t = -math.inf
    for n, line in enumerate(lines[row0 + 1 :], start=row0 + 2):
        if not line.strip():
            continue
        try:
            t, hx, hy, hz = (float(p) for p in line.split(","))
        except ValueError:
            raise ValueError(f"{name}:{n}: expected 4 numbers, got {line!r}") from None
        if not all(math.isfinite(v) for v in (t, hx, hy, hz)):
            raise ValueError(f"{name}:{n}: values must be finite")
        if t <= last_t:
            raise ValueError(f"{name}:{n}: times must increase")
        if max(abs(hx), abs(hy), abs(hz)) > MAX_HAND_M:
            raise ValueError(f"{name}:{n}: hand target beyond {MAX_HAND_M} m of the centre")
        samples.append((t, (hx, hy, hz)))
        last_t = t
    if not samples:
        raise ValueError(f"{name}: no samples")
    return meta, tuple(samples)


class ReplayOperator:
    """Plays recorded hand targets back, each held until the next row's time."""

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
