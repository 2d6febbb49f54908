"""`quadteleop run` checks before it starts anything, and leaves nothing behind when killed.

Real processes: the launcher and its four children on loopback ports, `kill -9` as a user's
`kill` or a crashed terminal would send it, and a port held by another program.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_realtime import _children_of, _wait_http, free_port, free_ports

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "zombie" not in status.lower()


def test_children_die_with_the_launcher_on_kill_9(tmp_path: Path) -> None:
    zport, uport = free_ports(2)
    launcher = subprocess.Popen(
        [
            *QT,
            "run",
            "--zenoh-port",
            str(zport),
            "--port",
            str(uport),
            "--recordings",
            str(tmp_path / "rec"),
        ],
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert _wait_http(f"http://127.0.0.1:{uport}/", 40.0)
        kids = _children_of(launcher.pid)
        assert len(kids) == 4
        launcher.kill()  # SIGKILL: no handler runs in the launcher
        launcher.wait()
        deadline = time.monotonic() + 10.0  # each stops cleanly on SIGTERM (~1.6 s idle)
        while any(_alive(p) for p in kids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(p) for p in kids), [p for p in kids if _alive(p)]
        # And their ports are free again.
        for port in (zport, uport):
            with socket.socket() as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(("127.0.0.1", port))
    finally:
        for p in _children_of(launcher.pid) if launcher.poll() is None else []:
            os.kill(p, signal.SIGKILL)


@pytest.mark.parametrize("which", ["--zenoh-port", "--port"])
def test_a_taken_port_is_one_line_and_starts_nothing(which: str) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        taken = held.getsockname()[1]
        other = free_port()
        ports = {"--zenoh-port": taken, "--port": other}
        if which == "--port":
            ports = {"--zenoh-port": other, "--port": taken}
        t0 = time.monotonic()
        r = subprocess.run(
            [*QT, "run", *[a for k, v in ports.items() for a in (k, str(v))]],
            capture_output=True,
            text=True,
            timeout=30,
            env=ENV,
        )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert which in lines[0] and str(taken) in lines[0] and "in use" in lines[0]
    assert "http://" not in r.stderr and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 10.0  # no child was started and waited for


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--port", "70000"], "--port"),
        (["--zenoh-port", "0"], "--zenoh-port"),
        (["--port", "9000", "--zenoh-port", "9000"], "--port and --zenoh-port"),
        (["--prefix", "quadteleop/*"], "--prefix"),
        (["--host", "no.such.host.invalid"], "--host"),
        (["--auth", "/no/such/credentials"], "--auth"),
        (["--auth", "/etc/hostname"], "--auth"),
        (["--channel", "nope"], "--channel"),
        (["--allow-origin", "javascript:alert(1)"], "--allow-origin"),
        (["--recordings", "/etc/hostname"], "--recordings"),
    ],
)
def test_bad_options_are_refused_before_anything_starts(args: list[str], names: str) -> None:
    # Free ports of its own, which the case's own options override (the last one counts): the
    # defaults (7448, 8080) may be held by another setup, and a taken port is refused first.
    zport, uport = free_ports(2)
    ports = ["--zenoh-port", str(zport), "--port", str(uport)]
    r = subprocess.run(
        [*QT, "run", *ports, *args], capture_output=True, text=True, timeout=30, env=ENV
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], r.stderr
    assert "http://" not in r.stderr and "Traceback" not in r.stderr


def test_the_others_start_only_once_the_hub_itself_listens(tmp_path: Path) -> None:
    """A program that takes the port between the check and the hub's bind cannot pose as
    the hub: zenoh cannot bind it then, so the relay exits and never says it is ready."""
    from quadteleop.launcher import READY_ENV, Child, _wait_for_hub

    def relay(port: int, ready: Path) -> Child:
        argv = [sys.executable, "-m", "quadteleop", "channel", "--listen",
                f"tcp/127.0.0.1:{port}"]  # fmt: skip
        kid = Child("channel", argv)
        kid.proc = subprocess.Popen(
            argv, env={**ENV, READY_ENV: str(ready)}, stderr=subprocess.PIPE, text=True
        )
        return kid

    ok = relay(free_port(), tmp_path / "ready-1")
    try:
        assert _wait_for_hub(ok, tmp_path / "ready-1", None)
    finally:
        ok.proc.send_signal(signal.SIGINT)
        ok.proc.communicate(timeout=10)
    port = free_port()
    with socket.socket() as rogue:
        rogue.bind(("127.0.0.1", port))
        rogue.listen()
        late = relay(port, tmp_path / "ready-2")
        try:
            assert not _wait_for_hub(late, tmp_path / "ready-2", None)
            _, err = late.proc.communicate(timeout=10)
        finally:
            if late.proc.poll() is None:
                late.proc.kill()
        assert late.proc.returncode == 2 and str(port) in err
        assert not (tmp_path / "ready-2").exists()
