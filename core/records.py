"""Records from tables: one decoder for every input that arrives as a table (TOML, JSON).

A record is a frozen dataclass or a NamedTuple. Each field's annotation is its type and, with
`typing.Annotated`, what it accepts: `Range` (bounds), `Unit` (for the reader and the errors),
`OneOf` (a string's choices), `MaxLen` (a string's or a list's length), `Length` (a point's
coordinates). `decode(cls, table,
source, prefix)` reads the table's keys onto the fields, by name, and returns the record, or
raises `RecordError`: one line naming the source (a file), the table and the key, e.g.
``paper.toml: delay.std_ms must be >= 0 (got -1.0)``. Unknown keys are refused; a field
without a default is required. What concerns several fields at once is the record's own
check: its `__post_init__` raises `FieldError(key, what)`, which `decode` prefixes the same way.

Types: float (an int is accepted; bool never; finite), int, bool, str, tuple[float, ...] (a
list), a nested record (a sub-table), tuple[Record, ...] (an array of tables), a union of
records that carry a `model` class name (the table's `model` key chooses; a registry of
models is the union), and `X | None` (absent: None).
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any, TypeVar, get_args, get_origin

R = TypeVar("R")
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 40
_REPR.maxlist = _REPR.maxdict = 4


@dataclass(frozen=True, slots=True)
class Range:
    """Bounds of a number: ge <= v, gt < v, v <= le, v < lt (None: no bound)."""

    ge: float | None = None
    le: float | None = None
    gt: float | None = None
    lt: float | None = None

    def problem(self, v: float) -> str | None:
        """What is wrong with `v`, or None."""
        if self.ge is not None and v < self.ge:
            return f"must be >= {self.ge:g} (got {v!r})"
        if self.gt is not None and v <= self.gt:
            return f"must be > {self.gt:g} (got {v!r})"
        if self.le is not None and v > self.le:
            return f"must be <= {self.le:g} (got {v!r})"
        if self.lt is not None and v >= self.lt:
            return f"must be < {self.lt:g} (got {v!r})"
        return None


@dataclass(frozen=True, slots=True)
class Unit:
    """The unit of a number, as the file writes it (ms, s, m, kg, Hz, 1/s)."""

    symbol: str


@dataclass(frozen=True, slots=True)
class OneOf:
    """The strings a field accepts."""

    choices: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Length:
    """The exact number of values of a list (a point's coordinates)."""

    n: int


@dataclass(frozen=True, slots=True)
class MaxLen:
    """The longest string (characters) or list (items) a field accepts."""

    n: int


class RecordError(ValueError):
    """A table that does not make its record: one line naming the source, table and key."""


class FieldError(ValueError):
    """A record's own check on `key` (several fields at once); `decode` names its table."""

    def __init__(self, key: str, what: str) -> None:
        super().__init__(f"{key} {what}")
        self.key, self.what = key, what


def show(value: object) -> str:
    """A short, printable form of a value from a file (never its whole text)."""
    return _REPR.repr(value)


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a record, as `decode` reads it."""

    name: str
    kind: Any  # float, int, bool, str, tuple (of floats), or a record class
    optional: bool  # `X | None`
    default: Any  # dataclasses.MISSING: required
    range: Range | None
    unit: str | None
    choices: tuple[str, ...] | None
    max_len: int | None
    length: int | None = None  # tuple[float, ...] of exactly this many values
    variants: Mapping[str, type] | None = None  # a union of records, by their `model` name
    item: type | None = None  # tuple[Record, ...]: the record of each item


def _is_record(kind: Any) -> bool:
    return isinstance(kind, type) and (
        dataclasses.is_dataclass(kind) or (issubclass(kind, tuple) and hasattr(kind, "_fields"))
    )


@cache
def fields(cls: type) -> tuple[Field, ...]:
    """The fields of a record class that a table sets (a dataclass's init fields, or a
    NamedTuple's), in declared order."""
    hints = typing.get_type_hints(cls, include_extras=True)
    if dataclasses.is_dataclass(cls):
        names = [(f.name, f.default) for f in dataclasses.fields(cls) if f.init]
    else:
        defaults = getattr(cls, "_field_defaults", {})
        names = [(n, defaults.get(n, dataclasses.MISSING)) for n in cls._fields]  # type: ignore[attr-defined]
    out = []
    for name, default in names:
        hint: Any = hints[name]
        meta: tuple[object, ...] = ()
        if get_origin(hint) is typing.Annotated:
            hint, *extra = get_args(hint)
            meta = tuple(extra)
        optional, variants, item = False, None, None
        if get_origin(hint) in (types.UnionType, typing.Union):
            args = [a for a in get_args(hint) if a is not type(None)]
            optional, hint = len(args) < len(get_args(hint)), args[0]
            if len(args) > 1:  # records told apart by their `model`
                variants = {a.model: a for a in args}
                hint = object
        if get_origin(hint) is tuple:
            first = get_args(hint)[0] if get_args(hint) else float
            item = first if _is_record(first) else None
            hint = tuple
        kind = hint
        out.append(
            Field(
                name,
                kind,
                optional,
                default,
                next((x for x in meta if isinstance(x, Range)), None),
                next((x.symbol for x in meta if isinstance(x, Unit)), None),
                next((x.choices for x in meta if isinstance(x, OneOf)), None),
                next((x.n for x in meta if isinstance(x, MaxLen)), None),
                next((x.n for x in meta if isinstance(x, Length)), None),
                variants,
                item,
            )
        )
    return tuple(out)


class _Where:
    def __init__(self, source: str, prefix: str) -> None:
        self.source, self.prefix = source, prefix

    def fail(self, key: object, what: str) -> ValueError:
        name = key if isinstance(key, str) and key.isprintable() and len(key) <= 60 else show(key)
        return RecordError(f"{self.source}: {self.prefix}{name} {what}")


class _Bare(_Where):
    """A record's own fields, checked where it is made (no file to name)."""

    def __init__(self) -> None:
        super().__init__("", "")

    def fail(self, key: object, what: str) -> ValueError:
        return FieldError(str(key), what)


def _number(where: _Where, f: Field, raw: object, key: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise where.fail(key, f"must be a number (got {show(raw)})")
    try:
        v = float(raw)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise where.fail(key, f"must be finite (got {show(raw)})")
    problem = None if f.range is None else f.range.problem(v)
    if problem is not None:
        raise where.fail(key, problem)
    return v


def _variant(where: _Where, f: Field, raw: object) -> Any:
    assert f.variants is not None
    if isinstance(raw, tuple(f.variants.values())):
        return raw  # (made already, by the caller's reader)
    if not isinstance(raw, Mapping):
        raise where.fail(f.name, "must be a table")
    default = None if f.default is dataclasses.MISSING else getattr(f.default, "model", None)
    sub = _Where(where.source, f"{where.prefix}{f.name}.")
    model = raw.get("model", default)
    if model is None:
        raise sub.fail("model", f"is required (one of {', '.join(f.variants)})")
    if not isinstance(model, str) or model not in f.variants:
        raise sub.fail("model", f"must be one of {', '.join(f.variants)} (got {show(model)})")
    return decode(f.variants[model], raw, where.source, sub.prefix, ignore=("model",))


def _item(where: _Where, item: type, key: str, i: int, raw: object) -> Any:
    return decode(item, raw, where.source, f"{where.prefix}{key}[{i}].")


def _value(where: _Where, f: Field, raw: object) -> Any:
    key = f.name
    if f.optional and raw is None:
        return None
    if f.variants is not None:
        return _variant(where, f, raw)
    if f.item is not None:
        if not isinstance(raw, list | tuple):
            raise where.fail(key, f"must be an array of tables, [[{key}]] (got {show(raw)})")
        if f.max_len is not None and len(raw) > f.max_len:
            raise where.fail(key, f"must hold at most {f.max_len} {key} (got {len(raw)})")
        item = f.item
        return tuple(
            v
            if isinstance(v, item)
            else decode(item, v, where.source, f"{where.prefix}{key}[{i}].")
            for i, v in enumerate(raw)
        )
    if f.kind is float:
        return _number(where, f, raw, key)
    if f.kind is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise where.fail(key, f"must be an integer (got {show(raw)})")
        problem = None if f.range is None else f.range.problem(raw)
        if problem is not None:
            raise where.fail(key, problem)
        return raw
    if f.kind is bool:
        if not isinstance(raw, bool):
            raise where.fail(key, f"must be true or false (got {show(raw)})")
        return raw
    if f.kind is str:
        if not isinstance(raw, str):
            raise where.fail(key, f"must be a string (got {show(raw)})")
        if f.max_len is not None and len(raw) > f.max_len:
            raise where.fail(key, f"must be at most {f.max_len} characters (got {len(raw)})")
        if f.choices is not None and raw not in f.choices:
            raise where.fail(key, f"must be one of {', '.join(f.choices)} (got {show(raw)})")
        return raw
    if f.kind is tuple and f.length is not None:
        if not isinstance(raw, list | tuple) or len(raw) != f.length:
            raise where.fail(key, f"must be a list of {f.length} finite numbers (got {show(raw)})")
        return tuple(_number(where, f, v, f"{key}[{i}]") for i, v in enumerate(raw))
    if f.kind is tuple:
        if not isinstance(raw, list | tuple) or not raw:
            raise where.fail(key, "must be a non-empty list of numbers")
        if f.max_len is not None and len(raw) > f.max_len:
            raise where.fail(key, f"must hold at most {f.max_len} values")
        return tuple(_number(where, f, v, f"{key}[{i}]") for i, v in enumerate(raw))
    if _is_record(f.kind):
        if isinstance(raw, f.kind):
            return raw
        return decode(f.kind, raw, where.source, f"{where.prefix}{key}.")
    raise TypeError(f"decode: no reader for {f.kind!r} ({key})")


def decode(
    cls: Callable[..., R] | type[R],
    table: object,
    source: str,
    prefix: str = "",
    *,
    ignore: tuple[str, ...] = (),
) -> R:
    """The record `cls` from `table` (module docstring); keys in `ignore` are the caller's."""
    where = _Where(source, prefix)
    if not isinstance(table, Mapping):
        raise RecordError(f"{source}: {prefix.rstrip('.') or 'the file'} must be a table")
    known = fields(cls)  # type: ignore[arg-type]
    names = {f.name for f in known}
    for key in table:
        if key not in names and key not in ignore:
            expected = ", ".join([*ignore, *(f.name for f in known)])
            raise where.fail(key, f"is not a known key here (expected one of: {expected})")
    values: dict[str, Any] = {}
    for f in known:
        if f.name in table:
            values[f.name] = _value(where, f, table[f.name])
        elif f.default is dataclasses.MISSING and not f.optional:
            raise where.fail(f.name, "is required")
    try:
        return cls(**values)
    except FieldError as exc:
        raise where.fail(exc.key, exc.what) from None
    except RecordError:
        raise
    except ValueError as exc:  # a check of the record's own that names what it checks
        table = prefix.rstrip(".")
        raise RecordError(f"{source}: {table + ': ' if table else ''}{exc}") from None


def _fields_of(record: object) -> tuple[Field, ...]:
    kind: Any = type(record)
    return fields(kind)


def check_fields(record: object) -> None:
    """Check a record's fields against their annotations, as `decode` does a table's (for a
    record made in code: its `__post_init__` calls this); FieldError names the field."""
    where = _Bare()
    for f in _fields_of(record):
        v = getattr(record, f.name)
        if f.kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if f.variants is not None or f.item is not None or _is_record(f.kind):
            continue  # records: checked when they were made
        _value(where, f, list(v) if isinstance(v, tuple) and f.kind is tuple else v)


def encode(record: object) -> dict[str, Any]:
    """The table of a record (what `decode` reads back): tuples as lists, nested records as
    sub-tables, None fields left out."""
    out: dict[str, Any] = {}
    for f in _fields_of(record):
        v = getattr(record, f.name)
        if v is None:
            continue
        if f.variants is not None:
            v = {"model": v.model, **encode(v)}
        elif _is_record(type(v)):
            v = encode(v)
        elif f.item is not None:
            v = [encode(x) for x in v]
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def is_record(value: object) -> bool:
    """Whether `value` is a record class `decode` can read."""
    return _is_record(value)


__all__ = [
    "Field",
    "Length",
    "check_fields",
    "FieldError",
    "MaxLen",
    "OneOf",
    "Range",
    "RecordError",
    "Unit",
    "decode",
    "encode",
    "fields",
    "is_record",
    "show",
]
