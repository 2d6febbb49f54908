"""Force Dimension Omega.3 as a HapticDevice, through forcedimension-core (SPEC 2.5, 4).

Axes. The Force Dimension device frame has x toward the user, y to the user's right and z up.
The master frame is NED-aligned for an operator who faces the device and looks north: pushing
the handle away is north, to the right is east, down is down. So, by default,

    q_master = R q_device,   R = R_master_device = [[-1, 0, 0], [0, 1, 0], [0, 0, -1]]

(a half turn about y, det R = +1), and a master-frame force goes back as f_device = R^T f_master.
Any signed permutation is accepted (an operator seated elsewhere); it is orthogonal, so
f^T q' is the same in both frames and the PSPM's passivity carries over to the device.

Safety. Gravity compensation is on; the commanded force is limited to `force_limit_N` (norm,
kept in direction) here and again by the SDK (dhd.setMaxForce); the device's watchdog makes the
firmware drop forces if no force command arrives within `watchdog_s`, e.g. when the loop stalls;
`close` always zeroes and disables forces before it closes the device.

forcedimension_core is imported when `open` is called, never before: without the SDK it raises
DeviceError with one line for the operator.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType

from master.devices import ZERO, DeviceError, Vec3
from master.stylus import saturate_force

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
AxisMap = tuple[tuple[int, int, int], Vec3]  # (index, sign): (R v)_i = sign_i v[index_i]

R_MASTER_DEVICE_DEFAULT: Matrix3 = ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
WATCHDOG_TICK_S = 125e-6  # the device counts its watchdog in units of 125 us
WATCHDOG_MAX_S = 255 * WATCHDOG_TICK_S  # one unsigned byte of ticks: 31.875 ms

SDK_MISSING = (
    "omega3: Force Dimension SDK not found (libdrd): install the SDK or use --device stylus"
)
PACKAGE_MISSING = (
    "omega3: forcedimension-core is not installed: pip install 'quadteleop[omega3]' "
    "or use --device stylus"
)


def signed_permutation(R: Sequence[Sequence[float]]) -> AxisMap:
    """(index, sign) such that (R v)_i = sign_i v[index_i]; ValueError unless R is one."""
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
    """The watchdog duration in the device's 125 us units (0: off)."""
    return round(watchdog_s / WATCHDOG_TICK_S)


@dataclass(frozen=True, slots=True)
class Omega3Config:
    """How the Omega.3 is opened, limited and mapped onto the master frame."""

    R_master_device: Matrix3 = R_MASTER_DEVICE_DEFAULT  # signed permutation, q_master = R q_dev
    center_device_m: Vec3 = ZERO  # device-frame point taken as q = 0, m
    workspace_radius_m: float = 0.055  # largest sphere in the Omega.3's 160 x 110 mm space, m
    force_limit_N: float = 12.0  # commanded force norm limit (Omega.3 maximum: 12 N), N
    watchdog_s: float = 0.008  # firmware drops forces after this long without a command, s
    velocity_window_ms: int = 10  # SDK velocity estimator window (SDK default 20), ms
    effector_mass_kg: float | None = None  # end-effector mass for gravity compensation, kg
    auto_init: bool = False  # calibrate an uncalibrated device with drd.autoInit (it moves!)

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
        if self.watchdog_s != 0.0 and not (1e-3 <= self.watchdog_s <= WATCHDOG_MAX_S):
            raise ValueError(
                f"watchdog_s must be 0 (off) or in [0.001, {WATCHDOG_MAX_S}] s,"
                f" got {self.watchdog_s}"
            )
        if not 1 <= self.velocity_window_ms <= 1000:
            raise ValueError("velocity_window_ms must be in [1, 1000]")
        if self.effector_mass_kg is not None and not (
            math.isfinite(self.effector_mass_kg) and self.effector_mass_kg > 0.0
        ):
            raise ValueError("effector_mass_kg must be finite and > 0 (or absent)")


def load_sdk() -> tuple[ModuleType, ModuleType]:
    """forcedimension_core's dhd and drd modules, or DeviceError with one line."""
    try:
        # Its loader writes a line of its own to stderr before raising: keep only ours.
        with contextlib.redirect_stderr(io.StringIO()):
            from forcedimension_core import dhd, drd
    except ImportError as e:
        if isinstance(e, ModuleNotFoundError) and (e.name or "").startswith("forcedimension_core"):
            raise DeviceError(PACKAGE_MISSING) from None
        if "libdrd" in str(e):
            raise DeviceError(SDK_MISSING) from None
        raise DeviceError(f"omega3: forcedimension_core failed to import: {e}") from None
    return dhd, drd


class Omega3Device:
    """An Omega.3 in the master frame: read() -> (q, q_dot), apply_force(f) -> sat(f)."""

    name = "omega3"

    def __init__(self, config: Omega3Config | None = None):
        self.config = config if config is not None else Omega3Config()
        self.workspace_radius_m = self.config.workspace_radius_m
        self.system_name = ""  # what the SDK calls the opened device
        self.velocity_errors = 0  # reads whose SDK velocity failed (previous one kept)
        self._axes = signed_permutation(self.config.R_master_device)
        self._dhd: ModuleType | None = None
        self._drd: ModuleType | None = None
        self._id: int | None = None
        self._p_device = [0.0, 0.0, 0.0]  # SDK output buffers, device frame
        self._v_device = [0.0, 0.0, 0.0]
        self._q_dot: Vec3 = ZERO

    def open(self) -> None:
        if self._id is not None:
            return
        dhd, drd = load_sdk()
        self._dhd, self._drd = dhd, drd
        device_id = drd.open()
        if device_id < 0:
            raise DeviceError(
                f"omega3: no Force Dimension device found ({dhd.errorGetLastStr()}):"
                " connect and power it, or use --device stylus"
            )
        self._id = device_id
        try:
            self._configure(dhd, drd, device_id)
        except BaseException:
            self.close()
            raise

    def _check(self, rc: int, what: str, hint: str = "") -> None:
        if rc < 0:
            assert self._dhd is not None
            raise DeviceError(f"omega3: {what} failed: {self._dhd.errorGetLastStr()}{hint}")

    def _configure(self, dhd: ModuleType, drd: ModuleType, device_id: int) -> None:
        c = self.config
        self.system_name = dhd.getSystemName(device_id) or "unknown"
        if not drd.isInitialized(device_id):
            if not c.auto_init:
                raise DeviceError(
                    f"omega3: {self.system_name} is not calibrated: calibrate it as its manual"
                    " says, or set auto_init to let drd.autoInit move it"
                )
            self._check(drd.autoInit(device_id), "drd.autoInit")
        if drd.isRunning(device_id):
            # Forces come from this loop, not from DRD's regulation thread; keep force mode on.
            self._check(drd.stop(True, device_id), "drd.stop")
        if c.effector_mass_kg is not None:
            self._check(dhd.setEffectorMass(c.effector_mass_kg, device_id), "dhd.setEffectorMass")
        self._check(dhd.setGravityCompensation(True, device_id), "dhd.setGravityCompensation")
        self._check(dhd.setMaxForce(c.force_limit_N, device_id), "dhd.setMaxForce")
        self._check(
            dhd.configLinearVelocity(c.velocity_window_ms, ID=device_id),
            "dhd.configLinearVelocity",
        )
        self._check(dhd.expert.enableExpertMode(), "dhd.expert.enableExpertMode")
        try:
            self._check(
                dhd.expert.setWatchdog(watchdog_ticks(c.watchdog_s), device_id),
                "dhd.expert.setWatchdog",
                " (set watchdog_s = 0 for a device without one)",
            )
        finally:
            dhd.expert.disableExpertMode()
        self._check(dhd.enableForce(True, device_id), "dhd.enableForce")
        self.apply_force(ZERO)

    def read(self) -> tuple[Vec3, Vec3]:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: read before open")
        self._check(dhd.getPosition(self._p_device, device_id), "dhd.getPosition")
        if dhd.getLinearVelocity(self._v_device, device_id) < 0:
            # The estimator times out until it has two positions in its window.
            self.velocity_errors += 1
        else:
            self._q_dot = device_to_master(self._axes, self._v_device)
        p, c = self._p_device, self.config.center_device_m
        q = device_to_master(self._axes, (p[0] - c[0], p[1] - c[1], p[2] - c[2]))
        return q, self._q_dot

    def apply_force(self, force_N: Sequence[float]) -> Vec3:
        dhd, device_id = self._dhd, self._id
        if dhd is None or device_id is None:
            raise DeviceError("omega3: apply_force before open")
        f = saturate_force(force_N, self.config.force_limit_N)
        self._check(dhd.setForce(master_to_device(self._axes, f), device_id), "dhd.setForce")
        return f

    def advance(self, dt_s: float) -> None:
        """The device's own mechanics integrate M q'' = tau + f: nothing to do."""

    def close(self) -> None:
        dhd, drd, device_id = self._dhd, self._drd, self._id
        if dhd is None or drd is None or device_id is None:
            return
        self._id = None
        try:
            dhd.setForce(ZERO, device_id)
        finally:
            try:
                dhd.enableForce(False, device_id)
            finally:
                drd.close(device_id)
