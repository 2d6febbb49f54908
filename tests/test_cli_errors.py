"""Bad input is one line on stderr naming the option, file or key, exit status 2, never a
traceback; and what the command line prints as JSON is strict JSON."""

import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import sessions.operator_csv
from link.profiles import (
    FILES_REFUSED,
    MAX_DELAY_MS,
    load_profile,
    profile_from_dict,
    profile_from_toml,
)
from quadteleop.cli import main
from quadteleop.compose import compose
from quadteleop.jsonsafe import dumps, json_safe
from sessions.recording import read_recording
from world.scenario import load_scenario, scenario_from_dict

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}
MAGIC = "# quadteleop operator recording\n"
COLUMNS = "t_s,hand_north_m,hand_east_m,hand_down_m\n"


def _fails(capsys, *argv: str) -> str:
    """Run the CLI in-process; assert exit status 2 and exactly one stderr line; return it."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    _, err = capsys.readouterr()
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _fails_subprocess(*argv: str, timeout: float = 120) -> str:
    """The same, as a user runs it (so that warnings printed by libraries would show)."""
    r = subprocess.run(
        [*QT, *map(str, argv)], capture_output=True, text=True, timeout=timeout, env=ENV
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "Warning" not in r.stderr, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def _recording(path: Path, meta, rows: str = "0.0,0.0,0.0,0.0\n") -> Path:
    text = meta if isinstance(meta, str) else json.dumps(meta)
    path.write_text(MAGIC + "# meta: " + text + "\n" + COLUMNS + rows)
    return path


# 1. TOML (and JSON) nested 20,000 deep: the parser's RecursionError is one line naming the file


DEEP_TOML = "x = " + "[" * 20_000 + "]" * 20_000 + "\n"


def test_deeply_nested_scenario_toml_names_the_file(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text(DEEP_TOML)
    line = _fails(capsys, "sim", "teleop", "--scenario", f)
    assert "--scenario" in line and "deep.toml" in line and "nested too deeply" in line


def test_deeply_nested_tables_in_a_profile_name_the_file(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text("x = " + "{ a = " * 20_000 + "1" + " }" * 20_000 + "\n")
    line = _fails(capsys, "sim", "teleop", "--channel", f, "--duration", "0.1")
    assert "--channel" in line and "deep.toml" in line


def test_deeply_nested_scenario_json_names_the_file(tmp_path, capsys):
    f = tmp_path / "deep.json"
    f.write_text('{"name": ' + "[" * 20_000 + "]" * 20_000 + "}")
    line = _fails(capsys, "sim", "teleop", "--scenario", f)
    assert "deep.json" in line


def test_deeply_nested_recording_meta_names_the_file(tmp_path, capsys):
    f = _recording(
        tmp_path / "deep.csv", '{"operator_hz": 250, "x": ' + "[" * 20_000 + "]" * 20_000 + "}"
    )
    line = _fails(capsys, "replay", f)
    assert "deep.csv" in line


def test_deep_toml_as_the_user_sees_it(tmp_path):
    f = tmp_path / "deep.toml"
    f.write_text(DEEP_TOML)
    assert "deep.toml" in _fails_subprocess("sim", "teleop", "--scenario", f)


# 2. Recording meta: a string scenario or channel is a packaged name; other types refused


def test_recording_with_a_packaged_scenario_name_replays(tmp_path, capsys):
    f = _recording(tmp_path / "op.csv", {"operator_hz": 250, "scenario": "paper-task"})
    assert main(["replay", str(f), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["scenario"] == "paper-task" and m["channel"] == "none"
    f = _recording(tmp_path / "op2.csv", {"operator_hz": 250, "channel": "paper-35ms"})
    rec = read_recording(f)
    assert rec.channel == load_profile("paper-35ms")
    assert rec.scenario == load_scenario("paper-task")


@pytest.mark.parametrize(
    ("meta", "key"),
    [
        ({"operator_hz": 250, "scenario": 5}, "meta.scenario"),
        ({"operator_hz": 250, "scenario": ["paper-task"]}, "meta.scenario"),
        ({"operator_hz": 250, "scenario": "../scenarios/paper-task"}, "meta.scenario"),
        ({"operator_hz": 250, "scenario": "/etc/passwd.toml"}, "meta.scenario"),
        ({"operator_hz": 250, "channel": "/tmp/x.toml"}, "meta.channel"),
        ({"operator_hz": 250, "channel": 3.5}, "meta.channel"),
        ({"operator_hz": 250, "seed": 1.5}, "meta.seed"),
        ({"operator_hz": 250, "seed": True}, "meta.seed"),
        ({"operator_hz": 250, "seed": 2**80}, "meta.seed"),
        ({"operator_hz": 1e-300}, "meta.operator_hz"),
        ({"operator_hz": 1e300}, "meta.operator_hz"),
        ({"operator_hz": "250"}, "meta.operator_hz"),
        ({"operator_hz": 250, "format": "1"}, "meta.format"),
        ({"operator_hz": 250, "scenario": {"start": [0, 0, 5]}}, "meta.scenario: start"),
    ],
)
def test_bad_recording_meta_names_the_file_and_key(tmp_path, capsys, meta, key):
    f = _recording(tmp_path / "op.csv", meta)
    line = _fails(capsys, "replay", f)
    assert "op.csv" in line and key in line


def test_nan_operator_rate_is_refused(tmp_path, capsys):
    f = _recording(tmp_path / "op.csv", '{"operator_hz": NaN}')
    assert "meta.operator_hz" in _fails(capsys, "replay", f)


@pytest.mark.parametrize(
    ("rows", "needle"),
    [
        ("0,0,0,0\n0.004,0,0,inf\n", "op.csv:5: values must be finite"),
        ("0,0,0,0\n0.004,0,0,0\n0.004,0,0,0\n", "op.csv:6: times must increase"),
        ("-0.004,0,0,0\n", "op.csv:4: times must be >= 0"),
        ("0,0,0,0\n0.004,0,0\n", "op.csv:5: expected 4 numbers"),
    ],
)
def test_bad_recording_rows_name_the_line(tmp_path, capsys, rows, needle):
    f = _recording(tmp_path / "op.csv", {"operator_hz": 250}, rows)
    assert needle in _fails(capsys, "replay", f)


def test_recording_size_and_row_count_are_capped(tmp_path, capsys, monkeypatch):
    rows = "".join(f"{0.004 * i!r},0.0,0.0,0.0\n" for i in range(10))
    f = _recording(tmp_path / "op.csv", {"operator_hz": 250}, rows)
    monkeypatch.setattr(sessions.operator_csv, "MAX_RECORDING_ROWS", 5)
    assert "op.csv:9: more than 5 rows" in _fails(capsys, "replay", f)
    monkeypatch.setattr(sessions.operator_csv, "MAX_RECORDING_BYTES", 100)
    line = _fails(capsys, "replay", f)
    assert "op.csv" in line and "larger than" in line


# 3. The start inside (or on) an obstacle, below the ground, a pad inside a column


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ('start = [0.1, 0.0, -1.0]\n[[obstacles]]\nkind = "column"\n', ("start", "obstacles[0]")),
        ('start = [0.3, 0.0, -1.0]\n[[obstacles]]\nkind = "column"\n', ("start", "obstacles[0]")),
        (
            'start = [-1.5, 0.0, -1.0]\n[[obstacles]]\nkind = "column"\n'
            '[[obstacles]]\nkind = "sphere"\ncentre = [-1.5, 0.1, -1.1]\n',
            ("start", "obstacles[1]"),
        ),
        ("start = [-1.5, 0.0, 0.5]\n", ("start", "below the ground")),
        ("start = [nan, 0.0, -1.0]\n", ("start", "finite")),
        (
            '[[obstacles]]\nkind = "column"\n[[pads]]\nname = "p1"\ncentre = [0.1, 0.2]\n',
            ("pads[0]", "obstacles[0]"),
        ),
    ],
)
def test_impossible_worlds_are_refused_naming_the_key(tmp_path, capsys, text, needles):
    f = tmp_path / "world.toml"
    f.write_text(text)
    line = _fails(capsys, "sim", "teleop", "--scenario", f)
    assert "world.toml" in line and all(n in line for n in needles), line


# 4. Delays beyond MAX_DELAY_MS, in every model


def test_max_delay_is_ten_seconds():
    assert MAX_DELAY_MS == 10_000.0


@pytest.mark.parametrize(
    ("delay", "key"),
    [
        ("value_ms = 1e300", "delay.value_ms"),
        ("value_ms = 10000.5", "delay.value_ms"),
        ('model = "uniform"\nmin_ms = 0\nmax_ms = 1e300', "delay.max_ms"),
        ('model = "uniform"\nmin_ms = 1e300\nmax_ms = 1e300', "delay.min_ms"),
        (
            'model = "truncnormal"\nmean_ms = 5e299\nstd_ms = 1\nmin_ms = 0\nmax_ms = 1e300',
            "delay.max_ms",
        ),
        ('model = "truncnormal"\nmean_ms = 35\nstd_ms = 1e300\nmin_ms = 20\nmax_ms = 50', "std_ms"),
        ('model = "trace"\nvalues_ms = [1.0, 1e300]', "delay.values_ms[1]"),
        ('model = "trace"\nfile = "trace.csv"', "trace.csv:3"),
        ("value_ms = 99999999999999999999999999", "delay.value_ms"),
        ("value_ms = " + "9" * 400, "delay.value_ms"),
    ],
)
def test_delays_beyond_the_maximum_are_refused_naming_the_key(tmp_path, capsys, delay, key):
    (tmp_path / "trace.csv").write_text("30\n40\n1e300\n")
    f = tmp_path / "far.toml"
    f.write_text(f"[delay]\n{delay}\n")
    line = _fails(capsys, "sim", "teleop", "--channel", f, "--duration", "0.1")
    assert "far.toml" in line and key in line, line


def test_other_unbounded_profile_numbers_are_bounded():
    burst = {"model": "gilbert-elliott", "rate": 0.5, "mean_burst_length": 1e300}
    with pytest.raises(ValueError, match=r"^x: loss\.mean_burst_length must be <="):
        profile_from_dict({"name": "n", "loss": burst}, "x")
    with pytest.raises(ValueError, match=r"^x: name must be at most"):
        profile_from_dict({"name": "n" * 1000}, "x")
    with pytest.raises(ValueError, match=r"^x: name must be printable"):
        profile_from_dict({"name": "a\nb"}, "x")


# 5. Rates


@pytest.mark.parametrize(
    ("rates", "key"),
    [
        ("operator_hz = 1e-300", "operator_hz"),
        ("master_hz = 1e12", "master_hz"),
        ("q_send_hz = 0.5\ny_send_hz = 0.5", "q_send_hz"),
        ("slave_hz = inf", "slave_hz"),
        ("operator_hz = 300.0", "operator_hz"),  # the existing rule: it must divide 2000 Hz
    ],
)
def test_rates_must_be_sane(tmp_path, capsys, rates, key):
    f = tmp_path / "fast.toml"
    f.write_text(f"[rates]\n{rates}\n")
    line = _fails(capsys, "sim", "teleop", "--scenario", f)
    assert "fast.toml" in line and "rates" in line and key in line, line


def test_duration_max_is_bounded(tmp_path, capsys):
    f = tmp_path / "long.toml"
    f.write_text("duration_max_s = 1e9\n")
    assert "duration_max_s" in _fails(capsys, "sim", "teleop", "--scenario", f)


# 6. Sweep options


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--jitter", "-1"], "--jitter"),
        (["--jitter", "nan"], "--jitter"),
        (["--jitter", "inf"], "--jitter"),
        (["--jitter", "5"], "--jitter"),
        (["--jobs", "-5"], "--jobs"),
        (["--jobs", "100000"], "--jobs"),
        (["--seeds", "0"], "--seeds"),
        (["--seeds", "-3"], "--seeds"),
        (["--seeds", "100000000"], "--seeds"),
        (["--delays", "1e300"], "--delays"),
        (["--losses", "1.5"], "--losses"),
        (["--delays", "nan"], "--delays"),
        (["--duplicates", "1.5"], "--duplicates"),
        (["--bursts", "0.5"], "--bursts"),
        (["--bursts", "2", "--losses", "0.8"], "--bursts 2, --duplicates 0): burst_len must"),
        (["--jitter", "0.1", "--jitters", "0.2"], "--jitter and --jitters"),
        (["--profiles", "paper-35ms", "--delays", "35"], "drop --delays"),
        (["--profiles", "paper-35ms,nosuch"], "unknown channel profile 'nosuch'"),
        (["--profiles", "paper-35ms,paper-35ms"], "--profiles must be distinct"),
        (["--first-seed", "-1"], "--first-seed"),
        (["--delays", "35,35"], "--delays repeats a value"),
        (["--scheduler", "foo"], "--scheduler must be tcp://HOST:PORT"),
        (["--profiles", "paper-35ms", "--jitter", "0.2"], "drop --jitter"),
        (
            [
                "--delays",
                "0,1,2,3,4,5,6,7,8,9",
                "--losses",
                "0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9",
                "--bursts",
                "0,5,10,20,40,60,80,100,200,400",
                "--seeds",
                "20",
            ],
            "more than 10000",
        ),
    ],
)
def test_bad_sweep_options_are_one_line(tmp_path, capsys, args, option):
    line = _fails(capsys, "sweep", *args, "--out", tmp_path / "sw")
    assert option in line, line
    assert not (tmp_path / "sw").exists()


# 7. Simulated flights: bounded rate, duration and settle time


@pytest.mark.parametrize("experiment", ["trajectory", "velocity-field"])
@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--rate", "1e12"], "--rate"),
        (["--rate", "10"], "--rate"),
        (["--duration", "1e9"], "--duration"),
        (["--duration", "inf"], "--duration"),
        (["--settle", "-1"], "--settle"),
        (["--settle", "nan"], "--settle"),
        (["--duration", "5", "--settle", "5"], "--settle"),
        (["--plant", "dynamic", "--drag", "nan"], "--drag"),
        (["--seed", "1" * 30], "--seed"),
    ],
)
def test_bad_flight_options_are_one_line(capsys, experiment, args, option):
    assert option in _fails(capsys, "sim", experiment, *args)


def test_teleop_duration_is_bounded(capsys):
    assert "--duration" in _fails(capsys, "sim", "teleop", "--duration", "1e9")


def test_an_argparse_error_is_one_line_as_the_user_sees_it():
    line = _fails_subprocess("sim", "trajectory", "--rate", "1e12")
    assert "--rate" in line


# 8. Strict JSON


def test_json_safe_maps_non_finite_to_null_and_tuples_to_lists():
    import numpy as np

    data = {"a": math.nan, "b": (1.0, math.inf, -math.inf), "c": [{"d": np.float32("nan")}]}
    assert json_safe(data) == {"a": None, "b": [1.0, None, None], "c": [{"d": None}]}
    assert json_safe({"e": np.int64(3), "f": np.bool_(True), "g": "x"}) == {
        "e": 3,
        "f": True,
        "g": "x",
    }
    assert dumps({"t": math.nan}) == '{"t": null}'
    assert dumps({"t": 1.5}, separators=(",", ":")) == '{"t":1.5}'


def _strict_loads(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_of_an_unfinished_run_is_strict_json_with_nulls():
    r = subprocess.run(
        [*QT, "sim", "teleop", "--duration", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    assert r.returncode == 0, r.stderr
    m = _strict_loads(r.stdout)
    assert m["task_completed"] is False
    assert m["task_time_s"] is None
    assert isinstance(m["max_force_N"], float)


def test_json_without_obstacles_has_null_clearance(tmp_path, capsys):
    f = tmp_path / "empty.toml"
    f.write_text("duration_max_s = 0.5\n")
    assert main(["sim", "teleop", "--scenario", str(f), "--json"]) == 0
    m = _strict_loads(capsys.readouterr().out)
    assert m["min_clearance_m"] is None


# 9. Files that are not UTF-8


def test_non_utf8_files_are_named(tmp_path, capsys):
    bad = tmp_path / "latin.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    assert "latin.toml" in _fails(capsys, "sim", "teleop", "--scenario", bad)
    assert "latin.toml" in _fails(capsys, "sim", "teleop", "--channel", bad, "--duration", "0.1")
    rec = tmp_path / "latin.csv"
    rec.write_bytes((MAGIC + '# meta: {"operator_hz": 250}\n' + COLUMNS).encode() + b"0,0,0,\xe9\n")
    assert "latin.csv" in _fails(capsys, "replay", rec)
    trace = tmp_path / "latin.txt"
    trace.write_bytes(b"30\n\xe9\n")
    prof = tmp_path / "uses_trace.toml"
    prof.write_text('[delay]\nmodel = "trace"\nfile = "latin.txt"\n')
    line = _fails(capsys, "sim", "teleop", "--channel", prof, "--duration", "0.1")
    assert "uses_trace.toml" in line and "latin.txt" in line


# 10. No scipy warnings before the error of an unreachable truncated normal


@pytest.mark.parametrize(
    ("mean", "std"),
    [(47.0, 8.4), (47.0, 3.0), (49.9, 5.0), (35.0, 12.0), (20.1, 10.0)],
)
def test_unreachable_truncated_normal_is_one_line_without_warnings(tmp_path, mean, std):
    f = tmp_path / "tn.toml"
    f.write_text(
        f'[delay]\nmodel = "truncnormal"\nmean_ms = {mean}\nstd_ms = {std}\n'
        "min_ms = 20.0\nmax_ms = 50.0\n"
    )
    line = _fails_subprocess("sim", "teleop", "--channel", f, "--duration", "0.1")
    assert "tn.toml" in line and "delay.std_ms" in line and "not reachable" in line


def test_solving_a_truncated_normal_warns_nothing(tmp_path):
    f = tmp_path / "tn.toml"
    f.write_text(
        '[delay]\nmodel = "truncnormal"\nmean_ms = 46.5\nstd_ms = 8.3\nmin_ms = 20\nmax_ms = 50\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ValueError, match="not reachable"):
            load_profile(f)
    assert [str(w.message) for w in caught] == []


# 11. A profile from the network never names a file


def test_profile_dicts_may_not_name_trace_files(tmp_path):
    (tmp_path / "lab.csv").write_text("30\n40\n")
    data = {"name": "x", "delay": {"model": "trace", "file": str(tmp_path / "lab.csv")}}
    with pytest.raises(ValueError) as info:
        profile_from_dict(data, "channel/profile")
    assert str(info.value) == f"channel/profile: delay.file: {FILES_REFUSED}"
    text = f'name = "n"\n[delay]\nmodel = "trace"\nfile = "{tmp_path / "lab.csv"}"\n'
    with pytest.raises(ValueError, match="delay.file: trace files may only be given"):
        profile_from_toml(text, "net")
    # A local file (the command line, a scenario file) may: in its own folder, or anywhere
    # with the command line's --allow-trace-path (tests/test_trace_paths.py).
    anywhere = profile_from_dict(data, "local", allow_files=True, trace_anywhere=True)
    assert anywhere.delay.delays_s == (0.03, 0.04)
    local = tmp_path / "lab.toml"
    local.write_text('[delay]\nmodel = "trace"\nfile = "lab.csv"\n')
    assert load_profile(local).delay.delays_s == (0.03, 0.04)


def test_a_recordings_channel_may_not_name_a_trace_file(tmp_path, capsys):
    (tmp_path / "lab.csv").write_text("30\n40\n")
    channel = {"name": "x", "delay": {"model": "trace", "file": str(tmp_path / "lab.csv")}}
    f = _recording(tmp_path / "op.csv", {"operator_hz": 250, "channel": channel})
    line = _fails(capsys, "replay", f)
    assert "op.csv: meta.channel: delay.file" in line


# 6. What the ticks would refuse is refused at load, naming the file and the table


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[master]\nK = 1e38\n", ("master:", "B = 4", "too small", "2000 Hz")),
        (
            "[rates]\nmaster_hz = 1.0\nslave_hz = 1.0\nq_send_hz = 1.0\ny_send_hz = 1.0\n"
            "operator_hz = 1.0\n",
            ("master:", "at 1 Hz"),
        ),
        (
            'name = "paper-task"\n[[obstacles]]\ngain = 1.0\n',
            ("odd.toml", "slave:", "Proposition 1", "lower eta"),
        ),
        ("[slave]\nmass_init_kg = 1000.0\n", ("slave: mass_init_kg", "mass bounds")),
        ("[slave]\nmass_kg = 2.5\n", ("slave:", "mass bounds")),
        ("[slave]\nfilter_b = 1000.0\n", ("slave:", "filter", "at most 50")),
        ("[slave]\neta = 1e6\n", ("slave:", "eta = 1e+06", "[0.5, 50]")),
        (
            "start = [-0.64, 0.0, -1.0]\n[[obstacles]]\nkind = 'column'\n",
            ("start", "influence", "obstacles[0]"),
        ),
        ("[[obstacles]]\ngain = 100.0\nstrength = 5.0\n", ("obstacles[0]", "both given")),
        (
            "start = [-1.5, 0.0, -1.0]\n[[obstacles]]\nkind = 'column'\n"
            "[slave]\nmass_init_kg = 0.82\n",
            ("slave: mass_init_kg = 0.82", "1 %", "in the air", "start z = 0"),
        ),
    ],
)
def test_a_scenario_the_ticks_would_refuse_is_refused_at_load(tmp_path, capsys, text, needles):
    f = tmp_path / "odd.toml"
    f.write_text(text)
    line = _fails(capsys, "sim", "teleop", "--scenario", f, "--duration", "0.1")
    assert "odd.toml" in line and all(n in line for n in needles), line


def test_the_slave_refuses_a_failsafe_that_never_lands(capsys):
    line = _fails(capsys, "slave", "--land-after", "inf", "--duration", "0.1")
    assert "--land-after" in line and "3600" in line


def test_an_estimate_off_by_more_than_1_percent_flies_from_the_ground_or_without_obstacles(
    tmp_path,
):
    """The same estimate is accepted where a lift-off measures it, or with no obstacle."""
    for text in (
        "start = [-1.5, 0.0, 0.0]\n[[obstacles]]\nkind = 'column'\n[slave]\nmass_init_kg = 0.82\n",
        "start = [-1.5, 0.0, -1.0]\n[slave]\nmass_init_kg = 0.82\n",
        "start = [-1.5, 0.0, -1.0]\n[[obstacles]]\nkind = 'column'\n"
        "[slave]\nmass_init_kg = 0.805\n",
    ):
        f = tmp_path / "ok.toml"
        f.write_text(text)
        compose(load_scenario(f))


def test_the_composer_refuses_what_the_ticks_would_for_a_scenario_built_in_code():
    """A scenario decoded from a table (not through a command) is data: composing it is the one
    check, naming the scenario, the table and the key."""
    scn = scenario_from_dict(
        {"name": "coded", "start": [-1.5, 0.0, -1.0], "obstacles": [{"kind": "column"}],
         "slave": {"mass_init_kg": 0.82}}
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"^scenario coded: slave: mass_init_kg = 0.82 kg .*1 %"):
        compose(scn)
    with pytest.raises(ValueError, match=r"^here: slave: eta = 40 1/s .*at most 12.5 1/s"):
        compose(scenario_from_dict({"name": "fast", "slave": {"eta": 40.0}}), where="here")


GROUP = """
[[pads]]
name = "a"
centre = [1.0, 0.5]
[[pads]]
name = "b"
centre = [1.0, -0.5]
[group]
avoid_gain = 400.0
avoid_distance_m = 0.6
formation_gain = 1.0
[[vehicles]]
start = [-1.5, 0.5, 0.0]
offset = [0.0, 0.5, 0.0]
pad = "a"
[[vehicles]]
start = [-1.5, -0.5, 0.0]
offset = [0.0, -0.5, 0.0]
pad = "b"
"""


@pytest.mark.parametrize(
    ("change", "needles"),
    [
        (("start = [-1.5, -0.5, 0.0]", "start = [-1.5, 0.5, 0.0]"),
         ("group: vehicles[0] and vehicles[1]", "starts are 0 mm apart")),
        (("offset = [0.0, -0.5, 0.0]", "offset = [0.0, 0.5, 0.0]"),
         ("group: vehicles[0] and vehicles[1]", "offsets are 0 mm apart")),
        (('pad = "b"', 'pad = "a"'), ("vehicles[1].pad", "vehicles[0]'s")),
        (("avoid_gain = 400.0", "avoid_gain = 1.0"),
         ("group: vehicles[0] and vehicles[1]", "raise avoid_gain")),
    ],
)  # fmt: skip
def test_a_group_that_would_collide_or_share_a_pad_is_refused_naming_the_vehicles(
    tmp_path, capsys, change, needles
):
    f = tmp_path / "g.toml"
    f.write_text(GROUP.replace(*change))
    line = _fails(capsys, "sim", "teleop", "--scenario", f, "--duration", "0.1")
    assert "g.toml" in line and all(n in line for n in needles), line
