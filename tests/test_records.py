"""The one decoder (core/records.py): tables onto annotated records, one line per error."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar

import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.records import (
    FieldError,
    MaxLen,
    OneOf,
    Range,
    RecordError,
    Unit,
    check_fields,
    decode,
    encode,
    fields,
)


@dataclass(frozen=True, slots=True)
class Hop:
    start_s: Annotated[float, Range(ge=0.0, le=10.0), Unit("s")]
    kind: Annotated[str, OneOf(("up", "down"))] = "up"


@dataclass(frozen=True, slots=True)
class Still:
    model: ClassVar[str] = "still"


@dataclass(frozen=True, slots=True)
class Moving:
    model: ClassVar[str] = "moving"
    speed_mps: Annotated[float, Range(gt=0.0), Unit("m/s")]

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True, slots=True)
class Plan:
    name: Annotated[str, MaxLen(8)]
    gain: Annotated[float, Range(ge=0.0, lt=1.0)] = 0.5
    count: Annotated[int, Range(ge=1, le=5)] = 1
    loud: bool = False
    path: Annotated[tuple[float, ...], Range(ge=-1.0, le=1.0), MaxLen(4)] = (0.0,)
    motion: Still | Moving = Still()
    hops: Annotated[tuple[Hop, ...], MaxLen(3)] = ()
    note: str | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        if self.count > 1 and not self.loud:
            raise FieldError("count", "must be 1 unless loud")


def test_a_table_makes_its_record_with_defaults_variants_and_arrays() -> None:
    plan = decode(
        Plan,
        {
            "name": "p",
            "gain": 0,  # an int is a float
            "path": [0.5, -1],
            "motion": {"model": "moving", "speed_mps": 2.0},
            "hops": [{"start_s": 1.5}, {"start_s": 2, "kind": "down"}],
        },
        "plan.toml",
    )
    assert plan == Plan(
        "p", 0.0, 1, False, (0.5, -1.0), Moving(2.0), (Hop(1.5), Hop(2.0, "down")), None
    )
    assert isinstance(plan.gain, float) and isinstance(plan.path[1], float)
    assert decode(Plan, {"name": "q"}, "x") == Plan("q")
    assert [f.unit for f in fields(Moving)] == ["m/s"]


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, "plan.toml: name is required"),
        ({"name": "p", "gain": 1.0}, "plan.toml: gain must be < 1 (got 1.0)"),
        ({"name": "p", "gain": -0.5}, "plan.toml: gain must be >= 0 (got -0.5)"),
        ({"name": "p", "gain": "0.5"}, "plan.toml: gain must be a number (got '0.5')"),
        ({"name": "p", "gain": True}, "plan.toml: gain must be a number (got True)"),
        ({"name": "p", "gain": float("nan")}, "plan.toml: gain must be finite (got nan)"),
        ({"name": "p", "gain": 10**400}, "plan.toml: gain must be finite"),
        ({"name": "p", "count": 2.0}, "plan.toml: count must be an integer (got 2.0)"),
        ({"name": "p", "count": 9}, "plan.toml: count must be <= 5 (got 9)"),
        ({"name": "p", "count": 2}, "plan.toml: count must be 1 unless loud"),
        ({"name": "p", "loud": 1}, "plan.toml: loud must be true or false (got 1)"),
        ({"name": "p" * 9}, "plan.toml: name must be at most 8 characters (got 9)"),
        ({"name": "p", "path": []}, "plan.toml: path must be a non-empty list of numbers"),
        ({"name": "p", "path": [0.0] * 5}, "plan.toml: path must hold at most 4 values"),
        ({"name": "p", "path": [0.0, 2.0]}, "plan.toml: path[1] must be <= 1 (got 2.0)"),
        ({"name": "p", "motion": {"model": "x"}}, "motion.model must be one of still, moving"),
        ({"name": "p", "motion": 3}, "plan.toml: motion must be a table"),
        ({"name": "p", "motion": {"model": "moving"}}, "motion.speed_mps is required"),
        ({"name": "p", "motion": {"model": "still", "v": 1}}, "motion.v is not a known key"),
        ({"name": "p", "hops": {"start_s": 1}}, "hops must be an array of tables, [[hops]]"),
        ({"name": "p", "hops": [{}] * 4}, "plan.toml: hops must hold at most 3 hops (got 4)"),
        ({"name": "p", "hops": [{"start_s": 11}]}, "hops[0].start_s must be <= 10 (got 11.0)"),
        ({"name": "p", "hops": [{"start_s": 1, "kind": "x"}]}, "hops[0].kind must be one of up"),
        ({"name": "p", "hops": [None]}, "plan.toml: hops[0] must be a table"),
        ({"name": "p", "nmae": 1}, "plan.toml: nmae is not a known key here (expected one of"),
        ({"name": "p", 7: 1}, "plan.toml: 7 is not a known key"),
    ],
)
def test_every_bad_table_is_one_line_naming_the_source_and_the_key(
    table: dict[object, object], message: str
) -> None:
    with pytest.raises(RecordError) as err:
        decode(Plan, table, "plan.toml")
    assert message in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("plan.toml: ")


def test_a_record_made_in_code_is_checked_by_the_same_annotations() -> None:
    with pytest.raises(FieldError, match=r"^speed_mps must be > 0 \(got 0\.0\)$"):
        Moving(0.0)
    with pytest.raises(FieldError, match=r"^path\[0\] must be >= -1"):
        Plan("p", path=(-2.0,))
    with pytest.raises(RecordError, match="the file must be a table"):
        decode(Plan, [1, 2], "x")


names = st.text(st.characters(codec="ascii", categories=("L", "N")), min_size=1, max_size=8)
unit = st.floats(-1.0, 1.0, allow_nan=False)


@given(
    name=names,
    gain=st.floats(0.0, 1.0, exclude_max=True),
    loud=st.booleans(),
    path=st.lists(unit, min_size=1, max_size=4).map(tuple),
    speed=st.one_of(st.none(), st.floats(1e-6, 1e6)),
    hops=st.lists(st.tuples(st.floats(0.0, 10.0), st.sampled_from(("up", "down"))), max_size=3),
)
def test_encode_then_decode_is_the_identity(
    name: str,
    gain: float,
    loud: bool,
    path: tuple[float, ...],
    speed: float | None,
    hops: list[tuple[float, str]],
) -> None:
    motion = Still() if speed is None else Moving(speed)
    plan = Plan(name, gain, 2 if loud else 1, loud, path, motion, tuple(Hop(*h) for h in hops))
    table = encode(plan)
    assert "note" not in table  # None is left out
    assert decode(Plan, table, "t") == plan
