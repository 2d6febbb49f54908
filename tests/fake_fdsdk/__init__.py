"""A fake Force Dimension C library, and the Python side of its control interface.

`build(root)` compiles fake_fdsdk.c into `root/lib/release/<platform>/libdrd.so.3.16.0`, the
place where forcedimension_core's loader looks when FDSDK=root, together with a weak stub for
every other C function the installed bindings bind (they set argtypes on each one when they
are imported, so each must exist). `FakeSDK(path)` then drives and inspects the device of the
library the bindings loaded: the same shared object, so the same state.
"""

from __future__ import annotations

import ctypes
import platform
import re
import shutil
import subprocess
import sys
from importlib import util
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "fake_fdsdk.c"
SDK_VERSION = "3.16.0"  # what forcedimension-core 1.0.0 requires (runtime.VERSION_TARGET)

# dhdc.h: DHD_FORCEOFF_*
FORCEOFF_BUTTON, FORCEOFF_VELOCITY, FORCEOFF_WATCHDOG = 1, 2, 3
FORCEOFF_SOFTWARE, FORCEOFF_USBDISCN, FORCEOFF_DEADMAN = 4, 5, 6
# dhdc.h: error numbers
DHD_ERROR, DHD_ERROR_COM, DHD_ERROR_TIMEOUT = 1, 2, 7


class BuildError(RuntimeError):
    """The fake library could not be built; its text is one line saying what is missing."""


def library_dir(root: Path) -> Path:
    """Where forcedimension_core's loader looks for libdrd when FDSDK=root."""
    if sys.platform == "linux":
        return root / "lib" / "release" / f"lin-{platform.machine()}-gcc"
    if sys.platform == "darwin":
        return root / "lib" / "release" / f"mac-{platform.machine()}-clang"
    raise BuildError(
        f"the fake Force Dimension SDK is built on Linux and macOS, not {sys.platform}"
    )


def bound_symbols() -> list[str]:
    """Every C function the installed forcedimension_core binds (from its sources)."""
    spec = util.find_spec("forcedimension_core")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("forcedimension-core is not installed")
    pattern = re.compile(r"_runtime\._lib(?:dhd|drd)\.(\w+)")
    names: set[str] = set()
    for source in Path(spec.submodule_search_locations[0]).rglob("*.py"):
        names.update(pattern.findall(source.read_text(encoding="utf-8")))
    names.add("dhdGetSDKVersion")  # the loader calls it before any binding
    return sorted(names)


def build(root: Path) -> Path:
    """Compile the fake libdrd under root (for FDSDK=root); returns the library's path."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        raise BuildError(
            "no C compiler (cc) to build the fake Force Dimension library tests/fake_fdsdk: "
            "apt-get install gcc"
        )
    out_dir = library_dir(root)
    out_dir.mkdir(parents=True, exist_ok=True)
    stubs = root / "stubs.c"
    stub = '__attribute__((weak)) long {0}(void) {{ fake_unimplemented("{0}"); return 0; }}\n'
    stubs.write_text(
        "void fake_unimplemented(const char *name);\n"
        + "".join(stub.format(name) for name in bound_symbols()),
        encoding="utf-8",
    )
    suffix = f".{SDK_VERSION}.dylib" if sys.platform == "darwin" else f".so.{SDK_VERSION}"
    lib = out_dir / f"libdrd{suffix}"
    cmd = [cc, "-shared", "-fPIC", "-O1", "-Wall", "-o", str(lib), str(SOURCE), str(stubs), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        first = (r.stderr.strip().splitlines() or ["(no output)"])[0]
        raise BuildError(f"building the fake Force Dimension library failed: {first}")
    return lib


def parse_call(line: str) -> tuple[str, tuple]:
    """'dhdSetForce(1.5,0,-2,3)' -> ('dhdSetForce', (1.5, 0.0, -2.0, 3))."""
    name, _, rest = line.partition("(")
    args: list[int | float] = []
    for a in filter(None, rest.rstrip(")").split(",")):
        try:
            args.append(int(a))
        except ValueError:
            args.append(float(a))
    return name, tuple(args)


class FakeSDK:
    """The fake device behind the loaded library: set it up, then read what the SDK saw."""

    def __init__(self, path: Path):
        self.path = path
        lib = ctypes.CDLL(str(path))  # the same shared object the bindings loaded
        lib.fakeLog.restype = ctypes.c_char_p
        lib.fakeState.restype = ctypes.c_char_p
        lib.fakeSetReturn.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_int]
        lib.fakeSetDevice.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_char_p,
            ctypes.c_int,
            ctypes.c_int,
        ]
        for name in ("fakeSetPosition", "fakeSetVelocity"):
            getattr(lib, name).argtypes = [ctypes.c_double] * 3
        lib.fakeAdvance.argtypes = [ctypes.c_double]
        lib.fakeForceOff.argtypes = [ctypes.c_int]
        lib.fakeSetConnected.argtypes = [ctypes.c_int]
        self._lib = lib

    # -- set-up --
    def reset(self) -> None:
        """A fresh omega.3 (type 33), calibrated, ID 3, forces off, an empty log."""
        self._lib.fakeReset()

    def set_device(
        self,
        open_id: int = 3,
        type_: int = 33,
        name: str = "omega.3",
        initialized: bool = True,
        running: bool = False,
    ) -> None:
        self._lib.fakeSetDevice(open_id, type_, name.encode(), int(initialized), int(running))

    def set_return(self, function: str, rc: int, error: int = DHD_ERROR) -> None:
        """Make `function` return rc from now on (< 0: fail with `error`, doing nothing)."""
        self._lib.fakeSetReturn(function.encode(), rc, error)

    def set_position(self, p) -> None:
        self._lib.fakeSetPosition(*p)

    def set_velocity(self, v) -> None:
        self._lib.fakeSetVelocity(*v)

    def advance(self, dt_s: float) -> None:
        """Let dt_s pass on the device's clock (its watchdog counts on it)."""
        self._lib.fakeAdvance(dt_s)

    def force_off(self, cause: int) -> None:
        """The device drops forces by itself (force button, velocity limit, ...)."""
        self._lib.fakeForceOff(cause)

    def set_connected(self, connected: bool) -> None:
        self._lib.fakeSetConnected(int(connected))

    def clear_log(self) -> None:
        self._lib.fakeClearLog()

    # -- what the SDK saw --
    def log(self) -> list[tuple[str, tuple]]:
        text = self._lib.fakeLog().decode()
        return [parse_call(line) for line in text.splitlines()]

    def names(self) -> list[str]:
        return [name for name, _ in self.log()]

    def called(self, name: str) -> list[tuple]:
        return [args for n, args in self.log() if n == name]

    def unimplemented(self) -> list[str]:
        return [n for n in self.names() if n.startswith("UNIMPLEMENTED")]

    def _state(self) -> list[str]:
        return self._lib.fakeState().decode().split()

    @property
    def is_open(self) -> bool:
        return self._state()[0] == "1"

    @property
    def force_on(self) -> bool:
        return self._state()[1] == "1"

    @property
    def brakes_on(self) -> bool:
        return self._state()[2] == "1"

    @property
    def gravity_on(self) -> bool:
        return self._state()[3] == "1"

    @property
    def expert(self) -> bool:
        return self._state()[4] == "1"

    @property
    def watchdog_ticks(self) -> int:
        return int(self._state()[5])

    @property
    def force_N(self) -> tuple[float, float, float]:
        """The force acting on the handle (device frame), N."""
        st = self._state()
        return float(st[6]), float(st[7]), float(st[8])

    @property
    def max_force_N(self) -> float:
        return float(self._state()[9])
