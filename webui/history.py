"""Time histories for the live plots, and the channel's realised delay and loss per window.

`History` is a fixed-size ring; `ChannelWindow` turns the relay's cumulative statistics into
per-interval values. Design: docs/design.md, "Web UI", "The browser stylus and the channel
fields".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


class History:
    """The last `capacity` rows of `width` values, each stamped with a time (s)."""

    def __init__(self, width: int, capacity: int) -> None:
        self._t = np.zeros(capacity)  # (capacity,)
        self._v = np.zeros((capacity, width))  # (capacity, width)
        self._next = 0  # index of the next row to write
        self.count = 0  # rows held, <= capacity

    def push(self, t_s: float, values: Sequence[float]) -> None:
        """Append one row (overwrites the oldest when full)."""
        i = self._next
        self._t[i] = t_s
        self._v[i] = values
        cap = len(self._t)
        self._next = (i + 1) % cap
        self.count = min(self.count + 1, cap)

    def series(self, now_s: float, window_s: float = math.inf) -> tuple[np.ndarray, ...]:
        """(t - now, column 0, column 1, ...), oldest first, of the rows at most `window_s`
        old; one zero row when there is none."""
        cap = len(self._t)
        idx = (np.arange(self.count) + (self._next - self.count)) % cap
        idx = idx[self._t[idx] >= now_s - window_s]
        if len(idx) == 0:
            return (np.zeros(1),) + tuple(np.zeros(1) for _ in range(self._v.shape[1]))
        return (self._t[idx] - now_s,) + tuple(self._v[idx, j] for j in range(self._v.shape[1]))

    def newest_s(self) -> float:
        """The newest row's time (-inf when empty)."""
        return float(self._t[(self._next - 1) % len(self._t)]) if self.count else -math.inf


PLOT_MAX_ABS = 1.0e9  # a plotted value beyond this is not plotted (no axis spans 1e17)


def nice_step(span: float) -> float:
    """A 1, 2 or 5 times a power of ten near a quarter of `span` (> 0): the ticks' step."""
    raw = span / 4.0
    k = 10.0 ** math.floor(math.log10(raw))
    return next(m * k for m in (1.0, 2.0, 5.0, 10.0) if m * k >= raw)


def y_range(
    columns: Sequence[np.ndarray],
    min_span: float,
    floor: float | None = None,
    current: tuple[float, float] | None = None,
) -> tuple[float, float]:
    """A plot's y range: the data's, at least `min_span` wide about its middle (so that
    noise at rest stays flat and the ticks' labels differ), not below `floor`, rounded out
    to whole ticks (`nice_step`). The `current` range is kept while the data fit in it and
    fill at least a quarter of it: the axis moves only when the data leave it (or shrink)."""
    vals = np.concatenate([np.asarray(c, float) for c in columns]) if columns else np.zeros(0)
    vals = vals[np.isfinite(vals) & (np.abs(vals) <= PLOT_MAX_ABS)]  # (from the network)
    lo, hi = (float(vals.min()), float(vals.max())) if len(vals) else (0.0, 0.0)
    if current is not None:
        c_lo, c_hi = current
        if c_lo <= lo and hi <= c_hi and c_hi - c_lo <= 4.0 * max(hi - lo, min_span):
            return current
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_span, mid + 0.5 * min_span
    if floor is not None and lo < floor:
        lo, hi = floor, max(hi, floor + min_span)
    step = nice_step(hi - lo)
    t_lo, t_hi = math.floor(lo / step) * step, math.ceil(hi / step) * step
    # The division rounds (5e-324 / 2 is 0): a tick that fell inside the data moves out.
    lo, hi = (t_lo if t_lo <= lo else t_lo - step), (t_hi if t_hi >= hi else t_hi + step)
    if floor is not None:
        lo = max(lo, floor)
    return lo, hi


@dataclass(frozen=True, slots=True)
class DirectionWindow:
    """What one direction of the channel did over one statistics interval."""

    loss_rate: float  # fraction of samples lost in the interval
    delay_ms: float  # mean injected delay of the samples delivered in the interval, ms
    received: int  # samples that entered the relay in the interval


class ChannelWindow:
    """Per-interval loss and delay from the relay's cumulative statistics."""

    def __init__(self) -> None:
        self._prev: dict[str, tuple[int, int, float | None]] = {}

    def update(self, stats: Mapping[str, object]) -> dict[str, DirectionWindow]:
        """The directions ("q", "y") with samples in the interval ending at `stats`."""
        out: dict[str, DirectionWindow] = {}
        for d in ("q", "y"):
            s = stats.get(d)
            if not isinstance(s, Mapping):
                continue
            r1, d1, m1 = (
                int(s.get("received") or 0),
                int(s.get("dropped") or 0),
                s.get("delay_mean_ms"),
            )
            prev = self._prev.get(d)
            self._prev[d] = (r1, d1, m1)
            if prev is None or r1 < prev[0]:
                prev = (0, 0, None)  # first report, or the relay was reconfigured
            r0, d0, m0 = prev
            if r1 == r0:
                continue
            n1, n0 = r1 - d1, r0 - d0
            if m1 is None:
                delay = math.nan
            elif n1 > n0 and m0 is not None:
                delay = (m1 * n1 - m0 * n0) / (n1 - n0)
            else:
                delay = float(m1)
            out[d] = DirectionWindow((d1 - d0) / (r1 - r0), delay, r1 - r0)
        return out
