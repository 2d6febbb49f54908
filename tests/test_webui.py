"""The web UI: its pure parts (world, stylus, channel form, windows, status), its safe
listening, and the whole stack in a real browser (Debian's chromium, headless, Playwright).

The browser tests start channel relay, slave, master (`--device stylus`) and web UI as
subprocesses on free loopback ports, watch the stack with their own zenoh client session,
and drive the page as an operator would: the canvas renders, a drag of the stylus handle
moves the vehicle (and drag updates keep coming during a drag and after one), keys move the
hand (also right after a panel control was used, which keeps the keyboard focus), typing a
loss rate into the panel changes the relay's realised loss, and the operator is recorded
and replayed by name (the master's recordings directory, listed in its status: the panel
never sends a path), and a recording flown into the column replays to the goals it reached,
in `quadteleop replay` as in the UI. A screenshot of the running UI goes to a temporary
folder, or with `make screenshot` to docs/screenshot.png.
(Attacks on the UI, and its token, are tested in test_webui_security.py.)
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from channel.control import ChannelStats, MasterState, record_decoder
from channel.keys import session_prefix
from channel.transport import TransportConfig, open_session, subscribe_latest
from channel.wire import decode_vehicle_state
from core.modes import Failsafe
from tests.browser import VIEWPORT, launch_browser, wait_rendered
from tests.tiers import examples
from webui.app import run_webui
from webui.channel_form import ChannelForm, form_profile, preset_profile, profile_form
from webui.gui import SETTLE_S, Settled
from webui.history import ChannelWindow, History, nice_step, y_range
from webui.options import STOP_NOTE_ENV
from webui.scene import HANDLE_SIZE_M, ConsoleLayout, console_layout, segments
from webui.serve import WebUIError, check_port_free, is_loopback
from webui.status import Link, details_markdown, status_markdown
from webui.stylus import BrowserStylus, clip_to_sphere
from webui.world import DEFAULT_WORLD, world_from_dict

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
SCREENSHOT_VIEWPORT = {"width": 1600, "height": 900}
CAMERA_FOV_RAD = math.radians(75.0)  # viser's default vertical field of view


def free_ports(n: int) -> list[int]:
    """`n` distinct free ports (each held while the next is drawn)."""
    from tests.test_realtime import free_ports as distinct

    return distinct(n)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario_world() -> dict:
    """The world of the paper-task scenario, as the composer hands it over."""
    from world.scenario import load_scenario, scenario_to_dict

    return scenario_to_dict(load_scenario("paper-task"))


# ---------------------------------------------------------------- pure parts


def test_the_scenario_world_reads_as_the_default_world() -> None:
    w = world_from_dict(scenario_world())
    d = world_from_dict(DEFAULT_WORLD)
    assert w.start_m == d.start_m == (-1.5, 0.0, -1.0)
    assert w.obstacles == d.obstacles and w.obstacles[0].kind == "column"
    assert [p.centre_m for p in w.pads] == [(1.3, 1.1), (1.3, -1.1)]
    assert (w.workspace_radius_m, w.K, w.K1, w.B, w.eta) == (0.08, 150.0, 40.0, 4.0, 10.0)


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        ({"start": [0.0, 1.0]}, "world: start must be a list of 3 finite numbers"),
        ({"obstacles": [{"kind": "cube"}]}, "world: obstacles[0].kind must be one of"),
        ({"obstacles": [{"radius_m": -1}]}, "world: obstacles[0].radius_m must be a number > 0"),
        ({"pads": [{"centre": [1.0, "a"]}]}, "world: pads[0].centre must be a list of 2"),
        ({"master": {"K": math.inf}}, "world: master.K must be a finite number"),
    ],
)
def test_a_bad_world_is_a_one_line_error_naming_the_key(patch: dict, message: str) -> None:
    with pytest.raises(ValueError, match="^" + message.replace("[", r"\[").replace("]", r"\]")):
        world_from_dict({**DEFAULT_WORLD, **patch})


def test_the_hand_target_stays_inside_the_workspace() -> None:
    st = BrowserStylus(radius_m=0.08, scale=5.0, step_m=0.03)
    st.drag_to((1.0, 0.0, 0.0))  # 0.2 m of stylus: clipped to the sphere
    assert st.hand_m == pytest.approx((0.08, 0.0, 0.0))
    st.drag_to((0.1, -0.05, 0.0))
    assert st.hand_m == pytest.approx((0.02, -0.01, 0.0))
    st.release()  # centre on release (the default)
    assert st.hand_m == (0.0, 0.0, 0.0) and not st.dragging
    for _ in range(5):
        st.nudge("east", +1)
    assert st.hand_m == pytest.approx((0.0, 0.08, 0.0))
    st.nudge("down", -1)
    assert math.dist(st.hand_m, (0, 0, 0)) == pytest.approx(0.08)
    assert st.handle_position() == pytest.approx(tuple(5.0 * h for h in st.hand_m))
    st.spring_back = False
    st.drag_to((0.1, 0.0, 0.0))
    st.release()
    assert st.hand_m == pytest.approx((0.02, 0.0, 0.0))
    assert clip_to_sphere((0.0, 0.0, 0.0), 0.08) == (0.0, 0.0, 0.0)


def test_the_channel_form_builds_the_profiles_the_relay_takes() -> None:
    p = form_profile(ChannelForm(35.0, 6.1, 59.62, 1.0))
    assert p["delay"] == {
        "model": "truncnormal",
        "mean_ms": 35.0,
        "std_ms": 6.1,
        "min_ms": pytest.approx(16.7),
        "max_ms": pytest.approx(53.3),
    }
    assert p["loss"] == {"model": "bernoulli", "rate": 0.5962}
    assert form_profile(ChannelForm())["delay"] == {"model": "constant", "value_ms": 0.0}
    assert form_profile(ChannelForm())["loss"] == {"model": "none"}
    burst = form_profile(ChannelForm(0.0, 0.0, 20.0, 4.0))["loss"]
    assert burst["model"] == "gilbert-elliott" and burst["p_bad_to_good"] == 0.25
    for form in (ChannelForm(100.0, 10.0, 20.0, 4.0), ChannelForm(35.0, 6.1, 59.62, 1.0)):
        back = profile_form(form_profile(form))
        assert dataclasses.astuple(back) == pytest.approx(dataclasses.astuple(form))
    assert profile_form(preset_profile("paper-500ms")).loss_pct == pytest.approx(81.24)
    with pytest.raises(ValueError, match="std_ms = 10 is not reachable"):
        form_profile(ChannelForm(5.0, 10.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="burst must be >= 1"):
        form_profile(ChannelForm(0.0, 0.0, 10.0, 0.5))


def test_a_value_is_acted_on_once_it_has_settled() -> None:
    s = Settled(0.0)
    assert not s.poll(5.0, 10.0)  # typed "5"
    assert not s.poll(50.0, 10.1)  # then "50"
    assert not s.poll(50.0, 10.1 + 0.5 * SETTLE_S)
    assert s.poll(50.0, 10.1 + SETTLE_S) and s.sent == 50.0
    assert not s.poll(50.0, 20.0)  # once only
    s.assume(7.0)  # set by the UI itself
    assert not s.poll(7.0, 30.0)


def test_the_channel_window_gives_per_interval_loss_and_delay() -> None:
    w = ChannelWindow()
    first = w.update({"q": {"received": 100, "dropped": 10, "delay_mean_ms": 30.0}})
    assert first["q"].loss_rate == pytest.approx(0.1) and first["q"].delay_ms == 30.0
    # 100 more samples, 50 of them lost, the 50 delivered delayed 60 ms each.
    mean = (90 * 30.0 + 50 * 60.0) / 140
    nxt = w.update({"q": {"received": 200, "dropped": 60, "delay_mean_ms": mean}})
    assert nxt["q"].loss_rate == pytest.approx(0.5) and nxt["q"].delay_ms == pytest.approx(60.0)
    assert w.update({"q": {"received": 200, "dropped": 60, "delay_mean_ms": mean}}) == {}
    reset = w.update({"q": {"received": 20, "dropped": 0, "delay_mean_ms": 0.0}})
    assert reset["q"].loss_rate == 0.0 and reset["q"].received == 20


def test_the_history_keeps_the_newest_rows_oldest_first() -> None:
    h = History(2, 4)
    t, a, b = h.series(0.0)
    assert len(t) == 1  # a placeholder row for an empty plot
    for i in range(6):
        h.push(float(i), (i, 10 * i))
    t, a, b = h.series(5.0)
    assert list(t) == [-3.0, -2.0, -1.0, 0.0] and list(b) == [20, 30, 40, 50]


def test_a_plot_shows_only_its_window() -> None:
    """The x axis is the last 30 s: rows older than the window are not sent (a lagging feed
    once showed -50 s on a "last 30 s" axis)."""
    h = History(1, 100)
    for i in range(60):
        h.push(float(i), (i,))
    t, v = h.series(59.0, 30.0)
    assert t[0] == -30.0 and t[-1] == 0.0 and len(t) == 31
    assert h.newest_s() == 59.0
    t, v = h.series(200.0, 30.0)  # nothing new for 141 s
    assert list(t) == [0.0] and list(v) == [0.0]  # the placeholder row


@settings(max_examples=examples(300), deadline=None)
@given(
    st.lists(st.floats(-1e4, 1e4), min_size=1, max_size=40),
    st.sampled_from([(1.0, None), (0.2, 0.0), (20.0, 0.0), (100.0, 0.0)]),
)
@example(data=[5e-324, -5.0], spec=(1.0, None))  # 5e-324 / 2 rounds to 0: CI found it
def test_a_plots_y_range_holds_its_data_and_is_never_narrower_than_its_minimum(
    data: list[float], spec: tuple[float, float | None]
) -> None:
    min_span, floor = spec
    vals = np.array(data) if floor is None else np.abs(np.array(data))
    lo, hi = y_range([vals], min_span, floor)
    assert lo <= vals.min() and vals.max() <= hi
    assert hi - lo >= min_span * (1 - 1e-9)
    assert floor is None or lo >= floor
    step = nice_step(hi - lo)
    assert hi - lo <= 3.0 * max(float(np.ptp(vals)), min_span) + 2 * step  # not far too wide


def test_a_hostile_value_does_not_break_a_plots_axis() -> None:
    """A master-role client's 1e17 J (finite, so past the wire's checks) is not plotted:
    the range stays the data's own."""
    assert y_range([np.array([0.1, 1e17, -1e308, 0.2])], 0.2, 0.0) == y_range(
        [np.array([0.1, 0.2])], 0.2, 0.0
    )
    assert y_range([np.array([1e17])], 1.0) == y_range([np.array([])], 1.0)


def test_noise_at_rest_does_not_move_a_plots_axis() -> None:
    """The complaint: autoscaling turned noise at rest into oscillations, and a constant
    0.8 kg gave the tick labels "0.8 / 0.8"."""
    rng = np.random.default_rng(1)
    rng_now = y_range([rng.normal(0.0, 0.01, 50)], 1.0)
    for _ in range(200):  # noise about 0 N, its sign flipping
        assert y_range([rng.normal(0.0, 0.01, 50)], 1.0, None, rng_now) == rng_now
    assert rng_now[1] - rng_now[0] >= 1.0
    lo, hi = y_range([np.full(20, 0.8)], 0.2, 0.0)
    step = nice_step(hi - lo)
    assert step >= 0.05 and (hi - lo) / step <= 5  # ticks 0.05 apart or more: distinct labels
    # a real change moves it: the data leave the range
    assert y_range([np.array([0.0, 3.5])], 1.0, None, rng_now) != rng_now


def test_segments_join_a_polyline() -> None:
    s = segments(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=float))
    assert s.shape == (2, 2, 3) and s[1, 0].tolist() == [1, 0, 0]
    assert segments(np.array([[1.0, 2.0, 3.0]])).shape == (1, 2, 3)


def test_the_status_names_each_link_and_the_failsafe() -> None:
    up = Link(
        {
            "timing": {
                "p50_us": 3,
                "p99_us": 40,
                "p999_us": 90,
                "max_us": 700,
                "late": 2,
                "ticks": 1000,
            },
            "device": "stylus",
        },
        0.2,
    )
    stopped, unseen = Link({"final": True}, 0.1), Link(None, math.inf)
    text = status_markdown(up, stopped, unseen, 5.0, 1)
    assert "| master | up | stylus" in text
    assert "| slave | stopped |" in text and "**HOVER**" in text
    assert "| channel | **not seen** |" in text
    assert "**lost** (5 s)" in text
    assert Link({}, 3.0).state == "lost"
    # The loops' timing is in the folded details, in words and milliseconds, not
    # percentiles of microseconds.
    assert "ticks start" not in text
    details = details_markdown(up, stopped, unseen, 1, 59.6)
    assert (
        "ticks start within 0.04 ms of time (99 %), 0.09 ms (99.9 %), worst 0.70 ms; "
        "2 of 1000 late" in details
    )
    assert "p99" not in details and " us" not in details and "in flight" not in details
    assert "browsers 1, UI loop 60 Hz" in details


def test_the_status_says_normal_drops_as_information_and_faults_as_rejections() -> None:
    """Stale samples and duplicates are what loss and reordering make (the newcomer read
    "master y: 9439 rejected (stale 9439)" as an alarm); a forged one is still a rejection."""
    master = Link({"rejects": {"y": {"stale": 9439, "duplicate": 2}}}, 0.2)
    slave = Link({"rejects": {"q": {"stale": 12, "bad_kind": 3}}}, 0.2)
    text = status_markdown(master, slave, Link(None, math.inf), 0.1, 0)
    assert (
        "master y: 9439 stale samples dropped (normal under reordering), 2 duplicates dropped"
        in text
    )
    assert "**master**" not in text and "rejected (stale" not in text
    assert "**slave** q: 3 rejected (bad\\_kind 3)" in text
    assert "slave q: 12 stale samples dropped" in text


def test_plain_text_keeps_brackets_and_punctuation_and_stays_markdown_safe() -> None:
    """The messages read "outside ?0.5, 38.59?": brackets and every other ASCII punctuation
    mark are kept (escaped for markdown), HTML never passes, the rest is "?"."""
    from webui.status import plain

    reason = "gains: eta = 60 is outside [0.5, 38.59] 1/s (condition (25))"
    assert plain(reason, 200) == (
        "gains: eta = 60 is outside \\[0\\.5, 38\\.59\\] 1/s \\(condition \\(25\\)\\)"
    )
    assert plain("<img src=x onerror=alert(1)>") == ("&lt;img src=x onerror=alert\\(1\\)&gt;")
    assert plain("*bold* _x_ `c` | [a](b) # ~ & \\") == (
        "\\*bold\\* \\_x\\_ \\`c\\` \\| \\[a\\]\\(b\\) \\# \\~ &amp; \\\\"
    )
    assert plain("é\n\x00") == "???"
    assert plain("x" * 70, 60) == "x" * 60 + "..."


def test_a_lost_link_needs_two_statuses_to_be_up_again() -> None:
    """The master killed in the browser test read "lost" at 0.22 s and then "up" again. A
    link is "late" (not lost) one missed status after its last, lost after three (1.5 s, the
    slave's own watchdog), and up again only after two statuses in a row."""
    from slave.tick import HOVER_AFTER_S
    from webui.status import LATE_S, LOST_S, Liveness, link_cell

    assert LOST_S == HOVER_AFTER_S == 1.5 and LATE_S == 1.0
    live, body = Liveness(), {"t_s": 1.0}
    assert live.link(body, 0.4, 1).state == "up"
    late = live.link(body, 1.2, 1)  # a stall of 1.2 s: the old 1.2 s bound said "lost (1 s)"
    assert late.state == "late" and link_cell(late) == "up (last status 1.2 s ago)"
    lost = live.link(body, 1.6, 1)
    assert lost.state == "lost" and link_cell(lost) == "**lost** (2 s)"
    back = live.link(body, 0.05, 2)  # one status, late (a hub that held it): still lost
    assert back.state == "lost" and "up at the next" in link_cell(back)
    assert live.link(body, 0.3, 2).state == "lost"  # no new status, no recovery
    assert live.link(body, 0.1, 3).state == "up"  # the second in a row
    assert live.link({"final": True}, 9.0, 4).state == "stopped"
    assert Liveness().link(None, math.inf, 0).state == "not seen"


def test_the_channel_list_holds_every_packaged_profile() -> None:
    """The panel lacked outage-demo and bursty-35ms: it lists the profile registry."""
    from link.profiles import profile_names
    from webui.channel_form import PRESETS

    assert set(PRESETS) == set(profile_names()) >= {"outage-demo", "bursty-35ms", "none"}
    for name in PRESETS:
        assert preset_profile(name)["name"] == name


# ---------------------------------------------------------------- listening


def test_loopback_hosts_are_told_apart() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")


def test_a_taken_port_is_one_error_line_and_no_other_port() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(WebUIError, match=f"cannot listen on 127.0.0.1:{port}"):
            check_port_free("127.0.0.1", port)
        r = subprocess.run(
            [
                *[PYTHON, "-m", "quadteleop", "webui"],
                "--port",
                str(port),
                "--connect",
                "tcp/127.0.0.1:9",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"quadteleop: error: cannot listen on 127.0.0.1:{port}: ")
    assert "viser" not in r.stdout  # viser never started, so it never moved to another port


def test_a_network_host_is_served_with_a_warning() -> None:
    port, zport = free_ports(2)
    stop = threading.Event()
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)
        if "open http" in line:
            stop.set()

    transport = TransportConfig(
        listen=(f"tcp/127.0.0.1:{zport}",), prefix=session_prefix(f"w{zport}")
    )
    run_webui(scenario_world(), transport, "0.0.0.0", port, stop, log)
    assert lines[0].startswith(f"webui: warning: listening on 0.0.0.0:{port}, not loopback")
    assert any(f"http://0.0.0.0:{port}/" in line for line in lines)


# ---------------------------------------------------------------- the stack in a browser


class Stack:
    """Channel relay, slave, master and web UI as subprocesses, on free loopback ports."""

    def __init__(self, tmp: Path) -> None:
        self.zport, self.ui_port = free_ports(2)
        self.prefix = session_prefix(f"webui{self.zport}")
        self.token = "stack-token-" + str(self.zport) + "-abcdefgh"
        self.url = f"http://127.0.0.1:{self.ui_port}/?token={self.token}"
        self.world = scenario_world()
        self.recordings = tmp / "recordings"
        hub = f"tcp/127.0.0.1:{self.zport}"
        self.commands = {
            "channel": ["-m", "quadteleop", "channel", "--listen", hub, "--channel", "none"],
            "slave": ["-m", "quadteleop", "slave", "--connect", hub],
            "master": ["-m", "quadteleop", "master", "--connect", hub, "--device", "stylus",
                       "--recordings", str(self.recordings)],
            # as `quadteleop run` starts it: the scenario's world and its task monitor
            "webui": ["-m", "quadteleop", "webui", "--scenario", "paper-task", "--connect",
                      hub, "--port", str(self.ui_port), "--recordings", str(self.recordings)],
        }  # fmt: skip
        for args in self.commands.values():
            args += ["--prefix", self.prefix]
        self.tmp = tmp
        self.stop_note = tmp / "stop-note"  # as `run` tells the UI why it stops it
        self.children: dict[str, subprocess.Popen] = {}
        self.stopped: set[str] = set()  # children a test stopped on purpose

    def start(self) -> None:
        for name, args in self.commands.items():
            log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 (closed with the child)
            self.children[name] = subprocess.Popen(
                [PYTHON, *args],
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
                env={
                    **os.environ,
                    "QUADTELEOP_WEBUI_TOKEN": self.token,
                    STOP_NOTE_ENV: str(self.stop_note),
                },
            )
            log.close()
            if name == "channel":
                wait_for_port(self.zport, 20.0, self)
        wait_for_port(self.ui_port, 30.0, self)

    def logs(self) -> str:
        return "\n".join(
            f"--- {n}:\n{(self.tmp / f'{n}.log').read_text(errors='replace')[-3000:]}"
            for n in self.commands
        )

    def check_alive(self) -> None:
        for name, child in self.children.items():
            if name not in self.stopped and child.poll() is not None:
                raise AssertionError(f"{name} exited with {child.returncode}\n{self.logs()}")

    def stop(self) -> dict[str, int | None]:
        """SIGINT to each child (web UI first), then wait; KILL stragglers."""
        codes: dict[str, int | None] = {}
        for name in ("webui", "master", "slave", "channel"):
            child = self.children.get(name)
            if child is None:
                continue
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
            try:
                codes[name] = child.wait(timeout=15)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
                codes[name] = None
        return codes


def wait_for_port(port: int, timeout_s: float, stack: Stack) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        stack.check_alive()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s\n{stack.logs()}")


class Watcher:
    """The test's own zenoh client: the vehicle state, the master's state, the relay's stats."""

    def __init__(self, stack: Stack) -> None:
        cfg = TransportConfig(connect=(f"tcp/127.0.0.1:{stack.zport}",), prefix=stack.prefix)
        self.session = open_session(cfg)
        keys = cfg.keys
        self.vehicle = subscribe_latest(self.session, keys.slave_state, decode_vehicle_state)
        self.master = subscribe_latest(
            self.session, keys.master_state, record_decoder((MasterState,))
        )
        self.stats = subscribe_latest(
            self.session, keys.channel_stats, record_decoder((ChannelStats,))
        )
        self.hands: list[tuple[float, tuple[float, float, float]]] = []  # distinct hand targets
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch_hand, daemon=True)
        self._thread.start()

    def _watch_hand(self) -> None:
        last, version = None, 0
        while not self._stop.is_set():
            if self.master.wait(0.1, version):
                msg, _, version = self.master.get_stamped()
                h = msg.body.hand_m  # type: ignore[union-attr]
                if h != last:
                    self.hands.append((time.monotonic(), h))  # type: ignore[arg-type]
                    last = h

    def position(self) -> tuple[float, float, float]:
        msg = self.vehicle.get()
        assert msg is not None
        return msg.body.p_world_m

    def hands_between(self, t0: float, t1: float) -> list[tuple[float, float, float]]:
        return [h for t, h in list(self.hands) if t0 <= t <= t1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.session.close()


def project(layout: ConsoleLayout, box: dict, point) -> tuple[float, float]:
    """Pixel of a scene point (NED) for the UI's initial camera, up -z, viser's default fov."""
    cam, look = np.array(layout.camera_m), np.array(layout.look_at_m)
    f = (look - cam) / np.linalg.norm(look - cam)
    r = np.cross(f, (0.0, 0.0, -1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(point, dtype=float) - cam
    px = 0.5 * box["height"] / math.tan(0.5 * CAMERA_FOV_RAD)
    return (
        box["x"] + 0.5 * box["width"] + px * (d @ r) / (d @ f),
        box["y"] + 0.5 * box["height"] - px * (d @ u) / (d @ f),
    )


def drag_handle(
    page, stack: Stack, watcher: Watcher, axis: int, distance_m: float, hold_s: float, during=None
) -> tuple[float, float]:
    """Drag the stylus gizmo's arrow along `axis` by `distance_m` (scene metres), hold it
    there `hold_s` (calling `during()` once while held), let go; returns (t_start, t_end).

    The arrow's pick cylinder is thin on screen: if a press catches nothing (no hand target
    reaches the master), the press is retried a pixel or two to the side."""
    layout = console_layout(world_from_dict(stack.world))
    box = page.locator("canvas[data-engine]").first.bounding_box()
    unit = np.eye(3)[axis]
    grab = np.array(layout.centre_m) + 0.6 * HANDLE_SIZE_M * unit
    a = np.array(project(layout, box, grab))
    b = np.array(project(layout, box, grab + distance_m * unit))
    side = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    for offset in (0.0, 1.5, -1.5, 3.0, -3.0):
        p0 = a + offset * side
        t0 = time.monotonic()
        page.mouse.move(*p0)
        page.mouse.down()
        page.mouse.move(*(p0 + 0.25 * (b - a)))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not any(
            any(abs(x) > 1e-4 for x in h) for h in watcher.hands_between(t0, math.inf)
        ):
            time.sleep(0.05)
        if any(any(abs(x) > 1e-4 for x in h) for h in watcher.hands_between(t0, math.inf)):
            break
        page.mouse.up()
    else:
        raise AssertionError("no press caught the stylus handle")
    for k in (0.5, 0.75, 1.0):
        page.mouse.move(*(p0 + k * (b - a)))
    t_hold = time.monotonic()
    while time.monotonic() - t_hold < hold_s:
        time.sleep(0.05)
    page.mouse.up()
    return t0, time.monotonic()


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("webui_stack"))
    try:
        s.start()
        yield s
        s.check_alive()
    finally:
        codes = s.stop()
    assert codes["webui"] == 0, s.logs()


@pytest.fixture(scope="module")
def watcher(stack: Stack) -> Iterator[Watcher]:
    w = Watcher(stack)
    try:
        assert w.vehicle.wait(20.0), stack.logs()
        assert w.master.wait(20.0), stack.logs()
        yield w
    finally:
        w.close()


@pytest.fixture(scope="module")
def page(stack: Stack, watcher: Watcher):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = launch_browser(pw, profile)
        try:
            pg = ctx.new_page()
            pg.goto(stack.url)
            pg.wait_for_selector("canvas[data-engine]", timeout=patience_ms())
            RENDERED["colours"] = wait_rendered(pg)
            yield pg
        finally:
            ctx.close()


RENDERED: dict[str, int] = {}  # distinct colours of the canvas once the page had loaded


def test_the_page_loads_and_its_canvas_renders(page) -> None:
    colours = RENDERED["colours"]
    assert colours > 200, f"canvas shows {colours} colours"
    assert page.get_by_text("Browser stylus").is_visible()


def test_a_drag_of_the_stylus_handle_moves_the_vehicle(page, stack, watcher) -> None:
    x0 = watcher.position()
    t0, t1 = drag_handle(page, stack, watcher, 0, 0.3, 1.5)  # north
    hands = watcher.hands_between(t0, t1)
    x1 = watcher.position()
    north = [h[0] for h in hands]
    assert len(set(north)) >= 3, f"hand targets during the drag: {hands}"
    assert max(north) > 0.03  # 0.3 scene metres of handle = 0.04 m of stylus
    assert x1[0] - x0[0] > 0.1, f"vehicle from {x0} to {x1}"
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))  # let go: the hand centres

    # A second drag after the first: updates keep arriving (a viser bug once stopped them).
    t0, t1 = drag_handle(page, stack, watcher, 1, 0.2, 0.5)  # east
    east = [h[1] for h in watcher.hands_between(t0, t1)]
    assert len(set(east)) >= 3 and max(east) > 0.015, east
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))


def release_focus(page) -> None:
    """Out of any input field, so that keys go to the page's hotkeys."""
    page.evaluate("() => document.activeElement && document.activeElement.blur()")


def wait_hand(watcher: Watcher, predicate, timeout_s: float = 5.0) -> bool:
    return watcher.master.wait_for(lambda m: predicate(m.body.hand_m), timeout_s)


def test_keys_move_the_hand_target(page, watcher) -> None:
    release_focus(page)
    for _ in range(3):
        page.keyboard.press("i")  # north, 10 mm a press
    page.keyboard.press("j")  # west
    assert wait_hand(watcher, lambda h: h == pytest.approx((0.03, -0.01, 0.0))), watcher.hands[-3:]
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))


def mouse_click(page, locator) -> None:
    """A real click of the mouse at the middle of `locator` (scrolled into view), as an
    operator clicks: the control takes the keyboard focus, as a DOM click would not.
    (Playwright's own click waits for stable frames, seconds each under swiftshader.)"""
    x, y = locator.evaluate(
        """(el) => {
            el.scrollIntoView({block: "center"});
            const r = el.getBoundingClientRect();
            return [r.x + 0.5 * r.width, r.y + 0.5 * r.height];
        }"""
    )
    page.mouse.click(x, y)


def focused_id(page) -> str:
    return page.evaluate("() => document.activeElement ? document.activeElement.id : ''")


def choose_option(page, label: str, name: str) -> None:
    """Choose `name` from the panel's dropdown `label` with the mouse, as an operator does
    (the dropdown keeps the keyboard focus afterwards)."""
    dropdown = page.get_by_label(label, exact=True)
    mouse_click(page, dropdown)
    option = page.get_by_role("option", name=name, exact=True)
    option.wait_for(timeout=10_000)
    mouse_click(page, option)
    deadline = time.monotonic() + 5.0
    while dropdown.input_value() != name and time.monotonic() < deadline:
        time.sleep(0.05)
    assert dropdown.input_value() == name


def test_the_flight_keys_fly_after_any_panel_control(page, watcher) -> None:
    """A channel profile chosen from the dropdown with the mouse, a button clicked, a
    checkbox ticked, a number typed and Enter: each control keeps the keyboard focus, and
    the next flight key still moves the hand, without typing into the control (the keys
    once went into the dropdown's search: "paper-500msiii", and the vehicle stayed put).
    Each move is centred at once (H): a flying vehicle keeps the page busy redrawing."""
    assert page.get_by_text("Keys fly the vehicle").count() == 1  # the panel says so
    release_focus(page)
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))
    profile = page.get_by_label("profile", exact=True)

    def choose(name: str) -> None:
        choose_option(page, "profile", name)
        assert focused_id(page) == profile.get_attribute("id")  # the focus the bug was about

    def flies(key: str, hand: tuple[float, float, float]) -> None:
        page.keyboard.press(key)
        assert wait_hand(watcher, lambda h: h == pytest.approx(hand)), watcher.hands[-3:]
        page.keyboard.press("h")
        assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0)), watcher.hands[-3:]

    choose("paper-35ms")
    flies("i", (0.01, 0.0, 0.0))
    assert profile.input_value() == "paper-35ms"  # no letter typed into it
    assert watcher.stats.wait_for(lambda m: m.body.profile_name == "paper-35ms", 10.0)
    choose("none")  # the stack's own channel again
    flies("l", (0.0, 0.01, 0.0))
    assert profile.input_value() == "none"
    assert watcher.stats.wait_for(lambda m: m.body.profile_name == "none", 10.0)

    mouse_click(page, page.get_by_role("button", name="centre the hand", exact=True))
    assert page.evaluate("() => document.activeElement.tagName") == "BUTTON"
    flies("j", (0.0, -0.01, 0.0))

    spring = page.get_by_label("centre on release", exact=True)
    for checked in (False, True):
        mouse_click(page, spring)
        assert spring.is_checked() == checked
        flies("u", (0.0, 0.0, -0.01))

    step = page.get_by_label("key step (mm)", exact=True)
    for mm in ("20", "10"):
        mouse_click(page, step)
        page.keyboard.press("Control+A")
        page.keyboard.type(mm)
        page.keyboard.press("Enter")
        # viser sends a field's newest value from a 50 ms timer, which a page slow to render
        # (swiftshader) may run after the next key: wait for a later timer.
        page.evaluate("() => new Promise((done) => setTimeout(done, 100))")
        flies("k", (-0.001 * int(mm), 0.0, 0.0))  # south, by the new step
        assert step.input_value() == mm


def test_the_page_key_handler_takes_every_flight_key() -> None:
    from webui.focus import SCRIPT_FLAG, event_key, flight_keys_script
    from webui.gui import KEYS, SAFETY_KEYS

    assert event_key("space") == " " and event_key("I") == "i"
    script = flight_keys_script((*KEYS, *SAFETY_KEYS))
    assert '[" ", "h", "i", "j", "k", "l", "o", "p", "u"]' in script
    assert script.count(SCRIPT_FLAG) == 2  # installed once a page, however often it is sent


def test_the_loss_set_in_the_panel_is_the_relays_realised_loss(page, watcher) -> None:
    def q_loss(m) -> bool:
        b = m.body
        loss = None if b.profile is None else b.profile.to_dict()["loss"]
        return loss == {"model": "bernoulli", "rate": 0.5} and (
            b.q.received >= 500 and b.y.received >= 500
        )

    field = page.get_by_label("loss (%)", exact=True)
    field.fill("50")
    field.press("Tab")
    release_focus(page)
    assert watcher.stats.wait_for(q_loss, 15.0), watcher.stats.get()
    body = watcher.stats.get().body  # type: ignore[union-attr]
    for link in (body.q, body.y):
        assert link.drop_rate is not None and 0.42 < link.drop_rate < 0.58, link
    assert body.profile_name == "custom"


def test_a_gain_the_slave_refuses_is_said_by_its_field_which_goes_back(page, watcher) -> None:
    """eta = 60 passes the field's bounds and the slave refuses it (condition (25)): the
    Gains folder says so with the slave's reason, brackets and all (they read "?0.5,
    38.59?"), and the field shows the eta in force again (it kept 60)."""
    field = page.get_by_label("eta (1/s)", exact=True)
    assert field.input_value() == "10"
    field.fill("60")
    field.press("Tab")
    release_focus(page)
    said = "slave refused eta = 60: gains: eta = 60 is outside [0.5, "
    assert wait_page_text(page, said, 15.0), page.evaluate("() => document.body.innerText")
    text = page.evaluate("() => document.body.innerText")
    # (the bound is the slave's, from this scenario's obstacles)
    assert re.search(r"outside \[0\.5, [0-9.]+\] 1/s \(Proposition 1's condition \(25\)", text)
    assert "in force: eta = 10" in text
    deadline = time.monotonic() + 10.0
    while field.input_value() != "10" and time.monotonic() < deadline:
        time.sleep(0.2)
    assert field.input_value() == "10"
    assert watcher.vehicle.get() is not None


# The page's keydown events' times (the browser's own event stamps, on the wall clock, ms).
KEYDOWN_STAMPS = """() => {
    window.__keydowns = [];
    window.addEventListener('keydown',
        (e) => window.__keydowns.push(performance.timeOrigin + e.timeStamp), true);
}"""


def click_button(page, name: str) -> None:
    """Click the panel's button `name` through the DOM (Playwright's click waits for stable
    frames, seconds each under swiftshader)."""
    page.evaluate(
        """(name) => [...document.querySelectorAll('button')]
            .find((b) => b.textContent.trim() === name).click()""",
        name,
    )


def test_the_operator_is_recorded_and_replayed_by_name(page, stack, watcher) -> None:
    """Record, stop: the master writes a file of its own naming in its directory, lists it in
    its status, the dropdown shows it; Replay replays it by name, Stop replay ends it."""
    release_focus(page)
    click_button(page, "record")
    time.sleep(0.5)
    for key in ("i", "i", "l"):
        page.keyboard.press(key)
        time.sleep(0.2)
    page.keyboard.press("h")
    time.sleep(0.3)
    click_button(page, "stop recording")
    deadline = time.monotonic() + 10.0
    while not list(stack.recordings.glob("*.csv")) and time.monotonic() < deadline:
        time.sleep(0.1)
    files = list(stack.recordings.glob("*.csv"))
    assert len(files) == 1, stack.logs()
    name = files[0].name
    dropdown = page.get_by_label("recordings", exact=True)
    deadline = time.monotonic() + 10.0
    while dropdown.input_value() != name and time.monotonic() < deadline:
        time.sleep(0.1)
    assert dropdown.input_value() == name  # the newest, chosen
    master_log = stack.tmp / "master.log"
    busy = "refused 'replay': replay: a recording is still being saved or loaded"
    refused = master_log.read_text().count(busy)
    click_button(page, "replay")
    deadline = time.monotonic() + 30.0
    while f"replaying {name}" not in master_log.read_text() and time.monotonic() < deadline:
        if master_log.read_text().count(busy) > refused:  # its saving thread had not finished
            refused += 1
            time.sleep(0.5)
            click_button(page, "replay")
        time.sleep(0.1)
    assert f"master: replaying {name}" in master_log.read_text(), stack.logs()
    # The replay moves the hand as recorded: north 20 mm, east 10 mm at its peak.
    assert wait_hand(watcher, lambda h: h[0] > 0.015, 10.0), watcher.hands[-5:]
    assert wait_page_text(page, f"replaying {name}", 10.0)
    click_button(page, "stop replay")
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0), 10.0)
    # (stopped, or finished already: the recording is 1.5 s long)
    assert wait_page_text(page, f"replay of {name} ", 10.0)
    assert re.search(f"replay of {re.escape(name)} (stopped|finished) after [0-9]+ s",
                     page.evaluate("() => document.body.innerText"))  # fmt: skip
    assert "paths are not accepted" not in master_log.read_text()


def test_a_screenshot_of_the_running_ui_for_the_readme(page, watcher, tmp_path) -> None:
    """A wider window, the stylus pushed north-east by keys; the picture goes to a temporary
    folder (the tests leave the checkout as they found it), or, from `make screenshot`, to
    the README's docs/screenshot.png ($QUADTELEOP_SCREENSHOT)."""
    page.set_viewport_size(SCREENSHOT_VIEWPORT)
    release_focus(page)
    for key in ("h", "i", "i", "i", "l", "l"):
        page.keyboard.press(key)
    assert wait_hand(watcher, lambda h: h == pytest.approx((0.03, 0.02, 0.0)))
    # Through the DOM: Playwright's click waits for stable frames, seconds each here.
    page.evaluate(
        """() => {
            document.querySelectorAll('.mantine-Notification-closeButton')
                .forEach((b) => b.click());  // viser's "software WebGL rendering" notice
            const status = document.evaluate(
                "//*[normalize-space(text())='Flight']", document, null,
                XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
            if (status) status.scrollIntoView();  // the panel back to its top
        }"""
    )
    page.wait_for_timeout(1500)  # the vehicle on its way, the stylus lagging the hand
    target = Path(os.environ.get("QUADTELEOP_SCREENSHOT") or tmp_path / "screenshot.png")
    page.screenshot(path=str(target))
    assert target.stat().st_size > 50_000  # a rendered scene, not a blank page
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))


def test_land_and_hold_reach_the_slave_and_show_in_the_status(page, watcher) -> None:
    """LAND by its hotkey (Space), HOLD by its button: the slave's failsafe follows over the
    authenticated control path, the page's status says so, and release flies again."""

    def failsafe(mode: Failsafe) -> bool:
        # (generous: with a second copy of the suite beside it a mode took over 5 s to show)
        return watcher.vehicle.wait_for(lambda m: m.body.failsafe == mode, timeout_s=20.0)

    def status_says(text: str) -> bool:
        # (generous: the status comes at 2 Hz; with a second copy of the suite beside it the
        # page once took over 5 s to show it)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            if page.get_by_text(text).count() > 0:
                return True
            time.sleep(0.2)
        return False

    release_focus(page)
    z0 = watcher.position()[2]
    t0 = time.monotonic()
    page.keyboard.press("Space")
    assert failsafe(Failsafe.LAND)
    # at once: first in the queue, polled at 10 Hz (0.2-0.5 s here; the bound is generous
    # for a loaded machine, and well under the 20 s a mode is given to show)
    assert time.monotonic() - t0 < 5.0
    assert status_says("operator: LAND")
    time.sleep(1.0)
    assert watcher.position()[2] > z0 + 0.15  # descending (NED: z grows downwards)
    click_button(page, "release")
    assert failsafe(Failsafe.NOMINAL)
    click_button(page, "HOLD")
    assert failsafe(Failsafe.HOVER)
    assert status_says("operator: HOLD")
    click_button(page, "release")
    assert failsafe(Failsafe.NOMINAL)


def test_the_heads_up_readout_shows_the_flight_numbers(page, watcher) -> None:
    """Altitude, distance to the column's surface (0.3 m radius), the reservoir and the
    timer, against the vehicle's own published position."""
    x = watcher.position()
    alt, clear = -x[2], math.hypot(x[0], x[1]) - 0.3
    deadline = time.monotonic() + 10.0
    text = ""
    while time.monotonic() < deadline:
        text = page.evaluate("() => document.body.innerText")
        if f"altitude {alt:.2f} m" in text and f"to obstacle {clear:.2f} m" in text:
            break
        time.sleep(0.3)
    assert f"altitude {alt:.2f} m" in text and f"to obstacle {clear:.2f} m" in text, text[:600]
    assert "reservoir 0." in text and "timer " in text
    assert "of 5 goals" in text and "touch column" in text and "return to start" in text


def test_the_readout_ticks_off_goals_and_measures_clearance() -> None:
    from webui.hud import Goal, clearance_m, hud_markdown
    from webui.world import Obstacle

    column = Obstacle("column", (0.0, 0.0, 0.0), 0.3, 0.65)
    ball = Obstacle("sphere", (2.0, 0.0, -1.0), 0.5, 1.0)
    assert clearance_m([column], (3.0, 4.0, -7.0)) == pytest.approx(4.7)  # horizontal only
    assert clearance_m([column, ball], (2.0, 0.0, -2.0)) == pytest.approx(0.5)
    assert clearance_m([], (0.0, 0.0, 0.0)) == math.inf
    md = hud_markdown(x=(-1.5, 0.0, -1.0), v=(0.3, 0.4, 0.0), obstacles=[column],
                      force_N=(0.0, 3.0, 4.0), energy_J=0.05, delay_ms=35.2, loss=0.6,
                      timer_s=75.25, goals=[Goal("touch column", 12.34), Goal("land on pad 1",
                      None), Goal("return to start", None)])  # fmt: skip
    assert "**altitude** 1.00 m · **speed** 0.50 m/s · **to obstacle** 1.20 m" in md
    assert "**felt force** 5.00 N" in md and "**delay** 35 ms" in md and "60 %" in md
    assert "**timer** 1:15.2" in md and "**task** 1 of 3 goals" in md
    assert "- ✔ touch column at 12.3 s" in md and "- ▶ **land on pad 1** (next)" in md
    assert "- ○ return to start" in md and "task complete" not in md
    done = hud_markdown(x=None, v=None, obstacles=[], force_N=None, energy_J=None,
                        delay_ms=None, loss=None, timer_s=0.0, goals=[Goal("a", 1.0)])  # fmt: skip
    assert "**task complete**" in done and "**altitude** -" in done


def test_the_readout_gives_the_position_and_the_next_goals_distance_and_tolerance() -> None:
    """The paper task's own goals (the task monitor's specs): north / east position, the way
    to the next goal and what counts, and why a landing 0.28 m off pad 1 did not count."""
    from quadteleop.compose import build_task_monitor
    from webui.hud import goal_line, hud_markdown, task_goals
    from world.scenario import load_scenario

    task = build_task_monitor(load_scenario("paper-task"))
    labels = [g.label for g in task.goals]
    assert labels[1] == "land on pad 1" and task.specs[1].radius_m == 0.25
    pad1 = task.specs[1].point  # (1.3, 1.1, 0)
    rest = (0.0, 0.0, 0.0)
    # landed 0.28 m south of pad 1's centre: it did not count, and the line says why
    off = (pad1[0] - 0.28, pad1[1], -0.01)
    assert goal_line(labels[1], task.specs[1], off, rest) == (
        "**landed 0.28 m from pad 1: needs < 0.25 m** (its centre N +0.28, E +0.00 m: lift "
        "off and move closer)"
    )
    task.score(0.0, off, rest)
    task.score(2.0, off, rest)  # the monitor agrees: no goal (its first is the touch anyway)
    on = (pad1[0] - 0.1, pad1[1], -0.01)
    assert goal_line(labels[1], task.specs[1], on, rest).startswith("on pad 1, 0.10 m from")
    air = (pad1[0] - 0.3, pad1[1] - 0.4, -1.0)
    assert goal_line(labels[1], task.specs[1], air, (0.2, 0.0, 0.0)) == (
        "0.50 m to pad 1's centre (N +0.30, E +0.40 m); counts within 0.25 m of it, on the "
        "ground, at rest"
    )
    # return to start: 3D, with the way up
    home = goal_line(labels[4], task.specs[4], (-1.3, 0.05, -0.9), rest)
    assert home == "0.23 m to go (N -0.20, E -0.05, up 0.10 m); counts within 0.10 m, at rest"
    touch = goal_line(labels[0], task.specs[0], (-1.5, 0.0, -1.0), rest)
    assert touch.startswith("1.50 m to its axis (N +1.50, E +0.00 m)")
    goals = task_goals(labels, [12.34], task.specs)
    md = hud_markdown(x=off, v=rest, obstacles=[], force_N=None, energy_J=None,
                      delay_ms=None, loss=None, timer_s=40.0, goals=goals)  # fmt: skip
    assert "**position** N +1.02 m · E +1.10 m" in md
    assert "- ▶ **land on pad 1** (next)\n  **landed 0.28 m from pad 1: needs < 0.25 m**" in md
    waiting = hud_markdown(x=None, v=None, obstacles=[], force_N=None, energy_J=None,
                           delay_ms=None, loss=None, timer_s=None, goals=goals)  # fmt: skip
    assert "**timer** 0:00.0 (starts when the vehicle moves)" in waiting


def test_the_flight_starts_with_the_vehicles_first_motion() -> None:
    from webui.hud import FLIGHT_START_MPS, flight_started

    assert FLIGHT_START_MPS == 0.1
    assert not flight_started((0.01, -0.01, 0.005))  # hovering at the start
    assert flight_started((0.0, 0.08, -0.07))  # 0.106 m/s


def test_a_goals_tolerance_ring_has_its_radius() -> None:
    from webui.scene import ring

    segs = ring((1.3, 1.1, -0.015), 0.25)
    pts = segs.reshape(-1, 3)
    assert segs.shape == (64, 2, 3)
    assert np.allclose(np.hypot(pts[:, 0] - 1.3, pts[:, 1] - 1.1), 0.25, atol=1e-6)
    assert np.allclose(pts[:, 2], -0.015)
    assert np.allclose(segs[0, 0], segs[-1, 1], atol=1e-6)  # closed


def test_a_nodes_answer_to_a_gain_is_read_from_its_status() -> None:
    """A new refusal of the command sent is a refusal (with its reason); the value in force
    equal to the one asked is taken; an old refusal or another command's is neither."""
    from webui.answers import Asked, answer, in_force_eta, in_force_gains, refusal_count

    before = {"refusals": 2, "refused": {"cmd": "set_eta", "reason": "old"}, "eta_per_s": 10.0}
    asked = Asked("set_eta", (60.0,), refusal_count(before), 100.0)
    assert answer(asked, before, in_force_eta(before), 100.5) is None  # not yet
    other = {**before, "refusals": 3, "refused": {"cmd": "set_coupling", "reason": "K"}}
    assert answer(asked, other, in_force_eta(other), 100.5) is None
    why = "gains: eta = 60 is outside [0.5, 38.58] 1/s"
    refused = {**before, "refusals": 3, "refused": {"cmd": "set_eta", "reason": why}}
    assert answer(asked, refused, in_force_eta(refused), 100.6) == ("refused", why)
    assert answer(asked, before, in_force_eta(before), 103.1) == ("no answer", "")
    late = dataclasses.replace(asked, late=True)  # said once, then still awaited
    assert answer(late, before, in_force_eta(before), 110.0) is None
    assert answer(late, refused, in_force_eta(refused), 130.0) == ("refused", why)
    taken = {**before, "eta_per_s": 60.0}
    assert answer(asked, taken, in_force_eta(taken), 100.6) == ("taken", "")
    master = {"refusals": 0, "gains": {"K": 150.0, "K1": 40.0, "B": 4.0}}
    assert in_force_gains(master) == (150.0, 40.0, 4.0)
    assert answer(Asked("set_coupling", (150.0, 40.0, 4.0), 0, 0.0), master,
                  in_force_gains(master), 0.5) == ("taken", "")  # fmt: skip
    assert in_force_gains({"gains": {"K": "x"}}) is None and refusal_count(None) == 0


def test_the_ui_recordings_are_named_by_their_start_and_private(tmp_path) -> None:
    """The operator's CSV was named by its stop time (the master writes it then) and the
    session's MCAP by its start, 0600 and 0644: both are named by the start, both 0600."""
    import stat

    from sessions.mcap import SessionRecording, start_session_recorder
    from sessions.operator_csv import write_new_recording
    from world.scenario import load_scenario

    os.umask(0o022)  # the usual one, under which "xb" made the MCAP file 0644
    started = time.time() - 600.0  # a recording begun ten minutes before it was stopped
    csv = write_new_recording(tmp_path, {"operator_hz": 250.0}, [(0.0, (0.0, 0.0, 0.0))], started)
    assert csv.name == time.strftime("session-%Y%m%d-%H%M%S.csv", time.localtime(started))
    zport = free_port()
    cfg = TransportConfig(listen=(f"tcp/127.0.0.1:{zport}",), prefix=session_prefix(f"r{zport}"))
    session = open_session(cfg)
    try:
        before = time.time()
        rec = start_session_recorder(
            session, cfg.keys, SessionRecording(tmp_path, load_scenario("paper-task")), "test"
        )
        rec.close()
    finally:
        session.close()
    stamp = time.strptime(rec.path.name, "session-%Y%m%d-%H%M%S.mcap")
    assert abs(time.mktime(stamp) - before) < 2.0  # its start
    for path in (csv, rec.path):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path


def test_a_recurring_goal_is_ticked_only_once_reached_again() -> None:
    """The paper's task touches the column twice: the first touch ticks the first goal only
    (the readout once ticked both, and said "2 of 5 goals")."""
    from quadteleop.compose import build_task_monitor
    from webui.hud import Goal, task_goals
    from world.scenario import load_scenario

    labels = [g.label for g in build_task_monitor(load_scenario("paper-task")).goals]
    assert labels.count("touch column") == 2
    goals = task_goals(labels, [4.3])
    assert goals[0] == Goal("touch column", 4.3)
    assert [g.reached_s for g in goals[1:]] == [None] * (len(labels) - 1)
    assert task_goals(labels, [4.3, 20.0, 31.5])[2] == Goal("touch column", 31.5)


def test_the_felt_force_arrow_is_scaled_and_coloured_by_magnitude() -> None:
    from webui.scene import FORCE_MAX_M, FORCE_MIN_M, force_arrow

    v, c = force_arrow((0.0, 0.0, 0.01))
    assert np.allclose(v, 0.0)  # below 0.05 N: hidden
    v, c = force_arrow((1.3, 0.0, 0.0))  # a light contact: long enough to see
    assert v[0] == pytest.approx(FORCE_MIN_M) and c[2] > 100  # cyan-ish
    v, _ = force_arrow((0.0, 5.0, 0.0))
    assert v[1] == pytest.approx(0.6)  # 0.12 m per N in between
    v, c = force_arrow((0.0, 0.0, 30.0))
    assert v[2] == pytest.approx(FORCE_MAX_M) and c == (255, 0, 200)  # magenta at the top
    assert force_arrow((3.0, 0.0, 0.0))[1] == (255, 190, 0)
    assert np.allclose(force_arrow((math.nan, 0.0, 0.0))[0], 0.0)


PHONE = {"width": 390, "height": 844}  # a phone held upright (the screen)


@pytest.mark.parametrize(
    ("preset", "screen"),
    [("overview", VIEWPORT), ("top-down", VIEWPORT), ("overview", PHONE), ("top-down", PHONE)],
)
def test_the_camera_presets_see_every_pad_the_column_and_the_start(preset: str, screen) -> None:
    """On the test's wide window and, backed off to its width, on a phone's upright one."""
    from webui.scene import camera_view

    world = world_from_dict(scenario_world())
    view = camera_view(world, preset, None, screen["width"] / screen["height"])
    cam = dataclasses.make_dataclass("Cam", ["camera_m", "look_at_m"])(
        view.position_m, view.look_at_m
    )
    box = {"x": 0.0, "y": 0.0, "width": screen["width"], "height": screen["height"]}
    points = [(*p.centre_m, 0.0) for p in world.pads] + [world.start_m]
    points += [(o.centre_m[0], o.centre_m[1], 0.0) for o in world.obstacles]
    for pt in points:
        u, v = project(cam, box, pt)
        assert 0.05 * box["width"] < u < 0.95 * box["width"], (preset, pt, u)
        assert 0.05 * box["height"] < v < 0.95 * box["height"], (preset, pt, v)
    if screen is PHONE and preset == "overview":
        # upright, everything shows in the top 45 % that viser's bottom sheet leaves free
        for pt in points:
            assert project(cam, box, pt)[1] < 0.45 * box["height"], (pt, project(cam, box, pt))
    follow = camera_view(world, "follow", (1.0, 2.0, -1.0))
    assert follow.look_at_m == (1.0, 2.0, -1.0) and follow.position_m[2] < -1.0  # above it


def test_the_first_view_on_a_phone_shows_the_arena_above_the_panel() -> None:
    """The UI's initial camera, fitted to an upright phone: the pads, the start and the
    column project inside the screen's width and its top 45 %; a wide screen is unchanged."""
    from webui.scene import CameraView, backed_off

    world = world_from_dict(scenario_world())
    layout = console_layout(world)
    wide = CameraView(layout.camera_m, layout.look_at_m)
    assert backed_off(wide, 1.7) == wide and backed_off(wide, math.nan) == wide
    view = backed_off(wide, PHONE["width"] / PHONE["height"])
    cam = dataclasses.make_dataclass("Cam", ["camera_m", "look_at_m"])(
        view.position_m, view.look_at_m
    )
    box = {"x": 0.0, "y": 0.0, **PHONE}
    points = [(*p.centre_m, 0.0) for p in world.pads] + [world.start_m]
    points += [(o.centre_m[0], o.centre_m[1], 0.0) for o in world.obstacles]
    for pt in points:
        u, v = project(cam, box, pt)
        assert 0.0 < u < box["width"] and 0.0 < v < 0.45 * box["height"], (pt, u, v)


LAPTOP = {"width": 1280, "height": 800}  # the newcomer's screen


def pad_green(rgb: np.ndarray) -> np.ndarray:
    """Pixels of a pad's green (PAD = (60, 170, 90), lit: (168, 210, 159) in the overview),
    as a boolean mask; the grey grid and the white ground are not."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (g > r + 25) & (g > b + 25)


def test_the_camera_buttons_move_the_view_and_fit_the_free_part_of_a_laptop_screen(
    page, stack
) -> None:
    """At 1280 x 800 the plots and the floating panel left 611 px of the canvas's width free
    (48 %), and the overview put the grid's east side under the panel. Now the panel is
    docked (the canvas is what it leaves free) and the plots folded: the canvas is at least
    65 % of the width and nothing floats over it; each preset is framed to the canvas's
    aspect, and in a screenshot both pads show their green where the preset projects them.
    A preset changes the view (more than 2 % of the scene's pixels)."""
    from PIL import Image, ImageChops

    from webui.scene import camera_view

    page.set_viewport_size(LAPTOP)
    try:
        page.wait_for_timeout(1500)
        canvas = page.locator("canvas[data-engine]").first
        box = canvas.bounding_box()
        assert box is not None
        assert box["width"] > 0.65 * LAPTOP["width"], box
        floating = page.locator("[data-floating-window]")
        for i in range(floating.count()):
            f = floating.nth(i).bounding_box()
            assert f is None or f["x"] >= box["x"] + box["width"] or f["x"] + f["width"] <= box["x"]
        world = world_from_dict(stack.world)
        shots = {}
        for preset in ("top-down", "overview"):
            click_button(page, preset)
            page.wait_for_timeout(2500)
            png = canvas.screenshot(timeout=patience_ms())
            shots[preset] = png
            rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
            view = camera_view(world, preset, None, box["width"] / box["height"])
            cam = dataclasses.make_dataclass("Cam", ["camera_m", "look_at_m"])(
                view.position_m, view.look_at_m
            )
            local = {"x": 0.0, "y": 0.0, "width": rgb.shape[1], "height": rgb.shape[0]}
            points = [(*p.centre_m, 0.0) for p in world.pads] + [world.start_m]
            points += [(o.centre_m[0], o.centre_m[1], 0.0) for o in world.obstacles]
            for pt in points:
                u, v = project(cam, local, pt)
                assert 0.05 * local["width"] < u < 0.95 * local["width"], (preset, pt, u)
                assert 0.05 * local["height"] < v < 0.95 * local["height"], (preset, pt, v)
            for pad in world.pads:
                u, v = (round(c) for c in project(cam, local, (*pad.centre_m, 0.0)))
                # (around the centre: the pad's label covers it)
                patch = rgb[max(0, v - 12) : v + 13, max(0, u - 12) : u + 13]
                assert pad_green(patch).mean() > 0.1, (preset, pad.name, u, v)
        a, b = (Image.open(io.BytesIO(png)).convert("L") for png in shots.values())
        changed = np.asarray(ImageChops.difference(a, b)) > 40
        assert changed.mean() > 0.02  # a different view, not the same one redrawn
    finally:
        page.set_viewport_size(VIEWPORT)


def patience_ms() -> float:
    """A screenshot's time bound on this loaded machine (the default 30 s timed out)."""
    load = os.getloadavg()[0] / max(1, len(os.sched_getaffinity(0)))
    return 1000.0 * 60.0 * min(5.0, max(1.0, load))


def test_a_session_recorded_from_the_page_holds_every_stream_and_its_latency(
    page, stack, watcher
) -> None:
    """'record session', four flight keys each from rest, 'stop': a new MCAP file in the
    recordings directory, read by the `mcap` reader, with every stream; each key press is
    followed through every stage (hand, q, the slave, y, the master's ybar, the vehicle)."""
    from mcap.reader import make_reader

    from sessions.mcap import latency_breakdown, read_session

    before = set(stack.recordings.glob("session-*.mcap"))
    release_focus(page)
    click_button(page, "record session")
    deadline = time.monotonic() + 10.0
    while not set(stack.recordings.glob("session-*.mcap")) - before:
        assert time.monotonic() < deadline, stack.logs()
        time.sleep(0.1)
    (path,) = set(stack.recordings.glob("session-*.mcap")) - before
    time.sleep(1.0)
    page.evaluate(KEYDOWN_STAMPS)
    presses = []
    for key in ("i", "l", "k", "j"):
        presses.append(time.monotonic())
        page.keyboard.press(key)
        time.sleep(1.0)  # at rest again before the next (ONSET_REST_S)
    click_button(page, "stop")  # (back at the centre: north, east, south, west)
    deadline = time.monotonic() + 10.0
    while page.get_by_text(f"wrote {path.name}").count() == 0:
        assert time.monotonic() < deadline, stack.logs()
        time.sleep(0.2)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert {
        "/master/hand",
        "/master/q",
        "/relay/q",
        "/slave/y",
        "/relay/y",
        "/slave/state",
        "/master/state",
        "/master/status",
        "/slave/status",
        "/channel/stats",
    } <= topics
    log = read_session(path)
    rows = latency_breakdown(log)
    assert len(rows) == 4, rows  # the four keys
    t0 = int(log.meta["t0_monotonic_ns"]) * 1e-9
    wall0 = int(log.meta["t0_wall_ns"]) * 1e-9
    keydowns = page.evaluate("() => window.__keydowns")  # the page's own stamps, ms
    assert len(keydowns) == 4
    for press, down_ms, r in zip(presses, keydowns, rows, strict=True):
        # Playwright's press to the page's keydown: the headless renderer's own lag
        assert 0.0 < down_ms * 1e-3 - (wall0 + press - t0) < 2.0
        key_to_hand = wall0 + r["t_hand_s"] - down_ms * 1e-3
        assert 0.0 < key_to_hand < 1.0, (key_to_hand, r)  # the websocket and the UI loop
        for stage in ("hand to q", "q to slave", "slave to y", "y to master", "y to force"):
            # nan: not within the analysis window (a stall: with a second copy of the suite
            # beside it, one press's y came later than that); at most one press may miss it
            assert math.isnan(r[stage]) or 0.0 <= r[stage] < 1.0, (stage, r)
        # (one press may meet one of this machine's stalls)
        assert math.isnan(r["q to slave"]) or r["q to slave"] < 0.1
        assert math.isnan(r["hand to vehicle"]) or r["hand to vehicle"] < 1.0
    # channel "none": the relay injected no delay (its own statistics, whatever the load), and
    # the hop is the hub's and the loops' only: on an idle machine below the 35 ms the least
    # packaged profile adds; CI once measured 39 ms for one of the four presses, and with a
    # second copy of the suite beside it the median was 22-36 ms: a correctness bound
    q_link = watcher.stats.get().body.q  # type: ignore[union-attr]
    assert q_link.delay_mean_ms is None or q_link.delay_mean_ms < 1.0, q_link
    assert float(np.nanmedian([r["q to slave"] for r in rows])) < 0.1
    stages = ("hand to q", "q to slave", "slave to y", "y to master", "y to force",
              "hand to vehicle")  # fmt: skip
    assert sum(any(math.isnan(r[s]) for s in stages) for r in rows) <= 1, rows


GOAL_TICKED = re.compile(r"✔ (.+?) at [0-9.]+ s")


def goals_ticked(page) -> list[str]:
    """The goals the readout (the Flight folder) shows reached, in order."""
    return GOAL_TICKED.findall(page.evaluate("() => document.body.innerText"))


def flight_said(page, watcher: Watcher) -> tuple[object, ...]:
    """What a failed wait for a goal shows: the goals ticked, the vehicle's newest state
    (its failsafe, where it is) and the page's Flight folder."""
    text = page.evaluate("() => document.body.innerText")
    start = text.find("Flight")
    return goals_ticked(page), watcher.vehicle.get(), text[start : start + 600]


def wait_page_text(page, text: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in page.evaluate("() => document.body.innerText"):
            return True
        time.sleep(0.2)
    return False


def reset_the_vehicle(page, stack: Stack, watcher: Watcher) -> None:
    """Reset: the vehicle back at the start at rest, the readout's timer and goals anew."""
    start = stack.world["start"]
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))
    click_button(page, "reset the vehicle")

    def at_rest_at_start(m) -> bool:
        return math.dist(m.body.p_world_m, start) < 0.02 and math.hypot(*m.body.v_world_mps) < 0.02

    assert watcher.vehicle.wait_for(at_rest_at_start, 10.0), watcher.vehicle.get()
    assert wait_page_text(page, "0 of 5 goals", 10.0)


def test_a_recording_made_in_the_ui_replays_to_the_same_goals(page, stack, watcher) -> None:
    """Fly by keys into the column until the readout ticks "touch column", recording; the
    file the master wrote, replayed by `quadteleop replay` in virtual time, reaches the same
    goals, and replayed in the UI the readout ticks the same goals again.

    The channel is `none` for it (chosen in the panel: the loss test left 50 % loss): with
    delay or losses drawn at random, the live run and the replay draw differently (the relay's
    draws run from its start, the replay's from the recording's), so their goals could part.
    The recording's meta names the channel the relay ran (`none`), not the master's
    configured one (the scenario's paper-35ms here), so the replay rebuilds the same run."""
    from sessions.recording import read_recording

    release_focus(page)
    choose_option(page, "profile", "none")
    assert watcher.stats.wait_for(lambda m: m.body.profile_name == "none", 10.0)
    reset_the_vehicle(page, stack, watcher)
    before = set(stack.recordings.glob("*.csv"))
    master_log = stack.tmp / "master.log"
    n_started = master_log.read_text().count("recording the operator")
    click_button(page, "record")
    deadline = time.monotonic() + 5.0
    while master_log.read_text().count("recording the operator") == n_started:
        assert time.monotonic() < deadline, stack.logs()
        time.sleep(0.05)
    t_rec = time.monotonic()
    for _ in range(5):
        page.keyboard.press("i")  # 50 mm north: the vehicle flies at the column
    assert wait_hand(watcher, lambda h: h == pytest.approx((0.05, 0.0, 0.0)))
    # (generous: with a second copy of the suite beside it the touch took over 40 s)
    assert wait_page_text(page, "✔ touch column at", 120.0), flight_said(page, watcher)
    time.sleep(2.0)  # pushing on: the replay's touch, held as long, has the same margin
    page.keyboard.press("h")
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0))
    time.sleep(1.0)
    click_button(page, "stop recording")
    live_s = time.monotonic() - t_rec
    live = goals_ticked(page)
    assert live == ["touch column"], live  # the first goal only: pad 1 is never flown to
    deadline = time.monotonic() + 10.0
    while not set(stack.recordings.glob("*.csv")) - before and time.monotonic() < deadline:
        time.sleep(0.1)
    (path,) = set(stack.recordings.glob("*.csv")) - before
    rec = read_recording(path)
    assert rec.channel.name == "none" and rec.seed == 0, (rec.channel, rec.seed)
    assert rec.samples[-1][0] == pytest.approx(live_s, abs=1.0)

    # Headless, in virtual time: the same goals.
    r = subprocess.run(
        [PYTHON, "-m", "quadteleop", "replay", str(path), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout)
    assert metrics["channel"] == "none" and metrics["goals_reached"] == len(live), metrics

    # In the UI, from a fresh start: the readout ticks the same goals.
    reset_the_vehicle(page, stack, watcher)
    choose_option(page, "recordings", path.name)  # (the earlier test's recording was chosen)
    busy = "refused 'replay': replay: a recording is still being saved or loaded"
    refused = master_log.read_text().count(busy)
    click_button(page, "replay")
    deadline = time.monotonic() + 30.0
    while f"replaying {path.name}" not in master_log.read_text():
        assert time.monotonic() < deadline, stack.logs()
        if master_log.read_text().count(busy) > refused:  # its saving thread had not finished
            refused += 1
            time.sleep(0.5)
            click_button(page, "replay")
        time.sleep(0.1)
    # (generous: with a second copy of the suite beside it the touch took over 40 s)
    assert wait_page_text(page, "✔ touch column at", 120.0), flight_said(page, watcher)
    assert wait_hand(watcher, lambda h: h == (0.0, 0.0, 0.0), 20.0)  # the recording's end
    # The panel says the replay ended, and what it did (it kept "asked the master to
    # replay ..." after the end).
    said = f"replay of {path.name} finished after"
    assert wait_page_text(page, said, 20.0), page.evaluate("() => document.body.innerText")
    text = page.evaluate("() => document.body.innerText")
    assert "goals reached meanwhile: touch column" in text
    assert f"asked the master to replay {path.name}" not in text
    time.sleep(1.0)
    assert goals_ticked(page) == live


def test_the_page_says_a_process_is_gone_and_then_that_the_setup_stopped(page, stack) -> None:
    """The master killed: the status's master row says lost within 3 s and stays lost (it
    once read "lost" at 0.22 s, then "up" again). Lost is 1.5 s of silence (the slave's own
    watchdog; 1.2 s made a stall during a drag read "master lost (1 s)"), so the page says it
    1.0-1.75 s after the kill on an idle machine; with the load near 20 on two cores, the
    statuses and the page's own polling lag: 2.54 s was measured. Then the UI is stopped as
    `run` stops it when a child dies (the reason in the note file, then SIGINT): the page
    says the setup stopped, and why, where it read "slave up" under the reconnect dots. (The
    last test of the stack: it leaves the master dead and the UI stopped.)"""

    def master_row() -> str:
        text = page.evaluate("() => document.body.innerText")
        return next((line for line in text.splitlines() if line.startswith("master")), "")

    deadline = time.monotonic() + 10.0
    while "up" not in master_row() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "up" in master_row(), master_row()
    master = stack.children.pop("master")  # (killed on purpose: not checked alive after)
    master.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    while "lost" not in master_row() and time.monotonic() - t_kill < 5.0:
        time.sleep(0.05)
    took = time.monotonic() - t_kill
    master.wait(timeout=10)
    assert "lost" in master_row() and took < 3.0, (took, master_row())
    rows = []
    while time.monotonic() - t_kill < took + 3.0:
        rows.append(master_row())
        time.sleep(0.1)
    assert all("lost" in r for r in rows), rows

    stack.stop_note.write_text(f"master exited with code {master.returncode}\n")
    stack.stopped.add("webui")
    stack.children["webui"].send_signal(signal.SIGINT)
    said = "THE SETUP STOPPED: master exited with code -9"
    assert wait_page_text(page, said, 10.0), page.evaluate("() => document.body.innerText")
    assert stack.children["webui"].wait(timeout=15) == 0


def test_the_launcher_says_why_it_stops_before_it_stops_the_ui(tmp_path) -> None:
    """`run`'s supervisor writes the reason into the note the UI reads, before its SIGINT."""
    from quadteleop.launcher import Child, Supervisor
    from webui.options import STOP_NOTE_ENV

    seen = tmp_path / "seen"
    waits = (
        "import os, signal, sys, time\n"
        "def on_int(*_):\n"
        f"    open({str(seen)!r}, 'w').write(open(os.environ[{STOP_NOTE_ENV!r}]).read())\n"
        "    sys.exit(0)\n"
        "signal.signal(signal.SIGINT, on_int)\n"
        "print('ready', flush=True)\n"
        "time.sleep(30)\n"
    )
    kids = [
        Child("dies", [PYTHON, "-c", "raise SystemExit(3)"]),
        Child("ui", [PYTHON, "-c", waits]),
    ]
    sup = Supervisor(kids, lambda _line: None, note=tmp_path / "note")
    sup.start()
    deadline = time.monotonic() + 30.0
    while (exited := sup.poll()) is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert exited == "dies exited with code 3"
    time.sleep(1.0)  # (the waiting child's handler installed)
    sup.stop(exited)
    assert kids[1].proc is not None and kids[1].proc.wait(timeout=10) == 0
    assert seen.read_text() == "dies exited with code 3\n"
