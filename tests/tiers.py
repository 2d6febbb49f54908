"""How many examples a property test draws: all of them in `make test` (and CI), a quarter
(at least 5) in `make test-fast`, which sets QUADTELEOP_TEST_TIER=fast. The fast tier keeps
every law's property; the full suite keeps its reach."""

from __future__ import annotations

import os

FAST = os.environ.get("QUADTELEOP_TEST_TIER", "") == "fast"


def examples(n: int) -> int:
    """`n` examples, or a quarter of them (at least 5) in the fast tier."""
    return max(5, n // 4) if FAST and n > 5 else n
