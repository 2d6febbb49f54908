"""Named channel profiles and their TOML files (`link/profiles/`).

A profile describes one direction of the channel (both draw it, with different seeds); its
models are `link.impairment`'s records, read by the one decoder. A trace's `file` is read only
from a profile given on the command line or in a scenario, from that file's own folder.
Format: README.md, "Channel profile format (TOML)".
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path, PurePath
from types import MappingProxyType
from typing import Annotated, Any, Literal, TypeVar

from core.records import (
    AnyText,
    FieldError,
    MaxLen,
    RecordError,
    check_fields,
    decode,
    encode,
    show,
)
from link.impairment import (
    DELAY_MODELS,
    LINK_DIRECTIONS,
    LOSS_MODELS,
    MAX_BURST_SAMPLES,
    MAX_DELAY_MS,
    MAX_OUTAGE_S,
    MAX_OUTAGES,
    MAX_TRACE_VALUES,
    OUTAGE_DIRECTIONS,
    BernoulliLoss,
    ConstantDelay,
    DelaySpec,
    GilbertElliottBursts,
    GilbertElliottLoss,
    Impairment,
    LossSpec,
    NoLoss,
    Outage,
    OutageSchedule,
    Probability,
    TraceDelay,
    TraceLoss,
    TruncatedNormalDelay,
    UniformDelay,
    model_table,
    read_loss_pattern,
    read_text_file,
    read_trace_ms,
)

__all__ = [  # (what the other packages import from here, the models' names among them)
    "DELAY_MODELS",
    "LOSS_MODELS",
    "MAX_BURST_SAMPLES",
    "MAX_DELAY_MS",
    "MAX_OUTAGE_S",
    "MAX_OUTAGES",
    "MAX_TRACE_VALUES",
    "OUTAGE_DIRECTIONS",
    "BernoulliLoss",
    "ChannelProfile",
    "ConstantDelay",
    "DelaySpec",
    "GilbertElliottLoss",
    "LossSpec",
    "NoLoss",
    "Outage",
    "TraceDelay",
    "TraceLoss",
    "TruncatedNormalDelay",
    "UniformDelay",
    "load_profile",
    "load_profile_file",
    "profile_from_dict",
    "profile_from_toml",
    "profile_names",
]

_T = TypeVar("_T")
PROFILE_DIR = Path(__file__).with_name("profiles")  # the shipped <name>.toml files

MAX_NAME_CHARS = 120  # longest profile name
MAX_COLUMN = 1000  # highest column of a trace file a profile may read
MAX_DESCRIPTION_CHARS = 4000  # longest description
FILES_REFUSED = "trace files may only be given on the command line or in a scenario file"


def is_profile_name(name: str) -> bool:
    """Whether `name` may name a profile: 1 to MAX_NAME_CHARS printable characters."""
    return 0 < len(name) <= MAX_NAME_CHARS and name.isprintable()


@dataclass(frozen=True, slots=True)
class ChannelProfile:
    """An impaired channel: delay, loss, duplication, ordering (each direction drawn alike,
    with its own seed), and outages (per direction). Its fields are the file's keys; the
    models are `link.impairment`'s records (DELAY_MODELS, LOSS_MODELS)."""

    name: Annotated[str, MaxLen(MAX_NAME_CHARS)]  # profile name, e.g. "paper-35ms"
    delay: DelaySpec = ConstantDelay()  # one-way delay model
    loss: LossSpec = NoLoss()  # loss model
    duplicate_probability: Probability = 0.0  # chance that a delivered sample arrives twice
    in_order: bool = False  # True: FIFO pipe, no overtaking; False: UDP-like reordering
    description: Annotated[str, MaxLen(MAX_DESCRIPTION_CHARS), AnyText()] = ""  # free text
    # link outages, in the file's order
    outages: Annotated[tuple[Outage, ...], MaxLen(MAX_OUTAGES)] = ()

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.name:
            raise FieldError("name", "must not be empty")
        if not all(c.isprintable() or c in "\n\t" for c in self.description):
            raise FieldError("description", "must be printable text (no control codes)")
        if not isinstance(self.outages, tuple) or not all(
            isinstance(o, Outage) for o in self.outages
        ):
            raise TypeError("outages must be a tuple of Outage")
        if len(self.outages) > MAX_OUTAGES:
            raise FieldError("outages", f"must hold at most {MAX_OUTAGES} outages")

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
            self.delay,
            self.loss,
            seed,
            duplicate_probability=self.duplicate_probability,
            in_order=self.in_order,
            outages=schedule if schedule else None,
            origin_s=origin_s,
        )

    def to_dict(self) -> dict[str, Any]:
        """Nested dict in the TOML layout; `profile_from_dict` inverts it.

        "outages" (a list of tables) is present only when there are outages, so that a
        profile without any keeps the layout it had before they existed."""
        data = {
            "name": self.name,
            "description": self.description,
            "duplicate_probability": self.duplicate_probability,
            "in_order": self.in_order,
            "delay": model_table(self.delay),
            "loss": model_table(self.loss),
        }
        if self.outages:
            data["outages"] = [encode(o) for o in self.outages]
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


# Where a profile's trace files may be: none (a profile from the network), in the profile's
# folder (a file's), or anywhere (the command line's --allow-trace-path).
_Files = Literal["refused", "beside", "anywhere"]
TRACE_PATH_HINT = "--allow-trace-path permits it"


class _Trace:
    """A trace table's `file` and `column`, read at the edge (before the records are made);
    every failure one line naming the key."""

    def __init__(self, source: str, prefix: str, base_dir: Path, files: _Files) -> None:
        self.source, self.prefix, self.base_dir, self.files = source, prefix, base_dir, files

    def fail(self, key: str, what: str) -> RecordError:
        return RecordError(f"{self.source}: {self.prefix}{key} {what}")

    def path(self, name: object) -> Path:
        """`file`, relative to the profile's folder and inside it: no absolute path, no '..',
        no symlink leading out of it (a profile from someone else must not read another file
        of the machine), unless the command line allows it anywhere."""
        if not isinstance(name, str):
            raise self.fail("file", f"must be a string (got {show(name)})")
        path = self.base_dir / name
        if self.files == "anywhere":
            return path
        given = PurePath(name)
        if given.is_absolute():
            raise self.fail("file", f"must be relative to the profile's folder ({TRACE_PATH_HINT})")
        if ".." in given.parts:
            raise self.fail(
                "file", f"must not climb out of the profile's folder ({TRACE_PATH_HINT})"
            )
        try:
            inside = path.resolve().is_relative_to(self.base_dir.resolve())
        except (OSError, RuntimeError):  # a symlink loop
            inside = False
        if not inside:
            raise self.fail(
                "file", f"leads out of the profile's folder by a symlink ({TRACE_PATH_HINT})"
            )
        return path

    def read(self, table: Mapping[str, Any], inline: str, read: Callable[[Path, int], _T]) -> _T:
        """The trace of a table that gives `file` (and `column`) instead of `inline`."""
        if self.files == "refused":
            raise self.fail("file:", FILES_REFUSED)
        if inline in table:
            raise self.fail(inline, "or file is required for model 'trace' (exactly one of them)")
        for key in table:
            if key not in ("model", "file", "column"):
                raise self.fail(
                    key, "is not a known key here (expected one of: model, file, column)"
                )
        path = self.path(table["file"])
        column = table.get("column", 0)
        if isinstance(column, bool) or not isinstance(column, int) or not 0 <= column <= MAX_COLUMN:
            raise self.fail(
                "column", f"must be an integer in [0, {MAX_COLUMN}] (got {show(column)})"
            )
        if not path.is_file():
            raise self.fail("file", f"names no readable file ({path})")
        try:
            return read(path, column)
        except ValueError as exc:
            raise self.fail("file:", str(exc)) from None


def _model_table(
    data: Mapping[str, Any], key: str, source: str, base_dir: Path, files: _Files
) -> Any:
    """The [delay] or [loss] table as `decode` takes it: a trace's file read, the
    Gilbert-Elliott table's burst form made into its four probabilities."""
    table = data[key]
    if not isinstance(table, Mapping):
        return table  # (decode says it must be a table)
    trace = _Trace(source, f"{key}.", base_dir, files)
    model = table.get("model")
    if model == "trace":
        inline = "values_ms" if key == "delay" else "pattern"
        if "file" in table:
            if key == "delay":
                values = trace.read(table, inline, lambda p, c: read_trace_ms(p, c, MAX_DELAY_MS))
                return TraceDelay(values)
            return TraceLoss.of(trace.read(table, inline, read_loss_pattern))
        if inline not in table:
            raise trace.fail(inline, "or file is required for model 'trace' (exactly one of them)")
    if key == "loss" and model == "gilbert-elliott":
        if "rate" in table or "mean_burst_length" in table:
            rest = {k: v for k, v in table.items() if k != "model"}
            return decode(GilbertElliottBursts, rest, source, "loss.").loss()
    return table


def profile_from_dict(
    data: Mapping[str, Any],
    source: str = "<dict>",
    base_dir: str | PathLike[str] = ".",
    default_name: str | None = None,
    *,
    allow_files: bool = False,
    trace_anywhere: bool = False,
) -> ChannelProfile:
    """Decode a TOML-layout dict (see the module docstring) into a `ChannelProfile`.

    `source` prefixes every error message; `default_name` is used when the dict has no `name`
    (a file's stem). A trace's `file` is refused unless `allow_files` (only for a profile
    read from a local file, never one received over the network); it is looked up relative to
    `base_dir` and must lie inside it (`_Trace.path`) unless `trace_anywhere` (the command
    line's --allow-trace-path).
    """
    files: _Files = ("anywhere" if trace_anywhere else "beside") if allow_files else "refused"
    if not isinstance(data, Mapping):
        raise RecordError(f"{source}: profile must be a table")
    table = dict(data)
    if "name" not in table and default_name is not None:
        table["name"] = default_name
    for key in ("delay", "loss"):
        if key in table:
            table[key] = _model_table(table, key, source, Path(base_dir), files)
    return decode(ChannelProfile, table, source)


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
            delay=TruncatedNormalDelay(mean_ms=35.0, std_ms=6.1, min_ms=20.0, max_ms=50.0),
            loss=BernoulliLoss(rate=0.5962),
            description="Ha et al. 2014, Sec. 5.3: delay 20-50 ms (mean 35, std 6.1), loss 59.62 %",
        ),
        "paper-500ms": ChannelProfile(
            name="paper-500ms",
            delay=TruncatedNormalDelay(mean_ms=500.1, std_ms=40.8, min_ms=400.0, max_ms=600.0),
            loss=BernoulliLoss(rate=0.8124),
            description=(
                "Ha et al. 2014, Sec. 5.3: delay 400-600 ms (mean 500.1, std 40.8), loss 81.24 %"
            ),
        ),
        "bursty-35ms": ChannelProfile(
            name="bursty-35ms",
            delay=TruncatedNormalDelay(mean_ms=35.0, std_ms=6.1, min_ms=20.0, max_ms=50.0),
            loss=GilbertElliottLoss.from_rate_and_burst(0.4, 100.0),
            description=(
                "paper-35ms's delay; Gilbert-Elliott loss 40 % in bursts of 100 samples (200 ms) "
                "on average"
            ),
        ),
        "outage-demo": ChannelProfile(
            name="outage-demo",
            delay=TruncatedNormalDelay(mean_ms=35.0, std_ms=6.1, min_ms=20.0, max_ms=50.0),
            description=(
                "paper-35ms's delay, no loss; both directions down from 5 s to 13 s: the slave "
                "hovers from 6.5 s, descends from 11 s, resumes at 13 s"
            ),
            outages=(Outage(start_s=5.0, duration_s=8.0, direction="both"),),
        ),
    }
)
"""The named profiles, in code; the shipped TOML files must load equal to these."""
