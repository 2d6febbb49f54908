"""Records from tables: one decoder for every input that arrives as a table (TOML, JSON).

`decode` reads a table onto a record whose annotations carry each field's type, range and unit,
or raises `RecordError`, one line naming the source, the table and the key.
Design: docs/design.md, "Records from tables".
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from functools import cache
from typing import Any, TypeVar, get_args, get_origin

R = TypeVar("R")
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 40
_REPR.maxlist = _REPR.maxdict = 4

MAX_TEXT_CHARS = 400  # longest string, unless its field's MaxLen says otherwise
MAX_ITEMS = 100  # longest list or map, unless its field's MaxLen says otherwise
MAX_DEPTH = 8  # deepest nesting of records, lists and maps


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
    """The longest string (characters), list (items) or map (entries) a field accepts."""

    n: int


@dataclass(frozen=True, slots=True)
class AnyText:
    """A string field that may hold any characters (a description's newlines and tabs; its
    record checks them)."""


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
class _Meta:
    """What a field's Annotated metadata says of its values."""

    range: Range | None = None
    unit: str | None = None
    choices: tuple[str, ...] | None = None
    max_len: int | None = None
    length: int | None = None
    any_text: bool = False

    def With(self, extra: tuple[object, ...]) -> _Meta:  # noqa: N802 (reads as a builder)
        m = self
        for x in extra:
            if isinstance(x, Range):
                m = dataclasses.replace(m, range=x)
            elif isinstance(x, Unit):
                m = dataclasses.replace(m, unit=x.symbol)
            elif isinstance(x, OneOf):
                m = dataclasses.replace(m, choices=x.choices)
            elif isinstance(x, MaxLen):
                m = dataclasses.replace(m, max_len=x.n)
            elif isinstance(x, Length):
                m = dataclasses.replace(m, length=x.n)
            elif isinstance(x, AnyText):
                m = dataclasses.replace(m, any_text=True)
        return m


NO_META = _Meta()


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a record, as `decode` reads it."""

    name: str
    hint: Any  # its type, Annotated stripped
    meta: _Meta
    default: Any  # dataclasses.MISSING: required
    optional: bool  # `X | None`

    @property
    def unit(self) -> str | None:
        return self.meta.unit


def _is_record(kind: Any) -> bool:
    return isinstance(kind, type) and (
        dataclasses.is_dataclass(kind) or (issubclass(kind, tuple) and hasattr(kind, "_fields"))
    )


def _strip(hint: Any, meta: _Meta) -> tuple[Any, _Meta]:
    while get_origin(hint) is typing.Annotated:
        hint, *extra = get_args(hint)
        meta = meta.With(tuple(extra))
    return hint, meta


_LOCALNS: dict[str, Any] = {}  # names the records' string annotations may use (`resolve`)


def resolve(name: str, value: Any) -> None:
    """Let records' annotations name `value` as `name` (a type their module imports only
    under TYPE_CHECKING, to stay light)."""
    _LOCALNS[name] = value
    fields.cache_clear()


@cache
def fields(cls: type) -> tuple[Field, ...]:
    """The fields of a record class that a table sets (a dataclass's init fields, or a
    NamedTuple's), in declared order."""
    hints = typing.get_type_hints(cls, localns=dict(_LOCALNS), include_extras=True)
    if dataclasses.is_dataclass(cls):
        names = [(f.name, f.default) for f in dataclasses.fields(cls) if f.init]
    else:
        defaults = getattr(cls, "_field_defaults", {})
        names = [(n, defaults.get(n, dataclasses.MISSING)) for n in cls._fields]  # type: ignore[attr-defined]
    out = []
    for name, default in names:
        hint, meta = _strip(hints[name], NO_META)
        optional = False
        if get_origin(hint) in (types.UnionType, typing.Union):
            optional = type(None) in get_args(hint)
        out.append(Field(name, hint, meta, default, optional))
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


def _number(where: _Where, meta: _Meta, raw: object, key: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise where.fail(key, f"must be a number (got {show(raw)})")
    try:
        v = float(raw)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise where.fail(key, f"must be finite (got {show(raw)})")
    problem = None if meta.range is None else meta.range.problem(v)
    if problem is not None:
        raise where.fail(key, problem)
    return v


def _variant(where: _Where, variants: dict[str, type], default: Any, raw: object, key: str,
             depth: int) -> Any:  # fmt: skip
    if isinstance(raw, tuple(variants.values())):
        return raw  # (made already, by the caller's reader)
    if not isinstance(raw, Mapping):
        raise where.fail(key, "must be a table")
    sub = _Where(where.source, f"{where.prefix}{key}.")
    model = raw.get("model", getattr(default, "model", None))
    if model is None:
        raise sub.fail("model", f"is required (one of {', '.join(variants)})")
    if not isinstance(model, str) or model not in variants:
        raise sub.fail("model", f"must be one of {', '.join(variants)} (got {show(model)})")
    return _decode(variants[model], raw, where.source, sub.prefix, ("model",), depth + 1)


def _read(where: _Where, hint: Any, meta: _Meta, raw: object, key: str, depth: int,
          default: Any = dataclasses.MISSING) -> Any:  # fmt: skip
    """`raw` as a value of type `hint` (module docstring), or a one-line error naming `key`."""
    if depth > MAX_DEPTH:
        raise where.fail(key, "is nested too deeply")
    hint, meta = _strip(hint, meta)
    origin = get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        args = [a for a in get_args(hint) if a is not type(None)]
        if raw is None and len(args) < len(get_args(hint)):
            return None
        if len(args) > 1:  # records told apart by their `model`
            return _variant(where, {a.model: a for a in args}, default, raw, key, depth)
        return _read(where, args[0], meta, raw, key, depth, default)
    if hint is float:
        return _number(where, meta, raw, key)
    if hint is bool:
        if not isinstance(raw, bool):
            raise where.fail(key, f"must be true or false (got {show(raw)})")
        return raw
    if hint is int or (isinstance(hint, type) and issubclass(hint, IntEnum)):
        if isinstance(raw, bool) or not isinstance(raw, int) or not -(2**63) <= raw < 2**63:
            raise where.fail(key, f"must be an integer (got {show(raw)})")
        if hint is not int:
            try:
                return hint(raw)
            except ValueError:
                members: Any = hint
                names = ", ".join(f"{int(m)} ({m.name})" for m in members)
                raise where.fail(key, f"must be one of {names} (got {raw})") from None
        problem = None if meta.range is None else meta.range.problem(raw)
        if problem is not None:
            raise where.fail(key, problem)
        return raw
    if hint is str:
        if not isinstance(raw, str):
            raise where.fail(key, f"must be a string (got {show(raw)})")
        limit = MAX_TEXT_CHARS if meta.max_len is None else meta.max_len
        if len(raw) > limit:
            raise where.fail(key, f"must be at most {limit} characters (got {len(raw)})")
        if meta.choices is not None and raw not in meta.choices:
            raise where.fail(key, f"must be one of {', '.join(meta.choices)} (got {show(raw)})")
        if not (meta.any_text or raw.isprintable()):
            raise where.fail(key, f"must be printable characters (got {show(raw)})")
        return raw
    if origin is tuple:
        return _tuple(where, hint, meta, raw, key, depth)
    if origin is dict:
        if not isinstance(raw, Mapping):
            raise where.fail(key, f"must be a table (got {show(raw)})")
        limit = MAX_ITEMS if meta.max_len is None else meta.max_len
        if len(raw) > limit:
            raise where.fail(key, f"must hold at most {limit} entries (got {len(raw)})")
        key_hint, value_hint = get_args(hint)
        out = {}
        for k, v in raw.items():
            name = _read(where, key_hint, NO_META, k, f"{key} key", depth + 1)
            out[name] = _read(where, value_hint, meta, v, f"{key}.{show(k)[:20]}", depth + 1)
        return out
    if _is_record(hint):
        if isinstance(raw, hint):
            return raw
        return _decode(hint, raw, where.source, f"{where.prefix}{key}.", (), depth + 1)
    raise TypeError(f"decode: no reader for {hint!r} ({key})")


def _tuple(where: _Where, hint: Any, meta: _Meta, raw: object, key: str, depth: int) -> Any:
    args = get_args(hint)
    variadic = len(args) == 2 and args[1] is Ellipsis
    item: Any = args[0] if variadic else None
    if _is_record(item):  # an array of tables
        if not isinstance(raw, list | tuple):
            raise where.fail(key, f"must be an array of tables, [[{key}]] (got {show(raw)})")
        limit = MAX_ITEMS if meta.max_len is None else meta.max_len
        if len(raw) > limit:
            raise where.fail(key, f"must hold at most {limit} {key} (got {len(raw)})")
        return tuple(
            v if isinstance(v, item) else _decode(
                item, v, where.source, f"{where.prefix}{key}[{i}].", (), depth + 1)
            for i, v in enumerate(raw)
        )  # fmt: skip
    length = meta.length if variadic else len(args)
    if length is not None:
        if not isinstance(raw, list | tuple) or len(raw) != length:
            what = "finite numbers" if item is float or all(a is float for a in args) else "items"
            raise where.fail(key, f"must be a list of {length} {what} (got {show(raw)})")
    elif not isinstance(raw, list | tuple):
        raise where.fail(key, f"must be a list (got {show(raw)})")
    limit = MAX_ITEMS if meta.max_len is None else meta.max_len
    if item is float and not raw:
        raise where.fail(key, "must be a non-empty list of numbers")
    if len(raw) > limit:
        raise where.fail(key, f"must hold at most {limit} values")
    if item is float:  # the common case, fast (a trace holds a million)
        return tuple(_number(where, meta, v, f"{key}[{i}]") for i, v in enumerate(raw))
    hints = [item] * len(raw) if variadic else list(args)
    return tuple(
        _read(where, h, meta, v, f"{key}[{i}]", depth + 1)
        for i, (h, v) in enumerate(zip(hints, raw, strict=True))
    )


def _decode(
    cls: Any, table: object, source: str, prefix: str, ignore: tuple[str, ...], depth: int
) -> Any:
    where = _Where(source, prefix)
    if depth > MAX_DEPTH:
        raise RecordError(f"{source}: {prefix.rstrip('.') or 'the file'} is nested too deeply")
    if not isinstance(table, Mapping):
        raise RecordError(f"{source}: {prefix.rstrip('.') or 'the file'} must be a table")
    known = fields(cls)
    names = {f.name for f in known}
    for key in table:
        if key not in names and key not in ignore:
            expected = ", ".join([*ignore, *(f.name for f in known)])
            raise where.fail(key, f"is not a known key here (expected one of: {expected})")
    values: dict[str, Any] = {}
    for f in known:
        if f.name in table:
            values[f.name] = _read(where, f.hint, f.meta, table[f.name], f.name, depth, f.default)
        elif f.default is dataclasses.MISSING:
            if not f.optional:
                raise where.fail(f.name, "is required")
            values[f.name] = None  # `X | None` without a default: absent is None
    try:
        return cls(**values)
    except FieldError as exc:
        raise where.fail(exc.key, exc.what) from None
    except RecordError:
        raise
    except ValueError as exc:  # a check of the record's own that names what it checks
        table_name = prefix.rstrip(".")
        raise RecordError(f"{source}: {table_name + ': ' if table_name else ''}{exc}") from None


def decode(
    cls: Callable[..., R] | type[R],
    table: object,
    source: str,
    prefix: str = "",
    *,
    ignore: tuple[str, ...] = (),
) -> R:
    """The record `cls` from `table` (module docstring); keys in `ignore` are the caller's."""
    return typing.cast(R, _decode(cls, table, source, prefix, ignore, 0))


def _fields_of(record: object) -> tuple[Field, ...]:
    kind: Any = type(record)
    return fields(kind)


def _checkable(hint: Any) -> bool:
    """Whether check_fields reads a value of this type again (records, variants, arrays of
    records and maps were checked when they were made or are the caller's)."""
    hint, _ = _strip(hint, NO_META)
    if get_origin(hint) in (types.UnionType, typing.Union):
        members = [a for a in get_args(hint) if a is not type(None)]
        return len(members) == 1 and _checkable(members[0])
    if get_origin(hint) is tuple:
        args = get_args(hint)
        return not (args and _is_record(args[0]))
    return hint in (float, int, bool, str)


def check_fields(record: object) -> None:
    """Check a record's fields against their annotations, as `decode` does a table's (for a
    record made in code: its `__post_init__` calls this); FieldError names the field."""
    where = _Bare()
    for f in _fields_of(record):
        if not _checkable(f.hint):
            continue
        v = getattr(record, f.name)
        if isinstance(v, int) and not isinstance(v, bool) and _strip(f.hint, NO_META)[0] is float:
            v = float(v)
        _read(where, f.hint, f.meta, v, f.name, 0)


def encode(record: object) -> dict[str, Any]:
    """The table of a record (what `decode` reads back): tuples as lists, nested records as
    sub-tables (a model's with its `model` name), None fields left out."""
    out: dict[str, Any] = {}
    for f in _fields_of(record):
        v = getattr(record, f.name)
        if v is not None:
            out[f.name] = _plain(v, f.hint)
    return out


def _plain(v: Any, hint: Any) -> Any:
    hint, _ = _strip(hint, NO_META)
    if get_origin(hint) in (types.UnionType, typing.Union):
        args = [a for a in get_args(hint) if a is not type(None)]
        if len(args) > 1 and _is_record(type(v)):
            return {"model": v.model, **encode(v)}
        hint = args[0]
    if _is_record(type(v)):
        return encode(v)
    if isinstance(v, IntEnum):
        return int(v)
    if isinstance(v, tuple):
        return [_plain(x, Any) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x, Any) for k, x in v.items()}
    return v


def is_record(value: object) -> bool:
    """Whether `value` is a record class `decode` can read."""
    return _is_record(value)


__all__ = [
    "MAX_DEPTH",
    "MAX_ITEMS",
    "MAX_TEXT_CHARS",
    "AnyText",
    "Field",
    "FieldError",
    "Length",
    "MaxLen",
    "OneOf",
    "Range",
    "RecordError",
    "Unit",
    "check_fields",
    "decode",
    "encode",
    "fields",
    "is_record",
    "resolve",
    "show",
]
