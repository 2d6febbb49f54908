"""Named channel profiles and their TOML files (README.md, "Channel profile format (TOML)").

A profile's delay, loss and duplication describe ONE direction of the channel (q(k) master ->
slave, or y(k) back): both directions draw them alike, with different seeds; its outages say
which direction they cut. Five are shipped, as TOML files in `link/profiles/`, and held in
`NAMED_PROFILES` (the paper's are its Sec. 5.3 values):

    none          no delay, no loss
    paper-35ms    delay 20-50 ms, realised mean 35 ms, std 6.1 ms; Bernoulli loss 59.62 %
    paper-500ms   delay 400-600 ms, realised mean 500.1 ms, std 40.8 ms; Bernoulli loss 81.24 %
    outage-demo   paper-35ms's delay, no loss; both directions down from 5 s to 13 s
    bursty-35ms   paper-35ms's delay; Gilbert-Elliott loss 40 % in bursts of 100 samples

`load_profile("paper-35ms")` reads a shipped file; `load_profile("my.toml")` any other;
`profile.build(seed, direction)` gives the `Impairment` of one direction ("master_to_slave"
for q, "slave_to_master" for y: their outages may differ). `profile.to_dict()` returns the
same layout as the file (so that a profile can be sent over the network and rebuilt by
`profile_from_dict`), `profile.to_toml()` the file's text.

TOML format (milliseconds in the fields named *_ms, seconds in those named *_s; seconds
everywhere inside)::

    name = "paper-35ms"          # optional in a file (default: the file's stem)
    description = "free text"    # optional
    duplicate_probability = 0.0  # optional, in [0, 1]: chance of a second copy, own delay
    in_order = false             # optional; true = FIFO pipe: no copy overtakes an earlier one

    [delay]                      # optional (default: model = "constant", value_ms = 0)
    model = "truncnormal"        # "constant" | "uniform" | "truncnormal" | "trace"
    mean_ms = 35.0               # truncnormal: REALISED mean, min_ms < mean_ms < max_ms
    std_ms = 6.1                 # truncnormal: REALISED std, >= 0
    min_ms = 20.0                # uniform, truncnormal: lower bound, >= 0
    max_ms = 50.0                # uniform, truncnormal: upper bound, >= min_ms
    # constant: value_ms (>= 0).
    # trace: file = "trace.csv" (relative to this file; ms, one record per line, fields split
    #        by commas/semicolons/spaces, a header line allowed) and column = 0 (0-based),
    #        or values_ms = [31.0, 42.5, ...]; replayed cyclically from the first value.
    #        A record `lost` (or `-`) is a lost sample, skipped here (see [loss] "trace").

    [loss]                       # optional (default: model = "none")
    model = "bernoulli"          # "none" | "bernoulli" | "gilbert-elliott"
    rate = 0.5962                # bernoulli: probability in [0, 1]
    # gilbert-elliott: p_good_to_bad, p_bad_to_good, loss_in_good = 0.0, loss_in_bad = 1.0
    #                  (probabilities per sample), or instead rate (mean loss, in [0, 1)) and
    #                  mean_burst_length (mean run of consecutive losses, in samples, >= 1).
    # trace: pattern = "0010011..." (per sample sent: 1 lost, 0 delivered; whitespace
    #        ignored), or file = "trace.csv" and column = 0 as for the delay (a record `lost`
    #        or `-` is a lost sample); replayed cyclically from the first sample. The delay
    #        trace and the loss trace of one file replay a measured link sample by sample
    #        (`quadteleop probe` writes such a pair).

    [[outages]]                  # optional, repeatable (at most MAX_OUTAGES): the link is down
    start_s = 5.0                # from start_s (s after the link started, in [0, 3600])
    duration_s = 3.0             # for duration_s (s, in (0, 3600]); a sample SENT meanwhile is
    direction = "both"           # lost; "both" (default) | "master_to_slave" (q only) |
                                 # "slave_to_master" (y only). Overlapping outages: their union.

The link starts (t = 0 of the outages) at t = 0 of a virtual-time run, and in real time when
the relay starts forwarding with the profile (`channel.relay.Relay`). A profile describes both
directions, so `build` takes the direction whose impairment it makes: that direction's
outages and the "both" ones apply. Without a direction (`build(seed)`, the call that predates
outages) only "both" outages can apply, so a profile that has direction-specific ones refuses
it (ValueError) rather than building a link that silently ignores them.

Unknown keys, wrong types and out-of-range values raise a one-line ValueError that names the
file and the key, e.g. ``paper.toml: delay.std_ms must be >= 0 (got -1.0)``; so does a file
that is not UTF-8 or not TOML at all (nested too deeply, for instance).

Bounds: every delay (and std_ms) is at most `MAX_DELAY_MS`, since the relay holds each copy
in flight until it is due; a trace holds at most `MAX_TRACE_VALUES` delays; a Gilbert-Elliott
mean_burst_length is at most `MAX_BURST_SAMPLES`; a name is at most `MAX_NAME_CHARS`
printable characters, a description at most `MAX_DESCRIPTION_CHARS`; at most `MAX_OUTAGES`
outages, each starting and lasting at most `MAX_OUTAGE_S`.

A profile from the network (the relay's `channel/profile` key, the web UI) must never make
the receiver open a file: `profile_from_dict` refuses `delay.file` unless it is called with
`allow_files=True`, which only `load_profile_file` (a file named on the command line or in a
scenario file) does.
"""

from __future__ import annotations

import math
import reprlib
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from decimal import Decimal
from os import PathLike
from pathlib import Path, PurePath
from types import MappingProxyType
from typing import Any, Literal, TypeVar

from link.impairment import (
    LINK_DIRECTIONS,
    MAX_OUTAGE_S,
    MAX_OUTAGES,
    MAX_TRACE_VALUES,
    OUTAGE_DIRECTIONS,
    BernoulliLoss,
    ConstantDelay,
    DelayModel,
    GilbertElliottLoss,
    Impairment,
    LossModel,
    NoLoss,
    Outage,
    OutageSchedule,
    TraceDelay,
    TraceLoss,
    TruncatedNormalDelay,
    UniformDelay,
    read_loss_pattern,
    read_text_file,
    read_trace_ms,
    solve_truncated_normal,
)

_T = TypeVar("_T")
PROFILE_DIR = Path(__file__).with_name("profiles")  # the shipped <name>.toml files

MAX_DELAY_MS = 10_000.0
"""Largest one-way delay a profile may ask for (ms), in every model: the relay holds each copy
of a sample until its delivery time, so this bounds how long (and so how many) samples it
holds; 10 s is twenty times the paper's worst channel."""
MAX_DELAY_S = MAX_DELAY_MS / 1000.0  # the same bound in seconds, for the specs
MAX_BURST_SAMPLES = 1_000_000.0  # largest Gilbert-Elliott mean_burst_length, samples
MAX_NAME_CHARS = 120  # longest profile name
MAX_COLUMN = 1000  # highest column of a trace file a profile may read
MAX_DESCRIPTION_CHARS = 4000  # longest description
FILES_REFUSED = "trace files may only be given on the command line or in a scenario file"

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_repr.maxlist = _repr.maxdict = 6


def _show(value: Any) -> str:
    """A short one-line repr of a value from the input, for error messages."""
    return _repr.repr(value)


def _check_delays_s(name: str, *values_s: float) -> None:
    for v in values_s:
        if not (isinstance(v, int | float) and 0.0 <= v <= MAX_DELAY_S):
            raise ValueError(f"{name} must lie in [0, {MAX_DELAY_S:g}] s (got {_show(v)})")


# ms <-> s by shifting the shortest decimal form, not by float arithmetic: 6.1 / 1e3 is not
# the float 0.0061, and 0.0061 * 1e3 is 6.1000000000000005. This way the TOML's "6.1" equals
# the literal 0.0061 s, and dict -> profile -> dict is exact for values of up to 15
# significant digits, so a profile sent over the network rebuilds bit-identically.
def _ms(value_s: float) -> float:
    return float(Decimal(repr(float(value_s))).scaleb(3))


def _s(value_ms: float) -> float:
    return float(Decimal(repr(float(value_ms))).scaleb(-3))


@dataclass(frozen=True, slots=True)
class ConstantDelaySpec:
    """d = delay_s."""

    delay_s: float = 0.0  # one-way delay (s), in [0, MAX_DELAY_S]

    def __post_init__(self) -> None:
        _check_delays_s("delay_s", self.delay_s)

    def build(self) -> DelayModel:
        """The delay model."""
        return ConstantDelay(self.delay_s)

    def to_dict(self) -> dict[str, Any]:
        """The [delay] table."""
        return {"model": "constant", "value_ms": _ms(self.delay_s)}


@dataclass(frozen=True, slots=True)
class UniformDelaySpec:
    """d ~ U[lo_s, hi_s]."""

    lo_s: float  # smallest delay (s)
    hi_s: float  # largest delay (s), at most MAX_DELAY_S

    def __post_init__(self) -> None:
        _check_delays_s("lo_s, hi_s", self.lo_s, self.hi_s)

    def build(self) -> DelayModel:
        """The delay model."""
        return UniformDelay(self.lo_s, self.hi_s)

    def to_dict(self) -> dict[str, Any]:
        """The [delay] table."""
        return {"model": "uniform", "min_ms": _ms(self.lo_s), "max_ms": _ms(self.hi_s)}


@dataclass(frozen=True, slots=True)
class TruncatedNormalDelaySpec:
    """d ~ normal truncated to [lo_s, hi_s] whose realised mean and std are mean_s, std_s."""

    mean_s: float  # realised mean delay (s)
    std_s: float  # realised standard deviation of the delay (s)
    lo_s: float  # smallest delay (s)
    hi_s: float  # largest delay (s), at most MAX_DELAY_S

    def __post_init__(self) -> None:
        _check_delays_s("mean_s, std_s, lo_s, hi_s", self.mean_s, self.std_s, self.lo_s, self.hi_s)

    def build(self) -> DelayModel:
        """The delay model (solves for the underlying normal; cached)."""
        return TruncatedNormalDelay(self.mean_s, self.std_s, self.lo_s, self.hi_s)

    def to_dict(self) -> dict[str, Any]:
        """The [delay] table."""
        return {
            "model": "truncnormal",
            "mean_ms": _ms(self.mean_s),
            "std_ms": _ms(self.std_s),
            "min_ms": _ms(self.lo_s),
            "max_ms": _ms(self.hi_s),
        }


@dataclass(frozen=True, slots=True)
class TraceDelaySpec:
    """Recorded delays, replayed cyclically."""

    delays_s: tuple[float, ...]  # the trace (s), in replay order, each at most MAX_DELAY_S

    def __post_init__(self) -> None:
        if not 1 <= len(self.delays_s) <= MAX_TRACE_VALUES:
            raise ValueError(f"a delay trace holds 1 to {MAX_TRACE_VALUES} delays")
        _check_delays_s("delays_s", *self.delays_s)

    def build(self) -> DelayModel:
        """The delay model, starting at the first value of the trace."""
        return TraceDelay(self.delays_s, checked=True)  # (checked in __post_init__)

    def to_dict(self) -> dict[str, Any]:
        """The [delay] table, with the values inline (a file path would not travel)."""
        return {"model": "trace", "values_ms": [_ms(d) for d in self.delays_s]}


DelaySpec = ConstantDelaySpec | UniformDelaySpec | TruncatedNormalDelaySpec | TraceDelaySpec


@dataclass(frozen=True, slots=True)
class NoLossSpec:
    """Nothing is lost."""

    def build(self) -> LossModel:
        """The loss model."""
        return NoLoss()

    def to_dict(self) -> dict[str, Any]:
        """The [loss] table."""
        return {"model": "none"}


@dataclass(frozen=True, slots=True)
class BernoulliLossSpec:
    """Independent losses."""

    rate: float  # probability that a sample is lost, in [0, 1]

    def build(self) -> LossModel:
        """The loss model."""
        return BernoulliLoss(self.rate)

    def to_dict(self) -> dict[str, Any]:
        """The [loss] table."""
        return {"model": "bernoulli", "rate": self.rate}


@dataclass(frozen=True, slots=True)
class GilbertElliottLossSpec:
    """Bursty losses from a two-state Markov chain (see `GilbertElliottLoss`)."""

    p_good_to_bad: float  # per-sample probability of leaving the good state
    p_bad_to_good: float  # per-sample probability of leaving the bad state
    loss_in_good: float = 0.0  # loss probability in the good state
    loss_in_bad: float = 1.0  # loss probability in the bad state

    @classmethod
    def from_rate_and_burst(
        cls, mean_loss_rate: float, mean_burst_length: float
    ) -> GilbertElliottLossSpec:
        """Simple Gilbert model with this mean loss and mean loss-run length (samples)."""
        m = GilbertElliottLoss.from_rate_and_burst(mean_loss_rate, mean_burst_length)
        return cls(m.p_good_to_bad, m.p_bad_to_good, m.loss_in_good, m.loss_in_bad)

    def build(self) -> LossModel:
        """The loss model (fresh state: first state drawn from the stationary law)."""
        return GilbertElliottLoss(
            self.p_good_to_bad, self.p_bad_to_good, self.loss_in_good, self.loss_in_bad
        )

    def to_dict(self) -> dict[str, Any]:
        """The [loss] table, in the four-probability form."""
        return {
            "model": "gilbert-elliott",
            "p_good_to_bad": self.p_good_to_bad,
            "p_bad_to_good": self.p_bad_to_good,
            "loss_in_good": self.loss_in_good,
            "loss_in_bad": self.loss_in_bad,
        }


@dataclass(frozen=True, slots=True)
class TraceLossSpec:
    """A recorded loss pattern, replayed cyclically (see `TraceLoss`)."""

    lost: tuple[bool, ...]  # per sample sent, in order: whether it was lost

    def __post_init__(self) -> None:
        if not 1 <= len(self.lost) <= MAX_TRACE_VALUES:
            raise ValueError(f"a loss trace holds 1 to {MAX_TRACE_VALUES} samples")
        if not all(type(x) is bool for x in self.lost):
            raise ValueError("a loss trace holds only true (lost) and false (delivered)")

    @property
    def rate(self) -> float:
        """The fraction of the samples lost."""
        return sum(self.lost) / len(self.lost)

    @property
    def mean_burst(self) -> float:
        """The mean run of consecutive lost samples (0 when none is lost)."""
        runs = sum(1 for i, x in enumerate(self.lost) if x and (i == 0 or not self.lost[i - 1]))
        return sum(self.lost) / runs if runs else 0.0

    def build(self) -> LossModel:
        """The loss model, starting at the first sample of the pattern."""
        return TraceLoss(self.lost, checked=True)  # (checked in __post_init__)

    def to_dict(self) -> dict[str, Any]:
        """The [loss] table, the pattern inline as a string of 0 (delivered) and 1 (lost)."""
        return {"model": "trace", "pattern": "".join("1" if x else "0" for x in self.lost)}


LossSpec = NoLossSpec | BernoulliLossSpec | GilbertElliottLossSpec | TraceLossSpec


@dataclass(frozen=True, slots=True)
class ChannelProfile:
    """An impaired channel: delay, loss, duplication, ordering (each direction drawn alike,
    with its own seed), and outages (per direction)."""

    name: str  # profile name, e.g. "paper-35ms"
    delay: DelaySpec = ConstantDelaySpec()  # one-way delay model
    loss: LossSpec = NoLossSpec()  # loss model
    duplicate_probability: float = 0.0  # chance that a delivered sample arrives twice
    in_order: bool = False  # True: FIFO pipe, no overtaking; False: UDP-like reordering
    description: str = ""  # free text for humans
    outages: tuple[Outage, ...] = ()  # link outages, in the file's order (at most MAX_OUTAGES)

    def __post_init__(self) -> None:
        if not isinstance(self.outages, tuple) or not all(
            isinstance(o, Outage) for o in self.outages
        ):
            raise TypeError("outages must be a tuple of Outage")
        if len(self.outages) > MAX_OUTAGES:
            raise ValueError(f"a profile holds at most {MAX_OUTAGES} outages")

    def build_link(self, run_seed: int, direction: str, *, origin_s: float = 0.0) -> Impairment:
        """The impairment of one direction of a run seeded `run_seed`: the one rule for both
        clocks (the co-simulation and the relay), q drawing with seed 2 run_seed and y with
        2 run_seed + 1, so that a seed reproduces a run's channel in virtual and real time."""
        index = LINK_DIRECTIONS.index(direction)
        return self.build(2 * run_seed + index, direction, origin_s=origin_s)

    def build(
        self, seed: int, direction: str | None = None, *, origin_s: float = 0.0
    ) -> Impairment:
        """A fresh `Impairment` with its own RNG seeded by `seed` and fresh model state.

        `direction` is the link it is for: "master_to_slave" (q) or "slave_to_master" (y);
        its outages and those of "both" apply, timed from `origin_s` on the clock the link
        will call `deliveries` with (0 in virtual time). `direction=None` (the default, and
        the call written before outages existed) applies the "both" outages, and raises
        ValueError for a profile that has direction-specific ones, which it could not apply.
        """
        if direction is None:
            directed = sorted({o.direction for o in self.outages} - {"both"})
            if directed:
                raise ValueError(
                    f"profile {self.name!r} has {', '.join(directed)} outages: build it with "
                    f"direction= one of {', '.join(LINK_DIRECTIONS)}"
                )
            direction = LINK_DIRECTIONS[0]  # any: only "both" outages exist
        schedule = OutageSchedule(self.outages, direction)
        return Impairment(
            self.delay.build(),
            self.loss.build(),
            seed,
            duplicate_probability=self.duplicate_probability,
            in_order=self.in_order,
            outages=schedule if schedule else None,
            origin_s=origin_s,
        )

    def to_dict(self) -> dict[str, Any]:
        """Nested dict in the TOML layout (ms fields); `profile_from_dict` inverts it.

        "outages" (a list of tables) is present only when there are outages, so that a
        profile without any keeps the layout it had before they existed."""
        data: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "duplicate_probability": self.duplicate_probability,
            "in_order": self.in_order,
            "delay": self.delay.to_dict(),
            "loss": self.loss.to_dict(),
        }
        if self.outages:
            data["outages"] = [o.to_dict() for o in self.outages]
        return data

    def to_toml(self) -> str:
        """The profile as TOML text, readable by `load_profile` / `profile_from_toml`."""
        data = self.to_dict()
        outages = data.pop("outages", [])
        lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
        for k, v in data.items():
            if isinstance(v, dict):
                lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        for o in outages:
            lines += ["", "[[outages]]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in o.items()]
        return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        escaped = v.replace("\\", "\\\\").replace('"', '\\"')
        escaped = "".join(c if c >= " " and c != "\x7f" else f"\\u{ord(c):04x}" for c in escaped)
        return f'"{escaped}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


class _Table:
    """Typed, range-checked reads from one TOML table; every error names source and key."""

    def __init__(self, data: Any, source: str, prefix: str) -> None:
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: {prefix.rstrip('.') or 'profile'} must be a table")
        self.data = data
        self.source = source
        self.prefix = prefix
        self.used: set[str] = set()

    def fail(self, key: str, what: str) -> ValueError:
        shown = key if isinstance(key, str) and key.isprintable() and len(key) <= 60 else _show(key)
        return ValueError(f"{self.source}: {self.prefix}{shown} {what}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str) -> Any:
        self.used.add(key)
        return self.data[key]

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        ge: float | None = None,
        gt: float | None = None,
        le: float | None = None,
        lt: float | None = None,
    ) -> float:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is required")
            return default
        raw = self.raw(key)
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise self.fail(key, f"must be a number (got {_show(raw)})")
        try:
            v = float(raw)
        except OverflowError:
            v = math.inf
        if not math.isfinite(v):
            raise self.fail(key, f"must be finite (got {_show(raw)})")
        if ge is not None and v < ge:
            raise self.fail(key, f"must be >= {ge:g} (got {v!r})")
        if gt is not None and v <= gt:
            raise self.fail(key, f"must be > {gt:g} (got {v!r})")
        if le is not None and v > le:
            raise self.fail(key, f"must be <= {le:g} (got {v!r})")
        if lt is not None and v >= lt:
            raise self.fail(key, f"must be < {lt:g} (got {v!r})")
        return v

    def string(
        self, key: str, default: str | None = None, max_chars: int = MAX_DESCRIPTION_CHARS
    ) -> str:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is required")
            return default
        v = self.raw(key)
        if not isinstance(v, str):
            raise self.fail(key, f"must be a string (got {_show(v)})")
        if len(v) > max_chars:
            raise self.fail(key, f"must be at most {max_chars} characters (got {len(v)})")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.data:
            return default
        v = self.raw(key)
        if not isinstance(v, bool):
            raise self.fail(key, f"must be true or false (got {_show(v)})")
        return v

    def choice(self, key: str, choices: tuple[str, ...], default: str) -> str:
        v = self.string(key, default)
        if v not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)} (got {_show(v)})")
        return v

    def finish(self, allowed: tuple[str, ...]) -> None:
        """Reject keys that were not read (unknown, or meaningless for the chosen model)."""
        for key in self.data:
            if key not in self.used:
                expected = ", ".join(allowed)
                raise self.fail(key, f"is not a known key here (expected one of: {expected})")


_DELAY_MODELS = ("constant", "uniform", "truncnormal", "trace")
_LOSS_MODELS = ("none", "bernoulli", "gilbert-elliott", "trace")


def _bounds(t: _Table) -> tuple[float, float]:
    lo = t.number("min_ms", ge=0.0, le=MAX_DELAY_MS)
    hi = t.number("max_ms", ge=0.0, le=MAX_DELAY_MS)
    if hi < lo:
        raise t.fail("max_ms", f"must be >= min_ms = {lo:g} (got {hi:g})")
    return lo, hi


def _parse_delay(t: _Table, base_dir: Path, files: _Files) -> DelaySpec:
    model = t.choice("model", _DELAY_MODELS, "constant")
    if model == "constant":
        value = t.number("value_ms", 0.0, ge=0.0, le=MAX_DELAY_MS)
        t.finish(("model", "value_ms"))
        return ConstantDelaySpec(_s(value))
    if model == "uniform":
        lo, hi = _bounds(t)
        t.finish(("model", "min_ms", "max_ms"))
        return UniformDelaySpec(_s(lo), _s(hi))
    if model == "truncnormal":
        lo, hi = _bounds(t)
        mean = t.number("mean_ms")
        if not lo <= mean <= hi:
            raise t.fail(
                "mean_ms", f"must lie in [min_ms, max_ms] = [{lo:g}, {hi:g}] (got {mean:g})"
            )
        std = t.number("std_ms", ge=0.0, le=MAX_DELAY_MS)
        t.finish(("model", "mean_ms", "std_ms", "min_ms", "max_ms"))
        if std > 0.0:
            if hi == lo:
                raise t.fail("std_ms", "must be 0 when min_ms == max_ms")
            if not lo < mean < hi:
                raise t.fail(
                    "mean_ms", "must lie strictly between min_ms and max_ms when std_ms > 0"
                )
            try:
                solve_truncated_normal(_s(mean), _s(std), _s(lo), _s(hi))
            except ValueError:
                raise t.fail(
                    "std_ms",
                    f"= {std:g} is not reachable by a normal truncated to [{lo:g}, {hi:g}] "
                    f"with mean {mean:g} (at most {(hi - lo) / math.sqrt(12.0):.4g}, less "
                    "near the bounds)",
                ) from None
        return TruncatedNormalDelaySpec(_s(mean), _s(std), _s(lo), _s(hi))
    # trace
    if t.has("file") and files == "refused":
        raise t.fail("file:", FILES_REFUSED)
    if t.has("values_ms") == t.has("file"):
        raise t.fail("values_ms", "or file is required for model 'trace' (exactly one of them)")
    if t.has("values_ms"):
        values = t.raw("values_ms")
        if not isinstance(values, list) or not values:
            raise t.fail("values_ms", "must be a non-empty list of numbers")
        if len(values) > MAX_TRACE_VALUES:
            raise t.fail("values_ms", f"must hold at most {MAX_TRACE_VALUES} delays")
        for i, v in enumerate(values):
            ok = not isinstance(v, bool) and isinstance(v, int | float)
            if not (ok and 0.0 <= v <= MAX_DELAY_MS):
                raise t.fail(
                    f"values_ms[{i}]", f"must be a number in [0, {MAX_DELAY_MS:g}] (got {_show(v)})"
                )
        t.finish(("model", "values_ms"))
        return TraceDelaySpec(tuple(_s(float(v)) for v in values))
    values_ms = _read_trace_file(t, base_dir, files, lambda p, c: read_trace_ms(p, c, MAX_DELAY_MS))
    return TraceDelaySpec(tuple(_s(v) for v in values_ms))


# Where a profile's trace files may be: none (a profile from the network), in the profile's
# folder (a file's), or anywhere (the command line's --allow-trace-path).
_Files = Literal["refused", "beside", "anywhere"]
TRACE_PATH_HINT = "--allow-trace-path permits it"


def _trace_path(t: _Table, base_dir: Path, anywhere: bool) -> Path:
    """A trace table's `file`, relative to the profile's folder `base_dir` and inside it: no
    absolute path, no '..', no symlink leading out of it (a profile from someone else must
    not read another file of the machine), unless `anywhere`."""
    name = t.string("file")
    path = base_dir / name
    if anywhere:
        return path
    given = PurePath(name)
    if given.is_absolute():
        raise t.fail("file", f"must be relative to the profile's folder ({TRACE_PATH_HINT})")
    if ".." in given.parts:
        raise t.fail("file", f"must not climb out of the profile's folder ({TRACE_PATH_HINT})")
    try:
        inside = path.resolve().is_relative_to(base_dir.resolve())
    except (OSError, RuntimeError):  # a symlink loop
        inside = False
    if not inside:
        raise t.fail("file", f"leads out of the profile's folder by a symlink ({TRACE_PATH_HINT})")
    return path


def _read_trace_file(
    t: _Table, base_dir: Path, files: _Files, read: Callable[[Path, int], _T]
) -> _T:
    """A trace table's `file` (relative to `base_dir`, the profile's folder) and `column`,
    read by `read`; every failure a one-line error naming the key, and the trace file's line
    without what it holds."""
    path = _trace_path(t, base_dir, files == "anywhere")
    column = _column(t)
    t.finish(("model", "file", "column"))
    if not path.is_file():
        raise t.fail("file", f"names no readable file ({path})")
    try:
        return read(path, column)
    except ValueError as exc:
        raise t.fail("file:", str(exc)) from None


def _parse_loss_trace(t: _Table, base_dir: Path, files: _Files) -> LossSpec:
    if t.has("file") and files == "refused":
        raise t.fail("file:", FILES_REFUSED)
    if t.has("pattern") == t.has("file"):
        raise t.fail("pattern", "or file is required for model 'trace' (exactly one of them)")
    if t.has("pattern"):
        text = "".join(t.string("pattern", None, 2 * MAX_TRACE_VALUES).split())
        if not text or set(text) - {"0", "1"}:
            raise t.fail("pattern", "must be a non-empty string of 0 (delivered) and 1 (lost)")
        if len(text) > MAX_TRACE_VALUES:
            raise t.fail("pattern", f"must hold at most {MAX_TRACE_VALUES} samples")
        t.finish(("model", "pattern"))
        return TraceLossSpec(tuple(c == "1" for c in text))
    return TraceLossSpec(_read_trace_file(t, base_dir, files, read_loss_pattern))


def is_profile_name(name: str) -> bool:
    """Whether `name` may name a profile: 1 to MAX_NAME_CHARS printable characters."""
    return 0 < len(name) <= MAX_NAME_CHARS and name.isprintable()


def _column(t: _Table) -> int:
    column = t.raw("column") if t.has("column") else 0
    if isinstance(column, bool) or not isinstance(column, int) or not 0 <= column <= MAX_COLUMN:
        raise t.fail("column", f"must be an integer in [0, {MAX_COLUMN}] (got {_show(column)})")
    return column


def _parse_loss(t: _Table, base_dir: Path, files: _Files) -> LossSpec:
    model = t.choice("model", _LOSS_MODELS, "none")
    if model == "trace":
        return _parse_loss_trace(t, base_dir, files)
    if model == "none":
        t.finish(("model",))
        return NoLossSpec()
    if model == "bernoulli":
        rate = t.number("rate", ge=0.0, le=1.0)
        t.finish(("model", "rate"))
        return BernoulliLossSpec(rate)
    four = ("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad")
    allowed = ("model", *four, "rate", "mean_burst_length")
    if t.has("rate") or t.has("mean_burst_length"):
        rate = t.number("rate", lt=1.0, ge=0.0)
        burst = t.number("mean_burst_length", ge=1.0, le=MAX_BURST_SAMPLES)
        t.finish(("model", "rate", "mean_burst_length"))
        minimum = rate / (1.0 - rate)
        if burst < minimum:
            raise t.fail(
                "mean_burst_length",
                f"must be >= {minimum:.6g} samples for rate {rate:g} (got {burst:g})",
            )
        return GilbertElliottLossSpec.from_rate_and_burst(rate, burst)
    p_gb = t.number("p_good_to_bad", ge=0.0, le=1.0)
    p_bg = t.number("p_bad_to_good", ge=0.0, le=1.0)
    in_good = t.number("loss_in_good", 0.0, ge=0.0, le=1.0)
    in_bad = t.number("loss_in_bad", 1.0, ge=0.0, le=1.0)
    t.finish(allowed)
    if p_gb + p_bg == 0.0:
        raise t.fail("p_bad_to_good", "and p_good_to_bad must not both be 0")
    return GilbertElliottLossSpec(p_gb, p_bg, in_good, in_bad)


def _parse_outages(top: _Table) -> tuple[Outage, ...]:
    raw = top.raw("outages")
    if not isinstance(raw, list):
        raise top.fail("outages", f"must be an array of tables, [[outages]] (got {_show(raw)})")
    if len(raw) > MAX_OUTAGES:
        raise top.fail("outages", f"must hold at most {MAX_OUTAGES} outages (got {len(raw)})")
    outages = []
    for i, item in enumerate(raw):
        t = _Table(item, top.source, f"outages[{i}].")
        start = t.number("start_s", ge=0.0, le=MAX_OUTAGE_S)
        duration = t.number("duration_s", gt=0.0, le=MAX_OUTAGE_S)
        direction = t.choice("direction", OUTAGE_DIRECTIONS, "both")
        t.finish(("start_s", "duration_s", "direction"))
        outages.append(Outage(start, duration, direction))
    return tuple(outages)


def profile_from_dict(
    data: Mapping[str, Any],
    source: str = "<dict>",
    base_dir: str | PathLike[str] = ".",
    default_name: str | None = None,
    *,
    allow_files: bool = False,
    trace_anywhere: bool = False,
) -> ChannelProfile:
    """Validate a TOML-layout dict (see the module docstring) into a `ChannelProfile`.

    `source` prefixes every error message; `default_name` is used when the dict has no `name`
    (a file's stem). A trace `delay.file` is refused unless `allow_files` (only for a profile
    read from a local file, never one received over the network); it is looked up relative to
    `base_dir` and must lie inside it (`_trace_path`) unless `trace_anywhere` (the command
    line's --allow-trace-path).
    """
    files: _Files = ("anywhere" if trace_anywhere else "beside") if allow_files else "refused"
    top = _Table(data, source, "")
    name = top.string("name", default_name, MAX_NAME_CHARS)
    if not name:
        raise top.fail("name", "must not be empty")
    if not name.isprintable():
        raise top.fail("name", f"must be printable characters only (got {_show(name)})")
    description = top.string("description", "")
    if not all(c.isprintable() or c in "\n\t" for c in description):
        raise top.fail("description", "must be printable text (no control codes)")
    duplicate_probability = top.number("duplicate_probability", 0.0, ge=0.0, le=1.0)
    in_order = top.boolean("in_order", False)
    delay: DelaySpec = ConstantDelaySpec()
    loss: LossSpec = NoLossSpec()
    if top.has("delay"):
        delay = _parse_delay(_Table(top.raw("delay"), source, "delay."), Path(base_dir), files)
    if top.has("loss"):
        loss = _parse_loss(_Table(top.raw("loss"), source, "loss."), Path(base_dir), files)
    outages = _parse_outages(top) if top.has("outages") else ()
    top.finish(
        ("name", "description", "duplicate_probability", "in_order", "delay", "loss", "outages")
    )
    return ChannelProfile(
        name,
        delay,
        loss,
        duplicate_probability,
        in_order,
        description,
        outages,
    )


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """tomllib.loads(text); any parser failure is a one-line ValueError prefixed by `source`
    (a TOMLDecodeError, but also the RecursionError of a document nested thousands deep)."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ValueError(f"{source}: document nested too deeply") from None
    except Exception as e:  # whatever the parser raises, the file is bad
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{source}: {first[:200]}") from None


def profile_from_toml(
    text: str,
    source: str = "<toml>",
    base_dir: str | PathLike[str] = ".",
    *,
    allow_files: bool = False,
) -> ChannelProfile:
    """Parse TOML text into a `ChannelProfile` (errors prefixed by `source`); a trace
    `delay.file` needs `allow_files` (text from a local file, see `profile_from_dict`)."""
    return profile_from_dict(parse_toml(text, source), source, base_dir, allow_files=allow_files)


def load_profile_file(path: str | PathLike[str], *, trace_anywhere: bool = False) -> ChannelProfile:
    """Load a profile from a local TOML file (its trace `file`s, if any, are read relative to
    it, and only from its folder unless `trace_anywhere`); its name defaults to the file's
    stem."""
    path = Path(path)
    text = read_text_file(path, "channel profile")
    return profile_from_dict(
        parse_toml(text, path.name),
        path.name,
        path.parent,
        default_name=path.stem,
        allow_files=True,
        trace_anywhere=trace_anywhere,
    )


def profile_names() -> tuple[str, ...]:
    """Names of the shipped profiles (the stems of link/profiles/*.toml)."""
    return tuple(sorted(p.stem for p in PROFILE_DIR.glob("*.toml")))


def load_profile(
    name_or_path: str | PathLike[str], *, trace_anywhere: bool = False
) -> ChannelProfile:
    """A shipped profile by name (see `profile_names`), or a TOML file (`load_profile_file`).

    Anything that is a PathLike, ends in ".toml" or contains a path separator is a file.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, PathLike) or text.endswith(".toml") or "/" in text:
        return load_profile_file(name_or_path, trace_anywhere=trace_anywhere)
    path = PROFILE_DIR / f"{text}.toml"
    if not path.is_file():
        known = ", ".join(profile_names())
        raise ValueError(f"unknown channel profile {text!r} (known: {known}; or a .toml path)")
    return load_profile_file(path)


NAMED_PROFILES: Mapping[str, ChannelProfile] = MappingProxyType(
    {
        "none": ChannelProfile(
            name="none",
            description="Ideal channel: no delay, no loss",
        ),
        "paper-35ms": ChannelProfile(
            name="paper-35ms",
            delay=TruncatedNormalDelaySpec(mean_s=0.035, std_s=0.0061, lo_s=0.020, hi_s=0.050),
            loss=BernoulliLossSpec(rate=0.5962),
            description="Ha et al. 2014, Sec. 5.3: delay 20-50 ms (mean 35, std 6.1), loss 59.62 %",
        ),
        "paper-500ms": ChannelProfile(
            name="paper-500ms",
            delay=TruncatedNormalDelaySpec(mean_s=0.5001, std_s=0.0408, lo_s=0.400, hi_s=0.600),
            loss=BernoulliLossSpec(rate=0.8124),
            description=(
                "Ha et al. 2014, Sec. 5.3: delay 400-600 ms (mean 500.1, std 40.8), loss 81.24 %"
            ),
        ),
        "bursty-35ms": ChannelProfile(
            name="bursty-35ms",
            delay=TruncatedNormalDelaySpec(mean_s=0.035, std_s=0.0061, lo_s=0.020, hi_s=0.050),
            loss=GilbertElliottLossSpec.from_rate_and_burst(0.4, 100.0),
            description=(
                "paper-35ms's delay; Gilbert-Elliott loss 40 % in bursts of 100 samples (200 ms) "
                "on average"
            ),
        ),
        "outage-demo": ChannelProfile(
            name="outage-demo",
            delay=TruncatedNormalDelaySpec(mean_s=0.035, std_s=0.0061, lo_s=0.020, hi_s=0.050),
            description=(
                "paper-35ms's delay, no loss; both directions down from 5 s to 13 s: the slave "
                "hovers from 6.5 s, descends from 11 s, resumes at 13 s"
            ),
            outages=(Outage(start_s=5.0, duration_s=8.0, direction="both"),),
        ),
    }
)
"""The named profiles, in code; the shipped TOML files must load equal to these."""
