"""A session file costs what its count of messages says, whatever the messages hold: the red
team's file (zstd chunks of `{"body":{"a":[{},{},...]}}`, a few KB that expanded to 4 GB of
Python objects) read within a bound by `read_session`, `quadteleop report` and `replay`;
what reading keeps of a message (`sessions.mcap.KEEP`) exact, the rest dropped."""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from link.profiles import load_profile
from sessions.mcap import (
    MAX_STATE_MESSAGES,
    Clock,
    read_session,
    session_channel,
    session_meta,
)
from world.scenario import load_scenario

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

SCN = load_scenario("paper-task")
CLOCK = Clock(10_000_000_000, 0)
HEAD = '{"seq":%d,"epoch":1,"send_s":%.6f,"recv_s":%.6f,'
MIB = 2**20


def _writer(f, chunk_bytes: int = 256 * 1024) -> tuple[Writer, int]:
    w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_bytes)
    w.start(profile="quadteleop", library="test")
    w.add_metadata("quadteleop", session_meta(SCN, "qt", CLOCK, "test"))
    return w, w.register_schema("x", "jsonschema", b"{}")


def empty_dicts_file(path: Path, chunks: int, message_bytes: int) -> int:
    """The red team's construction: /master/status messages whose body is a list of empty
    dicts, `message_bytes` each, in zstd chunks of 30 MiB decompressed (under the reader's
    32 MiB); the number of messages written."""
    with open(path, "wb") as f:
        w, sid = _writer(f, chunk_bytes=30 * MIB)
        ch = w.register_channel("/master/status", "json", sid)
        n = message_bytes // 3
        data = (HEAD % (0, 0.1, 0.1)).encode() + b'"body":{"a":[' + b"{}," * (n - 1) + b"{}]}}"
        count = chunks * (30 * MIB // len(data))
        for i in range(count):
            w.add_message(ch, i, data, i)
        w.finish()
    return count


# Peak resident memory of a command, from a wrapper process whose only child it is, under an
# address-space limit (a regression then fails with MemoryError, not the machine).
PEAK = """
import resource, subprocess, sys
resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))
out = subprocess.run(sys.argv[1:], capture_output=True, text=True, timeout=300)
peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(out.returncode, peak_kb, out.stderr.replace(chr(10), "|"), sep="\\t")
"""


def _peak(argv: list[str]) -> tuple[int, float, str]:
    out = subprocess.run(
        [sys.executable, "-c", PEAK, sys.executable, "-m", "quadteleop", *argv],
        capture_output=True,
        text=True,
        timeout=360,
        check=True,
    )
    rc, peak_kb, err = out.stdout.rstrip("\n").split("\t", 2)
    return int(rc), int(peak_kb) / 1024, err


def test_the_red_teams_file_is_refused_in_one_line_within_the_bound(tmp_path: Path) -> None:
    """A file of a few KB, two 30 MiB chunks of 1 MB messages of `{}` (four such chunks, 17 KB,
    took `report` and `replay` to 2.8 GB and a MemoryError under a 3 GB limit before): a
    message longer than its kind may be is skipped unparsed, and each command says in one
    line that the file holds nothing it reads."""
    path = tmp_path / "bomb.mcap"
    empty_dicts_file(path, chunks=2, message_bytes=1_000_000)
    assert path.stat().st_size < 20_000
    for cmd, says in (("report", "no vehicle states"), ("replay", "no hand targets")):
        rc, peak_mb, err = _peak([cmd, str(path), "--out", str(tmp_path / "out")])
        assert rc == 2 and err.count("|") == 1 and "Traceback" not in err, err
        assert err.startswith(f"quadteleop: error: bomb.mcap: {says}"), err
        assert peak_mb < 400, (cmd, peak_mb)


def test_messages_of_empty_dicts_within_their_bound_are_parsed_one_at_a_time(
    tmp_path: Path,
) -> None:
    """64 KB messages of `{}`, the most a JSON message may hold: each is parsed (some 1.4 MB
    of dicts), its flag kept and the rest dropped, so reading a 30 MiB chunk of them peaks
    at the chunk and one message, not at the 640 MB their dicts would take together."""
    path = tmp_path / "dicts.mcap"
    n = empty_dicts_file(path, chunks=1, message_bytes=64_000)
    tracemalloc.start()
    try:
        log = read_session(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(log.stream("master/status")) == n and n > 450 and log.skipped == 0
    assert peak < 3 * 30 * MIB, peak / MIB  # the chunk, compressed and not, and one message


def test_reading_keeps_exactly_what_its_readers_use_and_drops_the_rest(tmp_path: Path) -> None:
    """Every kept field read back exactly; a message's other fields (here a 40 KB list)
    cost nothing; a message over its kind's length, a JSON nested 10,000 deep and a state
    missing a field are skipped and counted; the channel is the relay's first profile by
    receipt, not by place in the file."""
    path = tmp_path / "fields.mcap"
    junk = [{}] * 13_000
    body = {"t_s": 1.25, "q_m": [0.1, -0.2, 0.3], "hand_m": [0.0, 0.05, 0.0],
            "force_N": [0.5, 0.0, -1.5], "ybar_m": [0.01, 0.0, 0.0], "energy_J": 0.3,
            "feedback": "fresh", "junk": junk}  # fmt: skip
    vehicle = {"p": [-1.5, 0.25, -1.0], "v": [0.1, 0.0, 0.0], "vp": [-1.4, 0.25, -1.0],
               "mass_kg": 0.75, "q_wxyz": [1.0, 0, 0, 0], "junk": [{}] * 100}  # fmt: skip
    profile = load_profile("paper-35ms").to_dict()
    with open(path, "wb") as f:
        w, sid = _writer(f)
        ch = {t: w.register_channel(f"/{t}", "json", sid)
              for t in ("master/state", "slave/state", "master/q", "channel/stats")}  # fmt: skip

        def put(topic: str, seq: int, t: float, fields: dict) -> None:
            row = {"seq": seq, "epoch": 1, "send_s": t, "recv_s": t + 0.001, **fields}
            w.add_message(ch[topic], 0, json.dumps(row).encode(), 0)

        put("master/state", 0, 0.5, {"body": body})
        put("master/state", 1, 0.6, {"body": {**body, "energy_J": None}})  # skipped
        put("slave/state", 0, 0.5, vehicle)
        put("slave/state", 1, 0.6, {**vehicle, "junk": [0.0] * 1000})  # over 2 KiB: skipped
        put("master/q", 0, 0.5, {"x": 0.01, "y": -0.02, "z": 1e-300})
        put("master/q", 1, 0.6, {"x": 0.01, "y": "0", "z": 0.0})  # skipped
        w.add_message(ch["master/q"], 0, b"[" * 10_000 + b"]" * 10_000, 0)  # skipped
        put("channel/stats", 0, 2.0, {"body": {"profile": {"name": "later"}, "seed": 1}})
        put("channel/stats", 1, 1.0, {"body": {"profile": None, "seed": 2}})
        put("channel/stats", 2, 1.5, {"body": {"profile": profile, "seed": 7}})
        w.finish()
    log = read_session(path)
    assert log.skipped == 4
    ms = log.stream("master/state")
    assert len(ms) == 1 and ms.column("t_s").tolist() == [1.25]
    for key in ("q_m", "hand_m", "force_N", "ybar_m"):
        assert ms.vectors(key).tolist() == [body[key]]
    assert ms.column("energy_J").tolist() == [0.3] and set(ms.fields) == {
        "t_s", "q_m", "hand_m", "force_N", "ybar_m", "energy_J"}  # fmt: skip
    vs = log.stream("slave/state")
    assert [vs.vectors(k).tolist() for k in ("p", "v", "vp")] == [
        [vehicle["p"]], [vehicle["v"]], [vehicle["vp"]]]  # fmt: skip
    assert vs.column("mass_kg").tolist() == [0.75]
    q = log.stream("master/q")
    assert q.vectors("xyz").tolist() == [[0.01, -0.02, 1e-300]] and q.seq.tolist() == [0]
    assert q.recv_s.tolist() == [0.501] and q.send_s.tolist() == [0.5]
    stats = log.stream("channel/stats")
    assert stats.recv_s == pytest.approx([1.001, 1.501, 2.001])  # in the order of receipt
    assert stats.seq.tolist() == [1, 2, 0]
    assert log.channel_start == (profile, 7)
    assert session_channel(log)[:2] == (load_profile("paper-35ms"), 7)


def test_a_state_topic_over_its_bound_is_refused_in_one_line(tmp_path: Path) -> None:
    """More vehicle states than MAX_STATE_MESSAGES (an hour at the recorder's 240 Hz): the
    file is refused, naming it and the topic, in a file of a few KB."""
    path = tmp_path / "states.mcap"
    row = HEAD + '"p":[0,0,0],"v":[0,0,0],"vp":[0,0,0],"mass_kg":0.8}'
    with open(path, "wb") as f:
        w, sid = _writer(f, chunk_bytes=8 * MIB)
        ch = w.register_channel("/slave/state", "json", sid)
        for i in range(MAX_STATE_MESSAGES + 1):
            w.add_message(ch, 0, (row % (i, 0.0, 0.0)).encode(), 0)
        w.finish()
    with pytest.raises(ValueError) as e:
        read_session(path)
    assert str(e.value) == f"states.mcap: more than {MAX_STATE_MESSAGES} messages on /slave/state"
