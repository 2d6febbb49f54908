"""Rates as whole numbers of a base loop's ticks."""

from __future__ import annotations

import math


def ticks_per(rate_hz: float, base_hz: float, name: str) -> int:
    """Ticks of a `base_hz` loop per event of `rate_hz` (q(k) sent, a hand target taken, a
    slave tick, ...); ValueError naming `name` unless the rate divides the base rate."""
    n = round(base_hz / rate_hz) if rate_hz > 0.0 and math.isfinite(rate_hz) else 0
    if n < 1 or abs(base_hz / rate_hz - n) > 1e-9 * n:
        raise ValueError(f"{name} ({rate_hz:g} Hz) must divide {base_hz:g} Hz")
    return n
