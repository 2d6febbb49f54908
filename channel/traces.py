"""Trace channel profiles: measured or imported links that virtual time replays sample by
sample (README.md, "Measuring a real link").

A trace profile is a TOML file and a CSV file beside it, one record per sample sent::

    sample,delay_ms
    0,31.204
    1,lost
    2,30.977

The profile's `[delay]` and `[loss]` are both `model = "trace"` on that file's column 1
(`channel.profiles`): the loss trace says which samples were lost, the delay trace gives the
delivered ones' delays in order, so that sample n of a replay has the fate of sample n of the
record (the trace wraps around when the run is longer). Written by `quadteleop probe`
(`channel.probe`) and by `quadteleop import-trace` from:

- a plain delay trace: one delay per line in ms (`lost` or `-` for a lost sample; commas,
  semicolons or spaces between fields, `column` chosen, `#` comments and a header line
  allowed: `channel.impairment.read_trace_records`);
- a Mahimahi packet-delivery trace (mm-link): one line per delivery opportunity, the integer
  millisecond at which 1500 bytes may cross the link, repeated for several in one ms, the
  whole trace repeating with the period of its last line. A stream of `packet_bytes` samples
  at `rate_hz` is queued behind it (byte-level accounting as mm-link does; unused bytes of an
  opportunity are wasted), optionally in a drop-tail queue of `queue_packets`, and each
  sample's delay is its wait plus `base_delay_ms` (mm-delay).
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Sequence
from pathlib import Path

from channel.impairment import MAX_TRACE_VALUES, read_text_file
from channel.profiles import MAX_DELAY_MS, load_profile_file

MTU_BYTES = 1500  # what one Mahimahi delivery opportunity carries
MAX_MAHIMAHI_LINES = 10_000_000


def write_trace_profile(
    path: Path,
    records_ms: Sequence[float | None],
    name: str | None = None,
    description: str = "",
    force: bool = False,
) -> tuple[Path, Path]:
    """Write the trace profile `path` (.toml) and its records beside it (same stem, .csv);
    returns both paths. Refuses (ValueError, one line) to overwrite either unless `force`, a
    record set without any delivered sample, more than MAX_TRACE_VALUES records, or a delay
    outside [0, MAX_DELAY_MS]. The written profile is loaded back before this returns."""
    path = Path(path)
    if path.suffix != ".toml":
        raise ValueError(f"{path}: a profile file must end in .toml")
    csv_path = path.with_suffix(".csv")
    if not records_ms:
        raise ValueError("no samples to write")
    if len(records_ms) > MAX_TRACE_VALUES:
        raise ValueError(f"{len(records_ms)} samples: a trace holds at most {MAX_TRACE_VALUES}")
    if all(r is None for r in records_ms):
        raise ValueError("every sample was lost: a trace needs at least one delivered sample")
    for i, r in enumerate(records_ms):
        if r is not None and not (math.isfinite(r) and 0.0 <= r <= MAX_DELAY_MS):
            raise ValueError(f"sample {i}: delay {r!r} ms outside [0, {MAX_DELAY_MS:g}]")
    if not force:
        for p in (path, csv_path):
            if p.exists():
                raise ValueError(f"{p}: already exists (--force to overwrite)")
    name = name or path.stem
    lost = sum(r is None for r in records_ms)
    lines = ["sample,delay_ms"]
    lines += [f"{i},{'lost' if r is None else f'{r:.6f}'}" for i, r in enumerate(records_ms)]
    text = "\n".join(
        [
            f"# {name}: {len(records_ms)} samples, {lost} lost; the records of {path.name}",
            *lines,
        ]
    )
    safe_description = "".join(c for c in description if c.isprintable())[:3000]
    toml = (
        f"# A trace profile: {path.name} replays {csv_path.name} sample by sample (README.md,\n"
        '# "Measuring a real link"); the loss and delay traces are the same file\'s column 1.\n'
        f"name = {_quoted(name)}\n"
        f"description = {_quoted(safe_description)}\n"
        "duplicate_probability = 0.0\n"
        "in_order = false\n\n"
        "[delay]\n"
        'model = "trace"\n'
        f"file = {_quoted(csv_path.name)}\n"
        "column = 1\n\n"
        "[loss]\n"
        'model = "trace"\n'
        f"file = {_quoted(csv_path.name)}\n"
        "column = 1\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    for p, body in ((csv_path, text + "\n"), (path, toml)):
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(body)
        os.replace(tmp, p)
    load_profile_file(path)  # what was written loads
    return path, csv_path


def _quoted(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def read_mahimahi(path: str | Path) -> tuple[int, ...]:
    """The delivery opportunities (integer ms, non-decreasing) of a Mahimahi trace file;
    errors name the file and the line. The last one must be > 0 (it is the period)."""
    path = Path(path)
    out: list[int] = []
    for lineno, raw in enumerate(read_text_file(path, "Mahimahi trace").splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if not line.isdigit():
            raise ValueError(
                f"{path.name}:{lineno}: not a millisecond timestamp (an integer >= 0): "
                f"{line[:80]!r}"
            )
        t = int(line)
        if out and t < out[-1]:
            raise ValueError(
                f"{path.name}:{lineno}: timestamps must not decrease ({t} < {out[-1]})"
            )
        if len(out) == MAX_MAHIMAHI_LINES:
            raise ValueError(f"{path.name}:{lineno}: more than {MAX_MAHIMAHI_LINES} lines")
        out.append(t)
    if not out:
        raise ValueError(f"{path.name}: no delivery opportunities found")
    if out[-1] == 0:
        raise ValueError(f"{path.name}: the last timestamp must be > 0 ms (it is the period)")
    return tuple(out)


def mahimahi_records(
    opportunities_ms: Sequence[int],
    rate_hz: float,
    duration_s: float | None = None,
    packet_bytes: int = 100,
    queue_packets: int | None = None,
    base_delay_ms: float = 0.0,
) -> list[float | None]:
    """The per-sample delays (ms; None: dropped by the queue) of a stream of `packet_bytes`
    samples sent at `rate_hz` from t = 0 through the Mahimahi link `opportunities_ms`, for
    `duration_s` (default: one period of the trace). ValueError, one line, when a delay would
    pass MAX_DELAY_MS (the stream is faster than the link and the queue is unbounded)."""
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 10_000.0):
        raise ValueError(f"rate must lie in (0, 10000] Hz, got {rate_hz!r}")
    if not 1 <= packet_bytes <= 65_535:
        raise ValueError(f"packet size must lie in [1, 65535] bytes, got {packet_bytes!r}")
    if queue_packets is not None and not 1 <= queue_packets <= 1_000_000:
        raise ValueError(f"queue must hold 1 to 1000000 packets, got {queue_packets!r}")
    if not (math.isfinite(base_delay_ms) and 0.0 <= base_delay_ms <= MAX_DELAY_MS):
        raise ValueError(f"base delay must lie in [0, {MAX_DELAY_MS:g}] ms, got {base_delay_ms!r}")
    period = opportunities_ms[-1]
    if duration_s is None:
        duration_s = period / 1000.0
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be > 0 s, got {duration_s!r}")
    n = max(1, round(rate_hz * duration_s))
    if n > MAX_TRACE_VALUES:
        raise ValueError(f"{n} samples: a trace holds at most {MAX_TRACE_VALUES} (shorten it)")
    out: list[float | None] = [None] * n
    arrival = [1000.0 * i / rate_hz for i in range(n)]
    queue: deque[list[float]] = deque()  # [sample index, bytes left]
    nxt = 0  # next sample to arrive
    cycle = 0
    limit_ms = MAX_DELAY_MS - base_delay_ms
    while nxt < n or queue:
        base = cycle * period
        for t_rel in opportunities_ms:
            t = base + t_rel
            while nxt < n and arrival[nxt] <= t:
                if queue_packets is None or len(queue) < queue_packets:
                    queue.append([float(nxt), float(packet_bytes)])
                nxt += 1
            if queue and t - arrival[int(queue[0][0])] > limit_ms:
                raise ValueError(
                    f"sample {int(queue[0][0])} would wait over {limit_ms:g} ms: the link "
                    f"carries less than the stream's {rate_hz:g} x {packet_bytes} B/s; bound "
                    "the queue (--queue-packets) or lower --rate or --packet-bytes"
                )
            budget = float(MTU_BYTES)
            while queue and budget > 0.0:
                head = queue[0]
                if head[1] <= budget:
                    budget -= head[1]
                    i = int(head[0])
                    out[i] = t - arrival[i] + base_delay_ms
                    queue.popleft()
                else:
                    head[1] -= budget
                    budget = 0.0
            if nxt >= n and not queue:
                break
        cycle += 1
    return out
