"""How the text outputs (sim, replay, report, the sweep's summary) print a value: one
rendering, NOT_MEASURED, for what was not measured, where the JSON has null (`jsonsafe`):
None, NaN and the infinities alike, never `None` in one place and `nan` in another."""

from __future__ import annotations

import math

NOT_MEASURED = "-"  # a figure that does not exist (the task not done, no obstacle, no motion)


def shown(value: object, fmt: str = ".6g") -> str:
    """`value` as text: floats in `fmt`, None and non-finite floats as NOT_MEASURED."""
    if value is None:
        return NOT_MEASURED
    if isinstance(value, float):
        return format(value, fmt) if math.isfinite(value) else NOT_MEASURED
    return str(value)
