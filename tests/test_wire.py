"""Wire format: exact layout, round trips of every kind, and decoders that survive anything."""

import json
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from channel.messages import Sample
from channel.wire import (
    HEADER_SIZE,
    JSON_MAX_BYTES,
    VEC3_KINDS,
    VEC3_MESSAGE_SIZE,
    VEHICLE_STATE_MESSAGE_SIZE,
    Kind,
    Message,
    Reason,
    Rejects,
    VehicleState,
    decode,
    decode_json,
    decode_sample,
    decode_vehicle_state,
    encode_json,
    encode_master_q,
    encode_vec3,
    encode_vehicle_state,
)
from link.profiles import NAMED_PROFILES
from tests.tiers import examples

SEQ = st.integers(0, 2**63 - 1)
T_NS = st.integers(0, 2**63 - 1)
# Components of at most 10/sqrt(3) m keep |v| <= 10 m.
COMPONENT = st.floats(-5.77, 5.77, allow_nan=False)
VEC3 = st.tuples(COMPONENT, COMPONENT, COMPONENT)
NONFINITE = st.sampled_from([math.nan, math.inf, -math.inf])


def unit_quaternion(draw: st.DrawFn) -> tuple[float, float, float, float]:
    c = st.floats(-1.0, 1.0, allow_nan=False)
    q = draw(st.tuples(c, c, c, c).filter(lambda q: sum(x * x for x in q) > 1e-3))
    n = math.sqrt(sum(x * x for x in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@st.composite
def vehicle_states(draw: st.DrawFn) -> VehicleState:
    pos = st.floats(-1e4, 1e4, allow_nan=False)
    vel = st.floats(-1e3, 1e3, allow_nan=False)
    return VehicleState(
        p_world_m=draw(st.tuples(pos, pos, pos)),
        v_world_mps=draw(st.tuples(vel, vel, vel)),
        q_world_body_wxyz=unit_quaternion(draw),
        vp_world_m=draw(st.tuples(pos, pos, pos)),
        mass_estimate_kg=draw(st.floats(1e-6, 1e3)),
        thrust_N=draw(st.floats(0.0, 1e4)),
        failsafe=draw(st.sampled_from([0, 1, 2])),
        tracking_error_m=draw(st.floats(0.0, 2e4)),
    )


JSON_TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=20)
JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**60), 2**60)
    | st.floats(allow_nan=False, allow_infinity=False)
    | JSON_TEXT,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(JSON_TEXT, inner, max_size=5),
    max_leaves=10,
)
JSON_OBJECTS = st.dictionaries(JSON_TEXT, JSON_VALUES, max_size=8)

STATE = VehicleState(
    p_world_m=(1.0, -2.0, -3.0),
    v_world_mps=(0.1, 0.2, 0.3),
    q_world_body_wxyz=(1.0, 0.0, 0.0, 0.0),
    vp_world_m=(1.1, -2.0, -3.0),
    mass_estimate_kg=0.9,
    thrust_N=8.8,
    failsafe=2,
    tracking_error_m=0.1,
)


def valid_messages() -> list[bytes]:
    return [
        encode_master_q(7, 123_456_789, (0.1, -0.2, 0.3)),
        encode_vec3(Kind.SLAVE_Y, 8, 5, (0.0, 0.0, -1.0)),
        encode_vec3(Kind.HAND_TARGET, 9, 5, (1.0, 2.0, 3.0)),
        encode_vehicle_state(10, 5, STATE),
        encode_json(11, 5, {"op": "profile", "profile": {"name": "none"}}),
    ]


def every_decoder(data: object, rejects: Rejects) -> list[object]:
    """Run every decoder on `data`; each returns a value or None, never raises."""
    out: list[object] = [decode_sample(data, k, rejects) for k in sorted(VEC3_KINDS)]  # type: ignore[arg-type]
    out.append(decode_vehicle_state(data, rejects))  # type: ignore[arg-type]
    out.append(decode_json(data, rejects))  # type: ignore[arg-type]
    out.append(decode(data, rejects))  # type: ignore[arg-type]
    return out


def test_layout_is_pinned() -> None:
    data = encode_vec3(
        Kind.MASTER_Q, 0x0102030405060708, 0x1112131415161718, (1.0, -2.0, 0.5), 0x21222324
    )
    expected = (
        b"QT\x02\x01"
        + bytes.fromhex("24232221")
        + bytes.fromhex("0807060504030201")
        + bytes.fromhex("1817161514131211")
        + struct.pack("<3d", 1.0, -2.0, 0.5)
    )
    assert data == expected
    assert (HEADER_SIZE, VEC3_MESSAGE_SIZE, VEHICLE_STATE_MESSAGE_SIZE) == (24, 48, 153)
    state = encode_vehicle_state(1, 2, STATE)
    assert state[3] == Kind.VEHICLE_STATE and state[-9] == STATE.failsafe
    assert struct.unpack_from("<d", state, 24 + 13 * 8)[0] == STATE.mass_estimate_kg
    assert encode_json(1, 2, {"a": 1})[HEADER_SIZE:] == b'{"a":1}'


@given(kind=st.sampled_from(sorted(VEC3_KINDS)), seq=SEQ, t_ns=T_NS, v=VEC3)
def test_vec3_round_trip(kind: Kind, seq: int, t_ns: int, v: tuple[float, float, float]) -> None:
    data = encode_vec3(kind, seq, t_ns, v)
    rejects = Rejects()
    assert decode_sample(data, kind, rejects) == Sample(seq, t_ns * 1e-9, v)
    assert decode(data, rejects) == Message(kind, seq, t_ns, v)
    assert decode_sample(bytearray(data), kind, rejects) == Sample(seq, t_ns * 1e-9, v)
    assert decode_sample(memoryview(data), kind, rejects) == Sample(seq, t_ns * 1e-9, v)
    assert rejects.total == 0


@given(seq=SEQ, t_ns=T_NS, state=vehicle_states())
def test_vehicle_state_round_trip(seq: int, t_ns: int, state: VehicleState) -> None:
    data = encode_vehicle_state(seq, t_ns, state)
    rejects = Rejects()
    expected = Message(Kind.VEHICLE_STATE, seq, t_ns, state)
    assert decode_vehicle_state(data, rejects) == expected
    assert decode(data, rejects) == expected
    assert rejects.total == 0


@settings(max_examples=examples(50))
@given(seq=SEQ, t_ns=T_NS, obj=JSON_OBJECTS)
def test_json_round_trip(seq: int, t_ns: int, obj: dict) -> None:
    data = encode_json(seq, t_ns, obj)
    rejects = Rejects()
    expected = Message(Kind.JSON, seq, t_ns, obj)
    assert decode_json(data, rejects) == expected
    assert decode(data, rejects) == expected
    assert rejects.total == 0


@pytest.mark.parametrize("name", sorted(NAMED_PROFILES))
def test_profile_dicts_travel_intact(name: str) -> None:
    # profile_from_dict(profile.to_dict()) == profile is the profiles module's own property.
    layout = NAMED_PROFILES[name].to_dict()
    msg = decode_json(encode_json(3, 4, layout), Rejects())
    assert msg is not None and msg.body == layout


@given(data=st.binary(max_size=200))
def test_arbitrary_bytes_never_raise_and_each_rejection_is_counted_once(data: bytes) -> None:
    rejects = Rejects()
    results = every_decoder(data, rejects)
    assert rejects.total == sum(r is None for r in results)


@given(index=st.integers(0, 4), cut=st.integers(0, 10_000))
def test_truncations_are_rejected(index: int, cut: int) -> None:
    data = valid_messages()[index]
    short = data[: cut % len(data)]
    rejects = Rejects()
    assert all(r is None for r in every_decoder(short, rejects))
    if len(short) < HEADER_SIZE:
        assert rejects[Reason.SHORT] == 6
    elif index == 4:
        assert rejects[Reason.JSON] == 2  # decode_json and decode; the others: wrong kind
    else:
        assert rejects[Reason.LENGTH] == 2


@given(index=st.integers(0, 4), bit=st.integers(0, 8 * 200))
def test_bit_flips_never_raise_and_header_flips_name_their_field(index: int, bit: int) -> None:
    data = bytearray(valid_messages()[index])
    byte, b = divmod(bit % (8 * len(data)), 8)
    data[byte] ^= 1 << b
    rejects = Rejects()
    got = decode(bytes(data), rejects)
    every_decoder(bytes(data), Rejects())
    if byte < 2:
        assert rejects[Reason.MAGIC] == 1
    elif byte == 2:
        assert rejects[Reason.VERSION] == 1
    elif byte == 15 and b == 7:
        assert rejects[Reason.SEQ] == 1
    elif byte == 23 and b == 7:
        assert rejects[Reason.TIME] == 1
    if got is not None:
        assert got.kind in Kind and 0 <= got.seq < 2**63 and got.send_time_ns >= 0


@given(kind=st.sampled_from(sorted(VEC3_KINDS)), i=st.integers(0, 2), bad=NONFINITE, v=VEC3)
def test_nonfinite_vectors_are_rejected(kind: Kind, i: int, bad: float, v: tuple) -> None:
    values = list(v)
    values[i] = bad
    rejects = Rejects()
    assert decode_sample(encode_vec3(kind, 1, 1, tuple(values)), kind, rejects) is None
    assert rejects.as_dict() == {"nonfinite": 1}


@given(kind=st.sampled_from(sorted(VEC3_KINDS)), v=VEC3, scale=st.floats(1.0, 1e300))
def test_vectors_beyond_10_m_are_rejected(kind: Kind, v: tuple, scale: float) -> None:
    n = math.hypot(*v)  # not sqrt(sum of squares): that underflows for components near 1e-160
    if n == 0.0:
        v, n = (1.0, 0.0, 0.0), 1.0
    far = tuple(x / n * 10.0 * (1.0 + 1e-9) * scale for x in v)
    rejects = Rejects()
    assert decode_sample(encode_vec3(kind, 1, 1, far), kind, rejects) is None
    assert rejects.as_dict() == {"range": 1}


@given(field=st.integers(0, 15), bad=NONFINITE)
def test_nonfinite_vehicle_state_fields_are_rejected(field: int, bad: float) -> None:
    data = bytearray(encode_vehicle_state(1, 1, STATE))
    offset = HEADER_SIZE + 8 * field + (1 if field == 15 else 0)  # field 15: after failsafe
    struct.pack_into("<d", data, offset, bad)
    rejects = Rejects()
    assert decode_vehicle_state(bytes(data), rejects) is None
    assert rejects.as_dict() == {"nonfinite": 1}


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"p_world_m": (1e4 + 1.0, 0.0, 0.0)}, Reason.RANGE),
        ({"vp_world_m": (0.0, -2e4, 0.0)}, Reason.RANGE),
        ({"v_world_mps": (0.0, 0.0, 1e3 + 1.0)}, Reason.RANGE),
        ({"mass_estimate_kg": 0.0}, Reason.RANGE),
        ({"mass_estimate_kg": 2e3}, Reason.RANGE),
        ({"thrust_N": -1.0}, Reason.RANGE),
        ({"tracking_error_m": -0.1}, Reason.RANGE),
        ({"q_world_body_wxyz": (1.1, 0.0, 0.0, 0.0)}, Reason.QUATERNION),
        ({"q_world_body_wxyz": (0.0, 0.0, 0.0, 0.0)}, Reason.QUATERNION),
    ],
)
def test_out_of_range_vehicle_states_are_rejected(change: dict, reason: Reason) -> None:
    fields = {f: getattr(STATE, f) for f in STATE.__dataclass_fields__}
    data = encode_vehicle_state(1, 1, VehicleState(**{**fields, **change}))
    rejects = Rejects()
    assert decode_vehicle_state(data, rejects) is None
    assert rejects.as_dict() == {str(reason): 1}


def with_json_payload(payload: bytes) -> bytes:
    return encode_json(1, 1, {})[:HEADER_SIZE] + payload


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b'{"a": NaN}', Reason.JSON),
        (b'{"a": -Infinity}', Reason.JSON),
        (b'{"a": 1e999}', Reason.JSON),
        (b'{"a": 1', Reason.JSON),
        (b"\xff\xfe{}", Reason.JSON),
        (b"", Reason.JSON),
        (b"[" * 60_000 + b"]" * 10, Reason.JSON),
        (b"[1, 2]", Reason.JSON_TYPE),
        (b'"text"', Reason.JSON_TYPE),
        (b"null", Reason.JSON_TYPE),
        (b'{"a": "' + b"x" * JSON_MAX_BYTES + b'"}', Reason.JSON_SIZE),
    ],
)
def test_bad_json_is_rejected(payload: bytes, reason: Reason) -> None:
    rejects = Rejects()
    assert decode_json(with_json_payload(payload), rejects) is None
    assert decode(with_json_payload(payload), rejects) is None
    assert rejects.as_dict() == {str(reason): 2}


def test_json_at_the_size_limit_is_accepted() -> None:
    obj = {"a": "x" * (JSON_MAX_BYTES - len('{"a":""}'))}
    data = encode_json(1, 1, obj)
    assert len(data) == HEADER_SIZE + JSON_MAX_BYTES
    msg = decode_json(data, Rejects())
    assert msg is not None and msg.body == obj


def test_header_rejections_by_reason() -> None:
    good = encode_master_q(1, 1, (0.0, 0.0, 0.0))
    cases = {
        Reason.TYPE: [None, "QT", 42],
        Reason.SHORT: [b"", good[:23]],
        Reason.MAGIC: [b"XT" + good[2:]],
        Reason.VERSION: [good[:2] + b"\x01" + good[3:], good[:2] + b"\x03" + good[3:]],
        Reason.KIND: [good[:3] + b"\x00" + good[4:], good[:3] + b"\x63" + good[4:]],
        Reason.SEQ: [good[:8] + struct.pack("<q", -1) + good[16:]],
        Reason.TIME: [good[:16] + struct.pack("<q", -5) + good[24:]],
        Reason.LENGTH: [good + b"\x00", good[:-1]],
    }
    for reason, payloads in cases.items():
        for payload in payloads:
            rejects = Rejects()
            assert decode_sample(payload, Kind.MASTER_Q, rejects) is None  # type: ignore[arg-type]
            assert decode(payload, rejects) is None  # type: ignore[arg-type]
            assert rejects.as_dict() == {str(reason): 2}, (reason, payload)


def test_a_valid_message_on_the_wrong_stream_is_rejected() -> None:
    rejects = Rejects()
    q = encode_master_q(1, 1, (0.1, 0.0, 0.0))
    assert decode_sample(q, Kind.SLAVE_Y, rejects) is None
    assert decode_vehicle_state(q, rejects) is None
    assert decode_json(q, rejects) is None
    assert decode_sample(encode_json(1, 1, {}), Kind.MASTER_Q, rejects) is None
    assert rejects[Reason.WRONG_KIND] == 4 and rejects.total == 4


def test_rejects_counts() -> None:
    rejects = Rejects()
    for _ in range(3):
        rejects.add(Reason.NONFINITE)
    rejects.add(Reason.MAGIC)
    assert rejects[Reason.NONFINITE] == 3 and rejects[Reason.RANGE] == 0
    assert rejects.total == 4
    assert rejects.as_dict() == {"magic": 1, "nonfinite": 3}
    assert json.loads(json.dumps(rejects.as_dict())) == rejects.as_dict()


@pytest.mark.parametrize("seq", [-1, 2**63])
def test_encoders_refuse_unrepresentable_header_fields(seq: int) -> None:
    with pytest.raises(ValueError, match="seq"):
        encode_master_q(seq, 1, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="send_time_ns"):
        encode_master_q(1, seq, (0.0, 0.0, 0.0))


def test_encoders_refuse_what_json_cannot_carry() -> None:
    with pytest.raises(ValueError):
        encode_json(1, 1, {"a": math.nan})
    with pytest.raises(ValueError, match="exceeds"):
        encode_json(1, 1, {"a": "x" * JSON_MAX_BYTES})
    with pytest.raises(TypeError):
        encode_json(1, 1, [1, 2])  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        encode_vec3(Kind.JSON, 1, 1, (0.0, 0.0, 0.0))
    fields = {f: getattr(STATE, f) for f in STATE.__dataclass_fields__}
    with pytest.raises(ValueError, match="failsafe"):
        encode_vehicle_state(1, 1, VehicleState(**{**fields, "failsafe": 256}))


def test_a_failsafe_code_the_slave_does_not_have_is_out_of_range() -> None:
    fields = {f: getattr(STATE, f) for f in STATE.__dataclass_fields__}
    with pytest.raises(ValueError, match="failsafe"):
        encode_vehicle_state(1, 1, VehicleState(**{**fields, "failsafe": 3}))
    good = bytearray(encode_vehicle_state(1, 1, STATE))
    at = good.index(bytes([STATE.failsafe]), HEADER_SIZE + 8 * 15)
    for code in (3, 7, 255):
        good[at] = code
        rejects = Rejects()
        assert decode_vehicle_state(bytes(good), rejects) is None
        assert rejects[Reason.RANGE] == 1


def test_a_repeated_key_makes_a_json_message_invalid() -> None:
    payload = b'{"type": "set_eta", "type": "reset_vehicle"}'
    rejects = Rejects()
    assert decode_json(with_json_payload(payload), rejects) is None
    assert rejects[Reason.JSON] == 1
    assert decode_json(with_json_payload(b'{"type": "reset_vehicle"}'), Rejects()) is not None
