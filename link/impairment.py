"""Seeded, composable network impairment: delay, loss, duplication, reordering.

The models as implemented: docs/equations.md, section 11.

An `Impairment` composes one `DelayModel` and one `LossModel` with a single seeded
`random.Random`, and turns a send time into the times at which copies of the sample arrive:

    deliveries(t) = ()                       lost
                  = (t + d1,)                delivered once, d1 ~ delay model
                  = (t + d1, t + d2) sorted  duplicated (probability p_dup), own delay d2

Independent delays reorder samples naturally, as UDP does; `in_order=True` turns the path into
a FIFO pipe instead (no copy is delivered before one sent earlier, at the cost of delays
inflated by queueing behind slow predecessors). `ImpairedLink` is the virtual-time queue built
on it, for the co-simulation; the real-time relay calls `deliveries` with its clock.

Link outages (`Outage`, `in_outage`, `OutageSchedule`): a sample SENT while its direction of
the link is down is lost, whatever the loss model says; samples sent before an outage still
arrive with their delay. An `Impairment` given an `OutageSchedule` masks its own result with
it, so the co-simulation (`ImpairedLink`) and the relay share this one definition. The
outage times count from the link's start, `origin_s` on the clock of `deliveries`: 0 in
virtual time (t = 0 of the run), the moment the relay took the profile in real time. The
draws are made for a masked sample as for any other, so a seed gives the same fate to every
sample sent outside the outages with or without them (in FIFO mode, a sample lost to an
outage queues nobody behind it, so later deliveries can only be earlier).

Everything is pure: no clock is read, times are arguments. The random draws are per sample
with `random.Random` (a few hundred ns each, much cheaper than a numpy call per sample), and
the same seed gives identical results to the last bit. Models that carry state (the trace
position, the Gilbert-Elliott channel state) belong to the one `Impairment` they were given to.
"""

from __future__ import annotations

import heapq
import math
import random
import re
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from statistics import NormalDist
from typing import Generic, Protocol, TypeVar

T = TypeVar("T")

_STANDARD_NORMAL = NormalDist()


class DelayModel(Protocol):
    """One-way delay of one copy of a sample."""

    def sample_s(self, rng: random.Random) -> float:
        """Draw one delay (s, >= 0) using `rng` (the only source of randomness allowed)."""
        ...


class LossModel(Protocol):
    """Whether one sample is lost."""

    def lost(self, rng: random.Random) -> bool:
        """Decide for the next sample, in send order, using `rng`."""
        ...


def _check_delay(name: str, value_s: float) -> None:
    if not (math.isfinite(value_s) and value_s >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value_s!r}")


def _check_probability(name: str, p: float) -> None:
    if not (0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {p!r}")


class ConstantDelay:
    """d = delay_s, always."""

    __slots__ = ("delay_s",)

    def __init__(self, delay_s: float) -> None:
        _check_delay("delay_s", delay_s)
        self.delay_s = delay_s

    def sample_s(self, rng: random.Random) -> float:
        """Return the constant delay; draws nothing from `rng`."""
        return self.delay_s


class UniformDelay:
    """d ~ U[lo_s, hi_s]."""

    __slots__ = ("lo_s", "hi_s", "_width_s")

    def __init__(self, lo_s: float, hi_s: float) -> None:
        _check_delay("lo_s", lo_s)
        _check_delay("hi_s", hi_s)
        if hi_s < lo_s:
            raise ValueError(f"hi_s ({hi_s}) must be >= lo_s ({lo_s})")
        self.lo_s = lo_s
        self.hi_s = hi_s
        self._width_s = hi_s - lo_s

    def sample_s(self, rng: random.Random) -> float:
        """One draw: lo + (hi - lo) u, u ~ U[0, 1)."""
        return self.lo_s + self._width_s * rng.random()


@lru_cache(maxsize=256)
def solve_truncated_normal(
    mean_s: float, std_s: float, lo_s: float, hi_s: float
) -> tuple[float, float]:
    """(mu, sigma) of the normal whose truncation to [lo, hi] has the given mean and std.

    Truncation pulls the mean towards the middle and shrinks the spread, so asking a normal
    for the measured mean and std directly would under-shoot the std (by 0.3 ms for the
    paper's 35 ms profile, 2.1 ms for the 500 ms one). Solves E[X] = mean, Std[X] = std for
    X ~ N(mu, sigma^2) | [lo, hi] (`truncated_normal_moments`), in units where
    [lo, hi] = [0, 1]. Raises ValueError when no truncated normal has these moments (std
    too large for the range: a truncated normal is at most as spread as the uniform; or
    mean too close to a bound for that std); the clearly impossible cases are refused before
    solving.
    """
    width = hi_s - lo_s
    unreachable = ValueError(
        f"no truncated normal on [{lo_s:.6g}, {hi_s:.6g}] s has mean {mean_s:.6g} s and std "
        f"{std_s:.6g} s (std must be below about {width / math.sqrt(12.0):.6g} s and mean "
        "farther from the bounds)"
    )
    values = (mean_s, std_s, lo_s, hi_s)
    if not (all(math.isfinite(v) for v in values) and lo_s < mean_s < hi_s and std_s > 0.0):
        raise unreachable
    m = (mean_s - lo_s) / width
    s = std_s / width
    # Necessary conditions, checked before solving (outside them the solver only wanders
    # through overflows): a truncated normal is log-concave, so it is at most as spread as the
    # uniform on [lo, hi] (s^2 < 1/12), and no law on [0, 1] with mean m has s^2 > m (1 - m).
    # Log-concave on a half-line, it is also at most as spread as the exponential: s < m and
    # s < 1 - m (the exponential's limit s = m is reached only as mu -> -inf).
    if not (s * s < 1.0 / 12.0 and s * s < m * (1.0 - m) and s < m and s < 1.0 - m):
        raise unreachable
    near = min(m, 1.0 - m)
    # Newton on (mu, log sigma), from several starts (the later ones help when std is close to
    # the uniform's: sigma much larger than s); the moments are the standard library's
    # (`truncated_normal_moments`), so no scipy is imported on the run path.
    ls = math.log(s)
    starts = [(m, ls), (m, ls + 2.0), (m, ls + 5.0)]
    # Nearly uniform but skewed: the density is then nearly linear, mu far outside [0, 1] on
    # the side away from the mean, with sigma about sqrt(|mu|) (a linear tilt).
    for far in (3.0, 10.0, 30.0, 100.0):
        mu0 = -far if m < 0.5 else 1.0 + far
        starts.append((mu0, 0.5 * math.log(far + 1.0)))
    for start in starts:
        z = _newton_moments(m, s, start)
        if z is not None:
            mu, sigma = z
            return lo_s + width * mu, width * sigma
    if s > 0.99 * near:
        raise ValueError(
            f"could not solve the truncated normal on [{lo_s:.6g}, {hi_s:.6g}] s for mean "
            f"{mean_s:.6g} s and std {std_s:.6g} s: the std is within 1 % of the distance "
            "from the mean to a bound, a nearly exponential law that a truncated normal "
            "reaches only in the limit (lower the std, or use a trace delay)"
        )
    raise unreachable


_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def truncated_normal_moments(mu: float, sigma: float) -> tuple[float, float]:
    """(mean, std) of N(mu, sigma^2) restricted to [0, 1], with the standard library only.

    With a = -mu / sigma, b = (1 - mu) / sigma, Z = Phi(b) - Phi(a) and phi the standard
    density: mean = mu + sigma (phi(a) - phi(b)) / Z and
    var = sigma^2 (1 + (a phi(a) - b phi(b)) / Z - ((phi(a) - phi(b)) / Z)^2). For mu < 1/2
    the problem is reflected about 1/2, so that a < 0 and Z is a difference of erfc tails
    rather than of numbers close to 1. (nan, nan) when Z or the variance vanishes in
    floating point (an interval far in a tail).
    """
    if not (math.isfinite(mu) and math.isfinite(sigma) and sigma > 0.0):
        return math.nan, math.nan
    if mu < 0.5:  # the interval lies mostly right of mu: reflect about 1/2
        mean, std = truncated_normal_moments(1.0 - mu, sigma)
        return 1.0 - mean, std
    a, b = -mu / sigma, (1.0 - mu) / sigma  # a < 0 here (mu >= 1/2)
    Z = 0.5 * (math.erfc(-b / _SQRT2) - math.erfc(-a / _SQRT2))
    if not Z > 1e-250:  # the interval lies this far in a tail: no digits left
        return math.nan, math.nan
    pa = _INV_SQRT_2PI * math.exp(-0.5 * a * a)
    pb = _INV_SQRT_2PI * math.exp(-0.5 * b * b)
    r = (pa - pb) / Z
    var = sigma * sigma * (1.0 + (a * pa - b * pb) / Z - r * r)
    mean = mu + sigma * r
    if not (var > 0.0 and 0.0 <= mean <= 1.0):  # cancellation ate the digits
        return math.nan, math.nan
    return mean, math.sqrt(var)


def _residual(m: float, s: float, mu: float, log_sigma: float) -> tuple[float, float]:
    if log_sigma > 700.0:
        return math.nan, math.nan
    mean, std = truncated_normal_moments(mu, math.exp(log_sigma))
    return mean - m, std - s


def _newton_moments(m: float, s: float, start: tuple[float, float]) -> tuple[float, float] | None:
    """(mu, sigma) in the unit interval with the moments (m, s), by damped Newton on
    (mu, log sigma) with a finite-difference Jacobian; None unless the residual ends below
    1e-9 (it stops at 1e-14, or where no step reduces it further)."""
    mu, ls = start
    r0, r1 = _residual(m, s, mu, ls)
    for _ in range(100):
        if not (math.isfinite(r0) and math.isfinite(r1)):
            return None
        if max(abs(r0), abs(r1)) < 1e-14:
            break
        # Central differences: the moments lose digits to cancellation far in a tail, and a
        # one-sided difference's error there can stall the iteration.
        h = 1e-6
        a0, a1 = _residual(m, s, mu + h, ls)
        b0, b1 = _residual(m, s, mu, ls + h)
        c0, c1 = _residual(m, s, mu - h, ls)
        e0, e1 = _residual(m, s, mu, ls - h)
        j00, j10 = (a0 - c0) / (2.0 * h), (a1 - c1) / (2.0 * h)
        j01, j11 = (b0 - e0) / (2.0 * h), (b1 - e1) / (2.0 * h)
        det = j00 * j11 - j01 * j10
        if not (math.isfinite(det) and det != 0.0):
            return None
        d_mu = (j11 * r0 - j01 * r1) / det
        d_ls = (j00 * r1 - j10 * r0) / det
        step = 1.0
        norm = max(abs(r0), abs(r1))
        while step > 1e-6:  # halve the step until the residual shrinks
            n0, n1 = _residual(m, s, mu - step * d_mu, ls - step * d_ls)
            if math.isfinite(n0) and math.isfinite(n1) and max(abs(n0), abs(n1)) < norm:
                break
            step *= 0.5
        else:
            # No step shrinks the residual: it is at the moments' rounding noise (about 1e-14
            # near the uniform's spread, where sigma is large) or the solve failed.
            break
        mu, ls, r0, r1 = mu - step * d_mu, ls - step * d_ls, n0, n1
    if max(abs(r0), abs(r1)) >= 1e-9:
        return None
    return mu, math.exp(ls)


class TruncatedNormalDelay:
    """d ~ N(mu, sigma^2) restricted to [lo_s, hi_s], with the REALISED mean and std requested.

    (mu, sigma) are solved at construction (`solve_truncated_normal`). Sampling is by inverse
    CDF, one uniform draw per sample: d = mu + sigma Phi^-1(Phi(a) + u (Phi(b) - Phi(a))).
    std_s == 0 or lo_s == hi_s degenerate to the constant mean.
    """

    __slots__ = ("mean_s", "std_s", "lo_s", "hi_s", "mu_s", "sigma_s", "_sign", "_pa", "_dp")

    def __init__(self, mean_s: float, std_s: float, lo_s: float, hi_s: float) -> None:
        for name, value in (("mean_s", mean_s), ("lo_s", lo_s), ("hi_s", hi_s)):
            _check_delay(name, value)
        if not (math.isfinite(std_s) and std_s >= 0.0):
            raise ValueError(f"std_s must be finite and >= 0, got {std_s!r}")
        if not (lo_s <= mean_s <= hi_s):
            raise ValueError(f"mean_s ({mean_s}) must lie in [lo_s, hi_s] = [{lo_s}, {hi_s}]")
        self.mean_s = mean_s
        self.std_s = std_s
        self.lo_s = lo_s
        self.hi_s = hi_s
        if std_s == 0.0 or hi_s == lo_s:
            if std_s != 0.0:
                raise ValueError(f"std_s must be 0 when lo_s == hi_s, got {std_s}")
            self.mu_s, self.sigma_s = mean_s, 0.0
            self._sign, self._pa, self._dp = 1.0, 0.0, 0.0
            return
        if not (lo_s < mean_s < hi_s):
            raise ValueError(f"mean_s ({mean_s}) must lie strictly inside ({lo_s}, {hi_s})")
        self.mu_s, self.sigma_s = solve_truncated_normal(mean_s, std_s, lo_s, hi_s)
        a = (lo_s - self.mu_s) / self.sigma_s
        b = (hi_s - self.mu_s) / self.sigma_s
        # Work in the tail where Phi is small (accurate): reflect when the interval lies
        # right of mu, so that Phi(a) is never a number close to 1.
        self._sign = 1.0
        if a > 0.0:
            self._sign, a, b = -1.0, -b, -a
        self._pa = _STANDARD_NORMAL.cdf(a)
        self._dp = _STANDARD_NORMAL.cdf(b) - self._pa
        if not self._dp > 0.0:
            raise ValueError(f"truncation of N({self.mu_s}, {self.sigma_s}^2) has no mass")

    def sample_s(self, rng: random.Random) -> float:
        """One draw by inverse CDF, clamped to [lo, hi] against rounding."""
        if self.sigma_s == 0.0:
            return self.mu_s
        u = self._pa + self._dp * rng.random()
        if u <= 0.0:
            return self.lo_s if self._sign > 0.0 else self.hi_s
        d = self.mu_s + self._sign * self.sigma_s * _STANDARD_NORMAL.inv_cdf(u)
        return min(max(d, self.lo_s), self.hi_s)


class TraceDelay:
    """Replay recorded delays cyclically, in order, from the first; draws nothing from `rng`."""

    __slots__ = ("delays_s", "_next")

    def __init__(self, delays_s: Sequence[float], checked: bool = False) -> None:
        """`checked`: `delays_s` is a tuple of floats already validated (a profile's spec
        checked them when it was made; a trace may hold a million)."""
        if len(delays_s) == 0:
            raise ValueError("a delay trace needs at least one delay")
        self.delays_s: tuple[float, ...]
        if checked and isinstance(delays_s, tuple):
            self.delays_s = delays_s
        else:
            for i, d in enumerate(delays_s):
                _check_delay(f"delays_s[{i}]", d)
            self.delays_s = tuple(float(d) for d in delays_s)
        self._next = 0

    @classmethod
    def from_file(cls, path: str | Path, column: int = 0) -> TraceDelay:
        """Load delays in milliseconds from a text or CSV file (see `read_trace_ms`)."""
        return cls([d * 1e-3 for d in read_trace_ms(path, column)])

    def sample_s(self, rng: random.Random) -> float:
        """Next delay of the trace, wrapping around at its end."""
        d = self.delays_s[self._next]
        self._next = (self._next + 1) % len(self.delays_s)
        return d


_FIELD_SPLIT = re.compile(r"[,;\s]+")

MAX_TEXT_FILE_BYTES = 64 * 2**20  # default cap of `read_text_file`: 64 MiB
MAX_TRACE_VALUES = 1_000_000  # longest delay trace accepted (33 min of samples at 500 Hz)


def read_text_file(path: str | Path, what: str, max_bytes: int = MAX_TEXT_FILE_BYTES) -> str:
    """The UTF-8 text of the regular file `path`, newlines normalised to LF (as
    `Path.read_text` does). Every failure is a one-line ValueError naming the file: missing,
    not a regular file (a FIFO would block, a directory cannot be read), unreadable, larger
    than `max_bytes`, or not UTF-8. `what` names the kind of file in the messages.
    """
    path = Path(path)
    try:
        if not path.is_file():
            raise ValueError(f"{path.name}: no such {what} (or not a regular file)")
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ValueError(f"{path.name}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise ValueError(f"{path.name}: {what} larger than {max_bytes / 2**20:g} MiB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path.name}: {what} is not UTF-8 text (byte {exc.start})") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


LOST_MARKERS = frozenset({"lost", "-"})  # a trace record that says its sample was lost


def read_trace_records(
    path: str | Path, column: int = 0, max_ms: float = math.inf
) -> tuple[float | None, ...]:
    """One entry per record of a delay trace file: the delay in milliseconds, or None for a
    lost sample (the field `lost` or `-`). One record per line, fields split by commas,
    semicolons or whitespace, `column` (0-based) taken; blank lines and `#` comments are
    ignored, and so is a first record that is neither a number nor a marker (a CSV header).
    Each delay must lie in [0, max_ms]; at most MAX_TRACE_VALUES records. Errors name the file
    and the line, never what the line holds (a trace file may be someone else's secret).
    """
    path = Path(path)
    records: list[float | None] = []
    header_allowed = True
    for lineno, raw in enumerate(read_text_file(path, "delay trace").splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f for f in _FIELD_SPLIT.split(line) if f]
        if column >= len(fields):
            raise ValueError(f"{path.name}:{lineno}: no column {column} (it has {len(fields)})")
        text = fields[column]
        if len(records) == MAX_TRACE_VALUES:
            raise ValueError(f"{path.name}:{lineno}: more than {MAX_TRACE_VALUES} records")
        if text.lower() in LOST_MARKERS:
            header_allowed = False
            records.append(None)
            continue
        try:
            value = float(text)
        except ValueError:
            if header_allowed:
                header_allowed = False
                continue
            raise ValueError(f"{path.name}:{lineno}: not a delay in ms (nor 'lost')") from None
        header_allowed = False
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{path.name}:{lineno}: delay must be finite and >= 0 ms")
        if value > max_ms:
            raise ValueError(f"{path.name}:{lineno}: delay must be <= {max_ms:g} ms")
        records.append(value)
    if not records:
        raise ValueError(f"{path.name}: no delays found")
    return tuple(records)


def read_trace_ms(path: str | Path, column: int = 0, max_ms: float = math.inf) -> tuple[float, ...]:
    """The delays (ms) of the delivered samples of a trace file (`read_trace_records`; the
    lost ones skipped, so that a delay trace replays the delivered samples in order)."""
    values = tuple(v for v in read_trace_records(path, column, max_ms) if v is not None)
    if not values:
        raise ValueError(f"{Path(path).name}: no delays found (every record is lost)")
    return values


def read_loss_pattern(path: str | Path, column: int = 0) -> tuple[bool, ...]:
    """Per record of a trace file (`read_trace_records`), whether its sample was lost."""
    return tuple(v is None for v in read_trace_records(path, column))


class NoLoss:
    """Nothing is lost; draws nothing from `rng`."""

    __slots__ = ()

    def lost(self, rng: random.Random) -> bool:
        """Always False."""
        return False


class BernoulliLoss:
    """Each sample lost independently with probability `p`."""

    __slots__ = ("p",)

    def __init__(self, p: float) -> None:
        _check_probability("p", p)
        self.p = p

    def lost(self, rng: random.Random) -> bool:
        """One draw: lost iff u < p."""
        return rng.random() < self.p


class TraceLoss:
    """Replay a recorded loss pattern cyclically, in send order, from the first sample: sample
    n is lost iff `pattern[n mod len]`; draws nothing from `rng`. With a `TraceDelay` of the
    delivered samples' delays, the pair replays a measured link sample by sample."""

    __slots__ = ("pattern", "_next")

    def __init__(self, pattern: Sequence[bool], checked: bool = False) -> None:
        """`checked`: `pattern` is a tuple of bools already validated (a profile's spec
        checked it when it was made; a trace may hold a million)."""
        if not 1 <= len(pattern) <= MAX_TRACE_VALUES:
            raise ValueError(f"a loss trace holds 1 to {MAX_TRACE_VALUES} samples")
        self.pattern: tuple[bool, ...]
        if checked and isinstance(pattern, tuple):
            self.pattern = pattern
        else:
            self.pattern = tuple(bool(p) for p in pattern)
        self._next = 0

    def lost(self, rng: random.Random) -> bool:
        """The next entry of the pattern, wrapping around at its end."""
        lost = self.pattern[self._next]
        self._next = (self._next + 1) % len(self.pattern)
        return lost


class GilbertElliottLoss:
    """Two-state Markov (Gilbert-Elliott) bursty loss.

    Per sample, in send order: lost with probability `loss_in_good` or `loss_in_bad`
    according to the current state, then the state moves good -> bad with `p_good_to_bad`,
    bad -> good with `p_bad_to_good`. The first state is drawn from the stationary law
    pi_bad = p_gb / (p_gb + p_bg), so the loss process is stationary from the first sample:
    mean loss = (1 - pi_bad) loss_in_good + pi_bad loss_in_bad.
    """

    __slots__ = ("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad", "_bad")

    def __init__(
        self,
        p_good_to_bad: float,
        p_bad_to_good: float,
        loss_in_good: float = 0.0,
        loss_in_bad: float = 1.0,
    ) -> None:
        _check_probability("p_good_to_bad", p_good_to_bad)
        _check_probability("p_bad_to_good", p_bad_to_good)
        _check_probability("loss_in_good", loss_in_good)
        _check_probability("loss_in_bad", loss_in_bad)
        if p_good_to_bad + p_bad_to_good == 0.0:
            raise ValueError("p_good_to_bad + p_bad_to_good must be > 0 (a state must be left)")
        self.p_good_to_bad = p_good_to_bad
        self.p_bad_to_good = p_bad_to_good
        self.loss_in_good = loss_in_good
        self.loss_in_bad = loss_in_bad
        self._bad: bool | None = None  # None until the first sample draws the initial state

    @classmethod
    def from_rate_and_burst(
        cls, mean_loss_rate: float, mean_burst_length: float
    ) -> GilbertElliottLoss:
        """Simple Gilbert model (no loss in good, all lost in bad) with the given stationary
        loss rate r and mean run length L of consecutive losses (in samples):
        p_bg = 1 / L, p_gb = r p_bg / (1 - r). Needs 0 <= r < 1 and L >= max(1, r / (1 - r)),
        because a good spell lasts at least one sample.
        """
        if not (0.0 <= mean_loss_rate < 1.0):
            raise ValueError(f"mean_loss_rate must be in [0, 1), got {mean_loss_rate!r}")
        if not (math.isfinite(mean_burst_length) and mean_burst_length >= 1.0):
            raise ValueError(f"mean_burst_length must be >= 1 sample, got {mean_burst_length!r}")
        p_bg = 1.0 / mean_burst_length
        p_gb = mean_loss_rate * p_bg / (1.0 - mean_loss_rate)
        if p_gb > 1.0:
            minimum = mean_loss_rate / (1.0 - mean_loss_rate)
            raise ValueError(
                f"mean_burst_length must be >= {minimum:.6g} samples for a loss rate of "
                f"{mean_loss_rate} (got {mean_burst_length})"
            )
        return cls(p_gb, p_bg, 0.0, 1.0)

    @property
    def pi_bad(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def mean_loss_rate(self) -> float:
        """Stationary loss probability."""
        pi_bad = self.pi_bad
        return (1.0 - pi_bad) * self.loss_in_good + pi_bad * self.loss_in_bad

    def lost(self, rng: random.Random) -> bool:
        """Loss draw in the current state, then one state transition (two draws)."""
        bad = self._bad
        if bad is None:
            bad = rng.random() < self.pi_bad
        lost = rng.random() < (self.loss_in_bad if bad else self.loss_in_good)
        if bad:
            self._bad = not rng.random() < self.p_bad_to_good
        else:
            self._bad = rng.random() < self.p_good_to_bad
        return lost


OUTAGE_DIRECTIONS = ("both", "master_to_slave", "slave_to_master")
"""What an outage may cut: both directions, q(k) only (master -> slave), y(k) only."""
LINK_DIRECTIONS = ("master_to_slave", "slave_to_master")
"""The direction of one link: q(k) master -> slave, y(k) slave -> master."""
MAX_OUTAGES = 1000  # outages a profile may declare
MAX_OUTAGE_S = 3600.0  # latest start_s and longest duration_s of an outage (s)


@dataclass(frozen=True, slots=True)
class Outage:
    """The link is down in `direction` for samples sent at t in [start_s, start_s + duration_s).

    t counts from the link's start (see the module docstring). The interval is half-open: a
    sample sent at `start_s` is lost, one sent at `end_s` is not.
    """

    start_s: float  # when the link goes down, s after its start, in [0, MAX_OUTAGE_S]
    duration_s: float  # how long it stays down, s, in (0, MAX_OUTAGE_S]
    direction: str = "both"  # one of OUTAGE_DIRECTIONS

    def __post_init__(self) -> None:
        for name, v in (("start_s", self.start_s), ("duration_s", self.duration_s)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"outage {name} must be a finite number, got {v!r}")
        if not 0.0 <= self.start_s <= MAX_OUTAGE_S:
            raise ValueError(
                f"outage start_s must lie in [0, {MAX_OUTAGE_S:g}], got {self.start_s!r}"
            )
        if not 0.0 < self.duration_s <= MAX_OUTAGE_S:
            raise ValueError(
                f"outage duration_s must lie in (0, {MAX_OUTAGE_S:g}], got {self.duration_s!r}"
            )
        if self.direction not in OUTAGE_DIRECTIONS:
            raise ValueError(
                f"outage direction must be one of {', '.join(OUTAGE_DIRECTIONS)}, "
                f"got {self.direction!r}"
            )

    @property
    def end_s(self) -> float:
        """When the link is up again (s after its start): the first send time not lost."""
        return self.start_s + self.duration_s

    def applies_to(self, direction: str) -> bool:
        """Whether this outage cuts the link direction `direction` (one of LINK_DIRECTIONS)."""
        return self.direction == "both" or self.direction == direction

    def to_dict(self) -> dict[str, float | str]:
        """The [[outages]] table of a profile file."""
        return {"start_s": self.start_s, "duration_s": self.duration_s, "direction": self.direction}


def _check_link_direction(direction: str) -> None:
    if direction not in LINK_DIRECTIONS:
        raise ValueError(
            f"link direction must be one of {', '.join(LINK_DIRECTIONS)}, got {direction!r}"
        )


def in_outage(outages: Iterable[Outage], direction: str, t_s: float) -> bool:
    """THE definition: a sample sent at `t_s` (s after the link's start) on the link direction
    `direction` ("master_to_slave" or "slave_to_master") is lost iff some outage that applies
    to that direction (its own, or "both") has start_s <= t_s < start_s + duration_s.
    Overlapping outages are simply their union. `OutageSchedule.covers` is the same test in
    O(log n), for the links.
    """
    _check_link_direction(direction)
    return any(o.applies_to(direction) and o.start_s <= t_s < o.end_s for o in outages)


class OutageSchedule:
    """The outages of one link direction, merged into sorted disjoint half-open intervals.

    `covers(t)` equals `in_outage(outages, direction, t)` (the intervals' ends are the
    outages' own `end_s`, so the two agree to the last bit) but bisects instead of scanning:
    a link asks once per sample.
    """

    __slots__ = ("direction", "intervals", "_starts")

    def __init__(self, outages: Iterable[Outage], direction: str) -> None:
        _check_link_direction(direction)
        spans = sorted((o.start_s, o.end_s) for o in outages if o.applies_to(direction))
        merged: list[tuple[float, float]] = []
        for start, end in spans:
            if merged and start <= merged[-1][1]:  # overlapping or touching: one interval
                merged[-1] = (merged[-1][0], max(merged[-1][1], end))
            else:
                merged.append((start, end))
        self.direction = direction
        self.intervals: tuple[tuple[float, float], ...] = tuple(merged)  # [start, end), s
        self._starts = [start for start, _ in merged]

    def covers(self, t_s: float) -> bool:
        """Whether a sample sent at `t_s` (s after the link's start) is lost to an outage."""
        i = bisect_right(self._starts, t_s) - 1
        return i >= 0 and t_s < self.intervals[i][1]

    def __bool__(self) -> bool:
        """False when no outage applies to this direction."""
        return bool(self.intervals)


class Impairment:
    """Delay, loss, duplication, (optionally forbidden) reordering, from one seeded RNG;
    and outages, which drop every sample sent while the link is down.

    `deliveries(t)` must be called once per sample, in send order; the draw sequence (loss,
    delay, duplicate?, second delay) is fixed so that a seed reproduces a run exactly. The
    outages (an `OutageSchedule`) are timed from `origin_s`, on the clock of `deliveries`:
    a sample sent at t is in an outage iff `outages.covers(t - origin_s)`.
    """

    __slots__ = (
        "delay",
        "loss",
        "seed",
        "duplicate_probability",
        "in_order",
        "outages",
        "origin_s",
        "_rng",
        "_floor_s",
    )

    def __init__(
        self,
        delay: DelayModel,
        loss: LossModel,
        seed: int,
        duplicate_probability: float = 0.0,
        in_order: bool = False,
        outages: OutageSchedule | None = None,
        origin_s: float = 0.0,
    ) -> None:
        _check_probability("duplicate_probability", duplicate_probability)
        if not math.isfinite(origin_s):
            raise ValueError(f"origin_s must be finite, got {origin_s!r}")
        self.delay = delay
        self.loss = loss
        self.seed = seed
        self.duplicate_probability = duplicate_probability
        self.in_order = in_order
        self.outages = outages  # None or empty: the link never goes down
        self.origin_s = origin_s  # t = 0 of the outages, on the clock of deliveries() (s)
        self._rng = random.Random(seed)
        self._floor_s = -math.inf  # latest delivery scheduled so far (FIFO mode only)

    def in_outage(self, send_time_s: float) -> bool:
        """Whether a sample sent at `send_time_s` (the clock of `deliveries`) is lost to an
        outage; draws nothing."""
        outages = self.outages
        return outages is not None and outages.covers(send_time_s - self.origin_s)

    def deliveries(self, send_time_s: float) -> tuple[float, ...]:
        """Delivery times of the copies of a sample sent at `send_time_s` (s), ascending.

        () when lost (by the loss model, or sent during an outage), one time normally, two
        when duplicated. With `in_order`, each time is at least every delivery time returned
        before (FIFO: queueing, never overtaking). A sample sent during an outage takes its
        draws like any other (the rest of the run does not depend on the outages) and is
        then dropped, without queueing later ones behind it.
        """
        rng = self._rng
        down = self.in_outage(send_time_s)
        if self.loss.lost(rng):
            return ()
        t1 = send_time_s + self.delay.sample_s(rng)
        if self.duplicate_probability > 0.0 and rng.random() < self.duplicate_probability:
            t2 = send_time_s + self.delay.sample_s(rng)
            if down:
                return ()
            if t2 < t1:
                t1, t2 = t2, t1
            if self.in_order:
                t1 = max(t1, self._floor_s)
                t2 = max(t2, t1)
                self._floor_s = t2
            return (t1, t2)
        if down:
            return ()
        if self.in_order:
            t1 = max(t1, self._floor_s)
            self._floor_s = t1
        return (t1,)


class ImpairedLink(Generic[T]):
    """A one-way virtual-time channel: samples go in at send time and come out when due.

    A heap of (delivery time, arrival order, item): items due at the same instant come out in
    the order they were scheduled, so runs are deterministic and FIFO mode stays FIFO.
    """

    __slots__ = (
        "impairment",
        "sent",
        "dropped",
        "outage_dropped",
        "duplicated",
        "delivered",
        "_heap",
        "_order",
    )

    def __init__(self, impairment: Impairment) -> None:
        self.impairment = impairment
        self.sent = 0  # samples handed to send()
        self.dropped = 0  # samples lost (no copy scheduled), outages included
        self.outage_dropped = 0  # of which sent during an outage
        self.duplicated = 0  # samples scheduled twice
        self.delivered = 0  # copies popped so far
        self._heap: list[tuple[float, int, T]] = []
        self._order = 0

    def send(self, t_s: float, item: T) -> tuple[float, ...]:
        """Schedule `item`, sent at `t_s` (s); returns its delivery times (() if lost)."""
        times = self.impairment.deliveries(t_s)
        self.sent += 1
        if not times:
            self.dropped += 1
            if self.impairment.in_outage(t_s):
                self.outage_dropped += 1
        elif len(times) > 1:
            self.duplicated += 1
        for t in times:
            heapq.heappush(self._heap, (t, self._order, item))
            self._order += 1
        return times

    def pop_due_timed(self, t_s: float) -> list[tuple[float, T]]:
        """(delivery time, item) of every copy due by `t_s` (s), in delivery order."""
        heap = self._heap
        out: list[tuple[float, T]] = []
        while heap and heap[0][0] <= t_s:
            t, _, item = heapq.heappop(heap)
            out.append((t, item))
        self.delivered += len(out)
        return out

    def pop_due(self, t_s: float) -> list[T]:
        """Every copy due by `t_s` (s), in delivery order."""
        return [item for _, item in self.pop_due_timed(t_s)]

    def next_delivery_s(self) -> float | None:
        """Delivery time of the next copy in flight (s), None when empty: lets an
        event-driven co-simulation jump straight to it."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        """Copies in flight."""
        return len(self._heap)
