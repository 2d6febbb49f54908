"""The typed commands and statuses and their one codec (channel/control.py).

Round trips of every record through JSON bytes, as they cross a process boundary, and the
refusals: an unknown or unaccepted type, a missing, unknown or mistyped field, non-finite
numbers, over-long strings and collections, deep nesting. Each refusal names the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from channel.control import (
    MASTER_COMMANDS,
    SLAVE_COMMANDS,
    ChannelStats,
    MasterState,
    MasterStatus,
    RecordError,
    Replay,
    ResetVehicle,
    SetAdaptation,
    SetCoupling,
    SetEta,
    SetProfile,
    SlaveStatus,
    from_json,
    record_decoder,
    to_json,
)
from channel.wire import Kind, Reason, Rejects, decode_json, encode_json
from core.modes import Failsafe, Feedback
from tests.records import master_status, slave_status
from tests.tiers import examples

finite = st.floats(-1e6, 1e6, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)
name = st.text(st.characters(categories=("L", "N")), min_size=1, max_size=40)


def wire(record: object) -> object:
    """What the receiver parses: the record's JSON object through bytes."""
    return json.loads(json.dumps(to_json(record)))


@settings(max_examples=examples(50))
@given(
    st.one_of(
        st.builds(SetCoupling, st.none() | finite, st.none() | finite, st.none() | finite),
        st.builds(Replay, name),
        st.builds(SetEta, finite),
        st.builds(SetAdaptation, st.booleans()),
        st.just(ResetVehicle()),
    )
)
def test_commands_round_trip(cmd: object) -> None:
    accepted = MASTER_COMMANDS + SLAVE_COMMANDS
    assert from_json(wire(cmd), accepted) == cmd


@settings(max_examples=examples(30))
@given(x=vec3, fs=st.sampled_from(list(Failsafe)), final=st.booleans())
def test_statuses_round_trip_with_their_enums(x: tuple[float, float, float], fs: Failsafe,
                                              final: bool) -> None:  # fmt: skip
    s = slave_status(x_m=x, failsafe=fs, final=final)
    back = from_json(wire(s), (SlaveStatus,))
    assert back == s and isinstance(back.failsafe, Failsafe)
    m = MasterState(0.5, x, x, x, x, x, 0.01, Feedback.STALE)
    assert from_json(wire(m), (MasterState,)) == m


def test_non_finite_values_travel_as_null_and_are_refused_where_a_number_is_due() -> None:
    body = to_json(SetEta(math.inf))
    assert body["eta_per_s"] is None
    with pytest.raises(RecordError, match="SetEta: eta_per_s must be a number"):
        from_json(body, SLAVE_COMMANDS)


@pytest.mark.parametrize(
    ("body", "accepted", "reason"),
    [
        ({"type": "set_eta", "eta_per_s": 10.0}, MASTER_COMMANDS, "is not one of"),
        ({"type": "launch_missiles"}, SLAVE_COMMANDS, "is not one of"),
        ({"eta_per_s": 10.0}, SLAVE_COMMANDS, "is not one of"),
        ({"type": "set_eta"}, SLAVE_COMMANDS, "eta_per_s is required"),
        ({"type": "set_eta", "eta_per_s": 1.0, "x": 1}, SLAVE_COMMANDS, "x is not a known key"),
        ({"type": "set_eta", "eta_per_s": "10"}, SLAVE_COMMANDS, "eta_per_s must be a number"),
        ({"type": "set_eta", "eta_per_s": True}, SLAVE_COMMANDS, "eta_per_s must be a number"),
        ({"type": "set_eta", "eta_per_s": 10**400}, SLAVE_COMMANDS, "eta_per_s must be finite"),
        ({"type": "set_adaptation", "on": 1}, SLAVE_COMMANDS, "on must be true or false"),
        ({"type": "replay", "name": "a" * 401}, MASTER_COMMANDS, "at most 400 characters"),
        ({"type": "replay", "name": "a\nb"}, MASTER_COMMANDS, "name must be printable"),
        ({"type": "replay", "name": ["a"]}, MASTER_COMMANDS, "name must be a string"),
        ([1, 2], MASTER_COMMANDS, "must be a JSON object"),
    ],
)
def test_what_is_not_a_valid_record_is_refused_naming_the_field(
    body: object, accepted: tuple[type, ...], reason: str
) -> None:
    with pytest.raises(RecordError, match=reason):
        from_json(body, accepted)


def test_status_fields_are_checked_deeply() -> None:
    good = to_json(slave_status())
    for path, value, reason in (
        (("failsafe",), 7, "failsafe must be one of 0"),
        (("x_m",), [1.0, 2.0], "x_m must be a list of 3"),
        (("timing", "ticks"), 1.5, "timing.ticks must be an integer"),
        (("rejects",), {"q": {"rate": "many"}}, "must be an integer"),
        (("rejects",), {str(i): {} for i in range(101)}, "at most 100"),
        (("refused",), {"cmd": "x"}, "refused.reason is required"),
        (("eta_limits",), [0.5, 1e999], r"eta_limits\[1\] must be finite"),
    ):
        bad = json.loads(json.dumps(good))
        target = bad
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        with pytest.raises(RecordError, match=reason):
            from_json(bad, (SlaveStatus,))


def test_a_subscription_counts_what_it_refuses() -> None:
    decode = record_decoder(MASTER_COMMANDS)
    rejects = Rejects()
    ok = decode(encode_json(1, 2, to_json(Replay("op.csv"))), rejects)
    assert ok is not None and ok.body == Replay("op.csv") and ok.kind == Kind.JSON
    assert decode(encode_json(1, 2, {"type": "replay", "path": "/etc"}), rejects) is None
    assert decode(b"QT junk", rejects) is None
    counts = rejects.as_dict()
    assert counts.get(Reason.RECORD.value) == 1 and sum(counts.values()) == 2
    assert decode_json(encode_json(1, 2, to_json(ResetVehicle())), Rejects()) is not None


def test_master_status_of_a_real_shape_round_trips() -> None:
    s = master_status(
        y_age_s=None, operator_energy_J=-0.01, operator_energy_min_J=-0.02,
        feedback_resume_s=2.5, rejects={"y": {}, "hand": {"rate": 3}},
        recordings=("op-1.csv",), final=True,
    )  # fmt: skip
    assert from_json(wire(s), (MasterStatus,)) == s


def test_a_profile_travels_as_a_record_validated_by_its_own_reader() -> None:
    from link.profiles import load_profile

    cmd = SetProfile(load_profile("outage-demo"), seed=7)
    assert from_json(wire(cmd), (SetProfile,)) == cmd
    for profile, reason in (
        ({"name": "t", "delay": {"model": "trace", "file": "/etc/passwd"}}, "file"),
        ({"name": "x", "loss": {"model": "bernoulli", "rate": 7}}, "loss.rate"),
        ({"name": "x", "outages": [{"start_s": -1.0, "duration_s": 1.0}]}, "outages[0].start_s"),
        ("paper-35ms", "profile must be a table"),
    ):
        with pytest.raises(RecordError, match=re.escape(reason)):
            from_json({"type": "set_profile", "profile": profile}, (SetProfile,))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=examples(300), deadline=None)
@given(data=st.data())
def test_any_json_is_a_record_or_one_refusal_never_a_crash(data: st.DataObject) -> None:
    """Hostile JSON in every field of every record a receiver accepts (and keys it does not
    know): the decoder returns the record or raises RecordError, one line, nothing else."""
    records = (*MASTER_COMMANDS, *SLAVE_COMMANDS, MasterStatus, SlaveStatus, MasterState,
               ChannelStats, SetProfile)  # fmt: skip
    cls = data.draw(st.sampled_from(records))
    good = to_json(slave_status()) if cls is SlaveStatus else {"type": cls.tag}
    keys = [*good, *(f.name for f in dataclasses.fields(cls)), "evil"]
    body = dict(good)
    for key in data.draw(st.lists(st.sampled_from(keys), max_size=3)):
        body[key] = data.draw(json_values)
    body["type"] = cls.tag
    try:
        from_json(json.loads(json.dumps(body)), records)
    except RecordError as exc:
        assert "\n" not in str(exc)
