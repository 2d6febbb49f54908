"""The two modes the ticks report: the slave's failsafe and the master's knowledge of y(k).

Plain IntEnums: the compiled ticks carry them as ints, the records and the UI by name.
"""

from __future__ import annotations

from enum import IntEnum

MAX_VEHICLES = 16  # the most vehicles a group holds (the laws' and the keys' limit)


class Failsafe(IntEnum):
    """The slave's failsafe state (also the VehicleState wire code)."""

    NOMINAL = 0  # following q(k)
    HOVER = 1  # no fresh q(k) for hover_after_s: VP at rest
    LAND = 2  # none for land_after_s: VP descends to the ground


class Feedback(IntEnum):
    """What the master knows about the feedback stream y(k)."""

    NONE = 0  # no y(k) taken yet
    FRESH = 1  # the newest y(k) is younger than feedback_stale_after_s
    STALE = 2  # none for feedback_stale_after_s: ybar is held, the operator is told
