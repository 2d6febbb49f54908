"""Passivity methods at the master, behind one interface: none, PSPM, TDPA.

As implemented: docs/equations.md, sections 10 (PSPM) and 13 (TDPA, and the comparison).

Each method is a parameter record (`NoPassivity`, `master.pspm.PSPMParams`,
`master.tdpa.TDPAParams`) with a state of its own, and the master tick asks it, through the
dispatchers below, for what `PassivityMethod` lists:

    receive(state, t, q, y)      a fresh y(k): the new set position (and the ledger's debit)
    observe(state, t, q)         every tick, before the coupling force: PSPM's range of q
    damp(state, q', dt)          every tick, after it: TDPA's variable damper (its force)
    limit(state, q, a, F_max)    the force limit, by moving the set position (PSPM) or not
    charge(state, J)             what an actuator limit kept the force from absorbing
    set_position(state)          ybar
    start(E0, t0)                the state at rest (CPython only, as figures)
    figures(state)               what only this method has, for a run's metrics
    ledger(state)                E (PSPM), W (TDPA), nan (none)
    activity(state)              receptions modulated (PSPM), ticks damped (TDPA), 0 (none)

so that the tick, and its compiled twin (core/jit.py), run the same code for all three:
the dispatchers are `polymorphic` on the parameter record's class.

- `none`: ybar(k) = y(k), held between receptions: active under delay (the baseline);
- `pspm`: the paper's passive set-position modulation;
- `tdpa`: ybar(k) = y(k), a passivity observer and a variable damper on the same ledger.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol, runtime_checkable

from core.jit import polymorphic
from core.vec import Vec3
from master.pspm import PSPMParams
from master.tdpa import TDPAParams

METHODS = ("none", "pspm", "tdpa")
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


def _by_class(name: str) -> dict[type, Any]:
    """Each method record's own function `name` (the record first), for the compiled tick."""
    return {cls: getattr(cls, name) for cls in (NoPassivity, PSPMParams, TDPAParams)}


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
