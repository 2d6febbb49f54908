"""Haptic devices behind one interface (`HapticDevice`): the virtual stylus and the Omega.3.

`gate_force` is the last gate before the motors; a device registers with `register_device` and
`DEVICE_MODULES`. The life cycle: docs/design.md, "Devices".
"""

from __future__ import annotations

import importlib
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from core.vec import Vec3
from master.stylus import StylusParams, StylusState, saturate_force, stylus_step

ZERO: Vec3 = (0.0, 0.0, 0.0)

# The loop polls device.check() this often: 5 ms at 2 kHz, well inside the Omega.3's 31.9 ms
# watchdog, so that forces cut by the firmware stop the loop before the operator is misled.
CHECK_EVERY_TICKS = 10


class DeviceError(RuntimeError):
    """A device could not be opened or driven; its text is one line meant for the operator."""


def _fmt(force_N: Sequence[float]) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in force_N) + ")"


def gate_force(force_N: Sequence[float], limit_N: float, device: str) -> Vec3:
    """The last check before a force reaches the motors: the force to send, N.

    DeviceError (one line, naming `device`) if a component is not a finite number or exceeds
    limit_N in magnitude (the loop limits its forces, so that is a fault upstream: the caller
    then sends zero force); otherwise the force with its norm limited to limit_N.
    """
    try:
        f = (float(force_N[0]), float(force_N[1]), float(force_N[2]))
        if len(force_N) != 3:
            raise ValueError
    except (TypeError, ValueError, IndexError):
        raise DeviceError(f"{device}: a force must be three numbers, got {force_N!r:.60}") from None
    if not all(math.isfinite(x) for x in f):
        raise DeviceError(f"{device}: non-finite force {_fmt(f)} N commanded: zero force sent")
    if max(abs(x) for x in f) > limit_N * (1.0 + 1e-9):
        raise DeviceError(
            f"{device}: force {_fmt(f)} N exceeds the {limit_N:g} N limit in a component:"
            " zero force sent"
        )
    return saturate_force(f, limit_N)


@runtime_checkable
class HapticDevice(Protocol):
    """One haptic device as the master's real-time loop sees it (master frame, SI units)."""

    name: str  # short name for logs and the command line ("stylus", "omega3")
    workspace_radius_m: float  # radius of the reachable sphere about q = 0, m
    force_limit_N: float  # largest force norm the device applies, N: the loop limits to it
    simulates_hand: bool  # True: the hand is a model whose force `advance` takes; False: real

    def open(self) -> None:
        """Connect and configure, leaving forces OFF (brakes on); raises DeviceError.

        A failed open leaves nothing open (close() after it is a no-op).
        """
        ...

    def arm(self) -> None:
        """Enable forces; call immediately before the first tick. Raises DeviceError.

        Refused after a fault (check() or the gate raised): forces are never re-enabled
        without closing and opening the device again.
        """
        ...

    def check(self) -> None:
        """Poll the device's status; DeviceError naming the cause if forces were cut
        (watchdog trip, force button, ...) or the device is gone. Every CHECK_EVERY_TICKS."""
        ...

    def read(self) -> tuple[Vec3, Vec3]:
        """Handle position q (m) and velocity q_dot (m/s) in the master frame."""
        ...

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        """Command a master-frame force (N), held until the next call; returns it after the
        limit. A non-finite or over-limit component: zero force sent and DeviceError."""
        ...

    def advance(self, dt_s: float, hand_N: Vec3) -> None:
        """Let dt_s pass with the held force and the hand force `hand_N` (N) of a simulated
        hand (virtual devices integrate; physical ones, whose hand is real: no-op)."""
        ...

    def close(self) -> str | None:
        """Forces off, brakes on, disconnect. Never raises: returns None, or one line naming
        what failed (every step is still attempted). Idempotent; a no-op after a failed open."""
        ...


class VirtualStylusDevice:
    """master.stylus behind the HapticDevice interface: M q'' = sat(tau) + f + f_wall.

    It has no motors to arm and no status to poll: open/arm/check/close only reset the held
    force. Its gate is the same as a physical device's (a non-finite or over-limit force
    holds zero and raises DeviceError).
    """

    name = "stylus"
    simulates_hand = True

    def __init__(self, params: StylusParams | None = None, state: StylusState | None = None):
        self.params = params if params is not None else StylusParams()
        self.workspace_radius_m = self.params.radius_m
        self.force_limit_N = self.params.force_limit_N
        self.state = state if state is not None else StylusState(ZERO, ZERO)
        self._tau_N: Vec3 = ZERO  # held actuator force, after the limit

    def open(self) -> None:
        self._tau_N = ZERO

    def arm(self) -> None:
        """Nothing to enable: the virtual actuator takes forces from the first tick."""

    def check(self) -> None:
        """Nothing to poll: the virtual device cannot trip."""

    def read(self) -> tuple[Vec3, Vec3]:
        return self.state.q, self.state.q_dot

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        try:
            self._tau_N = gate_force(force_N, self.params.force_limit_N, self.name)
        except DeviceError:
            self._tau_N = ZERO
            raise
        return self._tau_N

    def advance(self, dt_s: float, hand_N: Vec3) -> None:
        self.state = stylus_step(self.params, self.state, self._tau_N, hand_N, dt_s)

    def close(self) -> str | None:
        self._tau_N = ZERO
        return None


def open_device_or_exit(device: HapticDevice) -> HapticDevice:
    """Open the device for a command line: on DeviceError print one line and exit with 2.

    A failed open leaves nothing open (HapticDevice.open), so there is nothing to close.
    """
    try:
        device.open()
    except DeviceError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return device


@dataclass(frozen=True)
class DeviceKind:
    """A device as the registry holds it: its name (`--device`), a line for the command
    line's help, and how to make one for the master's stylus parameters (its force limit)."""

    name: str
    summary: str
    make: Callable[[StylusParams], HapticDevice]


DEVICES: dict[str, DeviceKind] = {}
# Modules that register a device when imported (their SDKs are loaded only when opened): a new
# device is its module, with its `register_device` line, and its name here.
DEVICE_MODULES = ("master.omega3",)


def register_device(kind: DeviceKind) -> DeviceKind:
    """Add a device kind (a name taken is a ValueError)."""
    if kind.name in DEVICES:
        raise ValueError(f"a device named {kind.name!r} is registered already")
    DEVICES[kind.name] = kind
    return kind


def device_kinds() -> dict[str, DeviceKind]:
    """Every registered device, by name (the stylus first, then DEVICE_MODULES')."""
    for module in DEVICE_MODULES:
        importlib.import_module(module)
    return DEVICES


register_device(
    DeviceKind(
        "stylus", "the browser's virtual stylus (hand targets from the web UI)", VirtualStylusDevice
    )
)
