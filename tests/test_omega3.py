"""Omega.3 adapter through the real bindings on a fake C library; the devices' interface.

The adapter tests load forcedimension_core exactly as a user's machine does, but on the fake
Force Dimension library compiled from tests/fake_fdsdk (FDSDK points the bindings' own
loader at it), so every call goes through the real Python bindings into C: the log the fake
keeps holds the arguments, in the order and with the types the SDK sees, and the return codes
are the SDK's. They need forcedimension-core (the `dev` extra) and a C compiler; without one,
each such test fails with one line saying which is missing.

No test opens a real device: the in-process tests assert that the library loaded is the fake,
and the command-line tests hide every other libdrd from their interpreter. The one test that
drives a real Omega.3 runs only with `pytest --omega3-hardware` (tests/conftest.py).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from master.devices import (
    CHECK_EVERY_TICKS,
    DeviceError,
    HapticDevice,
    VirtualStylusDevice,
    gate_force,
    open_device_or_exit,
)
from master.omega3 import (
    PACKAGE_MISSING,
    R_MASTER_DEVICE_DEFAULT,
    SDK_VERSION_REQUIRED,
    WATCHDOG_MAX_S,
    Omega3Config,
    Omega3Device,
    device_to_master,
    load_sdk,
    master_to_device,
    signed_permutation,
    watchdog_ticks,
)
from master.stylus import StylusParams, StylusState, saturate_force, stylus_step
from tests.fake_fdsdk import (
    DHD_ERROR_COM,
    DHD_ERROR_TIMEOUT,
    FORCEOFF_BUTTON,
    FORCEOFF_DEADMAN,
    FORCEOFF_SOFTWARE,
    FORCEOFF_USBDISCN,
    FORCEOFF_VELOCITY,
    BuildError,
    FakeSDK,
    build,
)

ROOT = Path(__file__).resolve().parents[1]
DEVICE_ID = 3  # what the fake's drdOpen returns: not 0, so a call without the ID is seen
NAN, INF = math.nan, math.inf
PACKAGE_NEEDED = (
    "forcedimension-core is not installed: the Omega.3 adapter tests run the real bindings"
    " on a fake C library and need it (pip install -e '.[dev]')"
)

SIGNED_PERMUTATIONS = [
    tuple(tuple(s[i] * float(p[i] == j) for j in range(3)) for i in range(3))
    for p in itertools.permutations(range(3))
    for s in itertools.product((-1.0, 1.0), repeat=3)
]


def det3(R) -> float:
    return (
        R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
        - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
        + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0])
    )


ROTATIONS = [R for R in SIGNED_PERMUTATIONS if det3(R) == 1.0]
REFLECTIONS = [R for R in SIGNED_PERMUTATIONS if det3(R) == -1.0]
vec = st.tuples(*[st.floats(-100.0, 100.0)] * 3)


def dot(a, b) -> float:
    return sum(x * y for x, y in zip(a, b, strict=True))


def norm(a) -> float:
    return math.sqrt(dot(a, a))


def one_line(e: pytest.ExceptionInfo) -> str:
    text = str(e.value)
    assert "\n" not in text and text.startswith(("omega3: ", "stylus: ")), text
    return text


# ---- the fake library ------------------------------------------------------------------


def _package_installed() -> bool:
    from importlib import util

    try:
        return util.find_spec("forcedimension_core") is not None
    except (ValueError, ImportError):  # present in sys.modules as None: hidden
        return False


@pytest.fixture(scope="session")
def sdk(tmp_path_factory: pytest.TempPathFactory) -> FakeSDK:
    """forcedimension_core imported on the fake library (for the whole session)."""
    if not _package_installed():
        pytest.fail(PACKAGE_NEEDED, pytrace=False)
    root = tmp_path_factory.mktemp("fdsdk")
    try:
        lib = build(root)
    except BuildError as e:
        pytest.fail(f"{e}: the Omega.3 adapter tests need it", pytrace=False)
    if "forcedimension_core.runtime" not in sys.modules:
        saved = {k: os.environ.get(k) for k in ("FDSDK", "FORCEDIM_SDK")}
        saved.update({k: v for k, v in os.environ.items() if k.startswith("__fdsdkpy")})
        for k in saved:
            os.environ.pop(k, None)
        os.environ["FDSDK"] = str(root)  # the bindings' loader looks here first
        try:
            load_sdk()
        finally:
            os.environ.pop("FDSDK", None)
            os.environ.update({k: v for k, v in saved.items() if v is not None})
    from forcedimension_core import runtime

    loaded = getattr(runtime._libdhd, "_name", repr(runtime._libdhd))
    if loaded != str(lib):  # never drive whatever else was loaded: it may be a real device
        pytest.fail(
            f"forcedimension_core was imported before these tests, on {loaded}:"
            " run tests/test_omega3.py in a fresh interpreter",
            pytrace=False,
        )
    return FakeSDK(lib)


@pytest.fixture
def fake(sdk: FakeSDK):
    """A fresh fake omega.3 (ID 3, calibrated, forces off); no unbound call may be made."""
    sdk.reset()
    yield sdk
    assert sdk.unimplemented() == []


def opened(config: Omega3Config | None = None, **kw) -> Omega3Device:
    dev = Omega3Device(config, **kw)
    dev.open()
    return dev


def armed(config: Omega3Config | None = None, **kw) -> Omega3Device:
    dev = opened(config, **kw)
    dev.arm()
    return dev


def tick(dev: Omega3Device, fake: FakeSDK, k: int, f=(0.0, 0.0, 0.0)) -> None:
    """One 2 kHz period as the loop runs it."""
    dev.read()
    dev.apply_force(f)
    fake.advance(0.0005)
    if k % CHECK_EVERY_TICKS == 0:
        dev.check()


def test_the_bindings_run_on_the_fake_c_library(fake: FakeSDK) -> None:
    from forcedimension_core import dhd, runtime

    assert runtime._libdhd._name == str(fake.path)
    assert tuple(dhd.getSDKVersion()) == (3, 16, 0, 0)
    assert str(runtime.VERSION_TARGET).startswith(SDK_VERSION_REQUIRED)  # what we tell users
    opened()
    assert fake.log()[0] == ("drdOpen", ())


# ---- axes ------------------------------------------------------------------------------


def test_the_24_rotations_are_accepted_and_invert() -> None:
    assert len(ROTATIONS) == 24 and len(REFLECTIONS) == 24
    v = (0.1, -0.2, 0.3)
    for R in ROTATIONS:
        axes = signed_permutation(R)
        Rv = tuple(dot(row, v) for row in R)
        assert device_to_master(axes, v) == pytest.approx(Rv)
        assert master_to_device(axes, device_to_master(axes, v)) == pytest.approx(v)


def test_the_24_reflections_are_refused() -> None:
    """Defect: a mirror map (det -1) was accepted; no seating of the operator produces one."""
    for R in REFLECTIONS:
        with pytest.raises(ValueError, match=r"must be a rotation \(det \+1\)"):
            Omega3Config(R_master_device=R)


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


@given(st.sampled_from(ROTATIONS), vec, vec)
def test_power_is_the_same_in_both_frames(R, f_master, v_device) -> None:
    """f^T q' is frame-invariant, so the PSPM's passivity carries over to the device."""
    axes = signed_permutation(R)
    p_master = dot(f_master, device_to_master(axes, v_device))
    p_device = dot(master_to_device(axes, f_master), v_device)
    assert p_master == pytest.approx(p_device, abs=1e-9)


def test_read_maps_device_up_to_ned_minus_z(fake: FakeSDK) -> None:
    dev = opened(Omega3Config(center_device_m=(0.0, 0.0, 0.01)))
    fake.set_position((0.02, -0.03, 0.05))  # toward the user, left, up
    fake.set_velocity((0.1, 0.2, 0.3))
    q, q_dot = dev.read()
    assert q == pytest.approx((-0.02, -0.03, -0.04))  # about the centre, 1 cm above the origin
    assert q_dot == pytest.approx((-0.1, 0.2, -0.3))
    assert fake.called("dhdGetPosition")[-1] == (DEVICE_ID,)
    assert fake.called("dhdGetLinearVelocity")[-1] == (DEVICE_ID,)


def test_forces_go_back_into_the_device_frame_in_the_sdks_argument_order(fake: FakeSDK) -> None:
    dev = armed()
    for f_master, f_device in [
        ((0.0, 0.0, 5.0), (0.0, 0.0, -5.0)),  # down in NED: -z on the device
        ((3.0, 0.0, 0.0), (-3.0, 0.0, 0.0)),  # north: away from the user
        ((0.0, 2.0, 0.0), (0.0, 2.0, 0.0)),  # east: right
        ((1.0, 2.0, 3.0), (-1.0, 2.0, -3.0)),
    ]:
        assert dev.apply_force(f_master) == f_master
        assert fake.called("dhdSetForce")[-1] == (*f_device, DEVICE_ID)  # fx, fy, fz, ID
        assert fake.force_N == f_device  # what acts on the handle


# ---- the force gate --------------------------------------------------------------------


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_non_finite_force_sends_zero_force_and_raises(fake: FakeSDK, bad, axis) -> None:
    """Defect: (nan, 0, 0) reached dhdSetForce as (nan, nan, nan), (inf, 0, 0) as (nan, 0, -0)."""
    dev = armed()
    dev.apply_force((1.0, -2.0, 3.0))
    f = [0.5, 0.5, 0.5]
    f[axis] = bad
    with pytest.raises(DeviceError, match="non-finite force") as e:
        dev.apply_force(f)
    one_line(e)
    assert fake.called("dhdSetForce")[-1] == (0.0, 0.0, 0.0, DEVICE_ID)
    assert fake.force_N == (0.0, 0.0, 0.0)
    assert all(math.isfinite(x) for args in fake.called("dhdSetForce") for x in args)
    with pytest.raises(DeviceError):  # the loop is stopped: nothing but zero goes out
        dev.apply_force((1.0, 0.0, 0.0))
    assert fake.called("dhdSetForce")[-1] == (0.0, 0.0, 0.0, DEVICE_ID)


def test_an_over_limit_component_sends_zero_force_and_raises(fake: FakeSDK) -> None:
    dev = armed()
    dev.apply_force((2.0, 0.0, 0.0))
    with pytest.raises(DeviceError, match="exceeds the 12 N limit") as e:
        dev.apply_force((0.0, 0.0, 12.5))
    one_line(e)
    assert fake.called("dhdSetForce")[-1] == (0.0, 0.0, 0.0, DEVICE_ID)
    assert fake.force_N == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("limit_N", [12.0, 5.0])
def test_force_norm_is_limited_keeping_its_direction(fake: FakeSDK, limit_N: float) -> None:
    dev = armed(Omega3Config(force_limit_N=limit_N))
    applied = dev.apply_force((0.72 * limit_N, 0.0, 0.96 * limit_N))  # norm 1.2 limit
    assert applied == pytest.approx((0.6 * limit_N, 0.0, 0.8 * limit_N))
    f_device = fake.called("dhdSetForce")[-1][:3]
    assert norm(f_device) == pytest.approx(limit_N)
    assert f_device == pytest.approx((-0.6 * limit_N, 0.0, -0.8 * limit_N))
    assert dev.apply_force((1.0, -2.0, 0.5)) == (1.0, -2.0, 0.5)  # under the limit: unchanged
    assert fake.called("dhdSetMaxForce") == [(limit_N, DEVICE_ID)]  # and the SDK limits it too


def test_the_force_limit_is_capped_at_the_omega3_rating(fake: FakeSDK) -> None:
    """Defect: a scenario's force_limit_N = 20 N went to dhdSetMaxForce and to the motors."""
    dev = Omega3Device(Omega3Config(force_limit_N=20.0))
    assert dev.force_limit_N == 12.0  # known before open, for the loop's own limit
    dev.open()
    dev.arm()
    assert fake.called("dhdSetMaxForce") == [(12.0, DEVICE_ID)]
    assert fake.max_force_N == 12.0
    assert norm(dev.apply_force((9.0, 0.0, 9.0))) == pytest.approx(12.0)
    with pytest.raises(DeviceError, match="exceeds the 12 N limit"):
        dev.apply_force((15.0, 0.0, 0.0))
    assert fake.force_N == (0.0, 0.0, 0.0)


def test_saturate_force_never_overflows_and_never_turns_inf_into_nan() -> None:
    """Defect: saturate_force((inf, 0, 0)) was (nan, 0, -0): 0 x inf."""
    assert saturate_force((INF, 0.0, 0.0), 12.0) == (12.0, 0.0, 0.0)
    assert saturate_force((0.0, -INF, 0.0), 12.0) == (0.0, -12.0, 0.0)
    f = saturate_force((INF, 0.0, -INF), 12.0)
    assert f == pytest.approx((12.0 / math.sqrt(2.0), 0.0, -12.0 / math.sqrt(2.0)))
    f = saturate_force((3e200, 0.0, 4e200), 5.0)  # its square overflows
    assert f == pytest.approx((3.0, 0.0, 4.0))
    f = saturate_force((-1e308, 1e308, 1e308), 12.0)
    assert norm(f) == pytest.approx(12.0) and f[0] < 0.0 < f[1]
    assert saturate_force((1e200, 0.0, 0.0), INF) == (1e200, 0.0, 0.0)  # no limit
    assert math.isnan(saturate_force((NAN, 0.0, 0.0), 12.0)[0])  # no force: the gate refuses it
    assert saturate_force((3.0, 0.0, 4.0), 5.0) == (3.0, 0.0, 4.0)  # unchanged otherwise
    assert saturate_force((30.0, 0.0, 40.0), 5.0) == pytest.approx((3.0, 0.0, 4.0))


@pytest.mark.parametrize(
    "f, match",
    [
        ((NAN, 0.0, 0.0), "non-finite"),
        ((0.0, INF, 0.0), "non-finite"),
        ((0.0, 0.0, 12.1), "exceeds"),
        ((1.0, 2.0), "three numbers"),
        (("a", 0.0, 0.0), "three numbers"),
        ((1.0, 2.0, 3.0, 4.0), "three numbers"),
    ],
)
def test_gate_force_refuses_in_one_line(f, match) -> None:
    with pytest.raises(DeviceError, match=match) as e:
        gate_force(f, 12.0, "stylus")
    one_line(e)
    assert gate_force((0.0, 9.0, 12.0), 12.0, "stylus") == pytest.approx((0.0, 7.2, 9.6))


# ---- open, arm, check ------------------------------------------------------------------


def test_open_leaves_forces_off_and_brakes_on(fake: FakeSDK) -> None:
    """Defect: open enabled forces, before the session and the loop, so the watchdog latched
    them off (or they acted) before the first tick."""
    dev = opened(Omega3Config(effector_mass_kg=0.19))
    assert not fake.force_on and fake.brakes_on
    assert fake.called("dhdEnableForce") == [(0, DEVICE_ID)]
    assert fake.called("dhdSetBrakes") == [(1, DEVICE_ID)]
    assert fake.gravity_on and fake.called("dhdSetGravityCompensation") == [(1, DEVICE_ID)]
    assert fake.called("dhdSetEffectorMass") == [(0.19, DEVICE_ID)]
    assert fake.called("dhdConfigLinearVelocity") == [(10, 0, DEVICE_ID)]  # ms, mode, ID
    assert fake.watchdog_ticks == 255 and not fake.expert  # set in expert mode, then left
    assert dev.system_name == "omega.3" and dev.system_type == 33
    fake.advance(5.0)  # a slow network session: nothing to trip, nothing acting
    dev.check()
    with pytest.raises(DeviceError, match="apply_force before arm"):
        dev.apply_force((1.0, 0.0, 0.0))


def test_arm_enables_forces_at_zero_force(fake: FakeSDK) -> None:
    dev = opened()
    fake.clear_log()
    dev.arm()
    assert fake.log() == [
        ("dhdSetForce", (0.0, 0.0, 0.0, DEVICE_ID)),
        ("dhdEnableForce", (1, DEVICE_ID)),
        ("dhdSetForce", (0.0, 0.0, 0.0, DEVICE_ID)),
    ]
    assert fake.force_on and not fake.brakes_on
    dev.arm()  # already armed: nothing sent
    assert len(fake.log()) == 3
    for k in range(200):  # 100 ms of ticks: the watchdog is fed
        tick(dev, fake, k, (0.0, 1.0, 0.0))
    assert fake.force_on and fake.force_N == (0.0, 1.0, 0.0)


def test_a_watchdog_trip_is_detected_by_check_and_stops_the_loop(fake: FakeSDK) -> None:
    """Defect: the adapter never read the device's status, so forces cut by the watchdog
    went unnoticed while the UI still showed a felt force."""
    dev = armed()
    for k in range(20):
        tick(dev, fake, k, (1.0, 0.0, 0.0))
    fake.advance(0.05)  # the loop stalls for 50 ms, longer than the 31.875 ms watchdog
    assert not fake.force_on
    dev.read()
    dev.apply_force((1.0, 0.0, 0.0))  # accepted by the SDK, but no force acts
    with pytest.raises(DeviceError, match="watchdog tripped") as e:
        dev.check()
    assert "31.9 ms" in one_line(e)


def test_forces_are_never_re_enabled_silently(fake: FakeSDK) -> None:
    dev = armed()
    fake.advance(0.05)
    with pytest.raises(DeviceError, match="watchdog"):
        dev.check()
    n = len(fake.log())
    with pytest.raises(DeviceError, match="watchdog"):
        dev.apply_force((1.0, 0.0, 0.0))
    with pytest.raises(DeviceError, match="close and open the device") as e:
        dev.arm()
    one_line(e)
    with pytest.raises(DeviceError, match="watchdog"):
        dev.check()
    after = fake.log()[n:]
    assert ("dhdEnableForce", (1, DEVICE_ID)) not in after
    assert all(args[:3] == (0.0, 0.0, 0.0) for name, args in after if name == "dhdSetForce")
    assert not fake.force_on
    assert dev.close() is None  # only a new open and arm bring forces back
    dev.open()
    assert not fake.force_on
    dev.arm()
    assert fake.force_on


@pytest.mark.parametrize(
    "cause, words",
    [
        (FORCEOFF_BUTTON, "force button"),
        (FORCEOFF_VELOCITY, "velocity limit"),
        (FORCEOFF_SOFTWARE, "software"),
        (FORCEOFF_USBDISCN, "USB link"),
        (FORCEOFF_DEADMAN, "dead-man"),
        (42, "force-off cause 42"),
    ],
)
def test_check_names_every_force_off_cause(fake: FakeSDK, cause: int, words: str) -> None:
    dev = armed()
    tick(dev, fake, 1)
    fake.force_off(cause)
    with pytest.raises(DeviceError, match=words) as e:
        dev.check()
    assert one_line(e).startswith("omega3: forces are off: ")


def test_a_device_gone_is_detected_by_check(fake: FakeSDK) -> None:
    dev = armed()
    fake.set_connected(False)
    with pytest.raises(DeviceError, match="device gone: dhd.getStatus failed: fake: commun") as e:
        dev.check()
    one_line(e)
    with pytest.raises(DeviceError, match="device gone"):
        dev.apply_force((0.0, 0.0, 0.0))


def test_check_switches_off_forces_that_came_on_before_arm(fake: FakeSDK) -> None:
    from forcedimension_core import dhd

    dev = opened()
    dhd.enableForce(True, DEVICE_ID)  # another program, or the device's force button
    assert fake.force_on
    dev.check()
    assert not fake.force_on and fake.brakes_on


def test_the_watchdog_is_on_by_default_at_chai3ds_255_ticks(fake: FakeSDK) -> None:
    assert Omega3Config().watchdog_s == WATCHDOG_MAX_S == 0.031875
    opened()
    assert fake.called("dhdSetWatchdog") == [(255, DEVICE_ID)]
    names = fake.names()
    assert names.index("dhdEnableExpertMode") < names.index("dhdSetWatchdog")
    assert names.index("dhdGetWatchdog") < names.index("dhdDisableExpertMode")  # read back
    assert watchdog_ticks(0.008) == 64 and watchdog_ticks(0.001) == 8


@pytest.mark.parametrize("watchdog_s", [0, 0.0, -0.01, 0.0005, 0.05, NAN, INF, True])
def test_a_watchdog_that_is_off_or_out_of_range_is_refused(watchdog_s) -> None:
    """Defect: watchdog_s = 0 switched the firmware watchdog off, and an error suggested it."""
    with pytest.raises(ValueError, match="always on") as e:
        Omega3Config(watchdog_s=watchdog_s)
    assert "\n" not in str(e.value) and "0 (off)" not in str(e.value)


def test_a_device_that_refuses_its_watchdog_is_not_driven(fake: FakeSDK) -> None:
    fake.set_return("dhdSetWatchdog", -1)
    with pytest.raises(DeviceError, match="refused its watchdog") as e:
        Omega3Device().open()
    text = one_line(e)
    assert "watchdog_s" not in text and "= 0" not in text  # never suggests switching it off
    assert not fake.expert and not fake.is_open
    assert ("dhdEnableForce", (1, DEVICE_ID)) not in fake.log()


@pytest.mark.parametrize(
    "type_, name", [(33, "omega.3"), (34, "omega.6"), (36, "omega.6"), (35, "omega.7"), (37, "o7")]
)
def test_the_omega_family_is_accepted(fake: FakeSDK, type_: int, name: str) -> None:
    fake.set_device(type_=type_, name=name)
    dev = opened()
    assert dev.system_type == type_ and dev.force_limit_N == 12.0


@pytest.mark.parametrize("type_, name", [(63, "delta.3"), (104, "sigma.7"), (60, "falcon")])
def test_another_device_type_is_refused_unless_allowed(fake: FakeSDK, type_, name) -> None:
    """Defect: any Force Dimension device was driven as an Omega.3."""
    fake.set_device(type_=type_, name=name)
    with pytest.raises(DeviceError, match=f"{name} \\(device type {type_}\\) is not an") as e:
        Omega3Device().open()
    assert "allow_other_devices" in one_line(e)
    assert fake.called("drdClose") == [(DEVICE_ID,)] and not fake.is_open
    assert ("dhdEnableForce", (1, DEVICE_ID)) not in fake.log()
    fake.reset()
    fake.set_device(type_=type_, name=name)
    dev = opened(Omega3Config(allow_other_devices=True))
    assert dev.force_limit_N == (8.0 if name == "falcon" else 12.0)
    assert fake.max_force_N == dev.force_limit_N


def test_an_unknown_device_type_is_refused(fake: FakeSDK) -> None:
    fake.set_device(type_=-1, name="?")
    with pytest.raises(DeviceError, match="cannot tell which device") as e:
        Omega3Device(Omega3Config(allow_other_devices=True)).open()
    one_line(e)
    assert not fake.is_open


def test_no_device_is_a_clear_error(fake: FakeSDK) -> None:
    fake.set_device(open_id=-1)
    with pytest.raises(DeviceError, match="no Force Dimension device found") as e:
        Omega3Device().open()
    assert "fake: no compatible device found" in one_line(e)
    assert not fake.called("drdClose")


def test_uncalibrated_device_is_refused_and_closed(fake: FakeSDK) -> None:
    fake.set_device(initialized=False)
    dev = Omega3Device()
    with pytest.raises(DeviceError, match="not calibrated"):
        dev.open()
    assert not fake.called("drdAutoInit")
    assert fake.called("drdClose") == [(DEVICE_ID,)]
    assert ("dhdEnableForce", (1, DEVICE_ID)) not in fake.log()
    assert fake.brakes_on and not fake.force_on


def test_auto_init_calibrates_then_stops_drd_into_brake_mode(fake: FakeSDK) -> None:
    fake.set_device(initialized=False)
    opened(Omega3Config(auto_init=True))
    assert fake.called("drdAutoInit") == [(DEVICE_ID,)]
    assert fake.called("drdStop") == [(0, DEVICE_ID)]  # force_on = false: BRAKE mode
    assert not fake.force_on and fake.brakes_on


# ---- reads -----------------------------------------------------------------------------


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_failed_velocity_read_falls_back_to_a_finite_difference(fake: FakeSDK) -> None:
    """Defect: a failed velocity read kept the previous velocity for ever, so the damping
    pushed (up to 12 N) with a force unrelated to the motion."""
    clock = Clock()
    dev = armed(Omega3Config(velocity_window_ms=10, velocity_failures_max=1000), clock=clock)
    fake.set_return("dhdGetLinearVelocity", -1, DHD_ERROR_TIMEOUT)
    fake.set_velocity((9.0, 9.0, 9.0))  # whatever the SDK left in its buffers: not used
    assert dev.read()[1] == (0.0, 0.0, 0.0)  # one position: no difference yet, zero
    for k in range(1, 41):  # 20 ms moving at (0.1, 0, -0.2) m/s in the device frame
        clock.t += 0.0005
        fake.set_position((0.1 * k * 0.0005, 0.0, -0.2 * k * 0.0005))
        q_dot = dev.read()[1]
    assert q_dot == pytest.approx((-0.1, 0.0, 0.2))  # in the master frame
    assert dev.velocity_errors == 41
    fake.set_return("dhdGetLinearVelocity", 0)
    fake.set_velocity((0.0, 0.3, 0.0))
    assert dev.read()[1] == pytest.approx((0.0, 0.3, 0.0))  # the SDK's estimate again


def test_a_run_of_failed_velocity_reads_stops_the_loop(fake: FakeSDK) -> None:
    dev = armed(Omega3Config(velocity_failures_max=5), clock=Clock())
    fake.set_return("dhdGetLinearVelocity", -1, DHD_ERROR_TIMEOUT)
    for _ in range(4):
        dev.read()
    fake.set_return("dhdGetLinearVelocity", 0)
    dev.read()  # a success ends the run
    fake.set_return("dhdGetLinearVelocity", -1, DHD_ERROR_TIMEOUT)
    for _ in range(4):
        dev.read()
    with pytest.raises(DeviceError, match="failed 5 times in a row") as e:
        dev.read()
    assert "fake: timeout" in one_line(e)


def test_sdk_return_codes_timeguard_and_motor_saturated_are_successes(fake: FakeSDK) -> None:
    dev = armed()
    fake.set_return("dhdGetPosition", 1)  # DHD_TIMEGUARD
    fake.set_return("dhdSetForce", 2)  # DHD_MOTOR_SATURATED
    fake.set_position((0.01, 0.0, 0.0))
    assert dev.read()[0] == pytest.approx((-0.01, 0.0, 0.0))
    assert dev.apply_force((1.0, 0.0, 0.0)) == (1.0, 0.0, 0.0)


def test_a_failed_position_read_raises(fake: FakeSDK) -> None:
    dev = armed()
    fake.set_return("dhdGetPosition", -1, DHD_ERROR_COM)
    with pytest.raises(DeviceError, match="dhd.getPosition failed: fake: communication") as e:
        dev.read()
    one_line(e)


# ---- close -----------------------------------------------------------------------------


def test_close_zeroes_disables_brakes_then_closes_once(fake: FakeSDK) -> None:
    dev = armed()
    dev.apply_force((1.0, 2.0, 3.0))
    assert dev.close() is None
    assert fake.log()[-4:] == [
        ("dhdSetForce", (0.0, 0.0, 0.0, DEVICE_ID)),
        ("dhdEnableForce", (0, DEVICE_ID)),
        ("dhdSetBrakes", (1, DEVICE_ID)),
        ("drdClose", (DEVICE_ID,)),
    ]
    assert not fake.is_open and not fake.force_on and fake.brakes_on
    assert dev.close() is None  # idempotent
    assert fake.called("drdClose") == [(DEVICE_ID,)]
    for call in (dev.read, dev.check, dev.arm, lambda: dev.apply_force((0.0, 0.0, 0.0))):
        with pytest.raises(DeviceError, match="before open"):
            call()


def test_close_attempts_every_step_and_never_raises(
    fake: FakeSDK, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Defect: a failing step raised out of close, so the caller's session close was skipped."""
    from forcedimension_core import dhd

    dev = armed()
    fake.set_return("dhdSetForce", -1, DHD_ERROR_COM)
    fake.set_return("dhdEnableForce", -1, DHD_ERROR_COM)

    def broken(enable, ID=-1):
        raise OSError("usb\ngone")

    monkeypatch.setattr(dhd, "setBrakes", broken)
    err = dev.close()
    assert err is not None and "\n" not in err and err.startswith("omega3: closing omega.3: ")
    assert "dhd.setForce(0) failed: fake: communication error" in err
    assert "dhd.enableForce(off) failed" in err
    assert "dhd.setBrakes(on) raised OSError: usb gone" in err
    assert fake.called("drdClose") == [(DEVICE_ID,)] and not fake.is_open
    assert dev.close() is None


def test_close_after_a_failed_open_is_a_no_op(fake: FakeSDK) -> None:
    fake.set_device(type_=63, name="delta.3")
    dev = Omega3Device()
    with pytest.raises(DeviceError):
        dev.open()
    n = len(fake.log())
    assert dev.close() is None and len(fake.log()) == n
    fake.set_device(open_id=-1)
    dev = Omega3Device()
    with pytest.raises(DeviceError):
        dev.open()
    assert dev.close() is None


def test_a_failure_during_configuration_closes_the_device(fake: FakeSDK) -> None:
    fake.set_return("dhdConfigLinearVelocity", -1)
    with pytest.raises(DeviceError, match="dhd.configLinearVelocity failed"):
        Omega3Device().open()
    assert fake.names()[-4:] == ["dhdSetForce", "dhdEnableForce", "dhdSetBrakes", "drdClose"]
    assert not fake.is_open and ("dhdEnableForce", (1, DEVICE_ID)) not in fake.log()


def test_a_session_loop_closes_the_device_whatever_happens(fake: FakeSDK) -> None:
    """The life cycle the master's loop follows (master.devices): a transport failing after
    open leaves nothing armed or open."""
    dev = Omega3Device()
    with pytest.raises(ConnectionError):
        try:
            dev.open()
            raise ConnectionError("transport failed to open")
        finally:
            assert dev.close() is None
    assert not fake.is_open and not fake.force_on and fake.brakes_on


# ---- without the SDK or the package: one line, and never a real device -----------------


HIDE_SDK = """
import os, os.path, sys
_isfile = os.path.isfile
_allow = os.environ.get("QT_TEST_ALLOW_LIBDRD")
def isfile(p):  # every libdrd but the one this test allows is absent, a real SDK included
    if "libdrd" in os.path.basename(str(p)):
        return bool(_allow) and os.path.realpath(p).startswith(_allow) and _isfile(p)
    return _isfile(p)
os.path.isfile = isfile
"""


def run_open(tmp_path: Path, prelude: str = HIDE_SDK, **env_extra: str):
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("__fdsdkpy") and k not in ("FDSDK", "FORCEDIM_SDK")
    }
    env.update(HOME=str(tmp_path), **env_extra)
    script = prelude + (
        "from master.devices import open_device_or_exit\n"
        "from master.omega3 import Omega3Device\n"
        "assert sys.modules.get('forcedimension_core') is None  # imported by open only\n"
        "open_device_or_exit(Omega3Device())\n"
        "print('opened')\n"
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
    return lines[0]


def test_without_the_sdk_the_command_line_fails_in_one_line(tmp_path: Path, sdk) -> None:
    # An SDK is installed (FDSDK names the fake, with a device) but hidden: nothing is opened.
    line = run_open(tmp_path, FDSDK=str(sdk.path.parents[3]))
    assert "SDK (libdrd) not found or not loadable" in line
    assert f"SDK {SDK_VERSION_REQUIRED} or newer" in line
    assert "Could not find libdrd" in line


def test_an_sdk_too_old_is_named_with_the_version_needed(tmp_path: Path, sdk) -> None:
    """Defect: "SDK not found (libdrd)" also covered an SDK present but too old."""
    root = str(sdk.path.parents[3])
    line = run_open(tmp_path, FDSDK=root, QT_TEST_ALLOW_LIBDRD=root, FAKE_FDSDK_VERSION="3.14.0.2")
    assert "not found or not loadable" in line
    assert "v3.14.0-2 found but v3.16.0-0 is required" in line


def test_an_sdk_that_cannot_be_loaded_is_named(tmp_path: Path, sdk) -> None:
    root = tmp_path / "broken-sdk"
    lib_dir = root / sdk.path.parent.relative_to(sdk.path.parents[3])
    lib_dir.mkdir(parents=True)
    (lib_dir / sdk.path.name).write_bytes(b"not a shared object")
    line = run_open(tmp_path, FDSDK=str(root), QT_TEST_ALLOW_LIBDRD=str(root))
    assert "not found or not loadable" in line and "could not be loaded" in line


def test_with_the_fake_sdk_allowed_the_command_line_opens_it(tmp_path: Path, sdk) -> None:
    """The converse of the tests above: the hiding is what keeps a device from opening."""
    root = str(sdk.path.parents[3])
    env = {k: v for k, v in os.environ.items() if not k.startswith("__fdsdkpy")}
    env.update(HOME=str(tmp_path), FDSDK=root, QT_TEST_ALLOW_LIBDRD=root)
    script = HIDE_SDK + (
        "from master.devices import open_device_or_exit\n"
        "from master.omega3 import Omega3Device\n"
        "d = open_device_or_exit(Omega3Device())\n"
        "print(d.system_name, d.close())\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == "omega.3 None\n"


def test_without_the_package_the_command_line_fails_in_one_line(tmp_path: Path) -> None:
    line = run_open(tmp_path, HIDE_SDK + "sys.modules['forcedimension_core'] = None\n")
    assert line == f"error: {PACKAGE_MISSING}"


def test_without_the_package_the_adapter_tests_fail_saying_why(tmp_path: Path) -> None:
    """Defect: without forcedimension-core the tests failed (1 failure, 12 errors) without
    saying why."""
    script = (
        "import sys\n"
        "sys.modules['forcedimension_core'] = None\n"
        "import pytest\n"
        "sys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', '-p', 'no:randomly',"
        " 'tests/test_omega3.py::test_open_leaves_forces_off_and_brakes_on',"
        " 'tests/test_omega3.py::test_the_24_reflections_are_refused']))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if not k.startswith("__fdsdkpy")},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert PACKAGE_NEEDED in r.stdout, r.stdout
    assert "1 passed, 1 error" in r.stdout, r.stdout  # the tests that need no package pass


# ---- the devices' interface ------------------------------------------------------------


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
    assert 5 <= CHECK_EVERY_TICKS <= 20  # 2.5-10 ms at 2 kHz, inside the 31.9 ms watchdog


def test_virtual_stylus_device_is_stylus_step() -> None:
    params = StylusParams()
    start = StylusState((0.01, 0.0, -0.02), (0.1, 0.0, 0.0))
    dev = VirtualStylusDevice(params, start)
    assert open_device_or_exit(dev) is dev
    dev.arm()
    dev.check()
    assert dev.force_limit_N == 12.0
    assert dev.apply_force((0.0, 9.0, 12.0)) == pytest.approx((0.0, 7.2, 9.6))  # 12 N
    dev.advance(0.0005, (1.0, 0.0, 0.0))
    expected = stylus_step(params, start, (0.0, 7.2, 9.6), (1.0, 0.0, 0.0), 0.0005)
    assert dev.read()[0] == pytest.approx(expected.q)
    assert dev.read()[1] == pytest.approx(expected.q_dot)
    assert dev.close() is None
    dev.advance(0.0005, (1.0, 0.0, 0.0))  # released: only the hand pushes
    after = stylus_step(params, expected, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0005)
    assert dev.read()[1] == pytest.approx(after.q_dot)
    assert dev.close() is None


def test_the_virtual_stylus_gates_forces_like_a_device() -> None:
    dev = VirtualStylusDevice()
    dev.open()
    dev.apply_force((1.0, 0.0, 0.0))
    with pytest.raises(DeviceError, match="stylus: non-finite force"):
        dev.apply_force((NAN, 0.0, 0.0))
    s0 = dev.state
    dev.advance(0.0005, (0.0, 0.0, 0.0))
    assert dev.state.q_dot == s0.q_dot  # zero force held: nothing moves it


# ---- a real device, only when asked ----------------------------------------------------

HARDWARE_SCRIPT = """
import json, sys, time
from master.devices import CHECK_EVERY_TICKS, DeviceError
from master.omega3 import Omega3Device

dev = Omega3Device()
try:
    dev.open()
    dev.check()
    q0 = dev.read()[0]
    dev.arm()
    for k in range(2000):  # about 1 s at zero force (gravity compensated)
        dev.read()
        dev.apply_force((0.0, 0.0, 0.0))
        if k % CHECK_EVERY_TICKS == 0:
            dev.check()
        time.sleep(0.0005)
except DeviceError as e:
    sys.exit(f"error: {e} (close: {dev.close()})")
err = dev.close()
print(json.dumps({"system": dev.system_name, "type": dev.system_type, "q0": q0, "close": err}))
"""


@pytest.mark.omega3_hardware
def test_a_real_omega3_opens_arms_at_zero_force_and_closes() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("__fdsdkpy")}
    r = subprocess.run(
        [sys.executable, "-c", HARDWARE_SCRIPT],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr.strip().splitlines()[-1:]
    out = json.loads(r.stdout)
    assert out["close"] is None, out
    print(f"opened {out['system']} (type {out['type']}), handle at {out['q0']} m")


# ---- the real-time master node drives the device: open late, arm at the first tick, check,
# ---- close in every path (issue 9, item 2). Real zenoh sessions on loopback, the fake SDK.


def _node_setup(tmp_path: Path, **kw):
    import socket

    from channel.transport import TransportConfig
    from master.node import MasterNodeConfig
    from quadteleop.compose import build_master
    from world.scenario import Scenario

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    params = build_master(Scenario())
    cfg = MasterNodeConfig(params, device="omega3", recordings_dir=tmp_path / "rec", **kw)
    hub = TransportConfig(listen=(f"tcp/127.0.0.1:{port}",))
    client = TransportConfig(connect=(f"tcp/127.0.0.1:{port}",), connect_wait_s=0.3)
    return cfg, hub, client


def _c_calls(fake: FakeSDK) -> list[str]:
    return [name for name, _ in fake.log()]


def test_the_node_arms_no_device_when_its_network_fails(fake: FakeSDK, tmp_path: Path) -> None:
    """Defect: forces were enabled before the session opened; a transport that failed to open
    left the device open with forces enabled. (The device is opened first, forces off and
    brakes on, so that a missing SDK or device is said before the wait for a hub.)"""
    import threading

    from channel.transport import TransportError
    from master.node import run_master

    cfg, _, client = _node_setup(tmp_path)  # nothing listens: the client cannot open
    with pytest.raises(TransportError):
        run_master(cfg, client, threading.Event(), log=lambda m: None)
    assert not fake.is_open and not fake.force_on
    assert not [a for n, a in fake.log() if n == "dhdEnableForce" and a[0] == 1], "never armed"
    assert _c_calls(fake)[-2:] == ["dhdSetBrakes", "drdClose"]


def test_the_node_arms_only_to_tick_and_closes_in_order(fake: FakeSDK, tmp_path: Path) -> None:
    import threading

    from channel.transport import open_session
    from master.node import run_master

    cfg, hub, client = _node_setup(tmp_path, duration_s=0.2)
    with open_session(hub):
        status = run_master(cfg, client, threading.Event(), log=lambda m: None)
    calls = _c_calls(fake)
    arm = [i for i, (n, a) in enumerate(fake.log()) if n == "dhdEnableForce" and a[0] == 1]
    assert len(arm) == 1  # armed once, after the device was configured ...
    first_force = calls.index("dhdSetForce")
    assert calls.index("drdOpen") < arm[0] < calls.index("dhdGetStatus", arm[0])
    assert first_force < arm[0]  # ... with zero force set before forces came on
    assert status.t_s > 0.15  # it ticked
    # Zero force, forces off, brakes on, closed: the last four calls the SDK sees.
    assert calls[-4:] == ["dhdSetForce", "dhdEnableForce", "dhdSetBrakes", "drdClose"]
    assert fake.log()[-4][1][:3] == (0.0, 0.0, 0.0) and fake.log()[-3][1][0] == 0
    assert not fake.is_open and not fake.force_on


def test_a_force_off_cause_stops_the_node_in_one_line_and_closes(
    fake: FakeSDK, tmp_path: Path
) -> None:
    """Defect: a watchdog trip (or any force-off cause) went unnoticed by the loop."""
    import threading

    from channel.transport import open_session
    from master.node import run_master

    cfg, hub, client = _node_setup(tmp_path, duration_s=5.0)
    stop = threading.Event()
    with open_session(hub):
        timer = threading.Timer(0.5, fake.force_off, (1,))  # the force button, mid-run
        timer.start()
        t0 = time.monotonic()
        with pytest.raises(DeviceError) as e:
            run_master(cfg, client, stop, log=lambda m: None)
        timer.join()
    assert time.monotonic() - t0 < 3.0
    assert "\n" not in str(e.value) and "force" in str(e.value)
    assert not fake.is_open and not fake.force_on
    assert _c_calls(fake).count("dhdEnableForce") >= 1
    arms = [a for n, a in fake.log() if n == "dhdEnableForce" and a[0] == 1]
    assert len(arms) == 1  # never re-enabled after the cause
