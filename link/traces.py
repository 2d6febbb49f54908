"""Trace channel profiles: measured or imported links, replayed sample by sample.

Writes a trace profile (a TOML file and the CSV of its records) for `quadteleop probe` and
`quadteleop import-trace`, from a plain delay trace or a Mahimahi trace, queued as mm-link
queues it (`mahimahi_records`). Format: README.md, "Measuring a real link"; the Mahimahi queue:
docs/equations.md, section 11.
"""

from __future__ import annotations

import math
import os
import re
from collections import deque
from collections.abc import Sequence
from pathlib import Path

from link.impairment import MAX_TRACE_VALUES, read_text_file
from link.profiles import MAX_DELAY_MS, MAX_NAME_CHARS, is_profile_name, load_profile_file

MTU_BYTES = 1504  # what one Mahimahi delivery opportunity carries (mm-link's PACKET_SIZE)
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
    if not is_profile_name(name):
        raise ValueError(f"the profile's name must be 1 to {MAX_NAME_CHARS} printable characters")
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
    try:
        load_profile_file(path)  # what was written loads
    except ValueError:
        for p in (path, csv_path):
            p.unlink(missing_ok=True)
        raise
    return path, csv_path


def _quoted(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


_DIGITS = re.compile(r"[0-9]+")


def read_mahimahi(path: str | Path) -> tuple[int, ...]:
    """The delivery opportunities (integer ms, non-decreasing) of a Mahimahi trace file;
    errors name the file and the line. The last one must be > 0 (it is the period)."""
    path = Path(path)
    out: list[int] = []
    for lineno, raw in enumerate(read_text_file(path, "Mahimahi trace").splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if not _DIGITS.fullmatch(line) or len(line) > 15:
            raise ValueError(f"{path.name}:{lineno}: not a millisecond timestamp (an integer >= 0)")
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


DEFAULT_MAHIMAHI_S = 60.0  # a stream of at least this long by default, s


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
    `duration_s` (default: one period of the trace, at least DEFAULT_MAHIMAHI_S), as mm-link
    does it (its LinkQueue): before a packet is queued, every opportunity up to its arrival
    is used, so it leaves at a later one; an opportunity carries MTU_BYTES, spent on the
    packet in transit first, then on the queue's head (a packet may span opportunities);
    the drop-tail limit counts the queue, not the packet in transit. ValueError, one line,
    naming the parameter, when one is out of range or a delay would pass MAX_DELAY_MS (the
    stream is faster than the link and the queue is unbounded)."""
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 10_000.0):
        raise ValueError(f"--rate must lie in (0, 10000] Hz, got {rate_hz!r}")
    if not 1 <= packet_bytes <= MTU_BYTES:
        raise ValueError(f"--packet-bytes must lie in [1, {MTU_BYTES}], got {packet_bytes!r}")
    if queue_packets is not None and not 1 <= queue_packets <= 1_000_000:
        raise ValueError(f"--queue-packets must lie in [1, 1000000], got {queue_packets!r}")
    if not (math.isfinite(base_delay_ms) and 0.0 <= base_delay_ms <= MAX_DELAY_MS):
        raise ValueError(
            f"--base-delay-ms must lie in [0, {MAX_DELAY_MS:g}] ms, got {base_delay_ms!r}"
        )
    period = opportunities_ms[-1]
    if duration_s is None:
        duration_s = max(period / 1000.0, DEFAULT_MAHIMAHI_S)
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 3600.0):
        raise ValueError(f"--duration must lie in (0, 3600] s, got {duration_s!r}")
    n = max(1, round(rate_hz * duration_s))
    if n > MAX_TRACE_VALUES:
        raise ValueError(
            f"--rate x --duration is {n} samples, more than a trace holds ({MAX_TRACE_VALUES})"
        )
    out: list[float | None] = [None] * n
    arrival = [1000.0 * i / rate_hz for i in range(n)]
    queue: deque[int] = deque()  # samples waiting
    transit = -1  # the sample being sent, -1: none
    transit_left = 0  # its bytes still to send
    limit_ms = MAX_DELAY_MS - base_delay_ms
    m = len(opportunities_ms)
    k = 0  # opportunities used so far (k // m: the cycle)

    def next_time() -> int:
        return (k // m) * period + opportunities_ms[k % m]

    def use(t: int) -> None:
        nonlocal transit, transit_left
        budget = MTU_BYTES
        while budget > 0:
            if transit < 0:
                if not queue:
                    return
                transit, transit_left = queue.popleft(), packet_bytes
            if t - arrival[transit] > limit_ms:
                raise ValueError(
                    f"sample {transit} would wait over {limit_ms:g} ms: the link carries less "
                    f"than the stream's {rate_hz:g} x {packet_bytes} B/s; bound the queue "
                    "(--queue-packets) or lower --rate or --packet-bytes"
                )
            sent = min(budget, transit_left)
            transit_left -= sent
            budget -= sent
            if transit_left == 0:
                out[transit] = t - arrival[transit] + base_delay_ms
                transit = -1

    for i in range(n):
        while next_time() <= arrival[i]:  # mm-link's rationalize(now), then enqueue
            use(next_time())
            k += 1
        if queue_packets is None or len(queue) < queue_packets:
            queue.append(i)
    while queue or transit >= 0:
        use(next_time())
        k += 1
    return out
