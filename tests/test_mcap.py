"""Sessions in MCAP (sessions/mcap.py): written by the recorder, read back by the `mcap`
package's own reader, the operator taken back out, the latency breakdown recovered from
streams of known stage latencies, hostile files refused in one line, and a real recorder on
an authenticated zenoh setup counting what it refuses."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from channel.control import MasterState, to_json
from channel.keys import Keys
from channel.security import Role, create_credentials
from channel.transport import wait_for_subscribers
from channel.wire import (
    Kind,
    Rejects,
    VehicleState,
    decode,
    encode_echo,
    encode_json,
    encode_vec3,
    encode_vehicle_state,
)
from core.modes import Feedback
from sessions.mcap import (
    Clock,
    SessionLog,
    SessionRecorder,
    SessionWriter,
    latency_breakdown,
    read_session,
    rest_onsets,
    session_meta,
    session_operator,
)
from tests.test_security import PREFIX, Net, free_port
from world.scenario import load_scenario

QT = [sys.executable, "-m", "quadteleop"]
SCN = load_scenario("paper-task")
T0_NS = 10_000_000_000  # the synthetic sessions' origin on the monotonic clock
HOVER = VehicleState(
    (0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.8, 7.85, 0, 0.0
)


def _ns(t_s: float) -> int:
    return T0_NS + round(t_s * 1e9)


class Session:
    """A synthetic session written through `SessionWriter` exactly as the recorder does:
    encoded on the wire, decoded, written with its receipt time."""

    def __init__(self) -> None:
        self.buf = io.BytesIO()
        self.clock = Clock(T0_NS, 1_700_000_000_000_000_000)
        self.w = SessionWriter(self.buf, self.clock, session_meta(SCN, PREFIX, self.clock, "t"))
        self.seq: dict[str, int] = {}

    def put(self, topic: str, payload_of_seq, send_s: float, recv_s: float) -> None:
        seq = self.seq.get(topic, 0)
        self.seq[topic] = seq + 1
        msg = decode(payload_of_seq(seq, _ns(send_s)), Rejects())
        assert msg is not None
        self.w.write(topic, msg, _ns(recv_s))

    def vec(self, topic: str, kind: Kind, v, send_s: float, recv_s: float) -> None:
        self.put(topic, lambda s, t: encode_vec3(kind, s, t, v), send_s, recv_s)

    def save(self, path: Path) -> Path:
        self.w.finish()
        path.write_bytes(self.buf.getvalue())
        return path


def test_every_kind_reads_back_exactly_through_the_mcap_reader(tmp_path: Path) -> None:
    s = Session()
    s.vec("master/q", Kind.MASTER_Q, (0.01, -0.02, 0.03), 0.5, 0.5004)
    s.vec("relay/q", Kind.MASTER_Q, (0.01, -0.02, 0.03), 0.5, 0.5351)
    s.vec("master/hand", Kind.HAND_TARGET, (0.0, 0.05, 0.0), 0.25, 0.2502)
    s.put("slave/state", lambda q, t: encode_vehicle_state(q, t, HOVER), 0.6, 0.6003)
    s.put("slave/echo", lambda q, t: encode_echo(q, t, 7, _ns(0.5)), 0.61, 0.6102)
    state = MasterState(
        1.25, (0.1, 0.0, 0.0), (0.1, 0.0, 0.0), (0.5, 0, 0), (0, 0, 0), (0, 0, 0), 0.3,
        Feedback.FRESH,
    )  # fmt: skip
    s.put("master/state", lambda q, t: encode_json(q, t, to_json(state)), 0.7, 0.7001)
    path = s.save(tmp_path / "s.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {
            "/master/q", "/relay/q", "/master/hand", "/slave/state", "/slave/echo",
            "/master/state",
        }  # fmt: skip
        for ch in topics.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
        got = {c.topic: (m, json.loads(m.data)) for _, c, m in reader.iter_messages()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert json.loads(meta["quadteleop"]["scenario"])["name"] == "paper-task"
    m, rec = got["/relay/q"]
    assert (rec["x"], rec["y"], rec["z"]) == (0.01, -0.02, 0.03)
    assert rec["send_s"] == pytest.approx(0.5, abs=1e-9)
    assert rec["recv_s"] == pytest.approx(0.5351, abs=1e-9)
    assert m.log_time == s.clock.wall_ns + round(0.5351e9)  # receipt on the wall clock
    assert m.publish_time == s.clock.wall_ns + round(0.5e9)  # the sender's stamp
    assert got["/slave/state"][1]["vp"] == [0.0, 0.0, -1.0]
    assert got["/slave/echo"][1]["echo_seq"] == 7
    assert got["/slave/echo"][1]["echo_send_s"] == pytest.approx(0.5, abs=1e-9)
    assert got["/master/state"][1]["body"]["energy_J"] == 0.3

    log = read_session(path)
    assert log.scenario == SCN
    assert log.stream("relay/q").recv_s - log.stream("relay/q").send_s == pytest.approx(0.0351)
    assert log.stream("master/state").column("t_s")[0] == 1.25


def test_the_operator_is_the_newest_target_at_each_hand_tick(tmp_path: Path) -> None:
    """As the master would have written it: at each hand tick (250 Hz) the newest target
    received; from the first tick holding one, at 0 s; a row per change."""
    s = Session()
    rng = np.random.default_rng(3)
    recv = np.cumsum(rng.uniform(0.010, 0.025, 60)) + 0.3  # a jittery ~60 Hz browser
    targets = [(0.001 * i, -0.0005 * i, 0.0) for i in range(60)]
    for t, v in zip(recv, targets, strict=True):
        s.vec("master/hand", Kind.HAND_TARGET, v, t - 0.002, t)
    rows = session_operator(read_session(s.save(tmp_path / "s.mcap")))
    hz = SCN.rates.operator_hz
    t0 = math.ceil(recv[0] * hz) / hz
    expect, last = [], None
    for k in range(math.ceil((recv[-1] - t0) * hz) + 1):  # through the last one's tick
        newest = targets[int(np.searchsorted(recv, t0 + k / hz, side="right")) - 1]
        if newest != last:
            expect.append((k / hz, newest))
            last = newest
    assert rows == expect
    assert rows[0] == (0.0, targets[0]) and len(rows) == 60


def test_a_browser_hand_that_falls_silent_is_let_go_as_the_master_does(tmp_path: Path) -> None:
    """5 cm held, then 4 s without a message: the master releases the hand after 1 s."""
    s = Session()
    for t in np.arange(0.0, 1.0, 1 / 60):
        s.vec("master/hand", Kind.HAND_TARGET, (0.05, 0.0, 0.0), t, t)
    s.vec("master/hand", Kind.HAND_TARGET, (0.01, 0.0, 0.0), 5.0, 5.0)
    rows = session_operator(read_session(s.save(tmp_path / "s.mcap")))
    assert [v for _, v in rows] == [(0.05, 0.0, 0.0), (0.0, 0.0, 0.0), (0.01, 0.0, 0.0)]
    assert rows[1][0] == pytest.approx(59 / 60 + 1.0, abs=0.005)  # the last + HAND_TIMEOUT_S
    assert rows[2][0] == pytest.approx(5.0, abs=0.005)


def test_a_session_the_master_replayed_gives_the_targets_it_used(tmp_path: Path) -> None:
    """The browser kept sending its (resting) hand while the master replayed a recording:
    the operator is the master's held target, from its states, not the browser's."""
    s = Session()
    for k in range(120):
        t = k / 60
        s.vec("master/hand", Kind.HAND_TARGET, (0.0, 0.0, 0.0), t, t + 0.001)
        held = (0.02 if k >= 30 else 0.0, 0.0, 0.0)
        ms = MasterState(t, (0, 0, 0), held, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.1,
                         Feedback.FRESH)  # fmt: skip
        s.put("master/state", lambda q, tn, ms=ms: encode_json(q, tn, to_json(ms)), t, t)
    status = {"tag": "master_status", "replay_done": False}
    s.put("master/status", lambda q, tn: encode_json(q, tn, status), 0.4, 0.4)
    rows = session_operator(read_session(s.save(tmp_path / "s.mcap")))
    assert rows[0] == (0.0, (0.0, 0.0, 0.0))
    assert rows[1][1] == (0.02, 0.0, 0.0) and rows[1][0] == pytest.approx(0.5, abs=0.005)
    assert len(rows) == 2


@pytest.mark.slow
def test_a_sessions_channel_is_the_relays_or_the_replay_says_why_not(tmp_path: Path) -> None:
    """The relay's first statistics with a profile name the channel to replay; a profile that
    does not validate (or none at all) is replayed without impairment, and `replay` says so
    on stderr, unless --channel chooses one."""
    from link.profiles import load_profile
    from sessions.mcap import session_channel

    def session(stats: list[dict], name: str) -> Path:
        s = Session()
        for k in range(60):
            s.vec("master/hand", Kind.HAND_TARGET, (0.0, 0.01, 0.0), k / 60, k / 60 + 0.001)
        for i, body in enumerate(stats):
            s.put("channel/stats", lambda q, tn, b=body: encode_json(q, tn, b), 0.5 * i, 0.5 * i)
        return s.save(tmp_path / name)

    good = load_profile("paper-35ms").to_dict()
    bad = {**good, "delay": {"model": "gamma"}}
    ok = session([{"tag": "channel_stats", "profile": None, "seed": 1},
                  {"tag": "channel_stats", "profile": good, "seed": 7}], "ok.mcap")  # fmt: skip
    got = session_channel(read_session(ok))
    assert got.profile == load_profile("paper-35ms") and got.seed == 7 and not got.unknown
    refused = session([{"tag": "channel_stats", "profile": bad, "seed": 7}], "bad.mcap")
    got = session_channel(read_session(refused))
    assert got.profile is None and got.seed == 0 and "delay.model" in got.unknown
    silent = session([], "silent.mcap")
    assert session_channel(read_session(silent)).unknown == "no channel statistics recorded"
    for path, says in ((refused, "delay.model must be one of"), (silent, "no channel stat")):
        out = subprocess.run([*QT, "replay", str(path), "--json"], capture_output=True,
                             text=True, timeout=60)  # fmt: skip
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["channel"] == "none"
        line = f"{path.name}: the channel it ran is not known ("
        assert line in out.stderr and says in out.stderr and "--channel PROFILE" in out.stderr
        chosen = subprocess.run([*QT, "replay", str(path), "--channel", "paper-35ms", "--json"],
                                capture_output=True, text=True, timeout=60)  # fmt: skip
        assert chosen.returncode == 0 and "not known" not in chosen.stderr, chosen.stderr
        assert json.loads(chosen.stdout)["channel"] == "paper-35ms"


def test_a_sessions_operator_keeps_the_rows_rules_of_a_recording(tmp_path: Path) -> None:
    """The hand targets taken out of a session obey the rules of a CSV recording's rows."""
    from sessions.operator_csv import MAX_HAND_M
    from sessions.recording import read_recording

    s = Session()
    for k in range(30):
        far = 2.0 * MAX_HAND_M if k >= 20 else 0.0  # a master-role client's wild target
        s.vec("master/hand", Kind.HAND_TARGET, (far, 0.0, 0.0), k / 60, k / 60 + 0.001)
    path = s.save(tmp_path / "far.mcap")
    with pytest.raises(ValueError, match=r"^far.mcap: the operator at 0\.3\d\d s: hand target b"):
        read_recording(path)


def test_a_session_recorded_mid_flight_says_its_replay_differs(tmp_path: Path) -> None:
    """`record` joined a flight under way: the operator replays from the scenario's start at
    rest, so `replay` says the flight differs; a session from the start says nothing."""
    from sessions.recording import read_recording

    def session(first: VehicleState, name: str) -> Path:
        s = Session()
        for k in range(30):
            s.vec("master/hand", Kind.HAND_TARGET, (0.0, 0.01, 0.0), k / 60, k / 60 + 0.001)
        s.put("slave/state", lambda q, tn: encode_vehicle_state(q, tn, first), 0.0, 0.001)
        return s.save(tmp_path / name)

    at_start = dataclasses.replace(HOVER, p_world_m=SCN.start, vp_world_m=SCN.start)
    assert read_recording(session(at_start, "start.mcap")).notes == ()
    late = session(HOVER, "late.mcap")  # 1.5 m from the start
    (note,) = read_recording(late).notes
    assert note.startswith("the session starts mid-flight (the vehicle 1.50 m from the")
    out = subprocess.run([*QT, "replay", str(late), "--json"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert out.returncode == 0 and f"late.mcap: {note}" in out.stderr, out.stderr


def _chain_session(stages: dict[str, float], onsets: list[float], path: Path) -> SessionLog:
    """Streams at their real rates (q, y at 500 Hz, the states at 60 Hz) in which each motion
    of the hand (a step at each onset) reaches every stage after the given latency."""
    s = Session()
    d_q, d_y = stages["q to slave"], stages["y to master"]
    t_end = onsets[-1] + 1.5

    def after(t: float, t_move: list[float]) -> float:
        return 0.01 * sum(t >= tm for tm in t_move)  # 10 mm per motion, held

    t_q = [t + stages["hand to q"] for t in onsets]
    t_y = [t + stages["hand to q"] + d_q + stages["slave to y"] for t in onsets]
    t_f = [t + stages["y to master"] + stages["y to force"] for t in t_y]
    t_v = [t + stages["hand to q"] + d_q + 0.012 for t in onsets]
    for k in range(int(t_end * 60)):
        t = k / 60
        s.vec("master/hand", Kind.HAND_TARGET, (after(t, onsets), 0, 0), t, t + 0.0005)
    for k in range(int(t_end * 500)):
        t = k / 500
        s.vec("master/q", Kind.MASTER_Q, (after(t, t_q), 0, 0), t, t + 0.0003)
        s.vec("relay/q", Kind.MASTER_Q, (after(t, t_q), 0, 0), t, t + d_q)
        s.vec("slave/y", Kind.SLAVE_Y, (after(t, t_y), 0, 0), t, t + 0.0003)
        s.vec("relay/y", Kind.SLAVE_Y, (after(t, t_y), 0, 0), t, t + d_y)
    for k in range(int(t_end * 60)):
        t = k / 60 + 0.001
        x = after(t, t_v)
        vs = VehicleState((x, 0, -1), (0, 0, 0), (1, 0, 0, 0), (x, 0, -1), 0.8, 7.85, 0, 0.0)
        s.put("slave/state", lambda q, tn, vs=vs: encode_vehicle_state(q, tn, vs), t, t + 1e-4)
        yb = after(t, t_f)
        ms = MasterState(t, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (yb, 0, 0), 0.1,
                         Feedback.FRESH)  # fmt: skip
        s.put("master/state", lambda q, tn, ms=ms: encode_json(q, tn, to_json(ms)), t, t)
    return read_session(s.save(path))


def test_the_breakdown_recovers_each_stage_of_every_motion(tmp_path: Path) -> None:
    stages = {"hand to q": 0.006, "q to slave": 0.035, "slave to y": 0.020,
              "y to master": 0.030, "y to force": 0.024}  # fmt: skip
    onsets = [1.0, 2.5, 4.0]
    rows = latency_breakdown(_chain_session(stages, onsets, tmp_path / "chain.mcap"))
    assert [r["t_hand_s"] for r in rows] == pytest.approx(
        [math.ceil(t * 60) / 60 for t in onsets], abs=1e-6
    )  # the first hand message after each step
    for r in rows:
        hand_late = r["t_hand_s"] - onsets[rows.index(r)]  # the hand's 60 Hz sampling
        # each stage within its stream's period: 2 ms (q, y at 500 Hz), 16.7 ms (the states)
        assert r["hand to q"] == pytest.approx(stages["hand to q"] - hand_late, abs=0.0021)
        assert r["q to slave"] == pytest.approx(stages["q to slave"], abs=0.0021)
        assert r["slave to y"] == pytest.approx(stages["slave to y"], abs=0.0041)
        assert r["y to master"] == pytest.approx(stages["y to master"], abs=0.0021)
        assert r["y to force"] == pytest.approx(stages["y to force"], abs=0.0170)
        assert r["hand to vehicle"] == pytest.approx(
            stages["hand to q"] - hand_late + stages["q to slave"] + 0.012, abs=0.0170
        )


def test_a_motion_starts_only_after_a_rest() -> None:
    t = np.arange(0, 3, 0.01)
    v = np.zeros((len(t), 3))
    v[t >= 1.0, 0] = 0.01  # a step after 1 s at rest: a motion
    v[t >= 1.1, 0] = 0.02  # 0.1 s later: the same motion going on
    v[t >= 2.0, 0] = 0.03  # after 0.9 s at rest: a second one
    assert rest_onsets(t, v, 0.0) == pytest.approx([1.0, 2.0])


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"", "not a readable MCAP file"),
        (b"\x89MCAP0\r\n" + b"\x00" * 40, "not a readable MCAP file"),
        (b"# quadteleop operator recording\n", "an operator recording"),  # (replay: CSV)
    ],
)
def test_a_bad_file_is_one_line_naming_it(tmp_path: Path, content: bytes, says: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=f"^bad.mcap: {says}") as e:
        read_session(path)
    assert "\n" not in str(e.value)
    for cmd in (["report", str(path)], ["replay", str(path)]):
        out = subprocess.run([*QT, *cmd], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and "bad.mcap" in lines[0] and "Traceback" not in out.stderr


def test_a_killed_recorders_file_gives_what_it_holds(tmp_path: Path) -> None:
    """A recorder killed (kill -9, a full disk) leaves a file without its end: what its
    complete chunks hold is read, and the log says where it stopped; a damaged chunk is
    skipped, the others read."""
    from sessions.mcap import CHUNK_BYTES

    s = Session()
    n = 12_000  # several 256 KiB chunks
    for i in range(n):
        s.vec("master/q", Kind.MASTER_Q, (0.0, 0.0, 1e-6 * i), i * 0.002, i * 0.002)
    good = s.save(tmp_path / "good.mcap").read_bytes()
    assert len(good) > 3 * 40_000 and CHUNK_BYTES == 256 * 1024
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good[: len(good) * 2 // 3])
    log = read_session(cut)
    got = len(log.stream("master/q"))
    assert 0 < got < n and log.damage and "truncated" in log.damage[0]
    assert list(log.stream("master/q").seq) == list(range(got))  # a prefix, in order
    flipped = bytearray(good)
    second = good.index(b"\x28\xb5\x2f\xfd", good.index(b"\x28\xb5\x2f\xfd") + 4)
    for k in range(second + 1000, second + 1008):
        flipped[k] ^= 0xFF  # inside the second chunk's zstd frame
    (tmp_path / "flip.mcap").write_bytes(bytes(flipped))
    log = read_session(tmp_path / "flip.mcap")
    assert 0 < len(log.stream("master/q")) < n and "damaged chunk" in log.damage[0]


def test_a_truncated_or_foreign_recording_is_refused_in_one_line(tmp_path: Path) -> None:
    s = Session()
    s.vec("master/hand", Kind.HAND_TARGET, (0.0, 0.0, 0.0), 0.1, 0.1)
    good = s.save(tmp_path / "good.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good[:20])  # the magic and a broken first record: nothing to read
    with pytest.raises(ValueError, match="^cut.mcap: not a readable MCAP file") as e:
        read_session(cut)
    assert "\n" not in str(e.value)
    cut.write_bytes(good[:100])  # its header and the start of a record: cut off, not foreign
    with pytest.raises(ValueError, match="^cut.mcap: cut off before its metadata"):
        read_session(cut)
    # an MCAP file of someone else's: no quadteleop metadata
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(ValueError, match="^other.mcap: not a quadteleop session"):
        read_session(other)
    # the metadata's scenario is untrusted: a bad one is named
    buf = io.BytesIO()
    clock = Clock(T0_NS, 0)
    meta = session_meta(SCN, PREFIX, clock, "t")
    meta["scenario"] = json.dumps({"name": "x", "rates": {"operator_hz": -1}})
    SessionWriter(buf, clock, meta).finish()
    (tmp_path / "scn.mcap").write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="^scn.mcap: metadata scenario") as e:
        read_session(tmp_path / "scn.mcap")
    assert "\n" not in str(e.value)


def test_malformed_messages_in_a_file_are_skipped_and_counted(tmp_path: Path) -> None:
    from mcap.writer import Writer

    clock = Clock(T0_NS, 0)
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("quadteleop", session_meta(SCN, PREFIX, clock, "t"))
        sid = w.register_schema("x", "jsonschema", b"{}")
        hand = w.register_channel("/master/hand", "json", sid)
        odd = w.register_channel("/not/ours", "json", sid)
        good = {"seq": 0, "epoch": 1, "send_s": 0.1, "recv_s": 0.1, "x": 0.0, "y": 0.0, "z": 0.0}
        for data in (b"not json", b'{"seq": "0"}', json.dumps({**good, "x": "1"}).encode()):
            w.add_message(hand, 0, data, 0)
        w.add_message(odd, 0, json.dumps(good).encode(), 0)
        w.add_message(hand, 1, json.dumps(good).encode(), 1)
        w.finish()
    log = read_session(path)
    assert log.skipped == 4 and len(log.stream("master/hand")) == 1


@pytest.fixture
def creds(tmp_path: Path) -> Path:
    return create_credentials(tmp_path / "auth")


def test_the_recorder_on_an_authenticated_setup_writes_what_it_hears(
    tmp_path: Path, creds: Path
) -> None:
    """A monitor-role recorder: every valid message written with its stamps; a forged payload,
    a message of the wrong kind for its key and keys the setup does not use are counted."""
    net = Net()
    try:
        hub = net.hub(Role.RELAY, credentials=creds)
        master = net.client(Role.MASTER, credentials=creds)
        monitor = net.client(Role.MONITOR, credentials=creds)
        keys = Keys(PREFIX)
        rec = SessionRecorder(monitor, keys, tmp_path / "s.mcap", SCN)
        pub = master.declare_publisher(keys.master_q)
        assert wait_for_subscribers(pub, 30.0)  # the recorder's subscription reached the hub
        sent = []
        for i in range(50):
            t_ns = time.monotonic_ns()
            sent.append(t_ns)
            pub.put(encode_vec3(Kind.MASTER_Q, i, t_ns, (0.001 * i, 0.0, 0.0), epoch=9))
            time.sleep(0.002)
        pub.put(b"QT\x02\x01" + b"\xff" * 10)  # a forged, truncated q
        pub.put(encode_json(0, time.monotonic_ns(), {"a": 1}))  # JSON on the q key
        hub.put(f"{PREFIX}/not/a/key", b"x")
        hub.put(f"{PREFIX}/probe/ping", b"x")
        deadline = time.monotonic() + 5.0
        while rec.counts.heard < 54 and time.monotonic() < deadline:
            time.sleep(0.05)
        before = dataclasses.replace(rec.counts)
        t_flood = time.monotonic()
        for i in range(20_000):  # a flood of well-formed q: over its key's rate
            pub.put(encode_vec3(Kind.MASTER_Q, 100 + i, time.monotonic_ns(), (0, 0, 0), epoch=9))
        deadline = time.monotonic() + 5.0
        while rec.counts.heard < 54 + 20_000 * 0.5 and time.monotonic() < deadline:
            time.sleep(0.05)
        # DROP: what the links could not take is gone; wait until the rest has arrived
        heard, deadline = -1, time.monotonic() + 10.0
        while rec.counts.heard != heard and time.monotonic() < deadline:
            heard = rec.counts.heard
            time.sleep(0.3)
        counts = rec.close()
        flood_s = time.monotonic() - t_flood  # (delivered over this long at most)
        with pytest.raises(FileExistsError):
            SessionRecorder(monitor, keys, tmp_path / "s.mcap", SCN)  # never overwritten
    finally:
        net.close()
    assert (before.heard, before.written, before.rejected, before.unknown_key) == (54, 50, 2, 2)
    # the flood: at most the key's 4 kHz (and its burst) written, the rest counted
    flood_written = counts.written - before.written
    assert counts.over_rate > 0 and flood_written <= 4000 * flood_s + 400 + 50, counts
    assert counts.written + counts.over_rate + counts.rejected == counts.heard - 2
    q = read_session(tmp_path / "s.mcap").stream("master/q")
    assert list(q.seq[:50]) == list(range(50)) and len(q) == 50 + flood_written
    assert q.vectors("xyz")[:50, 0] == pytest.approx([0.001 * i for i in range(50)])
    lat = q.recv_s[:50] - q.send_s[:50]
    assert np.all(lat > 0) and np.median(lat) < 0.05  # loopback, through the hub


@pytest.mark.realtime
def test_record_joins_a_running_setup_and_says_what_it_wrote(tmp_path: Path, creds: Path) -> None:
    """`quadteleop record` as a user runs it: a monitor-role process on the setup's hub,
    recording until --duration, then one line of what the file holds."""
    net = Net()
    try:
        net.hub(Role.RELAY, credentials=creds)
        master = net.client(Role.MASTER, credentials=creds)
        path = tmp_path / "joined.mcap"
        argv = ["record", str(path), "--connect", net.endpoint, "--auth", str(creds),
                "--prefix", PREFIX, "--duration", "4"]  # fmt: skip
        proc = subprocess.Popen([*QT, *argv], stderr=subprocess.PIPE, text=True)
        pub = master.declare_publisher(Keys(PREFIX).master_q)
        deadline = time.monotonic() + 60.0
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # the recorder's file: its session is up
        time.sleep(0.5)  # its subscription reaches the hub
        for i in range(200):
            pub.put(encode_vec3(Kind.MASTER_Q, i, time.monotonic_ns(), (0.0, 0.0, 1e-3 * i)))
            time.sleep(0.002)
        _, err = proc.communicate(timeout=60)
    finally:
        net.close()
    assert proc.returncode == 0, err
    q = read_session(path).stream("master/q")
    assert list(q.seq) == list(range(200)), err
    assert f"recorded {len(q)} messages into {path}" in err.strip().splitlines()[-1], err


@pytest.mark.slow
def test_recording_options_that_would_overwrite_or_cannot_write_are_one_line(
    tmp_path: Path,
) -> None:
    """Before anything starts: a recording is never overwritten, its folder must exist."""
    (tmp_path / "old.mcap").write_bytes(b"x")
    cases = [
        (["record", str(tmp_path / "old.mcap")], "already exists"),
        (["record", str(tmp_path / "no" / "s.mcap")], "no directory"),
        (["run", "--record-mcap", str(tmp_path / "old.mcap")], "already exists"),
        (["record", str(tmp_path / "s.mcap"), "--duration", "1e300"], "must be <="),
        # no hub there (or one that authenticates, without --auth): says what to check
        (
            ["record", str(tmp_path / "s.mcap"), "--connect", f"tcp/127.0.0.1:{free_port()}"],
            "A hub that authenticates, as run's does, needs --auth",
        ),
    ]
    for argv, says in cases:
        out = subprocess.run([*QT, *argv], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (argv, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], (argv, out.stderr)
    assert (tmp_path / "old.mcap").read_bytes() == b"x"
