"""Strict JSON for everything quadteleop prints: no NaN or Infinity, which strict parsers refuse.

A metric that does not exist is NaN inside quadteleop and `null` in what it prints:

    >>> dumps({"task_time_s": float("nan"), "goals": (1, 2)})
    '{"task_time_s": null, "goals": [1, 2]}'
"""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = ["dumps", "json_safe"]


def json_safe(obj: object) -> object:
    """`obj` with every non-finite float replaced by None and every tuple by a list.

    Recurses into dicts, lists and tuples; numpy scalars and arrays become Python numbers and
    lists first. Everything else is returned unchanged (json.dumps then accepts or rejects it).
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {key: json_safe(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(value) for value in obj]
    if type(obj).__module__ == "numpy" and hasattr(obj, "tolist"):
        # np.float64 is a float (handled above); np.float32, np.bool_, np.int64, ndarray are not.
        return json_safe(obj.tolist())
    return obj


def dumps(obj: object, **kw: Any) -> str:
    """`json.dumps` of `json_safe(obj)`, refusing NaN and Infinity (`allow_nan=False`).

    `kw` goes to json.dumps as it is (indent, sort_keys, ...)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)
