"""A gain the panel sent, and the node's answer to it, read from the node's status.

`answer` says whether the node took the value or refused it, and why, so the panel can put the
field back. Design: docs/design.md, "Web UI", "Status".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

ANSWER_WAIT_S = 3.0  # a command is polled at 10 Hz and statuses come at 2 Hz: 0.6 s at most

Verdict = Literal["refused", "taken", "no answer"]


@dataclass(frozen=True, slots=True)
class Asked:
    """Values sent to a node, awaiting its answer."""

    tag: str  # the command's tag ("set_eta", "set_coupling")
    value: tuple[float, ...]  # what was asked, in the order of the in-force values
    refusals: int  # the node's refusal count when it was sent (its newest status)
    sent_s: float  # when it was sent, time.monotonic() s
    late: bool = False  # "no answer yet" already said: a later answer is still shown


def refusal_count(status: Mapping[str, object] | None) -> int:
    """The node's count of refused commands (0 before a status, or if malformed)."""
    n = (status or {}).get("refusals")
    return n if isinstance(n, int) and not isinstance(n, bool) and n >= 0 else 0


def answer(
    asked: Asked,
    status: Mapping[str, object] | None,
    in_force: tuple[float, ...] | None,
    now_s: float,
) -> tuple[Verdict, str] | None:
    """(verdict, the node's reason for a refusal) once the status tells, else None (wait):
    "refused" when the node counts a new refusal of this command, "taken" when the values
    in force are the ones asked, "no answer" once after ANSWER_WAIT_S (the panel says so and
    goes on waiting: an answer that comes late, on a loaded machine, is still shown)."""
    refused = (status or {}).get("refused")
    if (
        refusal_count(status) > asked.refusals
        and isinstance(refused, Mapping)
        and refused.get("cmd") == asked.tag
    ):
        reason = refused.get("reason")
        return "refused", reason if isinstance(reason, str) else "no reason given"
    if in_force is not None and len(in_force) == len(asked.value):
        if all(
            math.isclose(a, b, rel_tol=1e-9) for a, b in zip(asked.value, in_force, strict=True)
        ):
            return "taken", ""
    if not asked.late and now_s - asked.sent_s > ANSWER_WAIT_S:
        return "no answer", ""
    return None


def in_force_eta(status: Mapping[str, object] | None) -> tuple[float, ...] | None:
    """The slave's eta in force, from its status."""
    v = (status or {}).get("eta_per_s")
    return (v,) if isinstance(v, float | int) and _finite(v) else None


def in_force_gains(status: Mapping[str, object] | None) -> tuple[float, ...] | None:
    """The master's (K, K1, B) in force, from its status."""
    g = (status or {}).get("gains")
    if not isinstance(g, Mapping):
        return None
    values = [g.get(k) for k in ("K", "K1", "B")]
    return tuple(float(v) for v in values) if all(_finite(v) for v in values) else None  # type: ignore[arg-type]


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
