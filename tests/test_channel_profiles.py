"""Channel profiles: shipped TOMLs, loader validation, round trips, building impairments."""

import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from channel.impairment import GilbertElliottLoss, TruncatedNormalDelay
from channel.profiles import (
    NAMED_PROFILES,
    PROFILE_DIR,
    BernoulliLossSpec,
    ChannelProfile,
    ConstantDelaySpec,
    GilbertElliottLossSpec,
    NoLossSpec,
    TraceDelaySpec,
    TruncatedNormalDelaySpec,
    UniformDelaySpec,
    load_profile,
    profile_from_dict,
    profile_from_toml,
    profile_names,
)


def test_named_profiles_hold_the_spec_values() -> None:
    assert set(NAMED_PROFILES) == {"none", "paper-35ms", "paper-500ms"}
    assert NAMED_PROFILES["paper-35ms"].delay == TruncatedNormalDelaySpec(
        mean_s=0.035, std_s=0.0061, lo_s=0.020, hi_s=0.050
    )
    assert NAMED_PROFILES["paper-35ms"].loss == BernoulliLossSpec(0.5962)
    assert NAMED_PROFILES["paper-500ms"].delay == TruncatedNormalDelaySpec(
        mean_s=0.5001, std_s=0.0408, lo_s=0.400, hi_s=0.600
    )
    assert NAMED_PROFILES["paper-500ms"].loss == BernoulliLossSpec(0.8124)
    none = NAMED_PROFILES["none"]
    assert none.delay == ConstantDelaySpec(0.0) and none.loss == NoLossSpec()


@pytest.mark.parametrize("name", sorted(NAMED_PROFILES))
def test_shipped_toml_equals_named_profile(name: str) -> None:
    assert load_profile(name) == NAMED_PROFILES[name]
    assert load_profile(PROFILE_DIR / f"{name}.toml") == NAMED_PROFILES[name]


def test_shipped_files_are_exactly_the_named_profiles() -> None:
    assert profile_names() == tuple(sorted(NAMED_PROFILES))


def test_none_profile_delivers_instantly() -> None:
    imp = load_profile("none").build(seed=0)
    assert [imp.deliveries(t) for t in (0.0, 0.002, 1.5)] == [(0.0,), (0.002,), (1.5,)]


def test_build_solves_the_truncated_normal_and_seeds_the_rng() -> None:
    imp = load_profile("paper-35ms").build(seed=5)
    assert isinstance(imp.delay, TruncatedNormalDelay)
    assert imp.delay.sigma_s > 0.0061  # truncation shrinks the spread: sigma must exceed it
    again = load_profile("paper-35ms").build(seed=5)
    assert [imp.deliveries(0.002 * k) for k in range(1000)] == [
        again.deliveries(0.002 * k) for k in range(1000)
    ]


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown channel profile 'paper-1s'.*paper-35ms"):
        load_profile("paper-1s")


EXTRA_PROFILES = [
    ChannelProfile("uni", UniformDelaySpec(0.0, 0.1), BernoulliLossSpec(0.1), 0.05, True, "u"),
    ChannelProfile("const", ConstantDelaySpec(0.0125)),
    ChannelProfile(
        "ge", loss=GilbertElliottLossSpec.from_rate_and_burst(0.3, 4.0), description='a "q"\n\\'
    ),
    ChannelProfile("ge4", loss=GilbertElliottLossSpec(0.02, 0.1, 0.01, 0.7)),
    ChannelProfile("trace", TraceDelaySpec((0.031, 0.0425, 0.0))),
]


@pytest.mark.parametrize(
    "profile", [*NAMED_PROFILES.values(), *EXTRA_PROFILES], ids=lambda p: p.name
)
def test_dict_and_toml_round_trips_are_exact(profile: ChannelProfile) -> None:
    d = profile.to_dict()
    assert profile_from_dict(d) == profile
    assert profile_from_dict(d).to_dict() == d
    text = profile.to_toml()
    assert tomllib.loads(text) == d
    assert profile_from_toml(text) == profile


def test_shipped_toml_text_has_the_serialised_layout() -> None:
    for name in NAMED_PROFILES:
        data = tomllib.loads((PROFILE_DIR / f"{name}.toml").read_text())
        assert data == NAMED_PROFILES[name].to_dict()


@given(
    st.decimals(min_value=0, max_value=2000, places=3, allow_nan=False, allow_infinity=False),
    st.decimals(min_value=0, max_value=2000, places=3, allow_nan=False, allow_infinity=False),
)
def test_millisecond_fields_survive_the_round_trip(a: object, b: object) -> None:
    lo_ms, hi_ms = sorted((float(a), float(b)))  # type: ignore[arg-type]
    d = {"name": "x", "delay": {"model": "uniform", "min_ms": lo_ms, "max_ms": hi_ms}}
    p = profile_from_dict(d)
    assert p.to_dict()["delay"] == {"model": "uniform", "min_ms": lo_ms, "max_ms": hi_ms}
    assert profile_from_dict(p.to_dict()) == p


def test_gilbert_elliott_from_rate_and_burst_in_toml(tmp_path: Path) -> None:
    f = tmp_path / "bursty.toml"
    f.write_text('[loss]\nmodel = "gilbert-elliott"\nrate = 0.3\nmean_burst_length = 4\n')
    p = load_profile(f)
    assert p.name == "bursty"  # default: the file's stem
    assert p.loss == GilbertElliottLossSpec.from_rate_and_burst(0.3, 4.0)
    model = p.build(0).loss
    assert isinstance(model, GilbertElliottLoss)
    assert model.mean_loss_rate == pytest.approx(0.3)
    assert model.p_bad_to_good == pytest.approx(0.25)


def test_minimal_profile_defaults_to_an_ideal_channel(tmp_path: Path) -> None:
    f = tmp_path / "empty.toml"
    f.write_text("")
    assert load_profile(str(f)) == ChannelProfile("empty")


def test_trace_file_is_found_next_to_the_toml(tmp_path: Path) -> None:
    (tmp_path / "lab.csv").write_text("t_s;delay_ms\n0;30\n0.002;45.5\n")
    f = tmp_path / "lab.toml"
    f.write_text('[delay]\nmodel = "trace"\nfile = "lab.csv"\ncolumn = 1\n')
    p = load_profile(f)
    assert p.delay == TraceDelaySpec((0.030, 0.0455))
    imp = p.build(0)
    assert [imp.deliveries(1.0) for _ in range(3)] == [(1.030,), (1.0455,), (1.030,)]
    assert p.to_dict()["delay"] == {"model": "trace", "values_ms": [30.0, 45.5]}


TRUNC = '[delay]\nmodel = "truncnormal"\nmin_ms = 20\nmax_ms = 50\n'
BAD = [
    (TRUNC + "mean_ms = 35\nstd_ms = -1\n", "delay.std_ms must be >= 0 (got -1.0)"),
    (TRUNC + "mean_ms = 35\n", "delay.std_ms is required"),
    (TRUNC + "mean_ms = 35\nstd_ms = nan\n", "delay.std_ms must be finite"),
    (TRUNC + 'mean_ms = 35\nstd_ms = "6.1"\n', "delay.std_ms must be a number"),
    (TRUNC + "mean_ms = 35\nstd_ms = true\n", "delay.std_ms must be a number"),
    (
        TRUNC + "mean_ms = 60\nstd_ms = 1\n",
        "delay.mean_ms must lie in [min_ms, max_ms] = [20, 50] (got 60)",
    ),
    (TRUNC + "mean_ms = 35\nstd_ms = 9\n", "delay.std_ms = 9 is not reachable"),
    (TRUNC + "mean_ms = 35\nstd_ms = 6\nmedian_ms = 3\n", "delay.median_ms is not a known key"),
    (
        '[delay]\nmodel = "uniform"\nmin_ms = 20\nmax_ms = 10\n',
        "delay.max_ms must be >= min_ms = 20 (got 10)",
    ),
    ('[delay]\nmodel = "uniform"\nmin_ms = 1\nmax_ms = 2\nmean_ms = 1\n', "delay.mean_ms is not"),
    ('[delay]\nmodel = "gamma"\n', "delay.model must be one of constant, uniform, truncnormal"),
    ("[delay]\nvalue_ms = -3\n", "delay.value_ms must be >= 0"),
    ('[delay]\nmodel = "trace"\n', "delay.values_ms or file is required"),
    ('[delay]\nmodel = "trace"\nvalues_ms = [1, -2]\n', "delay.values_ms[1] must be"),
    ('[delay]\nmodel = "trace"\nfile = "missing.csv"\n', "delay.file names no readable file"),
    ("delay = 3\n", "delay must be a table"),
    ('[loss]\nmodel = "bernoulli"\nrate = 1.5\n', "loss.rate must be <= 1 (got 1.5)"),
    ('[loss]\nmodel = "bernoulli"\n', "loss.rate is required"),
    ('[loss]\nmodel = "none"\nrate = 0.1\n', "loss.rate is not a known key"),
    ('[loss]\nmodel = "gilbert-elliott"\nrate = 0.8\nmean_burst_length = 2\n', "loss.mean_burst"),
    ('[loss]\nmodel = "gilbert-elliott"\nrate = 0.3\n', "loss.mean_burst_length is required"),
    ('[loss]\nmodel = "gilbert-elliott"\np_good_to_bad = 0.1\n', "loss.p_bad_to_good is required"),
    ('[loss]\nmodel = "gilbert-elliott"\np_good_to_bad = 0\np_bad_to_good = 0\n', "must not both"),
    ("duplicate_probability = 2\n", "duplicate_probability must be <= 1"),
    ("in_order = 1\n", "in_order must be true or false"),
    ("foo = 1\n", "foo is not a known key here"),
    ('name = ""\n', "name must not be empty"),
    ("name = \n", "paper.toml: Invalid value"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_toml_is_rejected_with_one_line_naming_file_and_key(
    tmp_path: Path, text: str, message: str
) -> None:
    f = tmp_path / "paper.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as info:
        load_profile(f)
    error = str(info.value)
    assert error.startswith("paper.toml: ")
    assert message in error
    assert "\n" not in error


def test_dict_errors_name_their_source() -> None:
    with pytest.raises(ValueError, match=r"^relay: loss\.rate must be >= 0"):
        profile_from_dict({"name": "x", "loss": {"model": "bernoulli", "rate": -0.1}}, "relay")
    with pytest.raises(ValueError, match=r"^<dict>: name is required"):
        profile_from_dict({})
