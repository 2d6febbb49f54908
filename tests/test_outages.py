"""Link outages: one definition (`in_outage`), its fast form, the virtual-time links and the
real-time relay (in process, then as a child process over real zenoh sessions on loopback)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from channel.control import ChannelStats, SetProfile, from_json, record_decoder, to_json
from channel.relay import Relay
from channel.transport import (
    StreamPublisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
    wait_for_subscribers,
)
from channel.wire import Kind, Rejects, decode_sample, encode_json, encode_vec3
from link.impairment import (
    LINK_DIRECTIONS,
    OUTAGE_DIRECTIONS,
    ImpairedLink,
    Outage,
    OutageSchedule,
    in_outage,
)
from link.profiles import ChannelProfile, load_profile
from tests.test_realtime import Stack

PERIOD_S = 0.002  # q(k) and y(k) at 500 Hz

outage_st = st.builds(
    Outage,
    st.floats(0.0, 20.0),
    st.floats(1e-3, 5.0),
    st.sampled_from(OUTAGE_DIRECTIONS),
)


@given(
    outages=st.lists(outage_st, max_size=12),
    direction=st.sampled_from(LINK_DIRECTIONS),
    times=st.lists(st.floats(-1.0, 30.0), max_size=30),
)
def test_the_schedule_is_the_definition_to_the_last_bit(
    outages: list[Outage], direction: str, times: list[float]
) -> None:
    schedule = OutageSchedule(outages, direction)
    edges = [t for o in outages for t in (o.start_s, o.end_s)]
    probes = [*times, *edges, *(math.nextafter(t, -math.inf) for t in edges)]
    for t in probes:
        assert schedule.covers(t) == in_outage(outages, direction, t), t
    # Disjoint, sorted, non-touching: the union, not a list of overlaps.
    for (_, e0), (s1, _) in zip(schedule.intervals, schedule.intervals[1:], strict=False):
        assert e0 < s1


def test_in_outage_is_the_union_per_direction() -> None:
    outages = [Outage(5.0, 3.0), Outage(7.0, 2.0, "master_to_slave")]
    q, y = "master_to_slave", "slave_to_master"
    assert [in_outage(outages, q, t) for t in (4.99, 5.0, 8.5, 9.0)] == [False, True, True, False]
    assert [in_outage(outages, y, t) for t in (4.99, 5.0, 8.0, 8.5)] == [False, True, False, False]
    assert OutageSchedule(outages, q).intervals == ((5.0, 9.0),)
    assert not OutageSchedule([Outage(1.0, 1.0, "slave_to_master")], q)
    with pytest.raises(ValueError, match="link direction"):
        in_outage(outages, "both", 1.0)


def test_virtual_time_links_of_the_outage_demo() -> None:
    """What the co-simulation does with `build(2 seed, "master_to_slave")` for q and
    `build(2 seed + 1, "slave_to_master")` for y: nothing sent in [5, 13) s arrives, all
    else does, and the last samples sent before the outage still arrive after it began."""
    demo = load_profile("outage-demo")
    seed = 3
    links: dict[str, ImpairedLink[int]] = {
        "q": ImpairedLink(demo.build(2 * seed, "master_to_slave")),
        "y": ImpairedLink(demo.build(2 * seed + 1, "slave_to_master")),
    }
    n = round(20.0 / PERIOD_S)
    for k in range(n):
        for link in links.values():
            link.send(k * PERIOD_S, k)
    for link in links.values():
        got = link.pop_due_timed(math.inf)
        sent_at = {k: k * PERIOD_S for _, k in got}
        assert not [k for k, t in sent_at.items() if 5.0 <= t < 13.0]
        assert len(got) == n - 4000 and link.outage_dropped == link.dropped == 4000
        arrivals = [t for t, k in got if sent_at[k] < 5.0]
        assert 5.0 < max(arrivals) <= 5.0 + 0.050  # in flight when the link went down
        assert min(t for t, k in got if sent_at[k] >= 13.0) >= 13.0 + 0.020
    # The old call (no direction) still builds "both" outages: the same q link, draw for draw.
    old: ImpairedLink[int] = ImpairedLink(demo.build(2 * seed))
    new: ImpairedLink[int] = ImpairedLink(demo.build(2 * seed, "master_to_slave"))
    assert [old.send(k * PERIOD_S, k) for k in range(n)] == [
        new.send(k * PERIOD_S, k) for k in range(n)
    ]


# --- the relay, in process (its clock is passed in: no thread, no network) ------------------


def _q(seq: int, t_s: float) -> bytes:
    return encode_vec3(Kind.MASTER_Q, seq, round(t_s * 1e9), (0.0, 0.0, 0.0), 1)


def _y(seq: int, t_s: float) -> bytes:
    return encode_vec3(Kind.SLAVE_Y, seq, round(t_s * 1e9), (0.0, 0.0, 0.0), 1)


def test_relay_drops_what_arrives_during_an_outage_of_its_direction() -> None:
    profile = ChannelProfile("cut", outages=(Outage(1.0, 0.5, "master_to_slave"),))
    out: list[tuple[str, bytes]] = []
    relay = Relay(profile, 0, lambda key, data: out.append((key, data)))
    t0 = relay.origin_s  # not started: the link's t = 0 is the relay's construction
    for k in range(1000):  # 2 s at 500 Hz, both directions, no delay: forwarded at once
        now = t0 + k * PERIOD_S
        relay.offer("q", "rq", _q(k, now), now)
        relay.offer("y", "ry", _y(k, now), now)
    samples = [decode_sample(data, Kind.MASTER_Q, Rejects()) for key, data in out if key == "rq"]
    got_q = [s.seq for s in samples if s is not None]
    got_y = [key for key, _ in out if key == "ry"]
    assert got_q == [k for k in range(1000) if not 500 <= k < 750]  # [1.0, 1.5) s: lost
    assert len(got_y) == 1000
    q, y = relay.stats["q"], relay.stats["y"]
    assert (q.received, q.dropped, q.outage_dropped, q.forwarded) == (1000, 250, 250, 750)
    assert (y.dropped, y.outage_dropped) == (0, 0)
    summary = relay.summary()
    assert summary["outages"] == [
        {"start_s": 1.0, "duration_s": 0.5, "direction": "master_to_slave"}
    ]
    assert summary["profile"]["outages"] == summary["outages"]
    assert summary["q"]["outage_dropped"] == 250 and summary["q"]["outage"] is False
    assert summary["link_time_s"] >= 0.0


def test_relay_summary_says_which_direction_is_down_and_a_new_profile_restarts_the_clock() -> None:
    relay = Relay(ChannelProfile("none"), 0, lambda key, data: None)
    relay.start()
    try:
        s = relay.summary()
        assert (s["q"]["outage"], s["y"]["outage"], s["outages"]) == (False, False, [])
        assert 0.0 <= s["link_time_s"] < 5.0
        time.sleep(0.05)
        cut = ChannelProfile("cut", outages=(Outage(0.0, 3600.0, "slave_to_master"),))
        before = relay.origin_s
        relay.reconfigure(cut)
        assert relay.origin_s > before  # t = 0 of the new profile's outages: now
        s = relay.summary()
        assert (s["q"]["outage"], s["y"]["outage"]) == (False, True)
        assert s["link_time_s"] < 0.05
        time.sleep(0.05)
        # The same over the network (channel/profile): the clock restarts at the message.
        before = relay.origin_s
        err = relay.handle_profile_message(encode_json(0, 0, to_json(SetProfile(cut))))
        assert err is None and relay.profile == cut and relay.origin_s > before
        assert relay.summary()["y"]["outage"] is True
    finally:
        relay.stop()


def test_channel_stats_fit_a_message_with_a_thousand_outages() -> None:
    outages = tuple(Outage(i * 3.0 + 0.123456789, 1.5, "master_to_slave") for i in range(1000))
    relay = Relay(ChannelProfile("many", outages=outages), 0, lambda key, data: None)
    assert len(json.dumps(relay.summary())) > 32 * 1024
    s = relay.channel_stats()
    encoded = json.dumps(to_json(s))
    assert len(encoded) <= 32 * 1024 and s.profile is None and s.profile_name == "many"
    assert from_json(json.loads(encoded), (ChannelStats,)) == s
    small = Relay(ChannelProfile("one", outages=outages[:3]), 0, lambda key, data: None)
    back = from_json(json.loads(json.dumps(to_json(small.channel_stats()))), (ChannelStats,))
    assert back.profile is not None and back.profile.outages == outages[:3]


# --- the relay as a process, over real zenoh sessions on loopback ----------------------------

START_S, DURATION_S = 6.0, 2.0  # the q outage, s after the relay started forwarding
GUARD_S = 0.2  # stamps this close to an edge are not judged: loopback and scheduling delay
SEND_HZ = 200.0


@pytest.fixture
def relay_stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path)
    yield s
    s.stop()


def test_a_real_relay_drops_what_is_sent_during_an_outage_in_that_direction_only(
    relay_stack: Stack, tmp_path: Path
) -> None:
    profile = tmp_path / "q-cut.toml"
    profile.write_text(
        f'name = "q-cut"\n[[outages]]\nstart_s = {START_S}\nduration_s = {DURATION_S}\n'
        'direction = "master_to_slave"\n'
    )
    relay_stack.relay(str(profile))
    cfg = relay_stack.client()
    k = cfg.keys
    lock = threading.Lock()
    got: dict[str, set[int]] = {"q": set(), "y": set()}

    def collect(name: str, kind: Kind) -> Any:
        def on_sample(sample: Any) -> None:
            s = decode_sample(sample.payload.to_bytes(), kind, Rejects())
            if s is not None:
                with lock:
                    got[name].add(s.seq)

        return on_sample

    with open_session(cfg) as session:
        subs = [
            session.declare_subscriber(k.relay_q, collect("q", Kind.MASTER_Q)),
            session.declare_subscriber(k.relay_y, collect("y", Kind.SLAVE_Y)),
        ]
        stats = subscribe_latest(session, k.channel_stats, record_decoder((ChannelStats,)))
        pub_q = declare_teleop_publisher(session, k.master_q)
        pub_y = declare_teleop_publisher(session, k.slave_y)
        ready = wait_for_subscribers(pub_q, 20.0) and wait_for_subscribers(pub_y, 20.0)
        assert ready and stats.wait(timeout_s=10.0), relay_stack.stderr("channel")
        first = stats.get()
        assert first is not None
        # t = 0 of the relay's outages, on this machine's monotonic clock (the relay's too).
        t0 = first.send_time_ns * 1e-9 - first.body.link_time_s
        assert time.monotonic() - t0 < START_S - 2.0, "the relay took too long to start"
        q_out, y_out = StreamPublisher(pub_q), StreamPublisher(pub_y)
        sent: dict[str, dict[int, float]] = {"q": {}, "y": {}}
        seen: list[tuple[float, bool, bool]] = []  # (link time, q down, y down) from the stats
        version = stats.version
        t_next = time.monotonic()
        while t_next < t0 + START_S + DURATION_S + 1.0:
            t_ns = time.monotonic_ns()
            sent["q"][q_out.put_vec3(Kind.MASTER_Q, (0.0, 0.0, 0.0), t_ns)] = t_ns * 1e-9
            sent["y"][y_out.put_vec3(Kind.SLAVE_Y, (0.0, 0.0, 0.0), t_ns)] = t_ns * 1e-9
            if stats.version != version:
                m = stats.get()
                version = stats.version
                if m is not None:
                    b = m.body
                    seen.append((b.link_time_s, b.q.outage, b.y.outage))
            t_next += 1.0 / SEND_HZ
            time.sleep(max(0.0, t_next - time.monotonic()))
        n_q, n_y = len(sent["q"]), len(sent["y"])
        assert stats.wait_for(
            lambda m: m.body.q.received >= n_q and m.body.y.received >= n_y,
            timeout_s=5.0,
        ), stats.get()
        final = stats.get()
        for s in subs:
            s.undeclare()
    assert final is not None
    start, end = t0 + START_S, t0 + START_S + DURATION_S
    with lock:
        q_got, y_got = set(got["q"]), set(got["y"])
    # Senders are routed a moment after they match: judge from the first sample relayed.
    q_from, y_from = min(q_got), min(y_got)
    assert sent["q"][q_from] < start - 1.0 and sent["y"][y_from] < start - 1.0
    inside = {seq for seq, t in sent["q"].items() if start + GUARD_S <= t < end - GUARD_S}
    outside = {
        seq
        for seq, t in sent["q"].items()
        if seq >= q_from and (t < start - GUARD_S or t >= end + GUARD_S)
    }
    assert len(inside) > 0.8 * (DURATION_S - 2 * GUARD_S) * SEND_HZ
    assert not inside & q_got  # everything sent during the outage is lost ...
    assert outside <= q_got  # ... and nothing sent outside it
    missing = sorted(set(range(q_from, n_q)) - q_got)
    assert missing == list(range(missing[0], missing[-1] + 1))  # one run: the outage
    assert (len(missing) / SEND_HZ) == pytest.approx(DURATION_S, abs=2 * GUARD_S)
    assert set(range(y_from, n_y)) <= y_got  # the other direction loses nothing
    q, y = final.body.q, final.body.y
    assert q.dropped == q.outage_dropped == len(missing)
    assert (y.dropped, y.outage_dropped) == (0, 0)
    assert final.body.profile is not None
    assert final.body.profile.outages == (Outage(START_S, DURATION_S, "master_to_slave"),)
    # The stats said so while it happened: q down (and y up) inside, both up outside.
    during = [
        (q_down, y_down) for lt, q_down, y_down in seen if START_S <= lt < START_S + DURATION_S
    ]
    assert during and all(q_down and not y_down for q_down, y_down in during)
    assert not any(
        q_down or y_down for lt, q_down, y_down in seen if not START_S <= lt < START_S + DURATION_S
    )
