"""Force Dimension Omega.3 as a HapticDevice, through forcedimension-core (imported by `open`).

Maps the device's axes onto the NED master frame (a rotation, never a mirror) and runs the life
cycle of `master.devices` on the SDK: forces off until `arm`, the firmware watchdog always on,
every force gated last, zero force on every way out. Usage and guarantees: README.md, "Using a
Force Dimension Omega.3"; the life cycle: docs/design.md, "Devices".
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

from core.vec import Vec3
from master.devices import ZERO, DeviceError, DeviceKind, gate_force, register_device
from master.stylus import StylusParams

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
AxisMap = tuple[tuple[int, int, int], Vec3]  # (index, sign): (R v)_i = sign_i v[index_i]

R_MASTER_DEVICE_DEFAULT: Matrix3 = ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
WATCHDOG_TICK_S = 125e-6  # the device counts its watchdog in units of 125 us
WATCHDOG_MAX_S = 255 * WATCHDOG_TICK_S  # one unsigned byte of ticks: 31.875 ms
WATCHDOG_MIN_S = 1e-3  # two 2 kHz periods; shorter trips on ordinary scheduling jitter

# dhdc.h device types (forcedimension_core.constants.DeviceType): the omega.x family shares
# the Omega.3's delta base (workspace 160 x 110 mm, 12 N).
OMEGA_FAMILY: dict[int, str] = {
    33: "omega.3",
    34: "omega.6",
    36: "omega.6 left",
    35: "omega.7",
    37: "omega.7 left",
}
OMEGA_RATING_N = 12.0  # continuous translational force of the omega.x, N
OTHER_RATINGS_N: dict[int, float] = {60: 8.0}  # Novint Falcon (as CHAI3D rates it), N

# dhdc.h DHD_FORCEOFF_*: why forces were last switched off.
FORCE_OFF_CAUSES: dict[int, str] = {
    1: "the force button on the device was pressed",
    2: "the device's velocity limit tripped (the handle moved too fast)",
    3: "the firmware watchdog tripped: no force command for {watchdog_ms:.3g} ms (loop stall)",
    4: "software switched them off (another program, or the SDK)",
    5: "the USB link was lost",
    6: "the dead-man switch was released",
}

SDK_VERSION_REQUIRED = "3.16.0"  # forcedimension-core 1.0.0's runtime.VERSION_TARGET


def sdk_missing(why: str) -> str:
    """The one line for an SDK that is absent, too old or not loadable (`why`: the loader's)."""
    return (
        f"omega3: Force Dimension SDK (libdrd) not found or not loadable ({why:.200}):"
        f" forcedimension-core 1.0.0 needs SDK {SDK_VERSION_REQUIRED} or newer; install it"
        " (or set FDSDK to its folder), or use --device stylus"
    )


PACKAGE_MISSING = (
    "omega3: forcedimension-core is not installed: pip install 'quadteleop[omega3]' "
    "or use --device stylus"
)


def signed_permutation(R: Sequence[Sequence[float]]) -> AxisMap:
    """(index, sign) such that (R v)_i = sign_i v[index_i]; ValueError unless R is a signed
    permutation with det R = +1 (a rotation)."""
    if len(R) != 3 or any(len(row) != 3 for row in R):
        raise ValueError("R_master_device must be 3x3")
    index: list[int] = []
    sign: list[float] = []
    for i, row in enumerate(R):
        nonzero = [(j, float(x)) for j, x in enumerate(row) if float(x) != 0.0]
        if len(nonzero) != 1 or abs(nonzero[0][1]) != 1.0:
            raise ValueError(
                f"R_master_device row {i} must hold exactly one entry +1 or -1, got {list(row)}"
            )
        index.append(nonzero[0][0])
        sign.append(nonzero[0][1])
    if sorted(index) != [0, 1, 2]:
        raise ValueError(f"R_master_device maps two master axes onto one device axis: {R}")
    inversions = sum(index[a] > index[b] for a in range(3) for b in range(a + 1, 3))
    det = (-1.0) ** inversions * sign[0] * sign[1] * sign[2]
    if det != 1.0:
        raise ValueError(
            f"R_master_device must be a rotation (det +1), got a reflection (det -1): {R}"
        )
    return (index[0], index[1], index[2]), (sign[0], sign[1], sign[2])


def device_to_master(axes: AxisMap, v_device: Sequence[float]) -> Vec3:
    """R v: a device-frame vector in the master frame."""
    (i0, i1, i2), (s0, s1, s2) = axes
    return (s0 * v_device[i0], s1 * v_device[i1], s2 * v_device[i2])


def master_to_device(axes: AxisMap, v_master: Sequence[float]) -> Vec3:
    """R^T v: a master-frame vector in the device frame."""
    index, sign = axes
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        out[index[i]] = sign[i] * v_master[i]
    return (out[0], out[1], out[2])


def watchdog_ticks(watchdog_s: float) -> int:
    """The watchdog duration in the device's 125 us units."""
    return round(watchdog_s / WATCHDOG_TICK_S)


@dataclass(frozen=True, slots=True)
class Omega3Config:
    """How the Omega.3 is opened, limited and mapped onto the master frame."""

    R_master_device: Matrix3 = R_MASTER_DEVICE_DEFAULT  # rotation (signed permutation, det +1)
    center_device_m: Vec3 = ZERO  # device-frame point taken as q = 0, m
    workspace_radius_m: float = 0.055  # largest sphere in the Omega.3's 160 x 110 mm space, m
    force_limit_N: float = 12.0  # force norm limit, N; capped at the device's rating (12 N)
    watchdog_s: float = WATCHDOG_MAX_S  # firmware drops forces after this without a command, s
    velocity_window_ms: int = 10  # SDK velocity estimator window (SDK default 20), ms
    velocity_failures_max: int = 20  # velocity reads failing in a row before DeviceError
    effector_mass_kg: float | None = None  # end-effector mass for gravity compensation, kg
    auto_init: bool = False  # calibrate an uncalibrated device with drd.autoInit (it moves!)
    allow_other_devices: bool = False  # drive a Force Dimension device outside the omega.x

    def __post_init__(self) -> None:
        signed_permutation(self.R_master_device)
        if len(self.center_device_m) != 3 or not all(
            math.isfinite(x) for x in self.center_device_m
        ):
            raise ValueError("center_device_m must be three finite numbers")
        if not (math.isfinite(self.workspace_radius_m) and self.workspace_radius_m > 0.0):
            raise ValueError("workspace_radius_m must be finite and > 0")
        if not (math.isfinite(self.force_limit_N) and self.force_limit_N > 0.0):
            raise ValueError("force_limit_N must be finite and > 0")
        w = self.watchdog_s
        if (
            isinstance(w, bool)
            or not isinstance(w, int | float)
            or not (WATCHDOG_MIN_S <= w <= WATCHDOG_MAX_S)
        ):
            raise ValueError(
                f"watchdog_s must be in [{WATCHDOG_MIN_S}, {WATCHDOG_MAX_S}] s"
                f" (the device's watchdog is always on), got {w!r}"
            )
        if not 1 <= self.velocity_window_ms <= 1000:
            raise ValueError("velocity_window_ms must be in [1, 1000]")
        if not 1 <= self.velocity_failures_max <= 100_000:
            raise ValueError("velocity_failures_max must be in [1, 100000]")
        if self.effector_mass_kg is not None and not (
            math.isfinite(self.effector_mass_kg) and self.effector_mass_kg > 0.0
        ):
            raise ValueError("effector_mass_kg must be finite and > 0 (or absent)")


class _Status(Protocol):
    """What the adapter reads of forcedimension_core.containers.Status (ctypes ints)."""

    connected: int
    power: int
    force: int
    forceoffcause: int


def load_sdk() -> tuple[ModuleType, ModuleType]:
    """forcedimension_core's dhd and drd modules, or DeviceError with one line."""
    loader_said = io.StringIO()
    try:
        # Its loader writes why to stderr before raising: keep it for our one line.
        with contextlib.redirect_stderr(loader_said):
            from forcedimension_core import dhd, drd
    except ImportError as e:
        if isinstance(e, ModuleNotFoundError) and (e.name or "").startswith("forcedimension_core"):
            raise DeviceError(PACKAGE_MISSING) from None
        why = " ".join(loader_said.getvalue().split()) or " ".join(str(e).split())
        raise DeviceError(sdk_missing(why)) from None
    except (OSError, AttributeError) as e:  # a library without a function the bindings need
        raise DeviceError(sdk_missing(" ".join(str(e).split()))) from None
    return dhd, drd


class Omega3Device:
    """An Omega.3 in the master frame: read() -> (q, q_dot), apply_force(f) -> sat(f)."""

    name = "omega3"
    simulates_hand = False  # the operator's own hand holds the handle

    def __init__(
        self, config: Omega3Config | None = None, clock: Callable[[], float] = time.monotonic
    ):
        self.config = config if config is not None else Omega3Config()
        self.workspace_radius_m = self.config.workspace_radius_m
        self.force_limit_N = min(self.config.force_limit_N, OMEGA_RATING_N)
        self.system_name = ""  # what the SDK calls the opened device
        self.system_type = -1  # its dhdc.h device type
        self.velocity_errors = 0  # velocity reads that failed (finite difference used)
        self._velocity_run = 0  # ... in a row
        self._axes = signed_permutation(self.config.R_master_device)
        self._clock = clock  # for the finite-difference velocity, s
        self._dhd: ModuleType | None = None
        self._drd: ModuleType | None = None
        self._id: int | None = None
        self._armed = False
        self._fault: str | None = None  # why forces are off for good (until close)
        self._status: _Status | None = None  # forcedimension_core.containers.Status
        self._p_device = [0.0, 0.0, 0.0]  # SDK output buffers, device frame
        self._v_device = [0.0, 0.0, 0.0]
        self._history: deque[tuple[float, Vec3]] = deque(maxlen=4096)  # (t s, device p m)

    # -- open ---------------------------------------------------------------------------

    def open(self) -> None:
        if self._id is not None:
            return
        dhd, drd = load_sdk()
        from forcedimension_core.containers import Status

        self._dhd, self._drd, self._status = dhd, drd, Status()
        device_id = drd.open()
        if device_id < 0:
            raise DeviceError(
                f"omega3: no Force Dimension device found ({dhd.errorGetLastStr()}):"
                " connect and power it, or use --device stylus"
            )
        self._id = device_id
        self._armed, self._fault = False, None
        self._velocity_run = 0
        self._history.clear()
        try:
            self._configure(dhd, drd, device_id)
        except BaseException:
            self.close()
            raise

    def _check(self, rc: int, what: str) -> None:
        if rc < 0:
            assert self._dhd is not None
            raise DeviceError(f"omega3: {what} failed: {self._dhd.errorGetLastStr()}")

    def _configure(self, dhd: ModuleType, drd: ModuleType, device_id: int) -> None:
        c = self.config
        self.system_name = dhd.getSystemName(device_id) or "unknown device"
        try:
            self.system_type = int(dhd.getSystemType(device_id))
        except ValueError:  # -1, or a type these bindings do not know
            raise DeviceError(
                f"omega3: cannot tell which device {self.system_name} is"
                f" (dhd.getSystemType: {dhd.errorGetLastStr()}): use --device stylus"
            ) from None
        if self.system_type in OMEGA_FAMILY:
            rating = OMEGA_RATING_N
        elif c.allow_other_devices:
            rating = min(OMEGA_RATING_N, OTHER_RATINGS_N.get(self.system_type, OMEGA_RATING_N))
        else:
            raise DeviceError(
                f"omega3: {self.system_name} (device type {self.system_type}) is not an"
                " omega.3, omega.6 or omega.7: set allow_other_devices to drive it, or use"
                " --device stylus"
            )
        self.force_limit_N = min(c.force_limit_N, rating)
        if not drd.isInitialized(device_id):
            if not c.auto_init:
                raise DeviceError(
                    f"omega3: {self.system_name} is not calibrated: calibrate it as its manual"
                    " says, or set auto_init to let drd.autoInit move it"
                )
            self._check(drd.autoInit(device_id), "drd.autoInit")
        if drd.isRunning(device_id):
            # Forces come from this loop, not from DRD's regulation thread: stop it into BRAKE.
            self._check(drd.stop(False, device_id), "drd.stop")
        # Idle until arm(): forces off, brakes on (the SDK's BRAKE mode, as dhdStop leaves it).
        self._check(dhd.enableForce(False, device_id), "dhd.enableForce(off)")
        self._check(dhd.setBrakes(True, device_id), "dhd.setBrakes(on)")
        if c.effector_mass_kg is not None:
            self._check(dhd.setEffectorMass(c.effector_mass_kg, device_id), "dhd.setEffectorMass")
        self._check(dhd.setGravityCompensation(True, device_id), "dhd.setGravityCompensation")
        self._check(dhd.setMaxForce(self.force_limit_N, device_id), "dhd.setMaxForce")
        self._check(
            dhd.configLinearVelocity(c.velocity_window_ms, ID=device_id),
            "dhd.configLinearVelocity",
        )
        ticks = watchdog_ticks(c.watchdog_s)
        self._check(dhd.expert.enableExpertMode(), "dhd.expert.enableExpertMode")
        try:
            rc = dhd.expert.setWatchdog(ticks, device_id)
            if rc < 0:
                raise DeviceError(
                    f"omega3: {self.system_name} refused its watchdog (dhd.expert.setWatchdog:"
                    f" {dhd.errorGetLastStr()}): update its firmware; it is not driven"
                    " without one"
                )
            got = dhd.expert.getWatchdog(device_id)
            if got != ticks:
                raise DeviceError(
                    f"omega3: {self.system_name} holds a watchdog of {got} ticks after"
                    f" {ticks} were set: it is not driven without its watchdog"
                )
        finally:
            dhd.expert.disableExpertMode()
        self._poll()  # connected and powered, or DeviceError

    # -- arm, check ---------------------------------------------------------------------

    def arm(self) -> None:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: arm before open")
        if self._fault is not None:
            raise DeviceError(f"{self._fault} (close and open the device to re-enable forces)")
        if self._armed:
            return
        self._check(dhd.setForce(ZERO, device_id), "dhd.setForce")
        self._check(dhd.enableForce(True, device_id), "dhd.enableForce(on)")
        self._armed = True
        self._check(dhd.setForce(ZERO, device_id), "dhd.setForce")  # the watchdog starts

    def _poll(self) -> _Status:
        """The device's status (forcedimension_core.containers.Status), or DeviceError."""
        dhd, device_id, status = self._dhd, self._id, self._status
        assert dhd is not None and device_id is not None and status is not None
        if dhd.getStatus(status, device_id) < 0:
            raise DeviceError(f"omega3: device gone: dhd.getStatus failed: {dhd.errorGetLastStr()}")
        if not status.connected:
            raise DeviceError("omega3: device gone: it reports no connection to its controller")
        if not status.power:
            raise DeviceError("omega3: the device's power is off")
        return status

    def check(self) -> None:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: check before open")
        if self._fault is not None:
            raise DeviceError(self._fault)
        try:
            status = self._poll()
        except DeviceError as e:
            self._fault = str(e)
            raise
        if self._armed and not status.force:
            cause = int(status.forceoffcause)
            why = FORCE_OFF_CAUSES.get(cause, f"force-off cause {cause}")
            why = why.format(watchdog_ms=1e3 * watchdog_ticks(self.config.watchdog_s) * 125e-6)
            self._fault = f"omega3: forces are off: {why}"
            self._send_zero()
            raise DeviceError(self._fault)
        if not self._armed and status.force:
            # Forces came on before arm() (the force button?): off again, until arm().
            self._check(dhd.enableForce(False, device_id), "dhd.enableForce(off)")
            self._check(dhd.setBrakes(True, device_id), "dhd.setBrakes(on)")

    # -- the real-time calls ------------------------------------------------------------

    def read(self) -> tuple[Vec3, Vec3]:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: read before open")
        self._check(dhd.getPosition(self._p_device, device_id), "dhd.getPosition")
        p = (float(self._p_device[0]), float(self._p_device[1]), float(self._p_device[2]))
        if not all(math.isfinite(x) for x in p):
            raise DeviceError(f"omega3: dhd.getPosition returned a non-finite position {p}")
        t = self._clock()
        history = self._history
        history.append((t, p))
        window_s = 1e-3 * self.config.velocity_window_ms
        while len(history) > 2 and t - history[1][0] >= window_s:
            history.popleft()  # keep the oldest sample within the window (and one before it)
        rc = dhd.getLinearVelocity(self._v_device, device_id)
        v = (float(self._v_device[0]), float(self._v_device[1]), float(self._v_device[2]))
        if rc >= 0 and all(math.isfinite(x) for x in v):
            self._velocity_run = 0
        else:
            # The estimator failed (it times out until it has two positions in its window):
            # the same windowed estimate from our own positions, or zero without two of them.
            self.velocity_errors += 1
            self._velocity_run += 1
            if self._velocity_run >= self.config.velocity_failures_max:
                raise DeviceError(
                    f"omega3: the velocity read failed {self._velocity_run} times in a row"
                    f" (dhd.getLinearVelocity: {dhd.errorGetLastStr()})"
                )
            t0, p0 = history[0]
            dt = t - t0
            if len(history) >= 2 and dt > 0.0:
                v = ((p[0] - p0[0]) / dt, (p[1] - p0[1]) / dt, (p[2] - p0[2]) / dt)
            else:
                v = ZERO
        c = self.config.center_device_m
        q = device_to_master(self._axes, (p[0] - c[0], p[1] - c[1], p[2] - c[2]))
        return q, device_to_master(self._axes, v)

    def _send_zero(self) -> None:
        """Zero force, best effort (the caller is raising already)."""
        with contextlib.suppress(Exception):
            assert self._dhd is not None and self._id is not None
            self._dhd.setForce(ZERO, self._id)

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: apply_force before open")
        if self._fault is not None:
            self._send_zero()
            raise DeviceError(self._fault)
        if not self._armed:
            raise DeviceError("omega3: apply_force before arm")
        try:
            f = gate_force(force_N, self.force_limit_N, self.name)
        except DeviceError as e:
            self._send_zero()
            self._fault = str(e)
            raise
        self._check(dhd.setForce(master_to_device(self._axes, f), device_id), "dhd.setForce")
        return f

    def advance(self, dt_s: float, hand_N: tuple[float, float, float]) -> None:
        """The device's own mechanics integrate M q'' = tau + f: nothing to do."""

    # -- close --------------------------------------------------------------------------

    def close(self) -> str | None:
        dhd, drd, device_id = self._dhd, self._drd, self._id
        if dhd is None or drd is None or device_id is None:
            return None
        self._id = None
        self._armed, self._fault = False, None
        failed: list[str] = []
        steps: tuple[tuple[str, Callable[[], int]], ...] = (
            ("dhd.setForce(0)", lambda: dhd.setForce(ZERO, device_id)),
            ("dhd.enableForce(off)", lambda: dhd.enableForce(False, device_id)),
            ("dhd.setBrakes(on)", lambda: dhd.setBrakes(True, device_id)),
            ("drd.close", lambda: drd.close(device_id)),
        )
        for what, step in steps:
            try:
                if step() < 0:
                    failed.append(f"{what} failed: {dhd.errorGetLastStr()}")
            except Exception as e:  # close goes on, and never raises
                failed.append(f"{what} raised {type(e).__name__}: {' '.join(str(e).split())}")
        if failed:
            return f"omega3: closing {self.system_name or 'the device'}: " + "; ".join(failed)
        return None


def _make(stylus: StylusParams) -> Omega3Device:
    return Omega3Device(Omega3Config(force_limit_N=stylus.force_limit_N))


register_device(DeviceKind("omega3", "a Force Dimension Omega.3 (forcedimension-core)", _make))
