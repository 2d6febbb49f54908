"""A group's vehicles as the web UI last heard them: the formation's centre (what the task
is scored on and the follow camera looks at, as in virtual time), the least distance between
two of them and the least clearance of any of them, now."""

from __future__ import annotations

import math
from collections.abc import Sequence

from channel.wire import VehicleState
from core.vec import Vec3
from webui.hud import clearance_m
from webui.world import Obstacle


class Fleet:
    """The newest state of each of `n` vehicles (vehicles[0] first)."""

    def __init__(self, n: int) -> None:
        self.states: list[VehicleState | None] = [None] * n

    def put(self, i: int, s: VehicleState) -> None:
        self.states[i] = s

    def _all(self) -> list[VehicleState] | None:
        states = [s for s in self.states if s is not None]
        return states if len(states) == len(self.states) else None

    def centre(self) -> tuple[Vec3, Vec3] | None:
        """The vehicles' mean position and velocity, once every vehicle has been heard."""
        states = self._all()
        if states is None:
            return None
        n = len(states)
        p = tuple(sum(s.p_world_m[c] for s in states) / n for c in range(3))
        v = tuple(sum(s.v_world_mps[c] for s in states) / n for c in range(3))
        return (p[0], p[1], p[2]), (v[0], v[1], v[2])

    def least_distance_m(self) -> float | None:
        """The least distance between two vehicles now (None: one vehicle, or not all heard)."""
        states = self._all()
        if states is None or len(states) < 2:
            return None
        return min(
            math.dist(a.p_world_m, b.p_world_m)
            for i, a in enumerate(states)
            for b in states[i + 1 :]
        )

    def least_clearance_m(self, obstacles: Sequence[Obstacle]) -> float | None:
        """The least clearance of any vehicle to an obstacle now (None: none heard, or no
        obstacles)."""
        states = [s for s in self.states if s is not None]
        if not states or not obstacles:
            return None
        return min(clearance_m(obstacles, s.p_world_m) for s in states)
