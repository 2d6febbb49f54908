"""LatestReceiver: newest-sample-wins, stale/duplicate classification, delay and loss."""

import math
import statistics

import pytest
from hypothesis import given
from hypothesis import strategies as st

from channel.messages import LatestReceiver, RunningStats, Sample


def sample(seq: int, send_time_s: float = 0.0) -> Sample:
    return Sample(seq, send_time_s, (float(seq),))


def test_sample_is_frozen() -> None:
    s = sample(1)
    with pytest.raises(AttributeError):
        s.seq = 2  # type: ignore[misc]


def test_in_order_stream_is_all_accepted_and_latest_wins() -> None:
    rx = LatestReceiver()
    for k in range(10):
        assert rx.accept(sample(k, 0.002 * k), 0.002 * k + 0.03)
        assert rx.latest == sample(k, 0.002 * k)
    assert (rx.accepted, rx.stale, rx.duplicate, rx.unique) == (10, 0, 0, 10)
    assert rx.loss_rate() == 0.0


def test_stale_sample_is_dropped_and_latest_kept() -> None:
    rx = LatestReceiver()
    assert rx.accept(sample(1), 0.1)
    assert rx.accept(sample(3), 0.2)
    assert not rx.accept(sample(2), 0.3)
    assert rx.latest is not None and rx.latest.seq == 3
    assert rx.latest_recv_time_s == 0.2
    assert (rx.accepted, rx.stale, rx.duplicate, rx.unique) == (2, 1, 0, 3)
    # Seq 2 arrived late but arrived: nothing was lost.
    assert rx.loss_rate() == 0.0


def test_duplicates_of_newest_and_of_stale_samples_are_told_apart() -> None:
    rx = LatestReceiver()
    assert rx.accept(sample(5), 0.0)
    assert not rx.accept(sample(5), 0.0)  # duplicate of the newest
    assert not rx.accept(sample(4), 0.0)  # stale, first copy
    assert not rx.accept(sample(4), 0.0)  # duplicate of a stale one
    assert (rx.accepted, rx.stale, rx.duplicate, rx.unique) == (1, 1, 2, 2)


def test_sample_older_than_window_is_stale_but_not_counted_unique() -> None:
    rx = LatestReceiver(window=4)
    rx.accept(sample(10), 0.0)
    assert not rx.accept(sample(6), 0.0)  # age 4: outside the window
    assert not rx.accept(sample(7), 0.0)  # age 3: inside
    assert (rx.stale, rx.duplicate, rx.unique) == (2, 0, 2)


def test_jump_past_window_keeps_memory_bounded_and_classification_working() -> None:
    rx = LatestReceiver(window=64)
    rx.accept(sample(0), 0.0)
    rx.accept(sample(10**15), 0.0)
    assert rx._seen.size == 64  # the ring of numbers seen is the window, whatever the numbers
    assert not rx.accept(sample(10**15 - 1), 0.0)
    assert not rx.accept(sample(10**15 - 1), 0.0)
    assert (rx.stale, rx.duplicate) == (1, 1)


def test_loss_rate_from_sequence_numbers_and_from_sent_count() -> None:
    rx = LatestReceiver()
    assert math.isnan(rx.loss_rate())
    for seq in (3, 4, 7, 9, 12):  # span 3..12 = 10 numbers, 5 received
        rx.accept(sample(seq), 0.0)
    assert rx.loss_rate() == pytest.approx(0.5)
    assert rx.loss_rate(sent_count=20) == pytest.approx(0.75)
    assert rx.stats().loss_rate == pytest.approx(0.5)


def test_delay_statistics_match_closed_form() -> None:
    rx = LatestReceiver()
    sends = [100.0, 100.002, 100.004, 100.006, 100.008]
    delays = [0.031, 0.045, 0.022, 0.050, 0.020]
    for k, (t, d) in enumerate(zip(sends, delays, strict=True)):
        rx.accept(sample(k, t), t + d)
    realised = [(t + d) - t for t, d in zip(sends, delays, strict=True)]
    st_all = rx.delay_stats()
    assert st_all.count == 5
    assert st_all.mean_s == pytest.approx(statistics.fmean(realised), abs=1e-15)
    assert st_all.std_s == pytest.approx(statistics.pstdev(realised), abs=1e-15)
    assert st_all.min_s == min(realised) and st_all.max_s == max(realised)
    # All arrived in order, so every delay is also an accepted one.
    assert rx.accepted_delay_stats() == st_all


def test_accepted_delay_excludes_dropped_copies() -> None:
    rx = LatestReceiver()
    rx.accept(sample(2, 0.0), 0.010)
    rx.accept(sample(1, 0.0), 0.500)  # stale: in the channel's delay, not in the accepted one
    assert rx.delay_stats().max_s == 0.500
    assert rx.accepted_delay_stats().max_s == 0.010
    assert rx.accepted_delay_stats().count == 1


def test_running_stats_is_accurate_with_a_large_offset() -> None:
    # Sum-of-squares formulas lose every digit here; Welford keeps them.
    rs = RunningStats()
    xs = [1e6 + 1e-3 * (k % 7) for k in range(10_000)]
    for x in xs:
        rs.add(x)
    assert rs.summary().std_s == pytest.approx(statistics.pstdev(xs), rel=1e-6)


def test_empty_statistics_are_nan() -> None:
    s = LatestReceiver().stats()
    assert s.delay.count == 0 and math.isnan(s.delay.mean_s) and math.isnan(s.loss_rate)
    assert s.newest_seq is None and s.first_seq is None


@given(st.lists(st.integers(min_value=0, max_value=300), max_size=400))
def test_any_arrival_order_accepts_each_seq_at_most_once(arrivals: list[int]) -> None:
    rx = LatestReceiver(window=512)
    accepted = [seq for seq in arrivals if rx.accept(sample(seq), 0.0)]
    # Accepted sequence numbers are exactly the strict running maxima of the arrivals.
    records, best = [], -1
    for seq in arrivals:
        if seq > best:
            records.append(seq)
            best = seq
    assert accepted == records
    assert len(set(accepted)) == len(accepted)
    distinct = len(set(arrivals))
    assert rx.unique == distinct
    assert rx.duplicate == len(arrivals) - distinct
    assert rx.accepted + rx.stale + rx.duplicate == len(arrivals)
    if arrivals:
        span = max(arrivals) - min(arrivals) + 1
        assert rx.loss_rate() == pytest.approx(1.0 - distinct / span)


@pytest.mark.parametrize("seq", [-1, 2**63, 2**70])
def test_a_sequence_number_outside_int64_is_refused_naming_it(seq: int) -> None:
    """The ring of numbers seen holds int64 (receiver_take); the wire refuses these too."""
    rx = LatestReceiver()
    with pytest.raises(ValueError, match=r"sequence number must be an integer in \[0, 2\*\*63\)"):
        rx.accept(sample(seq), 0.0)
    assert rx.accepted == 0 and rx.stale == 0
