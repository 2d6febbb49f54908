"""Haptic devices behind one interface: the virtual stylus and the Omega.3 (SPEC 2.5, 4).

The real-time master treats every device alike, once per tick:

    q, q_dot = device.read()          # master frame (NED-aligned), m and m/s
    device.apply_force(tau_N)         # held until the next tick, limited to the device's F_max
    device.advance(dt_s)              # the virtual stylus integrates M q'' = sat(tau) + f + f_wall

A physical device's own mechanics do what `advance` does for the virtual one, so there it is a
no-op; the hand force f is then the operator's real hand, and for the virtual stylus it is
whatever `set_hand_force` last received (the browser's drag or an operator script).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from master.stylus import StylusParams, StylusState, saturate_force, stylus_step

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


class DeviceError(RuntimeError):
    """A device could not be opened or driven; its text is one line meant for the operator."""


@runtime_checkable
class HapticDevice(Protocol):
    """One haptic device as the master's real-time loop sees it (master frame, SI units)."""

    name: str  # short name for logs and the command line ("stylus", "omega3")
    workspace_radius_m: float  # radius of the reachable sphere about q = 0, m

    def open(self) -> None:
        """Connect and make the device ready to take forces; raises DeviceError."""
        ...

    def read(self) -> tuple[Vec3, Vec3]:
        """Handle position q (m) and velocity q_dot (m/s) in the master frame."""
        ...

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        """Command a master-frame force, held until the next call; returns it after the limit."""
        ...

    def advance(self, dt_s: float) -> None:
        """Let dt_s pass with the held force (virtual devices integrate; physical ones: no-op)."""
        ...

    def close(self) -> None:
        """Release all forces and disconnect; safe to call twice and after a failed open."""
        ...


class VirtualStylusDevice:
    """master.stylus behind the HapticDevice interface: M q'' = sat(tau) + f + f_wall."""

    name = "stylus"

    def __init__(self, params: StylusParams | None = None, state: StylusState | None = None):
        self.params = params if params is not None else StylusParams()
        self.workspace_radius_m = self.params.radius_m
        self.state = state if state is not None else StylusState(ZERO, ZERO)
        self._tau_N: Vec3 = ZERO  # held actuator force, after the limit
        self._hand_N: Vec3 = ZERO  # held hand force on the handle

    def open(self) -> None:
        self._tau_N = ZERO

    def read(self) -> tuple[Vec3, Vec3]:
        return self.state.q, self.state.q_dot

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        self._tau_N = saturate_force(force_N, self.params.force_limit_N)
        return self._tau_N

    def set_hand_force(self, force_N: Sequence[float]) -> None:
        """The operator's force on the handle, held until the next call, N."""
        self._hand_N = (float(force_N[0]), float(force_N[1]), float(force_N[2]))

    def advance(self, dt_s: float) -> None:
        self.state = stylus_step(self.params, self.state, self._tau_N, self._hand_N, dt_s)

    def close(self) -> None:
        self._tau_N = ZERO


def open_device_or_exit(device: HapticDevice) -> HapticDevice:
    """Open the device for a command line: on DeviceError print one line and exit with 2."""
    try:
        device.open()
    except DeviceError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return device
