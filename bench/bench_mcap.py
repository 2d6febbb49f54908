#!/usr/bin/env python3
"""Benchmark MCAP writer libraries for a Python teleop session recorder.

Compares two ways of writing MCAP from Python:

* ``mcap``          -- PyPI ``mcap``: pure-Python ``mcap.writer.Writer``
                       (compression via the ``lz4`` / ``zstandard`` wheels).
* ``foxglove-sdk``  -- PyPI ``foxglove-sdk`` (``import foxglove``): Rust core,
                       ``foxglove.open_mcap`` sink + ``foxglove.Channel``.

Workload (one "session", per simulated second, all payloads JSON):

* 500 Hz each on ``master/q``, ``relay/q``, ``slave/y``, ``relay/y``
  ({"seq", "epoch", "send_s", "recv_s", "v": [x, y, z]}, ~120 B)
* 60 Hz ``master/state`` (8 vector fields), 60 Hz ``slave/state``
  (6 vector fields + scalars), 60 Hz ``master/hand``
* 2 Hz each ``status/master``, ``status/slave``, ``status/relay`` (~1 KB)

= 2186 msg/s; the default session is 20 simulated seconds (43 720 messages).
Timestamps are synthetic nanoseconds, so the writers run flat out and the
timing is the pure cost of recording.

What is measured, per variant (library x chunk compression):

1. write   -- time from open to close (schemas, channels, one metadata
              record, every message, finish) / messages, as wall time
              (-> msg/s), process CPU (all threads, so foxglove's Rust zstd
              workers are included) and CPU of the calling thread.  Median and
              p90 over ``--reps`` repetitions (variants interleaved in rotating
              order, after ``--warmup`` untimed rounds).  On a shared machine
              the CPU columns are the stable ones; wall time includes being
              descheduled by other processes.
2. size    -- final file size (bytes and bytes/message).
3. read    -- time to iterate every message with
              ``mcap.reader.make_reader(f).iter_messages()`` (the pure-Python
              reader, also for the foxglove-written files).  The message count
              is checked on every repetition; once per variant every topic's
              (log_time, data) sequence, the metadata record, the statistics
              record and (mcap only) publish_time/sequence are compared with
              what was written.
4. latency -- ``--latency-reps`` instrumented passes timing every write call
              (wall and calling-thread CPU: p50/p99/p99.9/max, calls > 1 ms,
              close()).  Shows stalls, e.g. a 1 MiB chunk being finished and
              compressed inside the call that filled it.
5. thread  -- ``--thread-seconds`` > 0: the writer runs in a thread, paced in
              real time (1 ms ticks), next to a pure-Python busy loop in the
              main thread.  Reports the writer thread's CPU and elapsed time
              inside write calls per message (~ its GIL share), the main
              loop's speed relative to a no-writer baseline, and its longest
              stall.  'null' is the same pacing loop with a no-op writer.

Payload serialisation (``json.dumps(...).encode()``) is the same for both
libraries, so it is done once up front and timed separately (reported as
"json.dumps us/msg"); both writers are handed the same ``bytes``.

Run (inside a venv with ``pip install mcap foxglove-sdk``)::

    python bench_mcap.py                       # 9 reps, 20 s session, all variants
    python bench_mcap.py --reps 7 --json results.json
    python bench_mcap.py --variants mcap-zstd,fox-zstd --thread-seconds 0
    python bench_mcap.py --thread-only --thread-reps 5   # just the threading test

Variants: mcap-none, mcap-lz4, mcap-zstd (Writer defaults otherwise: 1 MiB
chunks, all indexes, CRCs); fox-none, fox-lz4, fox-zstd (open_mcap defaults:
1 MiB chunks, zstd with compression_threads=None -> one worker per physical
core); fox-zstd-st (zstd, compression_threads=0: compress in the logging
thread); fox-zstd-base (as fox-zstd but calling the private
``Channel.base.log`` to show the Python wrapper's cost).  Also available, not
run by default: fox-zstd-256k, fox-lz4-256k (256 KiB chunks); mcap-zstd-256k, the session
recorder's own configuration, runs by default.

No dependency beyond the two libraries under test (and the standard library).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import random
import sys
import threading
import time
from importlib import metadata as importlib_metadata

try:
    import mcap.writer as mcap_writer
    from mcap.reader import make_reader
except ImportError:  # pragma: no cover
    mcap_writer = None
    make_reader = None

try:
    import foxglove
    import foxglove.mcap as fox_mcap
except ImportError:  # pragma: no cover
    foxglove = None
    fox_mcap = None


T0_NS = 1_700_000_000_000_000_000  # synthetic epoch of the session, ns
SESSION_METADATA = {"operator": "bench", "rig": "sim", "session": "bench-0001"}

# --------------------------------------------------------------------------
# Workload
# --------------------------------------------------------------------------

VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
NUM = {"type": "number"}
INT = {"type": "integer"}


def _obj_schema(title, props):
    return {"title": title, "type": "object", "properties": props}


TELEOP_SCHEMA = _obj_schema(
    "quadteleop.Sample",
    {"seq": INT, "epoch": INT, "send_s": NUM, "recv_s": NUM, "v": VEC3},
)
MASTER_STATE_FIELDS = ["q", "dq", "x", "xd", "f_ext", "f_cmd", "tau", "gravity"]
SLAVE_STATE_FIELDS = ["y", "yd", "y_ref", "f_contact", "tau", "err"]
MASTER_STATE_SCHEMA = _obj_schema(
    "quadteleop.MasterState", {"t": NUM, **{k: VEC3 for k in MASTER_STATE_FIELDS}}
)
SLAVE_STATE_SCHEMA = _obj_schema(
    "quadteleop.SlaveState",
    {
        "t": NUM,
        **{k: VEC3 for k in SLAVE_STATE_FIELDS},
        "energy": NUM,
        "passivity": NUM,
        "kp": NUM,
        "kd": NUM,
        "dt": NUM,
    },
)
HAND_SCHEMA = _obj_schema(
    "quadteleop.Hand",
    {
        "t": NUM,
        "pos": VEC3,
        "quat": {"type": "array", "items": NUM},
        "grip": NUM,
        "buttons": {"type": "array", "items": INT},
        "clutch": {"type": "boolean"},
    },
)
STATUS_SCHEMA = {"title": "quadteleop.Status", "type": "object"}

# (topic, rate Hz, phase offset in periods, kind, schema)
TOPICS = [
    ("master/q", 500, 0.00, "teleop", TELEOP_SCHEMA),
    ("relay/q", 500, 0.15, "teleop", TELEOP_SCHEMA),
    ("slave/y", 500, 0.50, "teleop", TELEOP_SCHEMA),
    ("relay/y", 500, 0.65, "teleop", TELEOP_SCHEMA),
    ("master/state", 60, 0.10, "master_state", MASTER_STATE_SCHEMA),
    ("slave/state", 60, 0.60, "slave_state", SLAVE_STATE_SCHEMA),
    ("master/hand", 60, 0.30, "hand", HAND_SCHEMA),
    ("status/master", 2, 0.05, "status", STATUS_SCHEMA),
    ("status/slave", 2, 0.35, "status", STATUS_SCHEMA),
    ("status/relay", 2, 0.70, "status", STATUS_SCHEMA),
]


def _vec(rng, scale=1.0):
    return [rng.gauss(0.0, scale), rng.gauss(0.0, scale), rng.gauss(0.0, scale)]


def _make_payload(kind, rng, seq, t_s, topic):
    if kind == "teleop":
        lat = 0.0005 + abs(rng.gauss(0.0, 0.0003))
        return {"seq": seq, "epoch": 3, "send_s": t_s - lat, "recv_s": t_s, "v": _vec(rng, 0.2)}
    if kind == "master_state":
        d = {"t": t_s}
        for k in MASTER_STATE_FIELDS:
            d[k] = _vec(rng)
        return d
    if kind == "slave_state":
        d = {"t": t_s}
        for k in SLAVE_STATE_FIELDS:
            d[k] = _vec(rng)
        d.update(
            energy=rng.random(),
            passivity=rng.gauss(0, 1),
            kp=350.0,
            kd=12.5,
            dt=0.002 + rng.gauss(0, 1e-5),
        )
        return d
    if kind == "hand":
        return {
            "t": t_s,
            "pos": _vec(rng, 0.1),
            "quat": [rng.random() for _ in range(4)],
            "grip": rng.random(),
            "buttons": [rng.randint(0, 1) for _ in range(4)],
            "clutch": rng.random() < 0.5,
        }
    if kind == "status":
        return {
            "t": t_s,
            "node": topic.split("/")[1],
            "state": "RUNNING",
            "seq": seq,
            "uptime_s": t_s - T0_NS / 1e9,
            "counters": {f"rx_{i}": rng.randint(0, 10**7) for i in range(12)},
            "drops": {f"q{i}": rng.randint(0, 100) for i in range(6)},
            "latency_ms": {
                p: round(rng.uniform(0.2, 5.0), 4) for p in ("p50", "p90", "p99", "max")
            },
            "params": {f"gain_{i}": rng.uniform(0, 500) for i in range(12)},
            "host": "rig-01.local",
            "pid": 4242,
            "version": "0.0.0+bench",
            "note": "nominal; watchdog ok; link ok; clock offset within bounds",
        }
    raise ValueError(kind)


def build_session(seconds, seed=1234):
    """Return (events, serialise_time_s).

    events: list of (topic_index, log_time_ns, publish_time_ns, seq, data) in
    log-time order.  seq is 1-based per topic (what foxglove-sdk assigns
    itself, and what we pass to mcap's Writer explicitly)."""
    rng = random.Random(seed)
    dicts = []  # (topic_index, log_time, publish_time, seq, dict)
    for ti, (topic, rate, phase, kind, _schema) in enumerate(TOPICS):
        n = int(round(seconds * rate))
        for k in range(n):
            t = T0_NS + int(round((k + phase) * 1e9 / rate))
            pub = t - rng.randint(200_000, 900_000)  # sender clock, earlier
            dicts.append((ti, t, pub, k + 1, _make_payload(kind, rng, k, t / 1e9, topic)))
    dicts.sort(key=lambda e: (e[1], e[0]))
    t0 = time.perf_counter()
    dumps = json.dumps
    events = [(ti, t, pub, seq, dumps(d).encode("utf-8")) for ti, t, pub, seq, d in dicts]
    ser_s = time.perf_counter() - t0
    return events, ser_s


def time_serialisation(seconds, seed, reps):
    """Median wall time of json.dumps(...).encode() per message."""
    rng = random.Random(seed)
    dicts = []
    for topic, rate, _phase, kind, _s in TOPICS:
        for k in range(int(round(seconds * rate))):
            dicts.append(_make_payload(kind, rng, k, (T0_NS + k * 1e9 / rate) / 1e9, topic))
    out = []
    dumps = json.dumps
    for _ in range(reps):
        gc.collect()
        t0 = time.perf_counter()
        for d in dicts:
            dumps(d).encode("utf-8")
        out.append((time.perf_counter() - t0) / len(dicts) * 1e6)
    return out


# --------------------------------------------------------------------------
# Writers.  Each variant is "open -> write events -> close"; the hot loops are
# written the way a recorder would write them (bound methods in locals).
# --------------------------------------------------------------------------

VARIANTS = {
    # name: (library, compression, options)
    "mcap-none": ("mcap", "none", {}),
    "mcap-lz4": ("mcap", "lz4", {}),
    "mcap-zstd": ("mcap", "zstd", {}),
    "fox-none": ("foxglove", "none", {}),
    "fox-lz4": ("foxglove", "lz4", {}),
    "fox-zstd": ("foxglove", "zstd", {}),
    "fox-zstd-st": ("foxglove", "zstd", {"compression_threads": 0}),
    "fox-zstd-base": ("foxglove", "zstd", {"base_log": True}),
    # smaller chunks -> shorter stalls; mcap-zstd-256k is what the session recorder writes
    # (sessions/mcap.py), so it runs by default too
    "mcap-zstd-256k": ("mcap", "zstd", {"chunk_size": 256 * 1024}),
    "fox-zstd-256k": ("foxglove", "zstd", {"chunk_size": 256 * 1024}),
    "fox-lz4-256k": ("foxglove", "lz4", {"chunk_size": 256 * 1024}),
}
DEFAULT_VARIANTS = [v for v in VARIANTS if not v.endswith("-256k")] + ["mcap-zstd-256k"]


class McapSession:
    """mcap.writer.Writer: start/register_schema/register_channel/add_message/
    add_metadata/finish."""

    def __init__(self, path, compression, opts):
        comp = {
            "none": mcap_writer.CompressionType.NONE,
            "lz4": mcap_writer.CompressionType.LZ4,
            "zstd": mcap_writer.CompressionType.ZSTD,
        }[compression]
        self._f = open(path, "wb")
        self.w = mcap_writer.Writer(
            self._f,
            compression=comp,  # chunk_size: 1 MiB default
            chunk_size=opts.get("chunk_size", 1024 * 1024),
        )
        self.w.start(profile="", library="bench_mcap")
        self.ids = []
        schema_ids = {}
        for topic, _rate, _ph, _kind, schema in TOPICS:
            key = schema["title"]
            if key not in schema_ids:
                schema_ids[key] = self.w.register_schema(
                    name=key, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            self.ids.append(
                self.w.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_ids[key]
                )
            )
        self.w.add_metadata("session", SESSION_METADATA)

    def writer_fn(self):
        add = self.w.add_message
        ids = self.ids

        def write(ti, t, pub, seq, data):
            add(channel_id=ids[ti], log_time=t, data=data, publish_time=pub, sequence=seq)

        return write

    def write_all(self, events):
        add = self.w.add_message
        ids = self.ids
        for ti, t, pub, seq, data in events:
            add(channel_id=ids[ti], log_time=t, data=data, publish_time=pub, sequence=seq)

    def close(self):
        self.w.finish()  # writes summary; does not close a stream it was given
        self._f.close()


class FoxSession:
    """foxglove.open_mcap + foxglove.Channel on a private foxglove.Context."""

    def __init__(self, path, compression, opts):
        comp = {
            "none": None,
            "lz4": fox_mcap.MCAPCompression.Lz4,
            "zstd": fox_mcap.MCAPCompression.Zstd,
        }[compression]
        wopts = {"compression": comp}
        for key in ("compression_threads", "chunk_size"):
            if key in opts:
                wopts[key] = opts[key]
        self.base_log = opts.get("base_log", False)
        # A private Context: with the default (global) context every sink
        # receives every channel in the process.
        self.ctx = foxglove.Context()
        self.w = foxglove.open_mcap(
            path,
            allow_overwrite=True,
            context=self.ctx,
            writer_options=fox_mcap.MCAPWriteOptions(**wopts),
        )
        self.w.write_metadata("session", SESSION_METADATA)
        self.chans = [
            foxglove.Channel(topic, schema=schema, context=self.ctx)
            for topic, _r, _p, _k, schema in TOPICS
        ]

    def _logs(self):
        if self.base_log:
            return [c.base.log for c in self.chans]  # private: skips wrapper checks
        return [c.log for c in self.chans]

    def writer_fn(self):
        logs = self._logs()
        if self.base_log:

            def write(ti, t, pub, seq, data):
                logs[ti](data, t)
        else:

            def write(ti, t, pub, seq, data):
                logs[ti](data, log_time=t)

        return write

    def write_all(self, events):
        logs = self._logs()
        if self.base_log:
            for ti, t, _pub, _seq, data in events:
                logs[ti](data, t)
        else:
            for ti, t, _pub, _seq, data in events:
                logs[ti](data, log_time=t)

    def close(self):
        self.w.close()
        for c in self.chans:
            c.close()


def open_session(variant, path):
    lib, comp, opts = VARIANTS[variant]
    if lib == "mcap":
        return McapSession(path, comp, opts)
    return FoxSession(path, comp, opts)


def run_write(variant, path, events):
    if os.path.exists(path):
        os.remove(path)
    gc.collect()
    c0 = time.process_time()
    h0 = time.thread_time()
    t0 = time.perf_counter()
    s = open_session(variant, path)
    t1 = time.perf_counter()
    s.write_all(events)
    t2 = time.perf_counter()
    s.close()
    t3 = time.perf_counter()
    h1 = time.thread_time()
    c1 = time.process_time()
    n = len(events)
    return {
        "us_per_msg": (t3 - t0) / n * 1e6,
        "msgs_per_s": n / (t3 - t0),
        "cpu_us_per_msg": (c1 - c0) / n * 1e6,
        "caller_cpu_us_per_msg": (h1 - h0) / n * 1e6,
        "open_ms": (t1 - t0) * 1e3,
        "loop_us_per_msg": (t2 - t1) / n * 1e6,
        "close_ms": (t3 - t2) * 1e3,
        "bytes": os.path.getsize(path),
    }


def run_latency(variant, path, events):
    """One pass timing every write call individually."""
    if os.path.exists(path):
        os.remove(path)
    gc.collect()
    s = open_session(variant, path)
    write = s.writer_fn()
    pc = time.perf_counter_ns
    tc = time.thread_time_ns
    durs = [0] * len(events)
    cpus = [0] * len(events)
    for i, (ti, t, pub, seq, data) in enumerate(events):
        c = tc()
        a = pc()
        write(ti, t, pub, seq, data)
        durs[i] = pc() - a
        cpus[i] = tc() - c
    c = tc()
    a = pc()
    s.close()
    close_ns = pc() - a
    close_cpu_ns = tc() - c
    durs.sort()
    cpus.sort()
    return {
        "p50_us": pct_sorted(durs, 50) / 1e3,
        "p99_us": pct_sorted(durs, 99) / 1e3,
        "p999_us": pct_sorted(durs, 99.9) / 1e3,
        "max_ms": durs[-1] / 1e6,
        "calls_over_1ms": sum(1 for d in durs if d > 1_000_000),
        "cpu_p999_us": pct_sorted(cpus, 99.9) / 1e3,
        "cpu_max_ms": cpus[-1] / 1e6,
        "cpu_calls_over_1ms": sum(1 for d in cpus if d > 1_000_000),
        "close_ms": close_ns / 1e6,
        "close_cpu_ms": close_cpu_ns / 1e6,
    }


# --------------------------------------------------------------------------
# Reading back with the mcap reader
# --------------------------------------------------------------------------


def run_read(path):
    gc.collect()
    c0 = time.process_time()
    t0 = time.perf_counter()
    n = 0
    with open(path, "rb") as f:
        for _schema, _channel, _msg in make_reader(f).iter_messages():
            n += 1
    return time.perf_counter() - t0, time.process_time() - c0, n


def verify(variant, path, events):
    """Compare what the mcap reader decodes with what was written."""
    lib = VARIANTS[variant][0]
    problems = []
    expected = {topic: [] for topic, *_ in TOPICS}
    for ti, t, pub, seq, data in events:
        expected[TOPICS[ti][0]].append((t, pub, seq, data))
    got = {topic: [] for topic, *_ in TOPICS}
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        for schema, channel, m in r.iter_messages():
            if channel.message_encoding != "json":
                problems.append(f"{channel.topic}: message_encoding {channel.message_encoding!r}")
            if schema is None or schema.encoding != "jsonschema":
                problems.append(f"{channel.topic}: schema {schema!r}")
            got.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, m.sequence, m.data)
            )
        md = [(x.name, dict(x.metadata)) for x in r.iter_metadata()]
    if md != [("session", SESSION_METADATA)]:
        problems.append(f"metadata {md!r}")
    total = 0
    for topic, exp in expected.items():
        g = got.get(topic, [])
        total += len(g)
        if len(g) != len(exp):
            problems.append(f"{topic}: {len(g)} read, {len(exp)} written")
            continue
        if [x[0] for x in g] != [x[0] for x in exp]:
            problems.append(f"{topic}: log_time mismatch")
        if [x[3] for x in g] != [x[3] for x in exp]:
            problems.append(f"{topic}: data mismatch")
        if lib == "mcap":
            if [x[1] for x in g] != [x[1] for x in exp]:
                problems.append(f"{topic}: publish_time mismatch")
            if [x[2] for x in g] != [x[2] for x in exp]:
                problems.append(f"{topic}: sequence mismatch")
        else:
            # foxglove-sdk: publish_time := log_time, sequence := per-channel counter
            if [x[1] for x in g] != [x[0] for x in g]:
                problems.append(f"{topic}: publish_time != log_time")
            if [x[2] for x in g] != list(range(1, len(g) + 1)):
                problems.append(f"{topic}: sequence not 1..N")
    stats = summary.statistics if summary else None
    if stats is None or stats.message_count != len(events):
        problems.append(f"statistics {stats!r}")
    chunks = len(summary.chunk_indexes) if summary else 0
    comps = sorted({c.compression for c in summary.chunk_indexes}) if summary else []
    return {
        "ok": not problems,
        "problems": problems,
        "messages_read": total,
        "chunks": chunks,
        "chunk_compression": comps,
    }


# --------------------------------------------------------------------------
# Writer thread vs busy main thread
# --------------------------------------------------------------------------


def _busy_unit():
    s = 0.0
    for i in range(25):
        s += i * 0.5
    return s


def run_thread_test(variant, path, events, seconds, gap_threshold_s=200e-6):
    """Main thread: busy pure-Python loop for `seconds`. Writer thread (unless
    variant is 'baseline'): writes `events` paced in real time (1 ms ticks)."""
    evs = [e for e in events if e[1] - T0_NS < seconds * 1e9]
    result = {}
    start_evt = threading.Event()
    wstats = {}

    def writer():
        if variant == "null":

            def write(*_a):
                return None

            s = None
        else:
            if os.path.exists(path):
                os.remove(path)
            s = open_session(variant, path)
            write = s.writer_fn()
        start_evt.wait()
        c0 = time.thread_time()
        t_start = time.perf_counter()
        i, n = 0, len(evs)
        max_lag = 0.0
        batch_cpu = 0.0
        batch_wall = 0.0
        tt = time.thread_time
        while i < n:
            now_ns = T0_NS + int((time.perf_counter() - t_start) * 1e9)
            if evs[i][1] <= now_ns:
                max_lag = max(max_lag, (now_ns - evs[i][1]) / 1e9)
                b0 = tt()
                w0 = time.perf_counter()
                while i < n and evs[i][1] <= now_ns:
                    ti, t, pub, seq, data = evs[i]
                    write(ti, t, pub, seq, data)
                    i += 1
                batch_cpu += tt() - b0
                batch_wall += time.perf_counter() - w0
            time.sleep(0.001)
        b0 = tt()
        if s is not None:
            s.close()
        batch_cpu += tt() - b0
        wstats["thread_cpu_us_per_msg"] = (time.thread_time() - c0) / max(n, 1) * 1e6
        wstats["write_cpu_us_per_msg"] = batch_cpu / max(n, 1) * 1e6
        wstats["write_wall_us_per_msg"] = batch_wall / max(n, 1) * 1e6
        wstats["max_lag_ms"] = max_lag * 1e3
        wstats["messages"] = n

    th = None
    if variant != "baseline":
        th = threading.Thread(target=writer, daemon=True)
        th.start()
        time.sleep(0.05)  # let the writer open its file first
    gc.collect()
    pc = time.perf_counter
    gaps = []
    iters = 0
    start_evt.set()
    m0 = time.thread_time()
    t_begin = last = pc()
    t_end = t_begin + seconds
    while True:
        _busy_unit()
        iters += 1
        now = pc()
        g = now - last
        if g > gap_threshold_s:
            gaps.append(g)
        last = now
        if now >= t_end:
            break
    elapsed = pc() - t_begin
    main_cpu = time.thread_time() - m0
    if th is not None:
        th.join()
    gaps.sort()
    result.update(
        {
            "main_iters_per_s": iters / elapsed,
            "main_cpu_share": main_cpu / elapsed,
            "main_max_gap_ms": (gaps[-1] * 1e3) if gaps else 0.0,
            "main_gaps_over_1ms": sum(1 for g in gaps if g > 1e-3),
            "main_gaps_over_5ms": sum(1 for g in gaps if g > 5e-3),
        }
    )
    result.update(wstats)
    return result


# --------------------------------------------------------------------------
# Statistics / output
# --------------------------------------------------------------------------


def pct_sorted(xs, p):
    """Percentile with linear interpolation (numpy's default) of a sorted list."""
    if not xs:
        return float("nan")
    k = (len(xs) - 1) * p / 100.0
    lo = int(k)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def med(xs):
    return pct_sorted(sorted(xs), 50)


def p90(xs):
    return pct_sorted(sorted(xs), 90)


def lib_versions():
    out = {}
    for dist in ("mcap", "foxglove-sdk", "lz4", "zstandard"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = None
    return out


def installed_size(dists):
    """Bytes on disk of the files recorded for each installed distribution."""
    out = {}
    for dist in dists:
        try:
            files = importlib_metadata.distribution(dist).files or []
        except importlib_metadata.PackageNotFoundError:
            out[dist] = None
            continue
        total = 0
        for f in files:
            try:
                total += os.path.getsize(f.locate())
            except OSError:
                pass
        out[dist] = total
    return out


def import_cost(module, reps=3):
    """Median wall time and max-RSS growth of `import module` in a fresh interpreter."""
    import subprocess

    # current RSS from /proc/self/statm (Linux); 0 elsewhere
    code = (
        "import os, time\n"
        "def rss():\n"
        "    try:\n"
        "        pages = int(open('/proc/self/statm').read().split()[1])\n"
        "        return pages * os.sysconf('SC_PAGE_SIZE') // 1024\n"
        "    except OSError:\n"
        "        return 0\n"
        "r0 = rss(); t = time.perf_counter()\n"
        f"import {module}\n"
        "print(time.perf_counter() - t, rss() - r0)\n"
    )
    ts, rss = [], []
    for _ in range(reps):
        try:
            out = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
            ).stdout.split()
        except (subprocess.SubprocessError, OSError):
            return None
        ts.append(float(out[0]))
        rss.append(int(out[1]))
    return {"import_ms": med(ts) * 1e3, "rss_growth_mb": med(rss) / 1024}


def print_table(headers, rows):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(headers)]
    line = "  ".join(
        str(h).rjust(w) if i else str(h).ljust(w)
        for i, (h, w) in enumerate(zip(headers, widths, strict=True))
    )
    print(line)
    print("-" * len(line))
    for r in rows:
        print(
            "  ".join(
                str(c).rjust(w) if i else str(c).ljust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--reps", type=int, default=9, help="timed repetitions (default 9, >= 7 advised)"
    )
    ap.add_argument("--warmup", type=int, default=1, help="untimed rounds first (default 1)")
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="simulated session length (default 20)"
    )
    ap.add_argument(
        "--variants",
        default=",".join(DEFAULT_VARIANTS),
        help="comma-separated list (default: all but fox-*-256k) from: " + ", ".join(VARIANTS),
    )
    ap.add_argument(
        "--latency-reps",
        type=int,
        default=3,
        help="instrumented per-call passes; the median of each statistic is shown (default 3)",
    )
    ap.add_argument(
        "--thread-seconds",
        type=float,
        default=5.0,
        help="length of each writer-thread test in real seconds; 0 disables (default 5)",
    )
    ap.add_argument(
        "--thread-reps", type=int, default=3, help="repetitions of the thread test (default 3)"
    )
    ap.add_argument(
        "--thread-variants",
        default="mcap-none,mcap-zstd,mcap-zstd-256k,fox-none,fox-zstd,fox-zstd-st",
        help="variants for the thread test ('null' and 'baseline' are always added)",
    )
    ap.add_argument(
        "--thread-only",
        action="store_true",
        help="run only the writer-thread test (skip write/read/latency tables)",
    )
    ap.add_argument(
        "--outdir", default=None, help="where the .mcap files go (default: ./bench_mcap_out)"
    )
    ap.add_argument("--json", metavar="PATH", help="write all results (raw and summarised) as JSON")
    ap.add_argument("--seed", type=int, default=1234)
    args = ap.parse_args(argv)

    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r}")
    missing = []
    if mcap_writer is None:
        missing.append("mcap")
    if foxglove is None:
        missing.append("foxglove")
    if make_reader is None:
        ap.error("the 'mcap' package is required (its reader checks every file)")
    variants = [v for v in variants if VARIANTS[v][0] not in missing]
    outdir = args.outdir or os.path.join(os.getcwd(), "bench_mcap_out")
    os.makedirs(outdir, exist_ok=True)

    env = {
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "versions": lib_versions(),
        "switch_interval_s": sys.getswitchinterval(),
        "argv": sys.argv[1:],
    }
    print(f"# python {env['python']} on {env['platform']}, {env['cpu_count']} CPUs")
    print("# " + ", ".join(f"{k} {v}" for k, v in env["versions"].items()))
    env["installed_bytes"] = installed_size(["mcap", "lz4", "zstandard", "foxglove-sdk"])
    env["import_cost"] = {m: import_cost(m) for m in ("mcap.writer", "foxglove")}
    sz = env["installed_bytes"]
    print(
        "# installed size: "
        + ", ".join(f"{k} {v / 2**20:.1f} MiB" for k, v in sz.items() if v is not None)
    )
    print(
        "# import (fresh interpreter, median of 3): "
        + ", ".join(
            f"{k} {v['import_ms']:.0f} ms / +{v['rss_growth_mb']:.1f} MB RSS"
            for k, v in env["import_cost"].items()
            if v
        )
    )

    events, _ = build_session(args.seconds, args.seed)
    n = len(events)
    raw_bytes = sum(len(e[4]) for e in events)
    rate = n / args.seconds
    print(
        f"# session: {args.seconds:g} s simulated, {n} messages ({rate:.0f} msg/s), "
        f"{raw_bytes / 1e6:.2f} MB of JSON payload ({raw_bytes / n:.0f} B/msg mean)"
    )
    ser = time_serialisation(args.seconds, args.seed, max(3, min(args.reps, 7)))
    print(
        f"# json.dumps(...).encode(): median {med(ser):.2f} us/msg (same for both libraries, "
        f"not included below)"
    )
    print(f"# {args.warmup} warm-up + {args.reps} timed rounds, variants interleaved\n")

    summary = {}
    bad = []
    if not args.thread_only:
        summary, bad = run_main_tables(args, variants, events, outdir, n, rate)
    thread = {}
    if args.thread_seconds > 0:
        thread = run_thread_tables(args, variants, events, outdir, rate)

    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "env": env,
                    "config": {
                        "seconds": args.seconds,
                        "messages": n,
                        "msg_per_s": rate,
                        "payload_bytes": raw_bytes,
                        "reps": args.reps,
                        "warmup": args.warmup,
                        "seed": args.seed,
                        "topics": [{"topic": t, "rate_hz": r} for t, r, *_ in TOPICS],
                    },
                    "json_dumps_us_per_msg": ser,
                    "results": summary,
                    "thread_test": thread,
                },
                f,
                indent=2,
            )
        print(f"\n# results written to {args.json}")
    return 0 if not bad else 1


def run_main_tables(args, variants, events, outdir, n, rate):
    paths = {v: os.path.join(outdir, f"{v}.mcap") for v in variants}
    writes = {v: [] for v in variants}
    reads = {v: [] for v in variants}
    read_cpu = {v: [] for v in variants}
    counts_ok = {v: True for v in variants}
    checks = {}
    for rnd in range(args.warmup + args.reps):
        timed = rnd >= args.warmup
        k = rnd % len(variants)
        order = variants[k:] + variants[:k]
        for v in order:
            w = run_write(v, paths[v], events)
            rt, rc, rn = run_read(paths[v])
            if rn != n:
                counts_ok[v] = False
            if timed:
                writes[v].append(w)
                reads[v].append(rt)
                read_cpu[v].append(rc)
            if v not in checks:
                checks[v] = verify(v, paths[v], events)
        print(
            f"  round {rnd + 1}/{args.warmup + args.reps} {'timed' if timed else 'warm-up'} done",
            file=sys.stderr,
        )

    latency = {}
    for v in variants:
        runs = [run_latency(v, paths[v], events) for _ in range(args.latency_reps)]
        latency[v] = {k: med([r[k] for r in runs]) for k in runs[0]}
        latency[v]["raw"] = runs
    # leave final files written by the un-instrumented writer
    for v in variants:
        run_write(v, paths[v], events)

    summary = {}
    for v in variants:
        ws = writes[v]
        col = lambda key, ws=ws: [w[key] for w in ws]  # noqa: E731
        summary[v] = {
            "library": VARIANTS[v][0],
            "compression": VARIANTS[v][1],
            "options": VARIANTS[v][2],
            "write_us_per_msg_median": med(col("us_per_msg")),
            "write_us_per_msg_p90": p90(col("us_per_msg")),
            "msgs_per_s_median": med(col("msgs_per_s")),
            "msgs_per_s_p10": pct_sorted(sorted(col("msgs_per_s")), 10),
            "cpu_us_per_msg_median": med(col("cpu_us_per_msg")),
            "cpu_us_per_msg_p90": p90(col("cpu_us_per_msg")),
            "caller_cpu_us_per_msg_median": med(col("caller_cpu_us_per_msg")),
            "caller_cpu_us_per_msg_p90": p90(col("caller_cpu_us_per_msg")),
            "close_ms_median": med(col("close_ms")),
            "file_bytes": ws[-1]["bytes"],
            "read_s_median": med(reads[v]),
            "read_s_p90": p90(reads[v]),
            "read_us_per_msg_median": med(reads[v]) / n * 1e6,
            "read_cpu_s_median": med(read_cpu[v]),
            "read_cpu_s_p90": p90(read_cpu[v]),
            "read_cpu_us_per_msg_median": med(read_cpu[v]) / n * 1e6,
            "read_counts_ok_every_rep": counts_ok[v],
            "verify": checks[v],
            "latency": latency[v],
            "raw_writes": ws,
            "raw_read_s": reads[v],
            "raw_read_cpu_s": read_cpu[v],
        }

    print(
        f"Write, open..close, per message: median / p90 over {args.reps} reps "
        "(wall = elapsed; cpu = process CPU, all threads; caller = CPU of the writing thread)"
    )
    rows = []
    for v in variants:
        s = summary[v]
        rows.append(
            [
                v,
                f"{s['write_us_per_msg_median']:.2f}",
                f"{s['write_us_per_msg_p90']:.2f}",
                f"{s['msgs_per_s_median'] / 1e3:.0f}k",
                f"{s['cpu_us_per_msg_median']:.2f}",
                f"{s['cpu_us_per_msg_p90']:.2f}",
                f"{s['caller_cpu_us_per_msg_median']:.2f}",
                f"{s['cpu_us_per_msg_median'] * rate / 1e4:.2f}%",
                f"{s['file_bytes'] / 1e6:.2f}",
                f"{s['file_bytes'] / n:.1f}",
                "yes" if (s["verify"]["ok"] and s["read_counts_ok_every_rep"]) else "NO",
            ]
        )
    print_table(
        [
            "variant",
            "wall us",
            "p90",
            "msg/s",
            "cpu us",
            "p90",
            "caller cpu us",
            f"core@{rate:.0f}/s",
            "MB",
            "B/msg",
            "verified",
        ],
        rows,
    )
    bad = [v for v in variants if not summary[v]["verify"]["ok"]]
    for v in bad:
        print(f"  {v}: " + "; ".join(summary[v]["verify"]["problems"][:5]))

    print(
        f"\nRead back every message with mcap.reader.make_reader(f).iter_messages(): "
        f"median / p90 over {args.reps} reps"
    )
    rows = []
    for v in variants:
        s = summary[v]
        rows.append(
            [
                v,
                f"{s['read_s_median']:.3f}",
                f"{s['read_s_p90']:.3f}",
                f"{s['read_cpu_s_median']:.3f}",
                f"{s['read_cpu_s_p90']:.3f}",
                f"{s['read_cpu_us_per_msg_median']:.1f}",
                f"{s['verify']['messages_read']}/{n}",
                ",".join(c or "none" for c in s["verify"]["chunk_compression"]),
            ]
        )
    print_table(["file", "wall s", "p90", "cpu s", "p90", "cpu us/msg", "msgs", "chunks"], rows)

    print(
        f"\nPer-call write latency, instrumented pass (median of {args.latency_reps}; "
        "wall includes preemption by other processes, cpu = writing thread only)"
    )
    rows = []
    for v in variants:
        L = latency[v]
        rows.append(
            [
                v,
                f"{L['p50_us']:.2f}",
                f"{L['p99_us']:.2f}",
                f"{L['p999_us']:.1f}",
                f"{L['max_ms']:.2f}",
                f"{L['calls_over_1ms']:.0f}",
                f"{L['cpu_p999_us']:.1f}",
                f"{L['cpu_max_ms']:.2f}",
                f"{L['cpu_calls_over_1ms']:.0f}",
                f"{L['close_ms']:.2f}",
                summary[v]["verify"]["chunks"],
            ]
        )
    print_table(
        [
            "variant",
            "wall p50 us",
            "p99",
            "p99.9",
            "max ms",
            ">1ms",
            "cpu p99.9 us",
            "cpu max ms",
            "cpu >1ms",
            "close ms",
            "chunks",
        ],
        rows,
    )

    return summary, bad


def run_thread_tables(args, variants, events, outdir, rate):
    thread = {}
    tvars = ["baseline", "null"] + [
        v.strip() for v in args.thread_variants.split(",") if v.strip() in variants
    ]
    for rep in range(args.thread_reps):
        k = rep % len(tvars)
        for v in tvars[k:] + tvars[:k]:
            p = os.path.join(outdir, f"thread-{v}.mcap")
            thread.setdefault(v, []).append(run_thread_test(v, p, events, args.thread_seconds))
        print(f"  thread round {rep + 1}/{args.thread_reps} done", file=sys.stderr)
    base = med([r["main_iters_per_s"] for r in thread["baseline"]])
    print(
        f"\nWriter thread paced in real time ({rate:.0f} msg/s for "
        f"{args.thread_seconds:g} s) next to a pure-Python busy main thread; "
        f"median of {args.thread_reps}.\n"
        "write cpu/wall = writer-thread CPU / elapsed time inside write calls per message; "
        "GIL% = write cpu x rate (approximate share of time the writer holds the GIL);\n"
        "main speed = busy-loop rate relative to no writer thread (noisy on a shared host)"
    )
    rows = []
    for v in tvars:
        rs = thread[v]
        g = lambda key, rs=rs: med([r.get(key, 0.0) for r in rs])  # noqa: E731
        nb = v != "baseline"
        rows.append(
            [
                v,
                f"{g('write_cpu_us_per_msg'):.2f}" if nb else "-",
                f"{g('write_cpu_us_per_msg') * rate / 1e4:.2f}%" if nb else "-",
                f"{g('write_wall_us_per_msg'):.2f}" if nb else "-",
                f"{g('thread_cpu_us_per_msg'):.2f}" if nb else "-",
                f"{g('main_iters_per_s') / base * 100:.1f}%",
                f"{g('main_cpu_share') * 100:.0f}%",
                f"{g('main_max_gap_ms'):.2f}",
                f"{g('main_gaps_over_1ms'):.0f}",
                f"{g('max_lag_ms'):.1f}" if nb else "-",
            ]
        )
    print_table(
        [
            "writer",
            "write cpu us/msg",
            "GIL%",
            "write wall us/msg",
            "thread cpu us/msg",
            "main speed",
            "main cpu share",
            "main max gap ms",
            "gaps>1ms",
            "writer max lag ms",
        ],
        rows,
    )
    return thread


if __name__ == "__main__":
    sys.exit(main())
