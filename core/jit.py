"""One source, two runtimes: the laws' functions run in CPython, or compiled by numba.

`compiled(fn)` returns numba's twin of `fn`, its globals rebound to the twins of the project's
functions it calls; `polymorphic` dispatchers pick a record's method in both. The twins are
cached under a hash of the sources; `QUADTELEOP_JIT=0` keeps everything in CPython.
As implemented: docs/equations.md, section 12.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import time
import types
from collections.abc import Callable, Iterable
from typing import Any, ClassVar, TypeVar

ENV = "QUADTELEOP_JIT"
_PACKAGES = ("core.", "master.", "slave.", "link.", "channel.", "quadteleop.")

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


def jit_enabled() -> bool:
    """Whether virtual time runs compiled: numba is installed and QUADTELEOP_JIT is not 0
    (nor false, no or off, in any case)."""
    if os.environ.get(ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return importlib.util.find_spec("numba") is not None


def sources_hash() -> str:
    """A hash of this project's sources (the five packages' .py files) and of Python's
    version: what a cached result depends on besides its inputs."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256(sys.version.encode())
    for package in ("core", "master", "slave", "link", "channel", "quadteleop"):
        folder = os.path.join(root, package)
        for name in sorted(os.listdir(folder)):
            if name.endswith(".py"):
                with open(os.path.join(folder, name), "rb") as f:
                    h.update(name.encode() + b"\0" + f.read())
    return h.hexdigest()


def cache_dir() -> str:
    """Where the kernels are cached: a directory per version of this project's sources (and of
    Python and numba), under NUMBA_CACHE_DIR if set, else the user's cache directory."""
    import numba

    h = hashlib.sha256(f"{sources_hash()}|{numba.__version__}".encode())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "quadteleop"
    )
    return os.path.join(base, f"kernels-{h.hexdigest()[:16]}")


_CACHE = [True]  # whether the twins are cached (False: the directory cannot be written)
KEEP_CACHES = 3  # kernel directories kept (the newest; one per version of the sources)


def _use_cache(numba: Any) -> None:
    """Point numba at `cache_dir()` if it can be written, and remove older kernel
    directories; else compile without a cache, saying so once. numba's own fallback (the
    `__pycache__` beside the sources) is not keyed by the sources: it would keep stale
    kernels after an edit, so it is never used."""
    directory = cache_dir()
    try:
        os.makedirs(directory, exist_ok=True)
        probe = os.path.join(directory, ".writable")
        with open(probe, "w") as f:
            f.write("ok")
    except OSError as exc:
        _CACHE[0] = False
        print(
            f"quadteleop: the kernel cache {directory} cannot be written ({exc.strerror}): "
            f"compiling without a cache (set NUMBA_CACHE_DIR to a writable directory)",
            file=sys.stderr,
        )
        return
    numba.config.CACHE_DIR = directory
    _prune(os.path.dirname(directory), keep=os.path.basename(directory))


def _prune(base: str, keep: str) -> None:
    """Remove all but the KEEP_CACHES newest kernel directories under `base` (and `keep`)."""
    import shutil

    try:
        olds = [e for e in os.scandir(base) if e.name.startswith("kernels-") and e.name != keep]
        olds.sort(key=lambda e: e.stat().st_mtime, reverse=True)
        for entry in olds[KEEP_CACHES - 1 :]:
            shutil.rmtree(entry.path, ignore_errors=True)
    except OSError:
        pass


def first_call(fn: Callable[..., T], *args: Any) -> T:
    """`fn(*args)` for the first call of a twin, which loads its kernels from the cache: a
    damaged cache file is removed and the kernels compiled again, once."""
    import pickle

    try:
        return fn(*args)
    except (pickle.UnpicklingError, EOFError) as exc:
        directory = cache_dir()
        print(
            f"quadteleop: the kernel cache {directory} is damaged ({type(exc).__name__}): "
            "compiling the kernels again",
            file=sys.stderr,
        )
        import shutil

        shutil.rmtree(directory, ignore_errors=True)
        os.makedirs(directory, exist_ok=True)
        return fn(*args)


def literal_unroll(values: T) -> T:
    """Iterate a tuple whose items have different types: itself in CPython, numba's
    `literal_unroll` in a twin (each item's type then compiles its own loop body)."""
    return values


def replaced(values: tuple[T, ...], i: int, value: T) -> tuple[T, ...]:
    """`values` with item i (0 <= i < len) set to `value`: how a tuple of like records (a group's
    vehicles) is updated in a loop; numba's `tuple_setitem` in a twin (no bounds check)."""
    return values[:i] + (value,) + values[i + 1 :]


def repeated(value: T, like: tuple[Any, ...]) -> tuple[T, ...]:
    """A tuple of len(like) copies of `value`: the first of a group's per-vehicle tuples, which
    `replaced` then fills (a twin builds it for like's length, known when it compiles)."""
    return (value,) * len(like)


def _make_impl(like: Any) -> Any:
    scope: dict[str, Any] = {}
    exec(f"def impl(value, like):\n    return ({'value, ' * len(like)})\n", scope)
    return scope["impl"]


# numba's overload of `repeated` (its signature, unannotated, as numba compares them)
_REPEATED_OVERLOAD: dict[str, Any] = {"make": _make_impl}
exec("def overload(value, like):\n    return make(like)\n", _REPEATED_OVERLOAD)


class ByType:
    """An implementation that depends on more of the record's numba type than its class
    (`pick(numba_type)` returns the function), for `polymorphic`."""

    def __init__(self, pick: Callable[[Any], Any]) -> None:
        self.pick = pick


_POLYMORPHIC: dict[Callable[..., Any], dict[type, Any]] = {}
_TWINS: dict[Callable[..., Any], Any] = {}
_OVERLOADED: set[Callable[..., Any]] = set()


def polymorphic(implementations: dict[type, Any]) -> Callable[[F], F]:
    """Declare `fn` a dispatcher on the class of its first argument: its body runs in CPython;
    a twin calls the twin of `implementations[class]` (a function taking the record first,
    such as the class's method)."""

    def declare(fn: F) -> F:
        _POLYMORPHIC[fn] = implementations  # (a live table: a registry may add to it)
        return fn

    return declare


def _ours(fn: types.FunctionType) -> bool:
    module = fn.__module__ or ""
    return module.startswith(_PACKAGES) and fn.__module__ != __name__


def _names(code: types.CodeType) -> Iterable[str]:
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _names(const)


def compiled(fn: Callable[..., Any]) -> Any:
    """The numba twin of `fn` (memoised): its callees in this project compiled too."""
    twin = _TWINS.get(fn)
    if twin is not None:
        return twin
    import numba

    if not _TWINS:
        _use_cache(numba)
    _register_overloads()
    assert isinstance(fn, types.FunctionType), fn
    scope = dict(fn.__globals__)
    for name in set(_names(fn.__code__)):
        obj = scope.get(name)
        if obj is literal_unroll:
            scope[name] = numba.literal_unroll
        elif obj is replaced:
            from numba.cpython.unsafe.tuple import tuple_setitem

            scope[name] = tuple_setitem
        elif isinstance(obj, types.FunctionType) and obj not in _POLYMORPHIC and _ours(obj):
            scope[name] = compiled(obj)
    copy = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = fn.__qualname__
    copy.__module__ = fn.__module__
    copy.__kwdefaults__ = fn.__kwdefaults__
    twin = numba.njit(cache=_CACHE[0])(copy)
    _TWINS[fn] = twin
    return twin


def _register_overloads() -> None:
    from numba.extending import overload

    if repeated not in _OVERLOADED:
        _OVERLOADED.add(repeated)
        overload(repeated)(_REPEATED_OVERLOAD["overload"])
    for dispatcher, impls in _POLYMORPHIC.items():
        if dispatcher in _OVERLOADED:
            continue
        _OVERLOADED.add(dispatcher)
        overload(dispatcher)(_typed_choice(dispatcher, impls))


def _typed_choice(dispatcher: Callable[..., Any], impls: dict[type, Any]) -> Callable[..., Any]:
    """numba's overload of `dispatcher`: the twin for the first argument's record type. Both
    the overload and the implementation it returns take the dispatcher's own arguments."""
    code = dispatcher.__code__
    if dispatcher.__defaults__ or dispatcher.__kwdefaults__:
        raise TypeError(f"{dispatcher.__qualname__}: a polymorphic function takes no defaults")
    args = ", ".join(code.co_varnames[: code.co_argcount])
    first = code.co_varnames[0]

    def pick(record_type: Any) -> Any:
        cls = getattr(record_type, "instance_class", None)
        fn = impls.get(cls) if cls is not None else None
        if isinstance(fn, ByType):
            fn = fn.pick(record_type)
        if fn is None:
            return None
        scope: dict[str, Any] = {"target": compiled(fn)}
        exec(f"def impl({args}):\n    return target({args})\n", scope)
        return scope["impl"]

    scope: dict[str, Any] = {"pick": pick}
    exec(f"def choose({args}):\n    return pick({first})\n", scope)
    return scope["choose"]  # type: ignore[no-any-return]


class CompileClock:
    """Announce, once, that kernels were compiled (not loaded from the cache) and how long."""

    said: ClassVar[bool] = False  # the line is printed once per process

    def __init__(self, what: str) -> None:
        self.what = what
        self._t0 = 0.0

    def __enter__(self) -> CompileClock:
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        misses = sum(sum(t.stats.cache_misses.values()) for t in _TWINS.values())
        if misses and not CompileClock.said:
            CompileClock.said = True
            took = time.perf_counter() - self._t0
            print(
                f"quadteleop: compiled the {self.what} kernels in {took:.1f} s "
                f"(cached for the next runs; {ENV}=0 runs them in CPython)",
                file=sys.stderr,
            )
