"""Omega.3 adapter on a fake device built on forcedimension-core's mocks; devices' interface.

With __fdsdkpy_unittest__=True forcedimension_core imports with its C library mocked; the dhd
and drd functions the adapter calls are then replaced by a fake device that keeps a state and
a log of calls. Without it (and without the SDK), a fresh interpreter must fail in one line.
"""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from hypothesis import given
from hypothesis import strategies as st

from master.devices import DeviceError, HapticDevice, VirtualStylusDevice, open_device_or_exit
from master.omega3 import (
    R_MASTER_DEVICE_DEFAULT,
    Omega3Config,
    Omega3Device,
    device_to_master,
    master_to_device,
    signed_permutation,
    watchdog_ticks,
)
from master.stylus import StylusParams, StylusState, stylus_step

ROOT = Path(__file__).resolve().parents[1]
DEVICE_ID = 3

SIGNED_PERMUTATIONS = [
    tuple(tuple(s[i] * float(p[i] == j) for j in range(3)) for i in range(3))
    for p in itertools.permutations(range(3))
    for s in itertools.product((-1.0, 1.0), repeat=3)
]
vec = st.tuples(*[st.floats(-100.0, 100.0)] * 3)


def dot(a, b) -> float:
    return sum(x * y for x, y in zip(a, b, strict=True))


def norm(a) -> float:
    return math.sqrt(dot(a, a))


class FakeOmega:
    """A device state and a log of (function, args) calls, patched over the mocked SDK."""

    def __init__(self, dhd: ModuleType, drd: ModuleType):
        self.dhd, self.drd = dhd, drd
        self.p_device = [0.0, 0.0, 0.0]  # m
        self.v_device = [0.0, 0.0, 0.0]  # m/s
        self.initialized = True
        self.open_id = DEVICE_ID
        self.expert = False
        self.rc: dict[str, int] = {}  # return code override per function name
        self.calls: list[tuple[str, tuple]] = []

    def called(self, name: str) -> list[tuple]:
        return [args for n, args in self.calls if n == name]

    def names(self) -> list[str]:
        return [n for n, _ in self.calls]

    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        def logged(name, body=None):
            def fn(*args, **kwargs):
                self.calls.append((name, args + tuple(kwargs.values())))
                out = body(*args, **kwargs) if body else None
                return self.rc.get(name, 0) if out is None else out

            return fn

        def get_into(src):
            def body(out, ID=-1):
                out[:] = src
                return None

            return body

        def set_expert(on):
            def body():
                self.expert = on

            return body

        dhd, drd = self.dhd, self.drd
        patches = {
            (dhd, "getPosition"): logged("getPosition", get_into(self.p_device)),
            (dhd, "getLinearVelocity"): logged("getLinearVelocity", get_into(self.v_device)),
            (dhd, "setForce"): logged("setForce"),
            (dhd, "enableForce"): logged("enableForce"),
            (dhd, "setGravityCompensation"): logged("setGravityCompensation"),
            (dhd, "setMaxForce"): logged("setMaxForce"),
            (dhd, "setEffectorMass"): logged("setEffectorMass"),
            (dhd, "configLinearVelocity"): logged("configLinearVelocity"),
            (dhd, "getSystemName"): logged("getSystemName", lambda ID=-1: "omega.3"),
            (dhd, "errorGetLastStr"): lambda: "fake error",
            (dhd.expert, "enableExpertMode"): logged("enableExpertMode", set_expert(True)),
            (dhd.expert, "disableExpertMode"): logged("disableExpertMode", set_expert(False)),
            (dhd.expert, "setWatchdog"): logged(
                "setWatchdog", lambda d, ID=-1: self.calls.append(("expert?", (self.expert,)))
            ),
            (drd, "open"): logged("drd.open", lambda: self.open_id),
            (drd, "isInitialized"): logged("drd.isInitialized", lambda ID=-1: self.initialized),
            (drd, "autoInit"): logged("drd.autoInit"),
            (drd, "isRunning"): logged("drd.isRunning", lambda ID=-1: False),
            (drd, "stop"): logged("drd.stop"),
            (drd, "close"): logged("drd.close"),
        }
        for (module, attr), fn in patches.items():
            monkeypatch.setattr(module, attr, fn)


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeOmega:
    monkeypatch.setenv("__fdsdkpy_unittest__", "True")  # before forcedimension_core's import
    from master.omega3 import load_sdk

    dhd, drd = load_sdk()
    device = FakeOmega(dhd, drd)
    device.install(monkeypatch)
    return device


def opened(config: Omega3Config | None = None) -> Omega3Device:
    dev = Omega3Device(config)
    dev.open()
    return dev


def test_all_48_signed_permutations_are_accepted_and_invert() -> None:
    assert len(SIGNED_PERMUTATIONS) == 48
    v = (0.1, -0.2, 0.3)
    for R in SIGNED_PERMUTATIONS:
        axes = signed_permutation(R)
        Rv = tuple(dot(row, v) for row in R)
        assert device_to_master(axes, v) == pytest.approx(Rv)
        assert master_to_device(axes, device_to_master(axes, v)) == pytest.approx(v)


@pytest.mark.parametrize(
    "R",
    [
        ((1, 1, 0), (0, 1, 0), (0, 0, 1)),  # two entries in a row
        ((2, 0, 0), (0, 1, 0), (0, 0, 1)),  # a scale
        ((0.5, 0, 0), (0, 1, 0), (0, 0, 1)),
        ((1, 0, 0), (1, 0, 0), (0, 0, 1)),  # two master axes on one device axis
        ((0, 0, 0), (0, 1, 0), (0, 0, 1)),  # a zero row
        ((1, 0), (0, 1)),  # not 3x3
    ],
)
def test_a_map_that_is_not_a_signed_permutation_is_rejected(R) -> None:
    with pytest.raises(ValueError, match="R_master_device"):
        Omega3Config(R_master_device=R)


def test_default_map_is_a_right_handed_half_turn_about_y() -> None:
    axes = signed_permutation(R_MASTER_DEVICE_DEFAULT)
    up, toward_user, right = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    assert device_to_master(axes, up) == (0.0, 0.0, -1.0)  # up is -z in NED
    assert device_to_master(axes, toward_user) == (-1.0, 0.0, 0.0)  # away from the user: north
    assert device_to_master(axes, right) == (0.0, 1.0, 0.0)  # right: east
    # north x east = down: the map keeps handedness.
    n, e = device_to_master(axes, (-1.0, 0.0, 0.0)), device_to_master(axes, right)
    down = (n[1] * e[2] - n[2] * e[1], n[2] * e[0] - n[0] * e[2], n[0] * e[1] - n[1] * e[0])
    assert down == (0.0, 0.0, 1.0)


@given(st.sampled_from(SIGNED_PERMUTATIONS), vec, vec)
def test_power_is_the_same_in_both_frames(R, f_master, v_device) -> None:
    """f^T q' is frame-invariant, so the PSPM's passivity carries over to the device."""
    axes = signed_permutation(R)
    p_master = dot(f_master, device_to_master(axes, v_device))
    p_device = dot(master_to_device(axes, f_master), v_device)
    assert p_master == pytest.approx(p_device, abs=1e-9)


def test_read_maps_device_up_to_ned_minus_z(fake: FakeOmega) -> None:
    dev = opened(Omega3Config(center_device_m=(0.0, 0.0, 0.01)))
    fake.p_device[:] = [0.02, -0.03, 0.05]  # toward the user, left, up
    fake.v_device[:] = [0.1, 0.2, 0.3]
    q, q_dot = dev.read()
    assert q == pytest.approx((-0.02, -0.03, -0.04))  # about the centre, 1 cm above the origin
    assert q_dot == pytest.approx((-0.1, 0.2, -0.3))
    assert fake.called("getPosition")[-1][1] == DEVICE_ID


def test_forces_go_back_into_the_device_frame(fake: FakeOmega) -> None:
    dev = opened()
    for f_master, f_device in [
        ((0.0, 0.0, 5.0), (0.0, 0.0, -5.0)),  # down in NED: -z on the device
        ((3.0, 0.0, 0.0), (-3.0, 0.0, 0.0)),  # north: away from the user
        ((0.0, 2.0, 0.0), (0.0, 2.0, 0.0)),  # east: right
    ]:
        assert dev.apply_force(f_master) == f_master
        assert fake.called("setForce")[-1] == (f_device, DEVICE_ID)


@pytest.mark.parametrize("limit_N", [12.0, 5.0])
def test_force_norm_is_limited_keeping_its_direction(fake: FakeOmega, limit_N: float) -> None:
    dev = opened(Omega3Config(force_limit_N=limit_N))
    applied = dev.apply_force((30.0, 0.0, 40.0))
    assert applied == pytest.approx((0.6 * limit_N, 0.0, 0.8 * limit_N))
    f_device = fake.called("setForce")[-1][0]
    assert norm(f_device) == pytest.approx(limit_N)
    assert f_device == pytest.approx((-0.6 * limit_N, 0.0, -0.8 * limit_N))
    assert dev.apply_force((1.0, -2.0, 0.5)) == (1.0, -2.0, 0.5)  # under the limit: unchanged
    assert fake.called("setMaxForce") == [(limit_N, DEVICE_ID)]  # and the SDK limits it too


def test_open_compensates_gravity_and_arms_the_watchdog_before_forces(fake: FakeOmega) -> None:
    opened(Omega3Config(watchdog_s=0.008, effector_mass_kg=0.19))
    assert fake.called("setGravityCompensation") == [(True, DEVICE_ID)]
    assert fake.called("setEffectorMass") == [(0.19, DEVICE_ID)]
    assert fake.called("setWatchdog") == [(64, DEVICE_ID)]  # 8 ms in 125 us ticks
    assert fake.called("expert?") == [(True,)]  # set in expert mode ...
    assert not fake.expert  # ... which is left again
    names = fake.names()
    assert names.index("enableForce") > names.index("setGravityCompensation")
    assert names.index("enableForce") > names.index("setWatchdog")
    assert fake.called("enableForce") == [(True, DEVICE_ID)]
    assert fake.called("setForce") == [((0.0, 0.0, 0.0), DEVICE_ID)]  # feeds the watchdog
    assert watchdog_ticks(0.005) == 40 and watchdog_ticks(0.0) == 0


def test_close_releases_forces_then_closes_once(fake: FakeOmega) -> None:
    dev = opened()
    dev.apply_force((1.0, 2.0, 3.0))
    dev.close()
    assert fake.names()[-3:] == ["setForce", "enableForce", "drd.close"]
    assert fake.called("setForce")[-1] == ((0.0, 0.0, 0.0), DEVICE_ID)
    assert fake.called("enableForce")[-1] == (False, DEVICE_ID)
    assert fake.called("drd.close") == [(DEVICE_ID,)]
    dev.close()
    assert len(fake.called("drd.close")) == 1
    with pytest.raises(DeviceError, match="before open"):
        dev.read()


def test_close_disables_forces_and_closes_even_when_zeroing_fails(
    fake: FakeOmega, monkeypatch: pytest.MonkeyPatch
) -> None:
    dev = opened()

    def broken(f, ID=-1):
        raise OSError("usb gone")

    monkeypatch.setattr(fake.dhd, "setForce", broken)
    with pytest.raises(OSError):
        dev.close()
    assert fake.called("enableForce")[-1] == (False, DEVICE_ID)
    assert fake.called("drd.close") == [(DEVICE_ID,)]


def test_no_device_is_a_clear_error(fake: FakeOmega) -> None:
    fake.open_id = -1
    with pytest.raises(DeviceError, match="no Force Dimension device found"):
        Omega3Device().open()
    assert not fake.called("drd.close")


def test_uncalibrated_device_is_refused_and_closed(fake: FakeOmega) -> None:
    fake.initialized = False
    with pytest.raises(DeviceError, match="not calibrated"):
        Omega3Device().open()
    assert not fake.called("drd.autoInit")
    assert fake.called("drd.close") == [(DEVICE_ID,)]
    assert fake.called("enableForce") == [(False, DEVICE_ID)]  # never enabled


def test_auto_init_calibrates(fake: FakeOmega) -> None:
    fake.initialized = False
    opened(Omega3Config(auto_init=True))
    assert fake.called("drd.autoInit") == [(DEVICE_ID,)]


def test_a_failing_watchdog_refuses_the_device(fake: FakeOmega) -> None:
    fake.rc["setWatchdog"] = -1
    with pytest.raises(DeviceError, match="setWatchdog failed: fake error"):
        Omega3Device().open()
    assert not fake.expert
    assert fake.called("enableForce") == [(False, DEVICE_ID)]
    assert fake.called("drd.close") == [(DEVICE_ID,)]


def test_failed_reads(fake: FakeOmega) -> None:
    dev = opened()
    fake.v_device[:] = [0.0, 0.0, 0.1]
    assert dev.read()[1] == (0.0, 0.0, -0.1)
    fake.rc["getLinearVelocity"] = -1  # the estimator timed out: keep the last velocity
    fake.v_device[:] = [9.0, 9.0, 9.0]
    assert dev.read()[1] == (0.0, 0.0, -0.1)
    assert dev.velocity_errors == 1
    fake.rc["getPosition"] = -1
    with pytest.raises(DeviceError, match="getPosition failed"):
        dev.read()


def test_without_the_sdk_the_command_line_fails_in_one_line() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("__fdsdkpy")}
    script = (
        "import sys\n"
        "from master.devices import open_device_or_exit\n"
        "from master.omega3 import Omega3Device\n"
        "assert 'forcedimension_core' not in sys.modules\n"
        "open_device_or_exit(Omega3Device())\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: omega3: ")
    assert "libdrd" in lines[0] or "no Force Dimension device" in lines[0]


def test_open_device_or_exit_prints_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    class Broken(VirtualStylusDevice):
        def open(self) -> None:
            raise DeviceError("stylus: nothing to open")

    with pytest.raises(SystemExit) as exc:
        open_device_or_exit(Broken())
    assert exc.value.code == 2
    assert capsys.readouterr().err == "error: stylus: nothing to open\n"


def test_both_devices_satisfy_the_interface() -> None:
    assert isinstance(VirtualStylusDevice(), HapticDevice)
    assert isinstance(Omega3Device(), HapticDevice)


def test_virtual_stylus_device_is_stylus_step() -> None:
    params = StylusParams()
    start = StylusState((0.01, 0.0, -0.02), (0.1, 0.0, 0.0))
    dev = VirtualStylusDevice(params, start)
    assert open_device_or_exit(dev) is dev
    assert dev.apply_force((0.0, 30.0, 40.0)) == pytest.approx((0.0, 7.2, 9.6))  # 12 N
    dev.set_hand_force((1.0, 0.0, 0.0))
    dev.advance(0.0005)
    expected = stylus_step(params, start, (0.0, 7.2, 9.6), (1.0, 0.0, 0.0), 0.0005)
    assert dev.read()[0] == pytest.approx(expected.q)
    assert dev.read()[1] == pytest.approx(expected.q_dot)
    dev.close()
    dev.advance(0.0005)  # released: only the hand pushes
    after = stylus_step(params, expected, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0005)
    assert dev.read()[1] == pytest.approx(after.q_dot)
