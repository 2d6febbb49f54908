"""The probe's analysis at its largest: a million pings, each answered (`probe.prober.analyse`).

Times the acknowledgement bookkeeping (`AckWindows`: which pings the received windows
acknowledge and cover) against the way it was first written (every 1024-ping window OR-ed
into one n-bit integer: quadratic), on replies in order (an honest link) and shuffled (a
reordering or hostile echo), then the whole `analyse` of a million-ping log. Medians of
`--repeats`, one process, one core.

    .venv/bin/python bench/bench_probe_analysis.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import random
import statistics
import time
from collections.abc import Callable

from channel.echo import ACK_BITS, EchoState, encode_pong
from probe.prober import AckWindows, ProbeLog, analyse

FULL = (1 << ACK_BITS) - 1


def big_int_or(n: int, replies: list[tuple[int, int]]) -> None:
    """The first version: one n-bit integer per bitmap, each window OR-ed in."""
    acked = covered = 0
    for top, ack in replies:
        base = top - (ACK_BITS - 1)
        if base >= 0:
            acked |= ack << base
            covered |= FULL << base
        else:
            acked |= ack >> -base
            covered |= FULL >> -base


def windows(n: int, replies: list[tuple[int, int]]) -> None:
    w = AckWindows(n)
    for top, ack in replies:
        w.add(top, ack)
    w.acked()
    w.covered()


def median_s(f: Callable[[int, list[tuple[int, int]]], object], n: int,
             replies: list[tuple[int, int]], repeats: int) -> float:  # fmt: skip
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(n, replies)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def probe_log(n: int) -> ProbeLog:
    """A log of n pings at 10 kHz, each answered 20 ms later by a real echo's pong."""
    log = ProbeLog(10_000.0, "peer")
    echo = EchoState()
    for i in range(n):
        t = 100_000 * i
        ping = log.send(t, t + 7)
        pong = echo.answer(ping, t + 10_000_000, t + 10_000_007, t + 10_000_100, t + 10_000_107)
        assert pong is not None
        assert log.take(encode_pong(pong), t + 20_000_000, t + 20_000_007)
    return log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rnd = random.Random(0)
    print("acknowledgement bookkeeping, median of", args.repeats, "(s)")
    print(f"{'replies':>9} {'order':>9} {'big-int OR':>11} {'AckWindows':>11} {'ratio':>6}")
    for n in (100_000, 300_000, 1_000_000):
        replies = [(i, rnd.getrandbits(ACK_BITS)) for i in range(n)]
        for order in ("in order", "shuffled"):
            if order == "shuffled":
                rnd.shuffle(replies)
            old = median_s(big_int_or, n, replies, args.repeats)
            new = median_s(windows, n, replies, args.repeats)
            print(f"{n:>9} {order:>9} {old:>11.2f} {new:>11.2f} {old / new:>5.1f}x")
    log = probe_log(1_000_000)
    whole = median_s(lambda n, _: analyse(log), 0, [], args.repeats)
    print(f"analyse() of a 1,000,000-ping log, every ping answered: {whole:.2f} s")


if __name__ == "__main__":
    main()
