"""What a newcomer met on a fresh clone (issue 19): files written over silently, secrets one
`git add -A` from a commit, a replay that fell behind exiting 0, the Omega.3 without its SDK,
`None` and `nan` for what was not measured, a certificate's hosts listed twice."""

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]
QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _qt(*argv: object, timeout: float = 300, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*QT, *map(str, argv)], capture_output=True, text=True, timeout=timeout, env=ENV, cwd=cwd
    )


def test_every_folder_and_file_the_readme_creates_is_ignored_by_git() -> None:
    """The README's commands write credentials, a CA and its key, recordings and outputs into
    folders of the checkout: none of them may be one `git add -A` from a commit."""
    readme = (ROOT / "README.md").read_text()
    made = set()
    for pattern in (
        r"quadteleop credentials ([\w./-]+)",
        r"quadteleop certs ([\w./-]+)",
        r"--(?:out|record|record-mcap|recordings) ([\w./-]+)",
        r"quadteleop record ([\w./-]+)",
    ):
        # (DIR, FILE, NAME.toml and friends are placeholders, not paths)
        made.update(m for m in re.findall(pattern, readme) if not m.split(".")[0].isupper())
    assert {"secrets/", "tls", "out/op.csv", "flight.mcap", "profiles/lab-wifi.toml"} <= made
    # Folders (and what goes in them) and session recordings; a profile written beside the
    # README (link.toml) is the user's to keep or commit. A folder is checked by a file in
    # it: git tells a folder only once it exists.
    made = {m for m in made if "/" in m or not Path(m).suffix or m.endswith(".mcap")}
    made = {m if Path(m).suffix else f"{m.rstrip('/')}/a.csv" for m in made}
    made |= {"recordings/session-20260101-000000.csv", "tls/ca-key.pem", "secrets/credentials"}
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        raise AssertionError("this test needs git and the checkout's .git")
    out = subprocess.run(
        ["git", "check-ignore", "--no-index", "--verbose", "--non-matching", *sorted(made)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    not_ignored = [line.split("\t")[1] for line in out.stdout.splitlines() if line.startswith("::")]
    assert not not_ignored, f"git would commit {not_ignored} (README: {sorted(made)})"


def test_certs_names_each_host_once_in_what_it_prints_and_writes(tmp_path: Path) -> None:
    from cryptography import x509

    out = _qt("certs", tmp_path / "tls", "--host", "127.0.0.1", "--host", "HOST-B",
              "--host", "[::1]", "--host", "host-b", timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    listed = re.search(r"certificates \((.*)\) to ", out.stdout)
    assert listed is not None, out.stdout
    hosts = listed.group(1).split(", ")
    assert hosts == ["127.0.0.1", "host-b", "::1", "localhost"]
    for role in ("master", "slave", "monitor"):
        cert = x509.load_pem_x509_certificate((tmp_path / "tls" / f"{role}.pem").read_bytes())
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        written = [str(n.value) for n in sans]
        assert written == hosts, (role, written)


JIT_OFF = {"QUADTELEOP_JIT": "0"}  # a few simulated seconds run faster than they compile


def _qt_env(*argv: object, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*QT, *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**ENV, **JIT_OFF},
        cwd=ROOT,
    )


def _refused(out: subprocess.CompletedProcess[str], option: str, path: Path) -> None:
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert lines == [f"quadteleop: error: {option}: {path} already exists (--force to overwrite)"]


def test_sim_teleop_and_replay_refuse_to_write_over_a_recording_or_figures(
    tmp_path: Path,
) -> None:
    """A newcomer's 15,937-line recording was replaced by 503 lines without a word: now the
    file is refused before the run, as import-trace refuses (and --force, its override)."""
    rec, figs = tmp_path / "op.csv", tmp_path / "figs"
    first = _qt_env("sim", "teleop", "--duration", "3", "--record", rec, "--out", figs)
    assert first.returncode == 0, first.stderr
    kept = rec.read_bytes()
    assert len(kept.splitlines()) == 2 + 1 + 750  # header, columns, 3 s at 250 Hz
    pngs = sorted(figs.glob("*.png"))
    assert len(pngs) == 3

    again = _qt_env("sim", "teleop", "--duration", "1", "--record", rec)
    _refused(again, "--record", rec)
    assert rec.read_bytes() == kept
    other = tmp_path / "op2.csv"
    for argv in (["sim", "teleop", "--duration", "1", "--record", other, "--out", figs],
                 ["replay", rec, "--out", figs]):  # fmt: skip
        _refused(_qt_env(*argv), "--out", figs / "teleop_paper-35ms_path3d.png")
    assert not other.exists(), "refused before the run: nothing written"

    stamps = {p: p.stat().st_mtime_ns for p in pngs}
    forced = _qt_env("sim", "teleop", "--duration", "1", "--record", rec, "--out", figs, "--force")
    assert forced.returncode == 0, forced.stderr
    assert len(rec.read_bytes().splitlines()) == 2 + 1 + 250
    assert sorted(figs.glob("*.png")) == pngs  # the same three files, written again
    assert all(p.stat().st_mtime_ns != stamps[p] for p in pngs)
    replayed = _qt_env("replay", rec, "--out", figs, "--force")
    assert replayed.returncode == 0, replayed.stderr


def test_a_flights_figures_are_refused_unless_forced(tmp_path: Path) -> None:
    argv = ["sim", "trajectory", "--duration", "1", "--settle", "0", "--out", tmp_path]
    assert _qt_env(*argv).returncode == 0
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 3
    _refused(_qt_env(*argv), "--out", tmp_path / "trajectory_path3d.png")
    assert _qt_env(*argv, "--no-adapt").returncode == 0  # other names: nothing in the way
    assert _qt_env(*argv, "--force").returncode == 0


def test_a_sweep_refuses_to_write_over_its_outputs(tmp_path: Path) -> None:
    """Its runs/ are its cache (the same command resumes a sweep); the files it writes at the
    end are refused, before any run, unless --force."""
    import socket

    with socket.socket() as s:  # a port nobody listens on: the scheduler fails at once
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "sw"
    argv = ["sweep", "--delays", "0", "--losses", "0", "--jobs", "1", "--out", out,
            "--scheduler", f"tcp://127.0.0.1:{port}"]  # fmt: skip
    out.mkdir()
    for name in ("summary.md", "sweep.png", "sweep.csv"):
        (out / name).write_text("an earlier sweep's\n")
        _refused(_qt_env(*argv, timeout=60), "--out", out / name)
        assert (out / name).read_text() == "an earlier sweep's\n"
        (out / name).unlink()
    assert not (out / "runs").exists(), "refused before anything was written"
    (out / "sweep.csv").write_text("an earlier sweep's\n")
    forced = _qt_env(*argv, "--force", timeout=120)
    assert forced.returncode == 2 and "--scheduler" in forced.stderr, forced.stderr


def _hovering_session(path: Path) -> Path:
    """Half a second of a hovering vehicle and a master at rest, recorded as the recorder
    writes sessions (tests/test_mcap.py's Session)."""
    from channel.control import MasterState, to_json
    from channel.wire import encode_json, encode_vehicle_state
    from core.modes import Feedback
    from tests.test_mcap import HOVER, Session

    s = Session()
    for k in range(30):
        t = 0.5 + k / 60
        s.put("slave/state", lambda q, ns: encode_vehicle_state(q, ns, HOVER), t, t + 1e-3)
        state = MasterState(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.3, Feedback.FRESH)  # fmt: skip
        s.put("master/state", lambda q, ns, st=state: encode_json(q, ns, to_json(st)), t, t)
    return s.save(path)


def test_report_refuses_to_write_over_its_figures(tmp_path: Path) -> None:
    session = _hovering_session(tmp_path / "flight.mcap")
    first = _qt_env("report", session)
    assert first.returncode == 0, first.stderr
    figs = sorted((tmp_path / "flight-report").glob("*.png"))
    assert len(figs) == 4, first.stdout
    stamps = [p.stat().st_mtime_ns for p in figs]
    first_checked = tmp_path / "flight-report" / "teleop_unknown_path3d.png"  # (no channel)
    _refused(_qt_env("report", session), "--out", first_checked)
    assert [p.stat().st_mtime_ns for p in figs] == stamps
    assert _qt_env("report", session, "--force").returncode == 0
    assert [p.stat().st_mtime_ns for p in figs] != stamps


def _without_the_sdk(tmp_path: Path, *argv: str) -> tuple[int, str, float]:
    """The command line's main, in a fresh interpreter that sees no Force Dimension SDK (a
    real one included): its exit status, its stderr and how long main took, s."""
    from tests.test_omega3 import HIDE_SDK

    script = HIDE_SDK + (
        "import time\n"
        "from quadteleop.cli import main\n"
        "t0 = time.monotonic()\n"
        f"rc = main({list(argv)!r})\n"
        "print(time.monotonic() - t0)\n"
        "sys.exit(rc)\n"
    )
    env = {k: v for k, v in ENV.items() if not k.startswith("__fdsdkpy") and k != "FDSDK"}
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120, env={**env, "HOME": str(tmp_path)}, cwd=ROOT)  # fmt: skip
    took = float(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else math.inf
    return r.returncode, r.stderr, took


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_omega3_without_its_sdk_is_one_line_exit_2_before_any_network(tmp_path: Path) -> None:
    """`run --device omega3` exited 1 (a child failed) where the README says 2, and `master
    --device omega3` waited 10.7 s for a hub and then named zenoh: the device is opened
    first, so the SDK is named at once."""
    port = _free_port()  # nobody listens: a client would wait connect_wait_s (10 s) for it
    master = ["master", "--scenario", "paper-task", "--device", "omega3",
              "--connect", f"tcp/127.0.0.1:{port}"]  # fmt: skip
    run = ["run", "--device", "omega3", "--zenoh-port", str(port), "--port", str(_free_port())]
    for argv in (master, run):
        rc, err, took = _without_the_sdk(tmp_path, *argv)
        lines = err.strip().splitlines()
        assert rc == 2, err
        assert len(lines) == 1 and "Traceback" not in err, err
        assert "omega3: Force Dimension SDK (libdrd) not found" in lines[0], lines[0]
        assert "zenoh" not in lines[0]
        assert took < 5.0, f"{argv[0]}: {took:.1f} s (waited for a hub?)"


def _metrics(done: bool, reached: int, ticks: int, skipped: int) -> dict[str, object]:
    timing = {"ticks": ticks, "skipped": skipped, "p50_us": 30.0, "late": 0}
    return {"task_completed": done, "task_time_s": 37.5 if done else None,
            "goals_reached": reached, "master_timing": timing}  # fmt: skip


def test_a_replay_whose_master_fell_behind_or_missed_the_task_does_not_stand() -> None:
    """The newcomer's run: 25,794 of about 129k ticks skipped, 3 of 5 goals, exit 0 without a
    word. The verdict says both, and the status is REPLAY_FAILED for either."""
    from quadteleop.replay_verdict import MAX_SKIPPED_SHARE, REPLAY_FAILED, replay_verdict

    theirs = replay_verdict(_metrics(False, 3, 129_000 - 25_794, 25_794), 5)
    assert theirs.status == REPLAY_FAILED == 3
    assert theirs.line == (
        "replay: 3 of 5 goals reached, task not completed; the master skipped 25794 of 129000 "
        "ticks (20.00 %, more than 5 %: it fell behind) (exit status 3)"
    )
    fine = replay_verdict(_metrics(True, 5, 76_000, 120), 5)
    assert fine.status == 0
    assert fine.line == (
        "replay: 5 of 5 goals reached, task completed in 37.5 s; the master skipped 120 of "
        "76120 ticks (0.16 %)"
    )
    at_bound = round(MAX_SKIPPED_SHARE * 100_000)
    assert replay_verdict(_metrics(True, 5, 100_000 - at_bound, at_bound), 5).status == 0
    over = replay_verdict(_metrics(True, 5, 100_000 - at_bound - 1, at_bound + 1), 5)
    assert over.status == 3 and "fell behind" in over.line and "task completed" in over.line
    unknown = replay_verdict({**_metrics(True, 5, 1, 0), "master_timing": None}, 5)
    assert unknown.status == 3 and "not known" in unknown.line


def test_a_real_time_replay_that_misses_the_task_says_so_and_exits_3(tmp_path: Path) -> None:
    rec = tmp_path / "op.csv"
    made = _qt_env("sim", "teleop", "--duration", "3", "--record", rec)  # too short for a goal
    assert made.returncode == 0, made.stderr
    rt = _qt("run", "--headless", "--replay", rec, "--zenoh-port", _free_port(),
             "--recordings", tmp_path / "rec", timeout=120)  # fmt: skip
    assert rt.returncode == 3, rt.stderr
    metrics = json.loads(rt.stdout)  # the figures still come, as strict JSON
    assert metrics["task_completed"] is False
    last = rt.stderr.strip().splitlines()[-1]
    m = re.fullmatch(
        r"quadteleop: replay: (\d) of 5 goals reached, task not completed; the master skipped "
        r"(\d+) of (\d+) ticks \((\d+\.\d\d) %(, more than 5 %: it fell behind)?\) "
        r"\(exit status 3\)",
        last,
    )
    assert m is not None, last
    timing = metrics["master_timing"]
    assert int(m.group(1)) == metrics["goals_reached"]
    assert (int(m.group(2)), int(m.group(3))) == (
        timing["skipped"],
        timing["ticks"] + timing["skipped"],
    )
    assert int(m.group(3)) >= 2000 * 3  # the whole recording, at 2 kHz


NOT_MEASURED_WORDS = re.compile(r"\b(None|nan|NaN|inf)\b")


def _values(text: str) -> dict[str, str]:
    return dict(line.split(None, 1) for line in text.splitlines() if " " in line.strip())


def test_text_outputs_print_what_was_not_measured_one_way(tmp_path: Path) -> None:
    """sim teleop printed `None` for the failsafe times and `nan` for the task time of the
    same unfinished run; replay and a flight the same: now one rendering, "-"."""
    from quadteleop.textout import NOT_MEASURED

    rec = tmp_path / "op.csv"
    teleop = _qt_env("sim", "teleop", "--duration", "2", "--record", rec)
    assert teleop.returncode == 0, teleop.stderr
    replay = _qt_env("replay", rec)
    assert replay.returncode == 0, replay.stderr
    for out in (teleop, replay):
        assert not NOT_MEASURED_WORDS.search(out.stdout), out.stdout
        v = _values(out.stdout)
        assert v["task_completed"] == "False" and v["goals_reached"] == "0"
        for key in ("task_time_s", "failsafe_hover_s", "feedback_stale_s"):  # (were nan, None)
            assert v[key] == NOT_MEASURED, (key, v[key])
        assert float(v["max_force_N"]) > 0.0  # what was measured stays a number


def test_the_sweep_summary_and_the_report_print_it_the_same_way(tmp_path: Path) -> None:
    from quadteleop.sweep import COLUMNS, SUMMARY_FIGURES, summary_table
    from quadteleop.textout import NOT_MEASURED

    row: dict[str, float | bool | str] = {c: 0.01 for c in COLUMNS}
    row.update(method="pspm", profile="paper-35ms", task_completed=False,
               task_time_s=math.nan)  # fmt: skip
    table = summary_table([row, {**row, "seed": 1.0}])
    head, _, line = table.splitlines()
    cells = dict(zip(head.strip("| ").split(" | "), line.strip("| ").split(" | "), strict=True))
    assert cells["task time [s]"] == NOT_MEASURED, cells
    labels = [label for key, label, _ in SUMMARY_FIGURES if key != "task_time_s"]
    assert all(cells[label] != NOT_MEASURED for label in labels), cells

    session = _hovering_session(tmp_path / "flight.mcap")
    report = _qt_env("report", session)
    assert report.returncode == 0, report.stderr
    assert not NOT_MEASURED_WORDS.search(report.stdout), report.stdout
