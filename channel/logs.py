"""Rate-limited logging: a flood of bad input costs a few lines, never the disk or the loop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from channel.control import Refusal


class RateLimitedLog:
    """Passes at most `lines` lines per `per_s` seconds to `log`; counts and reports the rest.

    The first line after a quiet spell says how many were suppressed, so nothing is lost
    from the record but the repetitions. Safe to call from several threads (zenoh callbacks,
    a UI's event loop and its own loop); it never raises (a broken stderr is ignored).
    """

    def __init__(
        self,
        log: Callable[[str], None],
        lines: int = 5,
        per_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if lines < 1 or not per_s > 0:
            raise ValueError("lines must be >= 1 and per_s > 0")
        self._log = log
        self._lines = lines
        self._per_s = per_s
        self._clock = clock
        self._lock = threading.Lock()
        self._window_start = -float("inf")
        self._in_window = 0
        self.suppressed = 0  # lines not passed on since the last one that was
        self.total_suppressed = 0  # lines not passed on, ever

    def __call__(self, line: str) -> None:
        with self._lock:
            now = self._clock()
            if now - self._window_start >= self._per_s:
                self._window_start = now
                self._in_window = 0
            if self._in_window >= self._lines:
                self.suppressed += 1
                self.total_suppressed += 1
                return
            self._in_window += 1
            if self.suppressed:
                line = f"{line} ({self.suppressed} similar lines suppressed)"
                self.suppressed = 0
            try:
                self._log(line)
            except Exception:  # a broken log (stderr closed) must not break its caller
                pass


MAX_REASON_CHARS = 300  # a refusal's reason, as a status carries it


class Refusals:
    """Commands a node refused: a count, the latest reason (for its status), a bounded log."""

    def __init__(self, who: str, log: Callable[[str], None]) -> None:
        self.who = who  # the node's name, first word of each line
        self.count = 0  # commands refused so far
        self.latest: Refusal | None = None  # the latest, as the node's status carries it
        self._log = RateLimitedLog(log)

    def __call__(self, cmd: object, reason: str) -> None:
        """Refuse `cmd` (a command name from the network: shown only if it is a str)."""
        self.count += 1
        shown = cmd[:40] if isinstance(cmd, str) and cmd.isprintable() else "-"
        self.latest = Refusal(shown, reason[:MAX_REASON_CHARS])
        self._log(f"{self.who}: refused {shown!r}: {reason}")
