"""Files named inside a file: a profile's trace `file` and a scenario's `channel` file are
found in the folder of the file that names them and nowhere else (no absolute path, no '..',
no symlink out of it) unless the command line says `--allow-trace-path`; a bad line of a
trace is named by file and line, never shown. A profile from someone else reads no other
file of the machine, and its errors echo none."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from link.profiles import load_profile
from world.scenario import load_scenario

SECRET = "AWS_SECRET=wJalrXUtnFEMI"  # what a file elsewhere holds


@pytest.fixture
def world(tmp_path: Path) -> Path:
    """A secret outside the profiles' folder and a good trace inside it."""
    (tmp_path / "secret.env").write_text(f"{SECRET}\n12345678\n")
    folder = tmp_path / "profiles"
    folder.mkdir()
    (folder / "lab.csv").write_text("sample,delay_ms\n0,30\n1,lost\n2,45.5\n")
    return folder


def _profile(folder: Path, file: str, table: str = "delay", column: int = 0) -> Path:
    path = folder / "p.toml"
    path.write_text(f'[{table}]\nmodel = "trace"\nfile = "{file}"\ncolumn = {column}\n')
    return path


def _refused(path: Path, says: str, **kw: bool) -> str:
    with pytest.raises(ValueError) as e:
        load_profile(path, **kw)
    msg = str(e.value)
    assert msg.startswith(f"p.toml: {says}"), msg
    assert "\n" not in msg and "wJalr" not in msg and "12345678" not in msg, msg
    return msg


@pytest.mark.parametrize("table", ["delay", "loss"])
def test_a_trace_outside_the_profiles_folder_is_refused(world: Path, table: str) -> None:
    outside = world.parent / "secret.env"
    _refused(_profile(world, str(outside), table), f"{table}.file must be relative")
    _refused(_profile(world, "../secret.env", table), f"{table}.file must not climb out")
    _refused(_profile(world, "sub/../../secret.env", table), f"{table}.file must not climb")
    (world / "link.csv").symlink_to(outside)
    _refused(_profile(world, "link.csv", table), f"{table}.file leads out of the profile's")
    (world / "sub").mkdir()
    (world / "sub" / "inside.csv").symlink_to(world / "lab.csv")  # a symlink that stays
    got = load_profile(_profile(world, "sub/inside.csv", table, column=1))
    assert got.to_dict()[table] == (
        {"model": "trace", "values_ms": [30.0, 45.5]}
        if table == "delay"
        else {"model": "trace", "pattern": "010"}
    )


def test_the_command_lines_permission_reads_a_trace_anywhere(world: Path) -> None:
    elsewhere = world.parent / "elsewhere.csv"
    elsewhere.write_text("31.5\n32\n")
    for name in (str(elsewhere), "../elsewhere.csv"):
        p = load_profile(_profile(world, name), trace_anywhere=True)
        assert p.to_dict()["delay"] == {"model": "trace", "values_ms": [31.5, 32.0]}


@pytest.mark.parametrize(
    ("text", "column", "says"),
    [
        ("30\nwJalrXUtnFEMI\n", 0, "lab.csv:2: not a delay in ms (nor 'lost')"),
        ("30,1\nwJalrXUtnFEMI\n", 1, "lab.csv:2: no column 1 (it has 1)"),
        ("30\n12345678\n", 0, "lab.csv:2: delay must be <= 10000 ms"),
        ("30\n-12345678\n", 0, "lab.csv:2: delay must be finite and >= 0 ms"),
    ],
)
def test_a_bad_line_of_a_trace_is_named_not_shown(
    world: Path, text: str, column: int, says: str
) -> None:
    (world / "lab.csv").write_text(text)
    msg = _refused(_profile(world, "lab.csv", column=column), "delay.file: ")
    assert msg == f"p.toml: delay.file: {says}"


def test_a_scenarios_channel_file_is_found_in_its_folder_only(world: Path) -> None:
    (world / "lab.toml").write_text('[delay]\nmodel = "trace"\nfile = "lab.csv"\ncolumn = 1\n')
    (world.parent / "other.toml").write_text("name = 'other'\n")
    scn_path = world / "s.toml"
    for channel, says in (
        (str(world.parent / "other.toml"), "s.toml: channel must be relative to its folder"),
        ("../other.toml", "s.toml: channel must not climb out of its folder"),
    ):
        scn_path.write_text(f'name = "s"\nchannel = "{channel}"\n')
        with pytest.raises(ValueError, match=f"^{says} \\(--allow-trace-path permits it\\)$"):
            load_scenario(scn_path)
        assert load_scenario(scn_path, channel_anywhere=True).channel.endswith("other.toml")
    (world / "out.toml").symlink_to(world.parent / "other.toml")
    scn_path.write_text('name = "s"\nchannel = "out.toml"\n')
    with pytest.raises(ValueError, match="^s.toml: channel leads out of its folder"):
        load_scenario(scn_path)
    scn_path.write_text('name = "s"\nchannel = "lab.toml"\n')
    scn = load_scenario(scn_path)
    assert Path(scn.channel) == world / "lab.toml"
    assert load_profile(scn.channel).to_dict()["delay"]["values_ms"] == [30.0, 45.5]


def test_sim_teleop_refuses_a_trace_elsewhere_in_one_line_unless_allowed(world: Path) -> None:
    """The scenario's profile reads `../secret.env`: one line naming the profile and the key,
    exit 2; with --allow-trace-path the file is read (and its bad line named, not shown)."""
    (world / "p.toml").write_text('[delay]\nmodel = "trace"\nfile = "../secret.env"\n')
    scn = world / "s.toml"
    scn.write_text('name = "s"\nchannel = "p.toml"\n')
    argv = [sys.executable, "-m", "quadteleop", "sim", "teleop", "--scenario", str(scn),
            "--duration", "0.1", "--json"]  # fmt: skip
    env = {**os.environ, "QUADTELEOP_JIT": "0"}
    for extra, says in (
        ([], "p.toml: delay.file must not climb out of the profile's folder"),
        (["--allow-trace-path"], "p.toml: delay.file: secret.env:2: delay must be <= 10000"),
    ):
        out = subprocess.run([*argv, *extra], capture_output=True, text=True, timeout=120, env=env)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and says in lines[0], out.stderr
        assert "wJalr" not in out.stderr and "12345678" not in out.stderr
    (world / "p.toml").write_text('[delay]\nmodel = "trace"\nfile = "../near.csv"\n')
    (world.parent / "near.csv").write_text("20\n")
    out = subprocess.run(
        [*argv, "--allow-trace-path"], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr


def test_a_json_scenarios_channel_file_is_found_in_its_folder_only(world: Path) -> None:
    """A JSON scenario follows the TOML one's rule (it named /etc/shadow, and the profile's
    parse errors told its key names): only the processes that never open its channel (given
    --channel, or needing none) take it from anywhere, as `run` hands them its scenario."""
    import json

    from world.scenario import scenario_from_dict, scenario_to_dict

    doc = scenario_to_dict(scenario_from_dict({"name": "s"}))
    for channel, says in (
        (str(world.parent / "secret.env"), "s.json: channel must be relative to its folder"),
        ("../secret.env", "s.json: channel must not climb out of its folder"),
    ):
        (world / "s.json").write_text(json.dumps({**doc, "channel": channel}))
        with pytest.raises(ValueError, match=f"^{says} \\(--allow-trace-path permits it\\)$"):
            load_scenario(world / "s.json")
        assert load_scenario(world / "s.json", channel_anywhere=True).channel.endswith("secret.env")
    env = {**os.environ, "QUADTELEOP_JIT": "0"}
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sim", "teleop", "--scenario",
         str(world / "s.json"), "--duration", "0.1", "--json"],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert out.returncode == 2 and "must not climb out" in out.stderr, out.stderr
    assert "AWS_SECRET" not in out.stderr and "wJalr" not in out.stderr
