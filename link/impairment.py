"""Seeded, composable network impairment: delay, loss, duplication, reordering, outages.

An `Impairment` (a delay model, a loss model, one seeded `random.Random`, an `OutageSchedule`)
turns a send time into the arrival times of the sample's copies (`deliveries`); `ImpairedLink`
is the virtual-time queue built on it, and the real-time relay calls `deliveries` with its own
clock. Pure: no clock is read. As implemented: docs/equations.md, section 11.
"""

from __future__ import annotations

import heapq
import math
import random
import re
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from statistics import NormalDist
from typing import Annotated, Any, ClassVar, Generic, Protocol, TypeVar

from core.records import AnyText, FieldError, MaxLen, OneOf, Range, Unit, check_fields, encode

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


def _check_probability(name: str, p: float) -> None:
    if not (0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {p!r}")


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


MAX_DELAY_MS = 10_000.0
"""Largest one-way delay a model may ask for (ms): the relay holds each copy of a sample until
its delivery time, so this bounds how long (and so how many) samples it holds; 10 s is twenty
times the paper's worst channel."""
MAX_BURST_SAMPLES = 1_000_000.0  # largest Gilbert-Elliott mean_burst_length, samples

Ms = Annotated[float, Range(ge=0.0, le=MAX_DELAY_MS), Unit("ms")]  # a delay in a file
Probability = Annotated[float, Range(ge=0.0, le=1.0)]


# ms <-> s by shifting the shortest decimal form, not by float arithmetic: 6.1 / 1e3 is not
# the float 0.0061, and 0.0061 * 1e3 is 6.1000000000000005. This way the TOML's "6.1" equals
# the literal 0.0061 s, and dict -> profile -> dict is exact for values of up to 15
# significant digits, so a profile sent over the network rebuilds bit-identically.
def ms_to_s(value_ms: float) -> float:
    """`value_ms` in seconds, exactly as its decimal form says."""
    return float(Decimal(repr(float(value_ms))).scaleb(-3))


def s_to_ms(value_s: float) -> float:
    """`value_s` in milliseconds, exactly as its decimal form says."""
    return float(Decimal(repr(float(value_s))).scaleb(3))


# The models are their own specs: frozen records of what a profile file says (its keys, in
# its units, `core.records.decode` reads them), with the seconds they draw in derived. A model
# that carries state (a trace's position, the Gilbert-Elliott channel's state) gives each
# `Impairment` its own by `start()`; the others are their own samplers.


@dataclass(frozen=True, slots=True)
class ConstantDelay:
    """d = value_ms, always; draws nothing."""

    model: ClassVar[str] = "constant"
    value_ms: Ms = 0.0
    delay_s: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "delay_s", ms_to_s(self.value_ms))

    def start(self) -> DelayModel:
        """The sampler: the record itself."""
        return self

    def sample_s(self, rng: random.Random) -> float:
        """The constant delay."""
        return self.delay_s

    @property
    def mean_ms(self) -> float:
        """The mean delay, ms."""
        return self.value_ms


@dataclass(frozen=True, slots=True)
class UniformDelay:
    """d ~ U[min_ms, max_ms]."""

    model: ClassVar[str] = "uniform"
    min_ms: Ms
    max_ms: Ms
    lo_s: float = field(init=False, repr=False, compare=False)
    width_s: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.max_ms < self.min_ms:
            raise FieldError("max_ms", f"must be >= min_ms = {self.min_ms:g} (got {self.max_ms:g})")
        lo, hi = ms_to_s(self.min_ms), ms_to_s(self.max_ms)
        object.__setattr__(self, "lo_s", lo)
        object.__setattr__(self, "width_s", hi - lo)

    def start(self) -> DelayModel:
        """The sampler: the record itself."""
        return self

    def sample_s(self, rng: random.Random) -> float:
        """One draw: lo + (hi - lo) u, u ~ U[0, 1)."""
        return self.lo_s + self.width_s * rng.random()

    @property
    def mean_ms(self) -> float:
        """The mean delay, ms."""
        return 0.5 * (self.min_ms + self.max_ms)


@dataclass(frozen=True, slots=True)
class TruncatedNormalDelay:
    """d ~ N(mu, sigma^2) restricted to [min_ms, max_ms], with the REALISED mean and std asked.

    (mu, sigma) are solved when the record is made (`solve_truncated_normal`). Sampling is by
    inverse CDF, one uniform draw per sample: d = mu + sigma Phi^-1(Phi(a) + u (Phi(b) - Phi(a))).
    std_ms = 0 or min_ms = max_ms degenerate to the constant mean.
    """

    model: ClassVar[str] = "truncnormal"
    mean_ms: Annotated[float, Unit("ms")]  # the realised mean, in [min_ms, max_ms]
    std_ms: Ms  # the realised standard deviation
    min_ms: Ms
    max_ms: Ms
    lo_s: float = field(init=False, repr=False, compare=False)
    hi_s: float = field(init=False, repr=False, compare=False)
    mu_s: float = field(init=False, repr=False, compare=False)
    sigma_s: float = field(init=False, repr=False, compare=False)
    sign: float = field(init=False, repr=False, compare=False)
    pa: float = field(init=False, repr=False, compare=False)
    dp: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self)
        lo_ms, hi_ms, mean_ms, std_ms = self.min_ms, self.max_ms, self.mean_ms, self.std_ms
        if hi_ms < lo_ms:
            raise FieldError("max_ms", f"must be >= min_ms = {lo_ms:g} (got {hi_ms:g})")
        if not lo_ms <= mean_ms <= hi_ms:
            raise FieldError(
                "mean_ms",
                f"must lie in [min_ms, max_ms] = [{lo_ms:g}, {hi_ms:g}] (got {mean_ms:g})",
            )
        mean, std, lo, hi = ms_to_s(mean_ms), ms_to_s(std_ms), ms_to_s(lo_ms), ms_to_s(hi_ms)
        derived = {"lo_s": lo, "hi_s": hi, "mu_s": mean, "sigma_s": 0.0}
        derived |= {"sign": 1.0, "pa": 0.0, "dp": 0.0}
        if std > 0.0:
            if hi_ms == lo_ms:
                raise FieldError("std_ms", "must be 0 when min_ms == max_ms")
            if not lo_ms < mean_ms < hi_ms:
                raise FieldError(
                    "mean_ms", "must lie strictly between min_ms and max_ms when std_ms > 0"
                )
            try:
                mu, sigma = solve_truncated_normal(mean, std, lo, hi)
            except ValueError:
                raise FieldError(
                    "std_ms",
                    f"= {std_ms:g} is not reachable by a normal truncated to [{lo_ms:g}, "
                    f"{hi_ms:g}] with mean {mean_ms:g} (at most "
                    f"{(hi_ms - lo_ms) / math.sqrt(12.0):.4g}, less near the bounds)",
                ) from None
            a, b = (lo - mu) / sigma, (hi - mu) / sigma
            # Work in the tail where Phi is small (accurate): reflect when the interval lies
            # right of mu, so that Phi(a) is never a number close to 1.
            sign = 1.0
            if a > 0.0:
                sign, a, b = -1.0, -b, -a
            pa = _STANDARD_NORMAL.cdf(a)
            dp = _STANDARD_NORMAL.cdf(b) - pa
            if not dp > 0.0:
                raise FieldError("std_ms", f"leaves N({mu}, {sigma}^2) no mass in its bounds")
            derived |= {"mu_s": mu, "sigma_s": sigma, "sign": sign, "pa": pa, "dp": dp}
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    def start(self) -> DelayModel:
        """The sampler: the record itself."""
        return self

    def sample_s(self, rng: random.Random) -> float:
        """One draw by inverse CDF, clamped to [lo, hi] against rounding."""
        if self.sigma_s == 0.0:
            return self.mu_s
        u = self.pa + self.dp * rng.random()
        if u <= 0.0:
            return self.lo_s if self.sign > 0.0 else self.hi_s
        d = self.mu_s + self.sign * self.sigma_s * _STANDARD_NORMAL.inv_cdf(u)
        return min(max(d, self.lo_s), self.hi_s)


@dataclass(frozen=True, slots=True)
class TraceDelay:
    """Recorded delays, replayed cyclically, in order, from the first; draws nothing.

    A profile file gives them inline (`values_ms`) or as a `file` and `column` that its reader
    (`link.profiles`) turns into `values_ms`."""

    model: ClassVar[str] = "trace"
    values_ms: Annotated[
        tuple[float, ...], Range(ge=0.0, le=MAX_DELAY_MS), Unit("ms"), MaxLen(MAX_TRACE_VALUES)
    ]
    delays_s: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 1 <= len(self.values_ms) <= MAX_TRACE_VALUES:
            raise FieldError("values_ms", f"must hold 1 to {MAX_TRACE_VALUES} delays")
        check_fields(self)
        object.__setattr__(self, "delays_s", tuple(ms_to_s(v) for v in self.values_ms))

    @classmethod
    def from_file(cls, path: str | Path, column: int = 0) -> TraceDelay:
        """Delays in milliseconds from a text or CSV file (see `read_trace_ms`)."""
        return cls(read_trace_ms(path, column, MAX_DELAY_MS))

    def start(self) -> DelayModel:
        """A sampler at the first value of the trace."""
        return _Cycle(self.delays_s)

    @property
    def mean_ms(self) -> float:
        """The mean delay, ms."""
        return s_to_ms(sum(self.delays_s) / len(self.delays_s))


class _Cycle:
    """The values of a trace in order, wrapping around at its end."""

    __slots__ = ("values", "_next")

    def __init__(self, values: tuple[Any, ...]) -> None:
        self.values = values
        self._next = 0

    def next(self) -> Any:
        v = self.values[self._next]
        self._next = (self._next + 1) % len(self.values)
        return v

    def sample_s(self, rng: random.Random) -> float:
        """The next delay of the trace."""
        return float(self.next())

    def lost(self, rng: random.Random) -> bool:
        """The next entry of a loss pattern."""
        return bool(self.next())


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


@dataclass(frozen=True, slots=True)
class NoLoss:
    """Nothing is lost; draws nothing."""

    model: ClassVar[str] = "none"

    def start(self) -> LossModel:
        """The sampler: the record itself."""
        return self

    def lost(self, rng: random.Random) -> bool:
        """Always False."""
        return False

    @property
    def mean_loss_rate(self) -> float:
        """The stationary loss probability."""
        return 0.0


@dataclass(frozen=True, slots=True)
class BernoulliLoss:
    """Each sample lost independently with probability `rate`."""

    model: ClassVar[str] = "bernoulli"
    rate: Probability

    def __post_init__(self) -> None:
        check_fields(self)

    def start(self) -> LossModel:
        """The sampler: the record itself."""
        return self

    def lost(self, rng: random.Random) -> bool:
        """One draw: lost iff u < rate."""
        return rng.random() < self.rate

    @property
    def mean_loss_rate(self) -> float:
        """The stationary loss probability."""
        return self.rate


@dataclass(frozen=True, slots=True)
class TraceLoss:
    """A recorded loss pattern, replayed cyclically in send order from the first sample:
    `pattern` is one character per sample sent, 1 lost and 0 delivered (whitespace ignored).
    With a `TraceDelay` of the delivered samples' delays, the pair replays a measured link
    sample by sample."""

    model: ClassVar[str] = "trace"
    pattern: Annotated[str, MaxLen(2 * MAX_TRACE_VALUES), AnyText()]  # whitespace ignored
    lost_samples: tuple[bool, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self)
        text = "".join(self.pattern.split())
        if not text or set(text) - {"0", "1"}:
            raise FieldError("pattern", "must be a non-empty string of 0 (delivered) and 1 (lost)")
        if len(text) > MAX_TRACE_VALUES:
            raise FieldError("pattern", f"must hold at most {MAX_TRACE_VALUES} samples")
        object.__setattr__(self, "pattern", text)
        object.__setattr__(self, "lost_samples", tuple(c == "1" for c in text))

    @classmethod
    def of(cls, lost: Sequence[bool]) -> TraceLoss:
        """The pattern of these fates (True: lost)."""
        return cls("".join("1" if x else "0" for x in lost))

    def start(self) -> LossModel:
        """A sampler at the first sample of the pattern."""
        return _Cycle(self.lost_samples)

    @property
    def mean_loss_rate(self) -> float:
        """The fraction of the samples lost."""
        return sum(self.lost_samples) / len(self.lost_samples)

    @property
    def mean_burst(self) -> float:
        """The mean run of consecutive lost samples (0 when none is lost)."""
        x = self.lost_samples
        runs = sum(1 for i, v in enumerate(x) if v and (i == 0 or not x[i - 1]))
        return sum(x) / runs if runs else 0.0


@dataclass(frozen=True, slots=True)
class GilbertElliottLoss:
    """Two-state Markov (Gilbert-Elliott) bursty loss.

    Per sample, in send order: lost with probability `loss_in_good` or `loss_in_bad`
    according to the current state, then the state moves good -> bad with `p_good_to_bad`,
    bad -> good with `p_bad_to_good`. The first state is drawn from the stationary law
    pi_bad = p_gb / (p_gb + p_bg), so the loss process is stationary from the first sample:
    mean loss = (1 - pi_bad) loss_in_good + pi_bad loss_in_bad. A file may give instead the
    mean loss `rate` and `mean_burst_length` (`GilbertElliottBursts`).
    """

    model: ClassVar[str] = "gilbert-elliott"
    p_good_to_bad: Probability
    p_bad_to_good: Probability
    loss_in_good: Probability = 0.0
    loss_in_bad: Probability = 1.0

    def __post_init__(self) -> None:
        check_fields(self)
        if self.p_good_to_bad + self.p_bad_to_good == 0.0:
            raise FieldError("p_bad_to_good", "and p_good_to_bad must not both be 0")

    @classmethod
    def from_rate_and_burst(
        cls, mean_loss_rate: float, mean_burst_length: float
    ) -> GilbertElliottLoss:
        """Simple Gilbert model (no loss in good, all lost in bad) with the given stationary
        loss rate r and mean run length L of consecutive losses (in samples):
        p_bg = 1 / L, p_gb = r p_bg / (1 - r). Needs 0 <= r < 1 and L >= max(1, r / (1 - r)),
        because a good spell lasts at least one sample.
        """
        return GilbertElliottBursts(mean_loss_rate, mean_burst_length).loss()

    @property
    def pi_bad(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def mean_loss_rate(self) -> float:
        """Stationary loss probability."""
        pi_bad = self.pi_bad
        return (1.0 - pi_bad) * self.loss_in_good + pi_bad * self.loss_in_bad

    @property
    def mean_burst(self) -> float:
        """The mean run of the bad state, samples."""
        return 1.0 / self.p_bad_to_good if self.p_bad_to_good > 0.0 else math.inf

    def start(self) -> LossModel:
        """A sampler whose first state is drawn from the stationary law."""
        return _GilbertElliottState(self)


@dataclass(frozen=True, slots=True)
class GilbertElliottBursts:
    """The Gilbert-Elliott table by its mean loss `rate` and `mean_burst_length` (samples)."""

    rate: Annotated[float, Range(ge=0.0, lt=1.0)]
    mean_burst_length: Annotated[float, Range(ge=1.0, le=MAX_BURST_SAMPLES), Unit("samples")]

    def __post_init__(self) -> None:
        check_fields(self)
        minimum = self.rate / (1.0 - self.rate)
        if self.mean_burst_length < minimum:
            raise FieldError(
                "mean_burst_length",
                f"must be >= {minimum:.6g} samples for rate {self.rate:g} "
                f"(got {self.mean_burst_length:g})",
            )

    def loss(self) -> GilbertElliottLoss:
        """The four-probability model."""
        p_bg = 1.0 / self.mean_burst_length
        return GilbertElliottLoss(self.rate * p_bg / (1.0 - self.rate), p_bg, 0.0, 1.0)


class _GilbertElliottState:
    """One link's Gilbert-Elliott channel state."""

    __slots__ = ("m", "_bad")

    def __init__(self, m: GilbertElliottLoss) -> None:
        self.m = m
        self._bad: bool | None = None  # None until the first sample draws the initial state

    def lost(self, rng: random.Random) -> bool:
        """Loss draw in the current state, then one state transition (two draws)."""
        m, bad = self.m, self._bad
        if bad is None:
            bad = rng.random() < m.pi_bad
        lost = rng.random() < (m.loss_in_bad if bad else m.loss_in_good)
        if bad:
            self._bad = not rng.random() < m.p_bad_to_good
        else:
            self._bad = rng.random() < m.p_good_to_bad
        return lost


DelaySpec = ConstantDelay | UniformDelay | TruncatedNormalDelay | TraceDelay
LossSpec = NoLoss | BernoulliLoss | GilbertElliottLoss | TraceLoss

# The registries: a model is its class and one line here (its `model` name is its TOML's).
DELAY_MODELS: dict[str, type[DelaySpec]] = {
    m.model: m for m in (ConstantDelay, UniformDelay, TruncatedNormalDelay, TraceDelay)
}
LOSS_MODELS: dict[str, type[LossSpec]] = {
    m.model: m for m in (NoLoss, BernoulliLoss, GilbertElliottLoss, TraceLoss)
}


def model_table(spec: DelaySpec | LossSpec) -> dict[str, Any]:
    """A model's [delay] or [loss] table: its name and its fields."""
    return {"model": spec.model, **encode(spec)}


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

    # when the link goes down, s after its start
    start_s: Annotated[float, Range(ge=0.0, le=MAX_OUTAGE_S), Unit("s")]
    duration_s: Annotated[float, Range(gt=0.0, le=MAX_OUTAGE_S), Unit("s")]  # how long
    direction: Annotated[str, OneOf(OUTAGE_DIRECTIONS)] = "both"

    def __post_init__(self) -> None:
        check_fields(self)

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
        delay: DelaySpec,
        loss: LossSpec,
        seed: int,
        duplicate_probability: float = 0.0,
        in_order: bool = False,
        outages: OutageSchedule | None = None,
        origin_s: float = 0.0,
    ) -> None:
        _check_probability("duplicate_probability", duplicate_probability)
        if not math.isfinite(origin_s):
            raise ValueError(f"origin_s must be finite, got {origin_s!r}")
        self.delay = delay.start()  # the models' samplers, with this link's own state
        self.loss = loss.start()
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
