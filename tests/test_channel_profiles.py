"""Channel profiles: shipped TOMLs, loader validation, round trips, building impairments."""

import random
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from link.impairment import Outage
from link.profiles import (
    NAMED_PROFILES,
    PROFILE_DIR,
    BernoulliLoss,
    ChannelProfile,
    ConstantDelay,
    GilbertElliottLoss,
    NoLoss,
    TraceDelay,
    TraceLoss,
    TruncatedNormalDelay,
    UniformDelay,
    load_profile,
    profile_from_dict,
    profile_from_toml,
    profile_names,
)


def test_named_profiles_hold_the_spec_values() -> None:
    assert set(NAMED_PROFILES) == {"none", "paper-35ms", "paper-500ms", "outage-demo",
                                   "bursty-35ms"}  # fmt: skip
    assert NAMED_PROFILES["paper-35ms"].delay == TruncatedNormalDelay(
        mean_ms=35.0, std_ms=6.1, min_ms=20.0, max_ms=50.0
    )
    assert NAMED_PROFILES["paper-35ms"].loss == BernoulliLoss(0.5962)
    assert NAMED_PROFILES["paper-500ms"].delay == TruncatedNormalDelay(
        mean_ms=500.1, std_ms=40.8, min_ms=400.0, max_ms=600.0
    )
    assert NAMED_PROFILES["paper-500ms"].loss == BernoulliLoss(0.8124)
    none = NAMED_PROFILES["none"]
    assert none.delay == ConstantDelay(0.0) and none.loss == NoLoss()
    for name in ("none", "paper-35ms", "paper-500ms"):
        assert NAMED_PROFILES[name].outages == ()
        assert "outages" not in NAMED_PROFILES[name].to_dict()  # the layout of before


def test_outage_demo_cuts_both_directions_long_enough_to_land() -> None:
    demo = load_profile("outage-demo")
    assert demo.delay == NAMED_PROFILES["paper-35ms"].delay and demo.loss == NoLoss()
    assert demo.outages == (Outage(5.0, 8.0, "both"),)
    # The slave hovers 1.5 s and lands 6 s after its last fresh q: both inside the outage,
    # even for the last q sent before it (delivered at most 50 ms later).
    (o,) = demo.outages
    assert o.start_s + 0.050 + 6.0 < o.end_s


def test_packaged_profiles_cite_what_exists() -> None:
    root = PROFILE_DIR.parent.parent
    equations = (root / "docs" / "equations.md").read_text()
    readme = (root / "README.md").read_text()
    assert "## 11. Channel models" in equations
    assert "#### Channel profile format (TOML)" in readme
    assert "### Real time over zenoh" in readme
    for path in PROFILE_DIR.glob("*.toml"):
        text = path.read_text()
        assert "SPEC" not in text, path.name
        if "Sec. 5.3" in text:
            assert "Ha, Zuo, Choi, Lee 2014, Sec. 5.3" in text, path.name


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
    ChannelProfile("uni", UniformDelay(0.0, 100.0), BernoulliLoss(0.1), 0.05, True, "u"),
    ChannelProfile("const", ConstantDelay(12.5)),
    ChannelProfile(
        "ge", loss=GilbertElliottLoss.from_rate_and_burst(0.3, 4.0), description='a "q"\n\\'
    ),
    ChannelProfile("ge4", loss=GilbertElliottLoss(0.02, 0.1, 0.01, 0.7)),
    ChannelProfile("trace", TraceDelay((31.0, 42.5, 0.0))),
    ChannelProfile("trace-loss", loss=TraceLoss("0110")),
    ChannelProfile(
        "outages",
        UniformDelay(20.0, 50.0),
        outages=(
            Outage(5.0, 3.0),
            Outage(0.0, 0.001, "master_to_slave"),
            Outage(4.5, 1.25, "slave_to_master"),
            Outage(3600.0, 3600.0, "both"),
        ),
    ),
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


def test_outages_in_toml(tmp_path: Path) -> None:
    f = tmp_path / "cut.toml"
    f.write_text(
        "[[outages]]\nstart_s = 5\nduration_s = 3.0\n"
        '[[outages]]\nstart_s = 6.0\nduration_s = 0.5\ndirection = "slave_to_master"\n'
    )
    p = load_profile(f)
    assert p.outages == (Outage(5.0, 3.0, "both"), Outage(6.0, 0.5, "slave_to_master"))
    assert all(type(x) is float for o in p.outages for x in (o.start_s, o.duration_s))
    assert p.to_dict()["outages"] == [
        {"start_s": 5.0, "duration_s": 3.0, "direction": "both"},
        {"start_s": 6.0, "duration_s": 0.5, "direction": "slave_to_master"},
    ]
    (tmp_path / "none.toml").write_text("outages = []\n")
    assert load_profile(tmp_path / "none.toml").outages == ()


def test_build_takes_the_direction_of_the_link() -> None:
    p = ChannelProfile("p", outages=(Outage(1.0, 1.0, "master_to_slave"), Outage(5.0, 1.0, "both")))
    q, y = p.build(0, "master_to_slave"), p.build(1, direction="slave_to_master")
    assert (q.deliveries(1.5), y.deliveries(1.5)) == ((), (1.5,))
    assert (q.deliveries(5.5), y.deliveries(5.5)) == ((), ())
    assert (q.deliveries(6.0), y.deliveries(6.0)) == ((6.0,), (6.0,))
    # The call of before (no direction) cannot apply a direction's outages: refused.
    with pytest.raises(ValueError, match="master_to_slave outages: build it with direction="):
        p.build(0)
    with pytest.raises(ValueError, match="link direction must be one of"):
        p.build(0, "both")
    # ... and applies the "both" ones.
    both = ChannelProfile("b", outages=(Outage(5.0, 1.0),)).build(0)
    assert [both.deliveries(t) for t in (4.9, 5.0, 5.9, 6.0)] == [(4.9,), (), (), (6.0,)]
    # origin_s moves t = 0 of the outages onto the caller's clock (the relay's monotonic).
    late = p.build(0, "master_to_slave", origin_s=100.0)
    assert (late.deliveries(1.5), late.deliveries(101.5)) == ((1.5,), ())


def test_profile_refuses_malformed_outages_in_code() -> None:
    with pytest.raises(TypeError, match="tuple of Outage"):
        ChannelProfile("x", outages=[Outage(1.0, 1.0)])  # type: ignore[arg-type]  # a list
    with pytest.raises(ValueError, match="at most 1000 outages"):
        ChannelProfile("x", outages=tuple(Outage(float(i), 1.0) for i in range(1001)))
    for args, message in (
        ((-1.0, 1.0), "start_s must be >= 0"),
        ((1.0, 0.0), "duration_s must be > 0"),
        ((float("nan"), 1.0), "start_s must be finite"),
        ((1.0, 1.0, "up"), "direction must be one of"),
    ):
        with pytest.raises(ValueError, match=message):
            Outage(*args)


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
    assert p.loss == GilbertElliottLoss.from_rate_and_burst(0.3, 4.0)
    model = p.loss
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
    assert p.delay == TraceDelay((30.0, 45.5))
    imp = p.build(0)
    assert [imp.deliveries(1.0) for _ in range(3)] == [(1.030,), (1.0455,), (1.030,)]
    assert p.to_dict()["delay"] == {"model": "trace", "values_ms": [30.0, 45.5]}


def test_a_loss_trace_holds_only_lost_or_delivered() -> None:
    """The record checks its pattern once; its sampler replays it cyclically."""
    spec = TraceLoss.of((False, True, True))
    loss = spec.start()
    rng = random.Random(0)
    assert [loss.lost(rng) for _ in range(4)] == [False, True, True, False]
    with pytest.raises(ValueError, match="pattern must be a non-empty string of 0"):
        TraceLoss("0120")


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
    ("outages = 3\n", "outages must be an array of tables, [[outages]] (got 3)"),
    ("outages = [3]\n", "outages[0] must be a table"),
    ("[outages]\nstart_s = 1\nduration_s = 1\n", "outages must be an array of tables"),
    ("[[outages]]\nduration_s = 1\n", "outages[0].start_s is required"),
    ("[[outages]]\nstart_s = 1\n", "outages[0].duration_s is required"),
    ("[[outages]]\nstart_s = -1\nduration_s = 1\n", "outages[0].start_s must be >= 0 (got -1.0)"),
    ("[[outages]]\nstart_s = 3601\nduration_s = 1\n", "outages[0].start_s must be <= 3600"),
    ("[[outages]]\nstart_s = 1\nduration_s = 0\n", "outages[0].duration_s must be > 0 (got 0.0)"),
    ("[[outages]]\nstart_s = 1\nduration_s = -2\n", "outages[0].duration_s must be > 0"),
    ("[[outages]]\nstart_s = 1\nduration_s = 1e9\n", "outages[0].duration_s must be <= 3600"),
    ("[[outages]]\nstart_s = inf\nduration_s = 1\n", "outages[0].start_s must be finite"),
    ("[[outages]]\nstart_s = nan\nduration_s = 1\n", "outages[0].start_s must be finite"),
    ('[[outages]]\nstart_s = "5"\nduration_s = 1\n', "outages[0].start_s must be a number"),
    ("[[outages]]\nstart_s = true\nduration_s = 1\n", "outages[0].start_s must be a number"),
    (
        '[[outages]]\nstart_s = 1\nduration_s = 1\ndirection = "up"\n',
        "outages[0].direction must be one of both, master_to_slave, slave_to_master (got 'up')",
    ),
    (
        "[[outages]]\nstart_s = 1\nduration_s = 1\ndirection = 1\n",
        "outages[0].direction must be a string",
    ),
    (
        "[[outages]]\nstart_s = 1\nduration_s = 1\n" * 2 + "end_s = 3\n",
        "outages[1].end_s is not a known key here (expected one of: start_s, duration_s, dire",
    ),
    (
        "[[outages]]\nstart_s = 1\nduration_s = 1\n" * 1001,
        "outages must hold at most 1000 outages (got 1001)",
    ),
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


@pytest.mark.parametrize(
    ("outages", "message"),
    [
        ({"start_s": 1.0}, "outages must be an array of tables"),
        ([{"start_s": 10**400, "duration_s": 1.0}], "outages[0].start_s must be finite"),
        ([{"start_s": 1.0, "duration_s": 2**70}], "outages[0].duration_s must be <= 3600"),
        ([{"start_s": 1.0, "duration_s": 1.0, "direction": None}], "direction must be a string"),
        ([{"start_s": 1.0, "duration_s": 1.0, "direction": "x" * 5000}], "direction must be at"),
        ([{"start_s": 1.0, "duration_s": 1.0, 7: 1}], "outages[0].7 is not a known key"),
        ([{"start_s": 1.0, "duration_s": 1.0, "k\n" * 100: 1}], "outages[0].'k\\nk"),
        ([None], "outages[0] must be a table"),
    ],
)
def test_outages_from_the_network_are_hostile_input(outages: object, message: str) -> None:
    # The relay's channel/profile key: JSON, not TOML, so any type and size may arrive.
    with pytest.raises(ValueError) as info:
        profile_from_dict({"name": "x", "outages": outages}, "channel/profile")
    error = str(info.value)
    assert error.startswith("channel/profile: ") and message in error and "\n" not in error
