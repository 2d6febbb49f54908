"""Passivity methods at the master, behind one interface: none, PSPM, TDPA.

Each method is a parameter record with a state of its own, which the master tick calls through
dispatchers `polymorphic` on the record's class, so that the tick and its compiled twin run the
same code for all three; a new method is its module and one `register` line.
As implemented, with the interface: docs/equations.md, sections 10 and 13.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

from core.jit import polymorphic
from core.vec import Vec3
from master.pspm import PSPMParams
from master.tdpa import TDPAParams

ZERO: Vec3 = (0.0, 0.0, 0.0)


@runtime_checkable
class PassivityMethod(Protocol):
    """What the master tick asks of a method's parameter record (see the module)."""

    def start(self, E0: float, t0: float) -> Any: ...

    def receive(self, state: Any, t: float, q: Vec3, y: Vec3) -> Any: ...

    def observe(self, state: Any, t: float, q: Vec3) -> Any: ...

    def damp(self, state: Any, q_dot: Vec3, dt: float) -> tuple[Any, Vec3]: ...

    def limit(self, state: Any, q: Vec3, a: Vec3, limit_N: float) -> Any: ...

    def charge(self, state: Any, shortfall_J: float) -> Any: ...

    def set_position(self, state: Any) -> Vec3: ...

    def ledger(self, state: Any) -> float: ...

    def activity(self, state: Any) -> int: ...

    def figures(self, state: Any) -> dict[str, float]: ...


class NoPassivityState(NamedTuple):
    ybar: Vec3  # the held set position, the last y(k) taken, m
    receptions: int  # samples taken


class NoPassivity(NamedTuple):
    """`none`: the feedback as it comes, ybar(k) = y(k) (no parameters)."""

    code: int = 0  # (a record needs a field)

    def start(self, E0: float, t0: float) -> NoPassivityState:
        return NoPassivityState(ZERO, 0)

    def receive(self, s: NoPassivityState, t: float, q: Vec3, y: Vec3) -> NoPassivityState:
        return NoPassivityState((y[0], y[1], y[2]), s.receptions + 1)

    def observe(self, s: NoPassivityState, t: float, q: Vec3) -> NoPassivityState:
        return s

    def damp(self, s: NoPassivityState, q_dot: Vec3, dt: float) -> tuple[NoPassivityState, Vec3]:
        return s, ZERO

    def limit(self, s: NoPassivityState, q: Vec3, a: Vec3, limit_N: float) -> NoPassivityState:
        return s

    def charge(self, s: NoPassivityState, shortfall_J: float) -> NoPassivityState:
        return s

    def set_position(self, s: NoPassivityState) -> Vec3:
        return s.ybar

    def ledger(self, s: NoPassivityState) -> float:
        return math.nan

    def activity(self, s: NoPassivityState) -> int:
        return 0

    def figures(self, s: NoPassivityState) -> dict[str, float]:
        return {}


class Gains(NamedTuple):
    """What a method's record is built from: the coupling's K, the sampled harvest damping
    B_s it may credit (docs/equations.md, section 10), the scenario's ledger cap and TDPA's
    damping bound."""

    K: Vec3  # per axis, N/m
    B: Vec3  # per axis, N s/m
    Ebar_J: float  # J
    alpha_max: float  # N s/m


@dataclass(frozen=True)
class Method:
    """A passivity method as the registry holds it: its name (a scenario's `[master] method`,
    `--method`), its parameter record's class (with `PassivityMethod`'s functions) and how to
    build one, and whether its activity counts receptions (else master ticks)."""

    name: str
    params: type
    build: Callable[[Gains], Any]
    per_reception: bool = False


REGISTRY: dict[str, Method] = {}  # by name, in the order registered (a record keeps the index)
_TABLES: dict[str, dict[type, Any]] = {}  # per dispatcher below: each record class's function


def _by_class(name: str) -> dict[type, Any]:
    """The dispatcher `name`'s table (the record first): filled by `register`, read when the
    tick is compiled, so that a method registered before that compiles with it."""
    return _TABLES.setdefault(name, {})


def register(method: Method) -> Method:
    """Add a method (a name taken, or a record without PassivityMethod's functions, is a
    ValueError): its module and this one line are all a new method needs."""
    if method.name in REGISTRY:
        raise ValueError(f"a passivity method named {method.name!r} is registered already")
    missing = [f for f in _FUNCTIONS if not callable(getattr(method.params, f, None))]
    if missing:
        raise ValueError(f"{method.params.__name__} lacks {', '.join(missing)}")
    REGISTRY[method.name] = method
    for name in _FUNCTIONS:
        _by_class(name)[method.params] = getattr(method.params, name)
    return method


def method_names() -> tuple[str, ...]:
    """The registered methods' names, in the order registered."""
    return tuple(REGISTRY)


_FUNCTIONS = ("receive", "observe", "damp", "limit", "charge", "set_position", "ledger",
              "activity", "start", "figures")  # fmt: skip


# The tick's calls: in CPython the record's method, compiled its twin (core/jit.py).


@polymorphic(_by_class("receive"))
def method_receive(p: PassivityMethod, s: Any, t: float, q: Vec3, y: Vec3) -> Any:
    """A fresh y(k) taken at t with the handle at q: the method's new state."""
    return p.receive(s, t, q, y)


@polymorphic(_by_class("observe"))
def method_observe(p: PassivityMethod, s: Any, t: float, q: Vec3) -> Any:
    """Every tick, before the coupling force."""
    return p.observe(s, t, q)


@polymorphic(_by_class("damp"))
def method_damp(p: PassivityMethod, s: Any, q_dot: Vec3, dt: float) -> tuple[Any, Vec3]:
    """Every tick, after the coupling force: (state, the method's own force)."""
    return p.damp(s, q_dot, dt)


@polymorphic(_by_class("limit"))
def method_limit(p: PassivityMethod, s: Any, q: Vec3, a: Vec3, limit_N: float) -> Any:
    """The force limit met by moving the set position, if the method does that."""
    return p.limit(s, q, a, limit_N)


@polymorphic(_by_class("charge"))
def method_charge(p: PassivityMethod, s: Any, shortfall_J: float) -> Any:
    """Debit what the applied force put into the device beyond the method's account."""
    return p.charge(s, shortfall_J)


@polymorphic(_by_class("set_position"))
def method_set_position(p: PassivityMethod, s: Any) -> Vec3:
    return p.set_position(s)


@polymorphic(_by_class("ledger"))
def method_ledger(p: PassivityMethod, s: Any) -> float:
    return p.ledger(s)


@polymorphic(_by_class("activity"))
def method_activity(p: PassivityMethod, s: Any) -> int:
    """How often the method acted: receptions modulated (PSPM), ticks damped (TDPA)."""
    return p.activity(s)


register(Method("none", NoPassivity, lambda g: NoPassivity()))
register(Method("pspm", PSPMParams, lambda g: PSPMParams(K=g.K, B=g.B, Ebar=g.Ebar_J), True))
register(
    Method(
        "tdpa",
        TDPAParams,
        lambda g: TDPAParams(K=g.K, B=g.B, Wbar=g.Ebar_J, alpha_max=g.alpha_max),
    )
)
