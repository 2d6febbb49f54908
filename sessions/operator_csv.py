"""Operator recordings: the hand targets of a run, replayable bit for bit.

Reads the CSV file (any defect is one line naming the file and the line or meta key), writes
it, replays it (`ReplayOperator`), and keeps the recordings directory: the only place the
real-time master writes recordings, under new names, and replays them from, by name
(`resolve_recording`). Format: README.md, "Operator recording format".
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from channel.wire import JSON, JSONObject
from core.records import Range, Unit, decode
from core.vec import Vec3
from link.impairment import read_text_file
from master.operator import OperatorView

MAGIC = "# quadteleop operator recording"
COLUMNS = "t_s,hand_north_m,hand_east_m,hand_down_m"
FORMAT = 1
MAX_HAND_M = 1.0  # a hand target farther than this from the workspace centre is a bad file
MAX_RECORDING_BYTES = 128 * 2**20  # largest file read: 1 h at 250 Hz is about 70 MB
MAX_RECORDING_ROWS = 1_000_000  # most rows read: 66 min at 250 Hz
MIN_OPERATOR_HZ = 1.0  # slowest operator rate in the meta line, Hz
MAX_OPERATOR_HZ = 100_000.0  # fastest, Hz (the scenario's bound on any rate)
MAX_SEED = 2**63 - 1  # largest |seed| in the meta line

RECORDING_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,120}\.csv")
"""A recording's file name in the recordings directory (matched in full): no path separator,
no leading dot, nothing but letters, digits, '_', '.', '-'; ends in '.csv'."""
MAX_NAME_ATTEMPTS = 1000  # session-...-1 ... -999: then the directory is refused


def format_recording(meta: Mapping[str, JSON], samples: Sequence[tuple[float, Vec3]]) -> str:
    """The file's text."""
    full = {"format": FORMAT, **meta}
    lines = [MAGIC, "# meta: " + json.dumps(full, separators=(",", ":")), COLUMNS]
    lines += [f"{t!r},{h[0]!r},{h[1]!r},{h[2]!r}" for t, h in samples]
    return "\n".join(lines) + "\n"


def write_recording_file(
    path: Path, meta: Mapping[str, JSON], samples: Sequence[tuple[float, Vec3]]
) -> None:
    """Write (or overwrite) the recording at `path`, creating its directory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_recording(meta, samples))


def write_new_recording(
    directory: Path,
    meta: Mapping[str, JSON],
    samples: Iterable[tuple[float, Vec3]],
    started_s: float | None = None,
) -> Path:
    """Write a recording under a new name in `directory`; returns its path.

    The directory is created (mode 0o700) if it does not exist. The name is
    `session-YYYYmmdd-HHMMSS.csv`, the local time of the recording's start `started_s`
    (time.time(); default now), as a session's MCAP file is named, with `-1`, `-2`, ... added
    before `.csv` when taken. The file is created with O_CREAT | O_EXCL (and O_NOFOLLOW), mode
    0o600: an existing file, or a symlink, at the name is never written through, the next name
    is tried instead.
    A write that fails removes the partial file. Raises OSError.
    """
    directory = Path(directory)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private_directory(directory)
    text = format_recording(meta, list(samples)).encode("utf-8")
    stem = time.strftime("session-%Y%m%d-%H%M%S", time.localtime(started_s))
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    flags |= getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    for n in range(MAX_NAME_ATTEMPTS):
        path = directory / (f"{stem}.csv" if n == 0 else f"{stem}-{n}.csv")
        try:
            fd = os.open(path, flags, 0o600)
        except FileExistsError:
            continue
        try:
            try:
                _write_all(fd, text)
            finally:
                os.close(fd)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        return path
    raise FileExistsError(
        f"{directory}: {MAX_NAME_ATTEMPTS} recordings named {stem}*.csv already exist"
    )


def check_private_directory(directory: Path) -> None:
    """OSError (one line) unless `directory` is a real directory (not a symbolic link) that
    this user owns and nobody else may write to.

    Otherwise another user could plant recordings in the list or take the files written
    there (say `recordings/` in a world-writable working directory such as /tmp)."""
    st = os.lstat(directory)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise OSError(f"{directory}: not a directory (a symbolic link is refused)")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise OSError(f"{directory}: owned by another user (uid {st.st_uid}), refused")
    if st.st_mode & 0o022:
        raise OSError(
            f"{directory}: writable by others (mode {stat.S_IMODE(st.st_mode):o}), refused: "
            f"chmod go-w {directory}"
        )


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def list_recordings(directory: Path, limit: int = 50) -> list[str]:
    """Names (not paths) of the recordings in `directory`, newest first (by modification
    time), at most `limit`: regular files (not symlinks) whose name matches RECORDING_NAME.
    [] if the directory does not exist; OSError if it cannot be read."""
    found: list[tuple[int, str]] = []
    try:
        check_private_directory(directory)
        with os.scandir(directory) as entries:
            for entry in entries:
                if not RECORDING_NAME.fullmatch(entry.name):
                    continue
                try:
                    st = entry.stat(follow_symlinks=False)
                except FileNotFoundError:  # removed while listing
                    continue
                if stat.S_ISREG(st.st_mode):
                    found.append((st.st_mtime_ns, entry.name))
    except (FileNotFoundError, NotADirectoryError):
        return []
    found.sort(reverse=True)
    return [name for _, name in found[: max(0, limit)]]


def resolve_recording(directory: Path, name: str) -> Path:
    """The path of the recording `name` in `directory`; ValueError (one line) unless `name`
    is a string matching RECORDING_NAME in full (so no '/', no '..', no NUL), names an existing
    regular file that is not a symlink, and resolves inside `directory`."""
    if not isinstance(name, str):
        raise ValueError(f"recording name must be a string, got {type(name).__name__}")
    shown = repr(name[:130]) + ("..." if len(name) > 130 else "")
    if not RECORDING_NAME.fullmatch(name) or ".." in name:
        raise ValueError(
            f"recording {shown}: not a recording name (letters, digits, '_', '.', '-', "
            "ending in .csv; no path)"
        )
    directory = Path(directory)
    try:
        check_private_directory(directory)
    except FileNotFoundError:
        raise ValueError(f"recording {shown}: no such recording in {directory}") from None
    except OSError as exc:
        raise ValueError(f"recording {shown}: {exc}") from None
    path = directory / name
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise ValueError(f"recording {shown}: no such recording in {directory}") from None
    except OSError as exc:
        raise ValueError(f"recording {shown}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISLNK(st.st_mode):
        raise ValueError(f"recording {shown}: is a symbolic link, refused")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"recording {shown}: not a regular file")
    if path.resolve().parent != directory.resolve():
        raise ValueError(f"recording {shown}: resolves outside {directory}")
    return path


@dataclass(frozen=True, slots=True)
class MetaFields:
    """The meta line's keys this module reads (the composer checks the scenario and channel
    it also holds)."""

    operator_hz: Annotated[float, Range(ge=MIN_OPERATOR_HZ, le=MAX_OPERATOR_HZ), Unit("Hz")]
    format: Annotated[int, Range(ge=FORMAT, le=FORMAT)] = FORMAT
    seed: Annotated[int, Range(ge=-MAX_SEED, le=MAX_SEED)] = 0


def _check_meta(name: str, meta: JSONObject) -> None:
    """Types and ranges of the meta keys this module knows, by the one decoder."""
    known = {k: v for k, v in meta.items() if k in ("format", "operator_hz", "seed")}
    decode(MetaFields, known, name, "meta.")


def read_recording_file(path: Path) -> tuple[JSONObject, tuple[tuple[float, Vec3], ...]]:
    """(meta, samples); any defect is a ValueError naming the file and the line.

    The meta's keys beyond format, operator_hz and seed are not checked here (parsed JSON:
    whoever reads them checks them)."""
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    lines = read_text_file(path, "recording", MAX_RECORDING_BYTES).splitlines()
    if not lines or lines[0].strip() != MAGIC:
        raise ValueError(
            f"{name}: not a quadteleop operator recording (first line must be {MAGIC!r})"
        )
    meta: object = {}
    row0 = 1
    for row0 in range(1, len(lines)):
        line = lines[row0]
        if line.startswith("# meta:"):
            try:
                meta = json.loads(line[len("# meta:") :])
            except RecursionError:
                raise ValueError(f"{name}:{row0 + 1}: meta is nested too deeply") from None
            except ValueError as exc:  # JSONDecodeError, or an integer of too many digits
                raise ValueError(
                    f"{name}:{row0 + 1}: meta is not valid JSON: {str(exc)[:200]}"
                ) from None
        elif not line.startswith("#"):
            break
    if not isinstance(meta, dict):
        raise ValueError(f"{name}: meta must be a JSON object")
    _check_meta(name, meta)
    if row0 >= len(lines) or lines[row0].strip() != COLUMNS:
        raise ValueError(f"{name}:{row0 + 1}: expected the header {COLUMNS!r}")
    samples: list[tuple[float, Vec3]] = []
    last_t = -math.inf
    for n, line in enumerate(lines[row0 + 1 :], start=row0 + 2):
        if not line.strip():
            continue
        try:
            t, hx, hy, hz = (float(p) for p in line.split(","))
        except ValueError:
            shown = repr(line[:80]) + ("..." if len(line) > 80 else "")
            raise ValueError(f"{name}:{n}: expected 4 numbers, got {shown}") from None
        problem = sample_problem(t, (hx, hy, hz), last_t, len(samples))
        if problem is not None:
            raise ValueError(f"{name}:{n}: {problem}")
        samples.append((t, (hx, hy, hz)))
        last_t = t
    if not samples:
        raise ValueError(f"{name}: no samples")
    return meta, tuple(samples)


def sample_problem(t: float, target: Vec3, last_t: float, count: int) -> str | None:
    """What is wrong with a recording's next sample (t, target), after `count` samples the
    last of which was at `last_t`; None when nothing is (the rows of every recording)."""
    if not (math.isfinite(t) and all(math.isfinite(c) for c in target)):
        return "values must be finite"
    if t < 0.0:
        return "times must be >= 0 s"
    if t <= last_t:
        return "times must increase"
    if count >= MAX_RECORDING_ROWS:
        return f"more than {MAX_RECORDING_ROWS} rows"
    if max(abs(c) for c in target) > MAX_HAND_M:
        return f"hand target beyond {MAX_HAND_M} m of the centre"
    return None


class ReplayOperator:
    """Plays recorded hand targets back, each held until the next row's time."""

    open_loop = True  # its target depends on the time only

    def __init__(self, samples: tuple[tuple[float, Vec3], ...]) -> None:
        self.samples = samples
        self.index = -1

    def hand_target(self, view: OperatorView) -> Vec3:
        s = self.samples
        while self.index + 1 < len(s) and s[self.index + 1][0] <= view.t_s + 1e-12:
            self.index += 1
        return s[self.index][1] if self.index >= 0 else (0.0, 0.0, 0.0)

    @property
    def done(self) -> bool:
        return self.index + 1 >= len(self.samples)

    @property
    def duration_s(self) -> float:
        return self.samples[-1][0]


def describe(value: object) -> str:
    """What a bad meta value is, in a few words (never the whole value)."""
    if isinstance(value, str):
        return repr(value[:60]) + ("..." if len(value) > 60 else "")
    return type(value).__name__
