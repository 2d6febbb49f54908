"""The browser virtual stylus: where the operator's hand aims the master's handle.

The drag handle, keys and buttons set the hand target h, kept inside the workspace sphere; the
master integrates the handle. Design: docs/design.md, "Web UI", "The browser stylus
and the channel fields".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from core.vec import Vec3

ZERO: Vec3 = (0.0, 0.0, 0.0)

AXES = {"north": 0, "east": 1, "down": 2}


def clip_to_sphere(v: Sequence[float], radius_m: float) -> Vec3:
    """v, scaled back onto the sphere |v| = radius_m if it lies outside (v finite; hypot and
    x / n keep a huge v from overflowing)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    n = math.hypot(x, y, z)
    if n <= radius_m or n == 0.0:
        return (x, y, z)
    return (x / n * radius_m, y / n * radius_m, z / n * radius_m)


@dataclass
class BrowserStylus:
    """The hand target of the browser operator, and how the drag handle shows it."""

    radius_m: float  # workspace sphere radius of the master's stylus, m
    scale: float  # console drawing scale: scene metres per stylus metre
    step_m: float = 0.01  # one key press or button click, m
    spring_back: bool = True  # letting go of the drag handle centres the hand
    hand_m: Vec3 = ZERO  # current hand target, master frame, m
    dragging: bool = False  # the handle is held in a browser
    drags: int = 0  # drag updates received so far (all gestures)

    def drag_to(self, p_console_m: Sequence[float]) -> bool:
        """The handle is at `p_console_m` (console frame, scene metres); False (and nothing
        changes) unless it is three finite numbers. Far poses are clamped to the workspace,
        as a hand is by the device's wall."""
        s = self.scale
        p = tuple(float(c) / s for c in p_console_m)
        if len(p) != 3 or not all(math.isfinite(c) for c in p):
            return False
        self.dragging = True
        self.drags += 1
        self.hand_m = clip_to_sphere(p, self.radius_m)
        return True

    def release(self) -> None:
        """The handle was let go of."""
        self.dragging = False
        if self.spring_back:
            self.hand_m = ZERO

    def nudge(self, axis: str, sign: int) -> None:
        """One step along `axis` ("north", "east" or "down"), `sign` +1 or -1."""
        h = list(self.hand_m)
        h[AXES[axis]] += sign * self.step_m
        self.hand_m = clip_to_sphere(h, self.radius_m)

    def centre(self) -> None:
        """Hand back to the workspace centre."""
        self.hand_m = ZERO

    def handle_position(self) -> Vec3:
        """Where the drag handle should be drawn (console frame, scene metres)."""
        s = self.scale
        h = self.hand_m
        return (h[0] * s, h[1] * s, h[2] * s)
