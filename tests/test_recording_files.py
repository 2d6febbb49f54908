"""The recordings directory: fresh names, never an overwrite, no path or symlink escapes."""

import os
import re
import stat
import time
from pathlib import Path

import pytest

from sessions import operator_csv as rec_mod
from sessions.operator_csv import (
    RECORDING_NAME,
    list_recordings,
    read_recording_file,
    resolve_recording,
    write_new_recording,
)

META = {"operator_hz": 250.0, "seed": 3}
ROWS = [(0.0, (0.0, 0.0, 0.0)), (0.004, (0.001, -0.002, 0.0003))]
GENERATED = re.compile(r"session-\d{8}-\d{6}(-\d+)?\.csv")


def test_the_name_pattern():
    assert RECORDING_NAME.fullmatch("session-20240101-120000.csv")
    assert RECORDING_NAME.fullmatch("op_1.v2.csv")
    for bad in ("../x.csv", "a/b.csv", ".hidden.csv", "x.txt", "x.csv\x00", "x\x00.csv", "-x.csv"):
        assert not RECORDING_NAME.fullmatch(bad), bad


def test_write_creates_a_private_directory_and_a_private_file(tmp_path):
    d = tmp_path / "new" / "recordings"
    path = write_new_recording(d, META, ROWS)
    assert path.parent == d and GENERATED.fullmatch(path.name)
    assert stat.S_IMODE(d.stat().st_mode) & 0o077 == 0
    assert stat.S_IMODE(path.stat().st_mode) & 0o177 == 0  # at most 0o600
    meta, rows = read_recording_file(path)
    assert meta["seed"] == 3 and meta["operator_hz"] == 250.0 and rows == tuple(ROWS)


def test_two_writes_in_the_same_second_give_two_files(tmp_path, monkeypatch):
    frozen = time.localtime()
    monkeypatch.setattr(rec_mod.time, "localtime", lambda *a: frozen)
    a = write_new_recording(tmp_path, META, ROWS)
    b = write_new_recording(tmp_path, {**META, "seed": 4}, ROWS)
    c = write_new_recording(tmp_path, {**META, "seed": 5}, ROWS)
    assert len({a, b, c}) == 3
    assert b.name == a.name.removesuffix(".csv") + "-1.csv"
    assert c.name == a.name.removesuffix(".csv") + "-2.csv"
    assert [read_recording_file(p)[0]["seed"] for p in (a, b, c)] == [3, 4, 5]


def test_a_file_at_the_target_name_is_never_overwritten(tmp_path, monkeypatch):
    frozen = time.localtime()
    monkeypatch.setattr(rec_mod.time, "localtime", lambda *a: frozen)
    name = time.strftime("session-%Y%m%d-%H%M%S", frozen) + ".csv"
    (tmp_path / name).write_text("precious")
    path = write_new_recording(tmp_path, META, ROWS)
    assert path.name != name
    assert (tmp_path / name).read_text() == "precious"


def test_a_symlink_at_the_target_name_is_not_followed(tmp_path, monkeypatch):
    frozen = time.localtime()
    monkeypatch.setattr(rec_mod.time, "localtime", lambda *a: frozen)
    name = time.strftime("session-%Y%m%d-%H%M%S", frozen) + ".csv"
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    d = tmp_path / "rec"
    d.mkdir()
    (d / name).symlink_to(victim)
    (d / name.replace(".csv", "-1.csv")).symlink_to(tmp_path / "dangling")
    path = write_new_recording(d, META, ROWS)
    assert path.name == name.replace(".csv", "-2.csv")
    assert victim.read_text() == "precious" and not (tmp_path / "dangling").exists()


def test_list_is_newest_first_regular_files_only_and_limited(tmp_path):
    assert list_recordings(tmp_path / "missing") == []
    names = ["a.csv", "b.csv", "c.csv"]
    for i, n in enumerate(names):
        (tmp_path / n).write_text("x")
        os.utime(tmp_path / n, (1000.0 + i, 1000.0 + i))
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / ".hidden.csv").write_text("x")
    (tmp_path / "dir.csv").mkdir()
    (tmp_path / "link.csv").symlink_to(tmp_path / "a.csv")
    assert list_recordings(tmp_path) == ["c.csv", "b.csv", "a.csv"]
    assert list_recordings(tmp_path, limit=2) == ["c.csv", "b.csv"]
    assert list_recordings(tmp_path, limit=0) == []


def test_resolve_gives_the_path_inside_the_directory(tmp_path):
    path = write_new_recording(tmp_path, META, ROWS)
    assert resolve_recording(tmp_path, path.name) == tmp_path / path.name


@pytest.mark.parametrize(
    "name",
    [
        "../x.csv",
        "sub/x.csv",
        "/etc/passwd",
        "x.csv\x00",
        "x\x00.csv",
        "a..csv",
        "",
        ".x.csv",
        "x" * 200 + ".csv",
        "x.txt",
    ],
)
def test_resolve_refuses_names_that_are_not_plain_recording_names(tmp_path, name):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "x.csv").write_text("x")
    (tmp_path.parent / "x.csv").write_text("x")
    with pytest.raises(ValueError) as info:
        resolve_recording(tmp_path, name)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", [None, 3, ["a.csv"], b"a.csv"])
def test_resolve_refuses_non_strings(tmp_path, name):
    with pytest.raises(ValueError, match="must be a string"):
        resolve_recording(tmp_path, name)


def test_resolve_refuses_missing_files_symlinks_and_directories(tmp_path):
    outside = tmp_path / "outside.csv"
    outside.write_text("secret")
    d = tmp_path / "rec"
    d.mkdir()
    (d / "link.csv").symlink_to(outside)
    (d / "dir.csv").mkdir()
    with pytest.raises(ValueError, match="no such recording"):
        resolve_recording(d, "missing.csv")
    with pytest.raises(ValueError, match="symbolic link"):
        resolve_recording(d, "link.csv")
    with pytest.raises(ValueError, match="not a regular file"):
        resolve_recording(d, "dir.csv")


def test_a_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    def broken(fd, data):
        os.write(fd, data[:10])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec_mod, "_write_all", broken)
    with pytest.raises(OSError):
        write_new_recording(tmp_path, META, ROWS)
    assert list(Path(tmp_path).iterdir()) == []


def test_a_directory_others_may_write_to_is_refused(tmp_path: Path) -> None:
    """Another user could plant recordings in the list, or take the ones written there."""
    import os

    from sessions.operator_csv import list_recordings, resolve_recording, write_new_recording

    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "session-20991231-235959.csv").write_text("planted")
    os.chmod(shared, 0o777)
    with pytest.raises(OSError, match="writable by others"):
        write_new_recording(shared, {"operator_hz": 250.0}, [(0.0, (0.0, 0.0, 0.0))])
    with pytest.raises(OSError, match="writable by others"):
        list_recordings(shared)
    with pytest.raises(ValueError, match="writable by others"):
        resolve_recording(shared, "session-20991231-235959.csv")
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    (tmp_path / "elsewhere").mkdir(mode=0o700)
    with pytest.raises(OSError, match="symbolic link"):
        write_new_recording(link, {"operator_hz": 250.0}, [(0.0, (0.0, 0.0, 0.0))])
    assert list(Path(tmp_path / "elsewhere").iterdir()) == []
