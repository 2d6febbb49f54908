"""Time histories for the live plots, and the channel's realised delay and loss per window.

`History` is a fixed-size ring of (time, values) rows: memory and the cost of one plot update
are bounded whatever the run length. `ChannelWindow` turns the relay's cumulative statistics
(since its last reconfiguration, published every 0.5 s) into per-interval values:

    loss  = (dropped_1 - dropped_0) / (received_1 - received_0)
    delay = (mean_1 n_1 - mean_0 n_0) / (n_1 - n_0),   n = received - dropped (delivered)

so that a change of profile shows within one interval rather than being averaged away.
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

    def series(self, now_s: float) -> tuple[np.ndarray, ...]:
        """(t - now, column 0, column 1, ...), oldest first; one zero row when empty."""
        if self.count == 0:
            return (np.zeros(1),) + tuple(np.zeros(1) for _ in range(self._v.shape[1]))
        cap = len(self._t)
        idx = (np.arange(self.count) + (self._next - self.count)) % cap
        return (self._t[idx] - now_s,) + tuple(self._v[idx, j] for j in range(self._v.shape[1]))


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
