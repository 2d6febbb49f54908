"""Real links into trace profiles (probe/prober.py, channel/echo.py, link/traces.py,
quadteleop/commands/probe.py).

- the probe's wire, the echo's acknowledgements and the prober's validation, on drawn input;
- the analysis recovers known delays and losses, per direction, by both methods;
- live, on loopback with authentication and access control: a probe against an echo that
  emulates paper-35ms measures that link (its seeded draws, sample by sample), writes a trace
  profile, and virtual time replays it exactly; the relay answers probes too;
- plain delay traces and Mahimahi traces import to the figures worked out by hand.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from channel.echo import (
    ACK_BITS,
    ECHO_PEER,
    ECHO_RELAY,
    MAX_PROBES,
    PING_SIZE,
    PONG_SIZE,
    EchoState,
    Ping,
    decode_ping,
    decode_pong,
    encode_ping,
    encode_pong,
)
from channel.security import create_credentials
from channel.wire import Reason, Rejects
from link.profiles import load_profile, load_profile_file, profile_from_dict
from link.traces import mahimahi_records, read_mahimahi, write_trace_profile
from probe.prober import AckWindows, ProbeLog, analyse
from tests.tiers import examples

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]
QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# 1. Wire and rules


@settings(max_examples=examples(200), deadline=None)
@given(
    st.integers(1, 3 * AckWindows.SPAN).flatmap(
        lambda n: st.tuples(
            st.just(n),
            st.lists(
                st.tuples(
                    st.integers(0, n - 1),
                    st.one_of(
                        st.integers(0, 2**ACK_BITS - 1), st.just(0), st.just(2**ACK_BITS - 1)
                    ),
                ),
                max_size=40,
            ),
        )
    )
)
def test_the_acknowledgements_are_the_or_of_their_windows(case: tuple) -> None:
    """Linear bookkeeping, the definition's answer: ping i is acknowledged iff some window's
    bit for it is set, covered iff it lies in some window (windows in any order, reaching
    before ping 0 or not)."""
    n, replies = case
    acked, covered = [False] * n, [False] * n
    for top, ack in replies:
        for k in range(ACK_BITS):
            i = top - (ACK_BITS - 1) + k
            if 0 <= i < n:
                covered[i] = True
                acked[i] = acked[i] or bool(ack >> k & 1)
    w = AckWindows(n)
    for top, ack in replies:
        w.add(top, ack)
    assert w.acked() == acked and w.covered() == covered


def test_ping_and_pong_round_trip_and_refuse_garbage() -> None:
    ping = Ping(7, 12, 1_000, 2_000)
    assert len(encode_ping(ping)) == PING_SIZE == 48
    assert decode_ping(encode_ping(ping), Rejects()) == ping
    echo = EchoState(ECHO_RELAY)
    pong = echo.answer(ping, 1_500, 2_500, 1_600, 2_600)
    assert pong is not None
    data = encode_pong(pong)
    assert len(data) == PONG_SIZE and decode_pong(data, Rejects()) == pong
    r = Rejects()
    assert decode_pong(encode_ping(ping), r) is None and r[Reason.WRONG_KIND] == 1
    assert decode_pong(data[:-1], r) is None and r[Reason.LENGTH] == 1
    bad_hold = encode_pong(pong._replace(send_mono_ns=pong.recv_mono_ns - 1))
    assert decode_pong(bad_hold, r) is None and r[Reason.TIME] == 1
    bad_kind = encode_pong(pong._replace(echo_kind=9))
    assert decode_pong(bad_kind, r) is None and r[Reason.RANGE] == 1


@settings(max_examples=examples(300), deadline=None)
@given(st.binary(max_size=200))
def test_decoders_never_raise(data: bytes) -> None:
    r = Rejects()
    assert decode_ping(data, r) is None or len(data) == PING_SIZE
    assert decode_pong(data, r) is None or len(data) == PONG_SIZE


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(st.integers(0, 3000), min_size=1, max_size=300))
def test_the_echo_acknowledges_exactly_what_it_received(arrivals: list[int]) -> None:
    echo = EchoState()
    seen: set[int] = set()
    top, reordered, twice = -1, 0, 0
    for seq in arrivals:
        pong = echo.answer(Ping(5, seq, 0, 0), 10, 10, 10, 10)
        assert pong is not None
        if seq in seen and top - seq < ACK_BITS:  # the echo remembers only its window
            twice += 1
        elif seq < top:
            reordered += 1
        top = max(top, seq)
        seen.add(seq)
        base = pong.ack_top - (ACK_BITS - 1)
        acked = {base + k for k in range(ACK_BITS) if pong.ack >> k & 1}
        assert pong.ack_top == top
        assert acked == {s for s in seen if top - s < ACK_BITS}
        assert (pong.reordered, pong.duplicates) == (reordered, twice)
    assert echo.probes[5].pongs == len(arrivals)


def test_the_echo_keeps_each_probe_apart_and_refuses_jumps() -> None:
    echo = EchoState()
    a = [echo.answer(Ping(1, i, 0, 0), 1, 1, 1, 1) for i in range(3)]
    b = [echo.answer(Ping(2, i, 0, 0), 1, 1, 1, 1) for i in range(2)]
    a.append(echo.answer(Ping(1, 3, 0, 0), 1, 1, 1, 1))
    assert [p.seq for p in a if p] == [0, 1, 2, 3] and [p.seq for p in b if p] == [0, 1]
    # a forged ping far ahead cannot move the probe's acknowledgements past its pings
    assert echo.answer(Ping(1, 2**62, 0, 0), 1, 1, 1, 1) is None and echo.refused == 1
    assert echo.probes[1].top == 3
    for epoch in range(10, 10 + MAX_PROBES):  # the least recently heard probe is forgotten
        echo.answer(Ping(epoch, 0, 0, 0), 1, 1, 1, 1)
    assert 1 not in echo.probes and len(echo.probes) == MAX_PROBES


def _pong(echo: EchoState, ping: Ping, t_ns: int) -> bytes:
    pong = echo.answer(ping, t_ns, 0, t_ns + 100_000, 0)
    assert pong is not None
    return encode_pong(pong)


def test_the_prober_keeps_only_answers_to_its_own_pings() -> None:
    log = ProbeLog(500.0, echo="peer")
    pings = [log.send(1_000_000 * i, 5_000_000 * i) for i in range(3)]
    peer, relay = EchoState(ECHO_PEER), EchoState(ECHO_RELAY)
    # junk first: an answer to no ping sent must not choose the echo to follow
    junk = EchoState(ECHO_PEER).answer(Ping(log.epoch, 7, 0, 0), 1, 1, 1, 1)
    assert junk is not None and not log.take(encode_pong(junk), 3_000_000, 0)
    assert log.followed is None
    assert log.take(_pong(peer, pings[0], 2_000_000), 3_000_000, 0)
    assert not log.take(_pong(relay, pings[1], 2_000_000), 3_000_000, 0)
    forged = peer.answer(pings[1]._replace(send_mono_ns=999), 2_000_000, 0, 2_000_000, 0)
    assert forged is not None and not log.take(encode_pong(forged), 3_000_000, 0)
    # an answer numbered far beyond the pings sent (a memory bomb for the analysis)
    bomb = peer.answer(pings[2], 2_000_000, 0, 2_000_000, 0)
    assert bomb is not None and not log.take(encode_pong(bomb._replace(seq=2**62)), 3_000_000, 0)
    other = EchoState().answer(Ping(log.epoch ^ 1, 0, 0, 0), 1, 1, 1, 1)
    assert other is not None and not log.take(encode_pong(other), 3_000_000, 0)
    assert log.ignored == {"other_probe": 1, "other_echo": 1, "forged": 3}
    assert len(log.replies) == 1
    report = analyse(log)
    assert report.summary["forward"]["samples"] == 3
    assert any("3 answers that match no ping" in w for w in report.summary["warnings"])


def _synthetic(fwd_ms: list[float | None], ret_ms: list[float | None], hold_ms: float = 0.3):
    """A probe log through a known link: ping i sent at 2 i ms, delayed fwd_ms[i] (None:
    lost), held hold_ms at the echo, its pong delayed ret_ms[k] (k: the pong's number)."""
    log = ProbeLog(500.0)
    echo = EchoState(ECHO_PEER)
    offset = 7_000_000_000  # the echo's clocks are another machine's: offset monotonic
    events = []
    for i, f in enumerate(fwd_ms):
        ping = log.send(2_000_000 * i, 10**18 + 2_000_000 * i)
        if f is not None:
            events.append((2_000_000 * i + round(f * 1e6), ping))
    k = 0
    for t_arrive, ping in sorted(events, key=lambda e: e[0]):
        real = 10**18 + t_arrive
        pong = echo.answer(ping, t_arrive + offset, real, t_arrive + offset + round(hold_ms * 1e6),
                           real + round(hold_ms * 1e6))  # fmt: skip
        assert pong is not None
        r = ret_ms[k]
        k += 1
        if r is not None:
            t_back = t_arrive + round((hold_ms + r) * 1e6)
            assert log.take(encode_pong(pong), t_back, 10**18 + t_back)
    return log


def test_a_long_return_blackout_does_not_lose_forward_deliveries() -> None:
    """900 answers lost in a row (1.8 s at 500 Hz, shorter than the 1024-ping window): every
    ping they answered is still known delivered; beyond the window, the fate is unknown."""
    n = 1500
    fwd: list[float | None] = [10.0] * n
    ret: list[float | None] = [10.0] * 300 + [None] * 900 + [10.0] * 300
    s = analyse(_synthetic(fwd, ret)).summary
    assert s["forward"]["lost"] == 0 and s["forward"]["fate_unknown"] == 0
    assert s["forward"]["delays_filled_in"] == 900 and s["return"]["lost"] == 900
    long = [10.0] * 300 + [None] * 1100 + [10.0] * 100
    s = analyse(_synthetic(fwd, long)).summary
    assert s["forward"]["fate_unknown"] == (1400 - (ACK_BITS - 1)) - 300  # pings 300-376
    assert any("outside every acknowledgement" in w for w in s["warnings"])
    assert not any("the last" in w for w in s["warnings"])  # a blackout, not the probe's end
    # The answers to the last 5 pings lost: their fate is unknown too, and said as what it is.
    s = analyse(_synthetic(fwd[:400], [10.0] * 395 + [None] * 5)).summary
    assert s["forward"]["fate_unknown"] == 5
    assert [w for w in s["warnings"] if "pings" in w] == [
        "the last 5 pings: no answer that came back acknowledges them (the answers to a "
        "probe's last pings, lost, look like their pings lost): counted lost, their fate unknown"
    ]


def test_the_analysis_recovers_a_known_link() -> None:
    fwd: list[float | None] = [10.0, None, None, 12.0, 11.0, None, 10.5, 10.0, 13.0, 10.0]
    ret: list[float | None] = [10.0, 12.0, None, 11.0, 10.5, 10.0, None]  # per pong sent
    log = _synthetic(fwd, ret)
    sync = analyse(log, synchronised=True)
    s = sync.summary
    # pings 4 and 8 were answered by lost pongs: a later pong acknowledges 4 (delivered, its
    # delay filled in); 8 arrived last, so nothing tells it from a lost one
    assert s["forward"]["lost"] == 4 and s["forward"]["bursts"] == 3
    assert s["forward"]["fate_unknown"] == 0  # 8 is inside the last window, acknowledged not
    # of the pongs, the third was lost; the last one's loss is invisible (nothing came after)
    assert s["forward"]["burst_max"] == 2 and s["return"]["lost"] == 1
    assert s["return"]["samples"] == 6
    assert s["forward"]["delays_filled_in"] == 1
    got = sync.records
    assert got[:4] == [pytest.approx(10.0), None, None, pytest.approx(12.0)]
    assert got[4] == pytest.approx(12.0)  # filled in from the last known delay
    assert got[5] is None and got[6:8] == pytest.approx([10.5, 10.0])
    assert got[8] is None and got[9] == pytest.approx(10.0)
    # half the round trip, less the echo's hold: exact when the directions are equal
    sym = analyse(_synthetic([20.0, 30.0, None, 25.0], [20.0, 25.0, 30.0]))  # in arrival order
    assert sym.records == [pytest.approx(20.0), pytest.approx(30.0), None, pytest.approx(25.0)]
    assert sym.summary["rtt_ms"]["max"] == pytest.approx(60.3)
    ret_records = analyse(log, synchronised=True, direction="return").records
    assert ret_records == [pytest.approx(10.0), pytest.approx(12.0), None, pytest.approx(11.0),
                           pytest.approx(10.5), pytest.approx(10.0)]  # fmt: skip


# 2. Trace profiles


def test_a_trace_profile_replays_its_records_sample_by_sample(tmp_path: Path) -> None:
    records: list[float | None] = [31.5, None, 40.0, None, None, 22.25, 35.0]
    toml, csv = write_trace_profile(tmp_path / "lab.toml", records, description="a test")
    profile = load_profile_file(toml)
    assert profile.name == "lab"
    for direction in ("master_to_slave", "slave_to_master"):
        link = profile.build_link(3, direction)
        for n in range(3 * len(records)):  # wraps around
            t = 0.002 * n
            want = records[n % len(records)]
            got = link.deliveries(t)
            assert got == (() if want is None else (pytest.approx(t + want / 1000.0),))
    with pytest.raises(ValueError, match="already exists"):
        write_trace_profile(toml, records)
    with pytest.raises(ValueError, match="every sample was lost"):
        write_trace_profile(tmp_path / "x.toml", [None, None])
    # over the network: the pattern inline, never a file
    data = profile.to_dict()
    assert data["loss"] == {"model": "trace", "pattern": "0101100"}
    assert profile_from_dict(data) == profile
    data["loss"] = {"model": "trace", "file": str(csv)}
    with pytest.raises(ValueError, match="trace files may only be given"):
        profile_from_dict(data)
    data["loss"] = {"model": "trace", "pattern": "01x"}
    with pytest.raises(ValueError, match="loss.pattern must be a non-empty string of 0"):
        profile_from_dict(data)


def test_a_plain_delay_trace_imports(tmp_path: Path) -> None:
    src = tmp_path / "delays.txt"
    src.write_text("# one delay per line\n12.5\nlost\n14\n-\n13.25\n")
    cmd = [*QT, "import-trace", str(src), "--out", str(tmp_path / "d.toml"), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["lost"] == 2
    link = load_profile(tmp_path / "d.toml").build_link(0, "master_to_slave")
    assert [link.deliveries(0.0) for _ in range(5)] == [
        (pytest.approx(0.0125),),
        (),
        (pytest.approx(0.014),),
        (),
        (pytest.approx(0.01325),),
    ]


def test_mahimahi_traces_queue_the_stream_as_mm_link_does(tmp_path: Path) -> None:
    # mm-link uses every opportunity up to a packet's arrival before it queues the packet:
    # one 1504-byte opportunity per ms, samples every 2 ms (at whole ms) each wait 1 ms
    one = mahimahi_records((1,), 500.0, 0.02)
    assert one == [1.0] * 10
    # opportunities at 0 and 4 ms, repeating every 4 ms; samples at 0, 4, 8, 12 ms each take
    # the next one, 4 ms later; a base delay adds
    assert mahimahi_records((0, 4), 250.0, 0.016, base_delay_ms=20.0) == [24.0] * 4
    # 1500-byte samples every 2 ms behind one opportunity per 10 ms, a drop-tail queue of 2:
    # samples 0 and 1 queue, 2-4 find it full (nothing is in transit before the first
    # opportunity); at 10 ms, before sample 5 is queued, 0 leaves (1500 bytes) and 1 takes
    # the opportunity's last 4 bytes into transit; at 20 ms 1 leaves, 5 takes 8 bytes; at
    # 30 ms 5 leaves
    slow = mahimahi_records((10,), 500.0, 0.012, packet_bytes=1500, queue_packets=2)
    assert slow == [10.0, 18.0, None, None, None, 20.0]
    long = mahimahi_records((10,), 500.0, 20.0, packet_bytes=1500, queue_packets=5)
    assert abs(sum(r is None for r in long) / len(long) - 0.8) < 0.01  # 100 of 500 pkt/s
    assert max(r for r in long if r is not None) <= 70.0  # 6 ahead of it, 10 ms each, + 10
    # byte-level: 752-byte samples, two per 1504-byte opportunity: 200 pkt/s of 500
    half = mahimahi_records((10,), 500.0, 20.0, packet_bytes=752, queue_packets=10)
    assert abs(sum(r is None for r in half) / len(half) - 0.6) < 0.01
    # a sample spans opportunities: 1000 bytes each, 1504 per ms; sample 1 (at 0.5 ms) takes
    # 504 bytes of the 1 ms opportunity and the rest of the 2 ms one
    span = mahimahi_records((1,), 2000.0, 0.001, packet_bytes=1000)
    assert span == [1.0, 1.5]
    # unbounded queue behind a slower link: refused, naming the fix
    with pytest.raises(ValueError, match="--queue-packets"):
        mahimahi_records((10,), 500.0, 60.0, packet_bytes=1500)
    with pytest.raises(ValueError, match="--packet-bytes must lie in"):
        mahimahi_records((10,), 500.0, 1.0, packet_bytes=2000)
    # a one-line trace is a constant-rate link: at least a minute of it by default
    assert len(mahimahi_records((1,), 500.0)) == 30_000
    trace = tmp_path / "cell.mahi"
    trace.write_text("5\n5\n9\n12\n")
    assert read_mahimahi(trace) == (5, 5, 9, 12)
    for text, needle in (("5\n4\n", r"cell.mahi:2: timestamps must not decrease"),
                         ("5\n\u0663\n", r"cell.mahi:2: not a millisecond timestamp"),
                         ("0\n0\n", "the last timestamp must be > 0")):  # fmt: skip
        trace.write_text(text)
        with pytest.raises(ValueError, match=needle):
            read_mahimahi(trace)
    trace.write_text("1\n2\n3\n")
    out = subprocess.run([*QT, "import-trace", str(trace), "--format", "mahimahi", "--rate",
                          "500", "--duration", "2", "--out", str(tmp_path / "m.toml")],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert len(load_profile(tmp_path / "m.toml").to_dict()["loss"]["pattern"]) == 1000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["import-trace", "missing.txt", "--out", "x.toml"], "missing.txt: no such delay trace"),
        (["import-trace", "{src}", "--out", "x.csv"], "must end in .toml"),
        (
            ["import-trace", "{src}", "--format", "delays", "--rate", "5", "--out", "x.toml"],
            "--rate applies to --format mahimahi only",
        ),
        (["probe", "--rate", "0"], "--rate must lie in"),
        (["probe", "--emulate", "paper-35ms"], "--emulate is --serve's"),
        (["probe", "--serve", "--emulate", "nosuch"], "--emulate: unknown channel profile"),
        (["probe", "--duration", "-1"], "--duration must lie in"),
        (["probe", "--rate", "10000", "--duration", "101"], "--rate x --duration is 1010000"),
        (["probe", "--out", "/nonexistent/x.toml"], "is not a folder this user can write"),
        (["import-trace", "{src}", "--column", "-1", "--out", "x.toml"], "--column must lie"),
        (["import-trace", "{src}", "--name", "a\x01b", "--out", "x.toml"], "--name must be"),
        (
            [
                "import-trace",
                "{src}",
                "--format",
                "mahimahi",
                "--queue-packets",
                "0",
                "--out",
                "x.toml",
            ],
            "--queue-packets must lie in",
        ),
    ],
)
def test_bad_link_options_are_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    src = tmp_path / "d.txt"
    src.write_text("1\n2\n")
    argv = [a.format(src=src) for a in args]
    out = subprocess.run([*QT, *argv], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr


# 3. Live, on loopback, authenticated


def _wait_for(proc: subprocess.Popen[str], text: str, timeout_s: float = 30.0) -> None:
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if text in line:
            return
        assert line or proc.poll() is None, f"exited {proc.returncode}"
    raise AssertionError(f"no {text!r} within {timeout_s} s")


def _probe_emulated(tmp_path: Path, emulate: str, *extra: str) -> dict[str, Any]:
    """A 6 s probe (3000 pings at 500 Hz, synchronised clocks: one machine) against an echo
    emulating `emulate` (seed 3), authenticated, on loopback; its figures."""
    creds = create_credentials(tmp_path / "secrets")
    port = free_port()
    serve = subprocess.Popen(
        [*QT, "probe", "--serve", "--emulate", emulate, "--seed", "3", "--listen",
         f"tcp/127.0.0.1:{port}", "--auth", str(creds), "--duration", "60"],
        stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT,
    )  # fmt: skip
    try:
        _wait_for(serve, "answering pings")
        out = subprocess.run(
            [*QT, "probe", "--connect", f"tcp/127.0.0.1:{port}", "--auth", str(creds),
             "--duration", "6", "--synchronised-clocks", "--json", *extra],
            capture_output=True, text=True, timeout=120, env=ENV, cwd=ROOT,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
    finally:
        serve.terminate()
        serve.wait(timeout=30)
    return json.loads(out.stdout)  # type: ignore[no-any-return]


def _fates(profile: str | Path, direction: str = "master_to_slave") -> list[bool]:
    """Whether each of 3000 samples sent at 500 Hz is lost, by the profile's seed-3 draws."""
    link = load_profile(profile).build_link(3, direction)
    return [not link.deliveries(0.002 * i) for i in range(3000)]


@pytest.mark.parametrize("emulate", ["paper-35ms", "bursty-35ms"])
def test_a_probe_measures_an_emulated_link_sample_by_sample(tmp_path: Path, emulate: str) -> None:
    s = _probe_emulated(tmp_path, emulate, "--out", str(tmp_path / "link.toml"))
    assert s["sent"] == 3000 and s["echo"] == "peer" and s["method"] == "synchronised clocks"
    fwd, ret = s["forward"], s["return"]
    want = _fates(emulate)
    true_rate = sum(want) / len(want)
    assert abs(fwd["loss_rate"] - true_rate) < 0.01, (fwd["loss_rate"], true_rate)
    assert fwd["fate_unknown"] == 0 and s["warnings"] == []
    # sample by sample: the echo's seeded forward draws, in the order the pings arrived
    pattern = load_profile(tmp_path / "link.toml").to_dict()["loss"]["pattern"]
    same_fate = sum((c == "1") == w for c, w in zip(pattern, want, strict=True))
    assert same_fate >= 0.99 * 3000, same_fate
    # (the machine's wake-up lag adds to the emulated delay: +1.7 ms with a second copy of the
    # suite beside it; a wrong emulation is off by the delay itself)
    assert abs(fwd["delay_ms"]["mean"] - 35.0) < 4.0 and abs(fwd["delay_ms"]["std"] - 6.1) < 1.0
    assert 19.5 < fwd["delay_ms"]["min"] and fwd["delay_ms"]["p99"] < 52.0  # (max: stalls)
    assert abs(ret["delay_ms"]["mean"] - 35.0) < 4.0
    # the answers' fates: the return direction's draws, one per ping taken, in that order
    back = _fates(emulate, "slave_to_master")[: int(ret["samples"])]
    assert abs(ret["loss_rate"] - sum(back) / len(back)) < 0.01
    if emulate == "bursty-35ms":
        assert fwd["burst_mean"] > 20.0  # bursts, not independent losses (1.7 at 40 %)
        return
    assert fwd["reordered"] > 100  # 20-50 ms of jitter against 2 ms between pings
    # the written profile is what virtual time replays
    replay = load_profile(tmp_path / "link.toml").build_link(0, "master_to_slave")
    records = (tmp_path / "link.csv").read_text().splitlines()[2:]
    for n, line in enumerate(records):
        field = line.split(",")[1]
        d = replay.deliveries(0.002 * n)
        assert d == (() if field == "lost" else (pytest.approx(0.002 * n + float(field) / 1e3),))
    teleop = subprocess.run([*QT, "sim", "teleop", "--channel", str(tmp_path / "link.toml"),
                             "--duration", "4", "--json"], capture_output=True, text=True,
                            timeout=300, cwd=ROOT)  # fmt: skip
    assert teleop.returncode == 0, teleop.stderr
    metrics = json.loads(teleop.stdout)
    assert metrics["channel"] == "link" and abs(metrics["loss_rate"] - fwd["loss_rate"]) < 0.03


def test_an_emulated_outage_cuts_its_own_direction(tmp_path: Path) -> None:
    """The emulated link starts at the first ping: an outage of q only, 1 s to 2 s, cuts the
    forward direction's pings of that second, in one burst, and no answer."""
    cut = tmp_path / "cut.toml"
    cut.write_text('name = "cut"\n[delay]\nmodel = "constant"\nvalue_ms = 5.0\n'
                   '[[outages]]\nstart_s = 1.0\nduration_s = 1.0\n'
                   'direction = "master_to_slave"\n')  # fmt: skip
    s = _probe_emulated(tmp_path, str(cut))
    fwd, ret = s["forward"], s["return"]
    assert fwd["bursts"] == 1 and 480 <= fwd["lost"] <= 520, fwd
    # the constant 5 ms and this machine's timer lateness: a correctness bound (with a second
    # copy of the suite beside it the mean was 6.5 ms; a delay not applied would read ~0.1 ms)
    assert ret["lost"] == 0 and 4.0 < fwd["delay_ms"]["mean"] < 9.0, fwd


def test_the_relay_answers_probes_and_nobody_forges_its_answers(tmp_path: Path) -> None:
    """The relay as the hub, with credentials: `--echo relay` measures the link to it; a
    client with the probe's credentials cannot publish answers (access control)."""
    from channel.security import Role, Security
    from channel.transport import TransportConfig, open_session

    creds = create_credentials(tmp_path)
    port = free_port()
    relay = subprocess.Popen(
        [sys.executable, "-m", "quadteleop", "channel", "--channel", "none", "--listen",
         f"tcp/127.0.0.1:{port}", "--auth", str(creds), "--duration", "60"],
        stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT,
    )  # fmt: skip
    try:
        _wait_for(relay, "relaying with profile")
        cfg = TransportConfig(connect=(f"tcp/127.0.0.1:{port}",),
                              security=Security(Role.PROBE, credentials=creds))  # fmt: skip
        heard: list[bytes] = []
        with open_session(cfg) as forger, open_session(
            TransportConfig(connect=(f"tcp/127.0.0.1:{port}",),
                            security=Security(Role.MONITOR, credentials=creds))
        ) as monitor:  # fmt: skip
            subs = [monitor.declare_subscriber(k, lambda s: heard.append(s.payload.to_bytes()))
                    for k in (cfg.keys.relay_pong, cfg.keys.probe_pong)]  # fmt: skip
            time.sleep(0.5)
            fake = _pong(EchoState(ECHO_RELAY), Ping(1, 0, 0, 0), 1)
            for _ in range(20):
                forger.put(cfg.keys.relay_pong, fake)
                forger.put(cfg.keys.probe_pong, fake)
            time.sleep(0.5)
            for sub in subs:
                sub.undeclare()
        assert heard == []  # dropped by the hub's access control
        out = subprocess.run(
            [*QT, "probe", "--connect", f"tcp/127.0.0.1:{port}", "--auth", str(creds),
             "--echo", "relay", "--duration", "2", "--drain", "0.5", "--json"],
            capture_output=True, text=True, timeout=120, env=ENV, cwd=ROOT,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
    finally:
        relay.terminate()
        relay.wait(timeout=30)
    s = json.loads(out.stdout)
    assert s["echo"] == "relay" and s["sent"] == 1000
    assert s["forward"]["loss_rate"] < 0.01 and s["rtt_ms"]["p50"] < 20.0


def test_a_probe_without_an_echo_says_so(tmp_path: Path) -> None:
    port = free_port()
    hub = subprocess.Popen(
        [*QT, "probe", "--serve", "--listen", f"tcp/127.0.0.1:{port}", "--prefix",
         "quadteleop/elsewhere", "--duration", "30"], stderr=subprocess.PIPE, text=True,
        env=ENV, cwd=ROOT,
    )  # fmt: skip
    try:
        _wait_for(hub, "answering pings")
        out = subprocess.run(
            [*QT, "probe", "--connect", f"tcp/127.0.0.1:{port}", "--duration", "0.5",
             "--drain", "0.3", "--out", str(tmp_path / "x.toml")],
            capture_output=True, text=True, timeout=60, env=ENV, cwd=ROOT,
        )  # fmt: skip
    finally:
        hub.terminate()
        hub.wait(timeout=30)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "no answer came back" in out.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "x.toml").exists()
