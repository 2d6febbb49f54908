"""The channel controls of the panel, as a channel profile and back.

Mean delay, jitter, loss rate and burst length become a profile for both directions, and the
relay's profile maps back onto them. The mapping: docs/design.md, "Web UI", "The browser
stylus and the channel fields".
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, TypeAlias

from link.profiles import NAMED_PROFILES, profile_from_dict

# A channel profile as a dict, in the layout of its TOML file (`ChannelProfile.to_dict`):
# tables of numbers and strings. Any, because one also comes from the relay's stats, parsed
# and unchecked: `profile_form` and `profile_from_dict` check what they read.
ProfileDict: TypeAlias = dict[str, Any]

PRESETS = tuple(NAMED_PROFILES)  # every packaged profile, from the registry
CUSTOM = "custom"
JITTER_SPAN = 3.0  # truncation bounds at mean +- JITTER_SPAN * jitter


@dataclass(frozen=True, slots=True)
class ChannelForm:
    """The four numbers of the channel controls."""

    delay_mean_ms: float = 0.0  # mean one-way delay, ms
    jitter_ms: float = 0.0  # standard deviation of the delay, ms
    loss_pct: float = 0.0  # loss rate, % of samples
    burst: float = 1.0  # mean length of a run of losses, samples (1: independent)


def form_profile(form: ChannelForm, name: str = CUSTOM) -> ProfileDict:
    """The profile dict of `form`; ValueError (one line naming the field) if it is invalid."""
    mean, std = float(form.delay_mean_ms), float(form.jitter_ms)
    rate, burst = float(form.loss_pct) / 100.0, float(form.burst)
    for label, v in (("delay", mean), ("jitter", std), ("loss", rate), ("burst", burst)):
        if not math.isfinite(v):
            raise ValueError(f"{label} must be a finite number")
    if mean < 0.0 or std < 0.0:
        raise ValueError("delay and jitter must be >= 0 ms")
    if not 0.0 <= rate <= 1.0:
        raise ValueError("loss must lie in [0, 100] %")
    if burst < 1.0:
        raise ValueError("burst must be >= 1 sample")
    if std == 0.0:
        delay: dict[str, str | float] = {"model": "constant", "value_ms": mean}
    else:
        delay = {
            "model": "truncnormal",
            "mean_ms": mean,
            "std_ms": std,
            "min_ms": max(0.0, mean - JITTER_SPAN * std),
            "max_ms": mean + JITTER_SPAN * std,
        }
    if rate == 0.0:
        loss: dict[str, str | float] = {"model": "none"}
    elif burst == 1.0 or rate == 1.0:
        loss = {"model": "bernoulli", "rate": rate}
    else:
        loss = {"model": "gilbert-elliott", "rate": rate, "mean_burst_length": burst}
    data = {
        "name": name,
        "description": "set in the web UI",
        "delay": delay,
        "loss": loss,
    }
    try:
        with warnings.catch_warnings():
            # scipy warns while probing an unreachable (mean, std); the error says it better.
            warnings.simplefilter("ignore", RuntimeWarning)
            return profile_from_dict(data, "channel").to_dict()
    except ValueError as exc:
        # "channel: delay.std_ms = 9 is not reachable ..." -> the panel's words.
        raise ValueError(str(exc).removeprefix("channel: ")) from None


def preset_profile(name: str) -> ProfileDict:
    """The shipped profile `name` (one of PRESETS), as the relay takes it."""
    return NAMED_PROFILES[name].to_dict()


def _mean_std(values: list[float]) -> tuple[float, float]:
    n = len(values)
    m = sum(values) / n
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / n)


def profile_form(profile: ProfileDict) -> ChannelForm:
    """The four numbers that describe a profile dict (approximately, for uniform, trace and
    general Gilbert-Elliott models, which the form cannot express exactly)."""
    delay = profile.get("delay", {})
    model = delay.get("model", "constant")
    if model == "constant":
        mean, std = float(delay.get("value_ms", 0.0)), 0.0
    elif model == "truncnormal":
        mean, std = float(delay["mean_ms"]), float(delay["std_ms"])
    elif model == "uniform":
        lo, hi = float(delay["min_ms"]), float(delay["max_ms"])
        mean, std = (lo + hi) / 2.0, (hi - lo) / math.sqrt(12.0)
    else:
        mean, std = _mean_std([float(v) for v in delay.get("values_ms", [0.0])])
    loss = profile.get("loss", {})
    lmodel = loss.get("model", "none")
    rate, burst = 0.0, 1.0
    if lmodel == "bernoulli":
        rate = float(loss["rate"])
    elif lmodel == "gilbert-elliott":
        p_gb, p_bg = float(loss["p_good_to_bad"]), float(loss["p_bad_to_good"])
        in_good, in_bad = float(loss["loss_in_good"]), float(loss["loss_in_bad"])
        pi_bad = p_gb / (p_gb + p_bg)
        rate = (1.0 - pi_bad) * in_good + pi_bad * in_bad
        burst = 1.0 / p_bg if p_bg > 0.0 else math.inf
    return ChannelForm(mean, std, 100.0 * rate, burst)
