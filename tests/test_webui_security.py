"""The web UI against a hostile web: foreign origins, DNS rebinding, the token, crafted GUI
values, and recordings by name only.

The attacks use real websocket clients (`websockets.sync.client`) speaking viser's own
protocol (zstd-compressed msgpack from the server, msgpack to it): they read the panel's
widgets as a browser does and send GUI updates no browser would (inf, NaN, 1e9, strings,
other properties). The web UI runs as its own process (`quadteleop webui`, zenoh listening
on a free loopback port that the test's session connects to), so that "the process must
not exit" is observed, and what it publishes on master/control, slave/control and
channel/profile is collected. The tokened page is opened in Debian's chromium.
"""

from __future__ import annotations

import http.client
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import viser
import websockets.asyncio.server
import zstandard
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.http11 import Request
from websockets.sync.client import connect

from channel.control import Replay, SetEta, StartRecording, StopRecording, StopReplay, to_json
from channel.keys import session_prefix
from channel.transport import (
    StreamPublisher,
    TransportConfig,
    declare_control_publisher,
    open_session,
    subscribe_samples,
)
from channel.wire import Kind, Rejects, decode_json
from core.modes import Feedback
from tests.browser import launch_browser, wait_rendered
from tests.records import master_status
from tests.test_webui import free_port, free_ports, release_focus
from webui.guard import (
    TOKEN_ENV,
    Admission,
    GuardError,
    RateLimitedLog,
    guard_of,
    parse_host_header,
    parse_origin,
    resolve_token,
)
from webui.gui import NO_RECORDINGS, finite_vec3, recordings_list
from webui.inputs import Checked, Refusals
from webui.serve import WebUIError, start_viser
from webui.status import Link, plain, status_markdown
from webui.stylus import clip_to_sphere

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
PROTOCOL = f"viser-v{viser.__version__}"
TOKEN = "test-token-" + "x" * 24
WORLD_ETA = 10.0  # the default world's eta (webui.world.DEFAULT_WORLD)
WORKSPACE_RADIUS_M = 0.08  # the default world's stylus workspace


# ---------------------------------------------------------------- pure parts


def request(path: str = "/", **headers: str | list[str]) -> Request:
    h = Headers()
    for name, value in headers.items():
        for v in value if isinstance(value, list) else [value]:
            h[name.replace("_", "-")] = v
    return Request(path, h)


def ws_request(path: str = "/", **headers: str | list[str]) -> Request:
    return request(path, Upgrade="websocket", Connection="Upgrade", **headers)


def admission(**kw: Any) -> Admission:
    args: dict[str, Any] = dict(
        host="127.0.0.1", port=8080, loopback=True, token=TOKEN, require_token=False
    )
    args.update(kw)
    return Admission(log=lambda _line: None, **args)


def test_host_and_origin_parse_as_browsers_send_them() -> None:
    assert parse_host_header("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_host_header("[::1]:8080") == ("::1", 8080)
    assert parse_host_header("LocalHost:8080") == ("localhost", 8080)
    assert parse_host_header("example.org") == ("example.org", None)
    for bad in ("", "a b:1", "::1:8080", "host:99999", "host:x", "h/x:1", "[::1"):
        assert parse_host_header(bad) is None, bad
    assert parse_origin("http://127.0.0.1:8080") == ("http", "127.0.0.1", 8080)
    assert parse_origin("https://UI.example") == ("https", "ui.example", 443)
    for bad in ("null", "file://x", "http://a/b", "http://a:x", "ftp://a", "http://u@a"):
        assert parse_origin(bad) is None, bad


def test_the_admission_rules() -> None:
    a = admission()
    same = "http://127.0.0.1:8080"
    assert a.check(ws_request(Host="127.0.0.1:8080", Origin=same)).reason is None
    assert a.check(ws_request(Host="localhost:8080", Origin="http://localhost:8080")).reason is None
    assert a.check(ws_request(Host="[::1]:8080", Origin="http://[::1]:8080")).reason is None
    # A foreign page, DNS rebinding, a mismatched pair, a missing or doubled header.
    assert a.check(ws_request(Host="127.0.0.1:8080", Origin="http://evil.example")).reason == (
        "origin"
    )
    rebound = ws_request(Host="evil.example:8080", Origin="http://evil.example:8080")
    assert a.check(rebound).reason == "host"
    assert a.check(request(Host="evil.example:8080")).reason == "host"  # the page too
    assert a.check(ws_request(Host="127.0.0.1:8080", Origin="http://localhost:8080")).reason
    assert a.check(ws_request(Host="127.0.0.1:9999", Origin="http://127.0.0.1:9999")).reason
    assert a.check(ws_request(Origin=same)).reason == "host"
    assert a.check(ws_request(Host=["127.0.0.1:8080", "evil.example"], Origin=same)).reason
    assert a.check(ws_request(Host="127.0.0.1:8080", Origin="null")).reason == "origin"
    # No Origin: the page is served (a navigation), a websocket needs the token.
    assert a.check(request(Host="127.0.0.1:8080")).reason is None
    assert a.check(ws_request(Host="127.0.0.1:8080")).reason == "no-origin"
    assert a.check(ws_request(f"/?token={TOKEN}", Host="127.0.0.1:8080")).reason is None
    assert a.check(ws_request("/?token=nope", Host="127.0.0.1:8080")).reason == "token"
    # A token never excuses a foreign origin.
    evil = ws_request(f"/?token={TOKEN}", Host="127.0.0.1:8080", Origin="http://evil.example")
    assert a.check(evil).reason == "origin"


def test_the_token_when_required_by_query_or_by_path_never_by_cookie() -> None:
    a = admission(require_token=True)
    host = {"Host": "127.0.0.1:8080"}
    same = {**host, "Origin": "http://127.0.0.1:8080"}
    assert a.check(request(**host)).reason == "token"
    assert a.check(ws_request(**same)).reason == "token"
    # The printed URL's page goes to the token's path, the other query kept; relative, so
    # that a proxy's own path prefix is kept.
    v = a.check(request(f"/?token={TOKEN}", **host))
    assert v.reason is None and v.redirect == f"./{TOKEN}/"
    v = a.check(request(f"/?darkMode&token={TOKEN}", **host))
    assert v.redirect == f"./{TOKEN}/?darkMode="
    assert a.check(request(f"/{TOKEN}", **host)).redirect == f"./{TOKEN}/"
    assert a.check(request(f"/a/b.html?token={TOKEN}", **host)).redirect == f"../{TOKEN}/a/b.html"
    assert a.check(request(f"/{TOKEN}/a/?token={TOKEN}", **host)).redirect == f"../../{TOKEN}/a/"
    # Under the token's path, viser is given the path without it.
    v = a.check(request(f"/{TOKEN}/", **host))
    assert v.reason is None and v.redirect is None and v.path == "/"
    assert a.check(request(f"/{TOKEN}/x/y.js?v=1", **host)).path == "/x/y.js?v=1"
    # viser's client opens its websocket at the page's URL, the query and last / cut off.
    v = a.check(ws_request(f"/{TOKEN}", **same))
    assert v.reason is None and v.redirect is None and v.path == "/"
    assert a.check(ws_request(f"/?token={TOKEN}", **same)).redirect is None  # a script's
    assert a.check(ws_request(f"/{TOKEN}x", **same)).reason == "token"
    assert a.check(ws_request(f"/x/{TOKEN}", **same)).reason == "token"
    assert a.check(request(f"/{TOKEN[:-1]}/", **host)).reason == "token"
    # A cookie, which every server of the host receives, never admits.
    cookie = {"Cookie": f"other=1; quadteleop-token-8080={TOKEN}"}
    assert a.check(ws_request(**same, **cookie)).reason == "token"
    assert a.check(request("/assets/x.js", **host, **cookie)).reason == "token"
    assert a.has_old_cookie(request("/", **host, **cookie))
    assert not a.has_old_cookie(request("/", **host, Cookie=f"quadteleop-token-9090={TOKEN}"))
    assert a.expired_cookie_header() == (
        "quadteleop-token-8080=; Path=/; Max-Age=0; HttpOnly; SameSite=Strict"
    )
    assert a.url() == f"http://127.0.0.1:8080/?token={TOKEN}"
    assert admission().url() == "http://127.0.0.1:8080/"
    # Without --require-token the page is served at / too, and the token's path still works.
    assert admission().check(request(**host)).path is None
    assert admission().check(request(f"/{TOKEN}/", **host)).path == "/"


def test_beyond_loopback_the_names_are_the_listen_address_and_the_allowed_ones() -> None:
    a = admission(
        host="192.168.1.10",
        loopback=False,
        require_token=True,
        allow_origins=("https://ui.lab.example", "http://proxy.example:9000"),
    )
    tok = f"/?token={TOKEN}"
    assert a.check(request(tok, Host="192.168.1.10:8080")).reason is None
    assert a.check(request(tok, Host="127.0.0.1:8080")).reason == "host"
    assert a.check(request(tok, Host="ui.lab.example")).reason is None
    assert a.check(request(tok, Host="ui.lab.example:443")).reason is None
    proxied = ws_request(tok, Host="ui.lab.example", Origin="https://ui.lab.example")
    assert a.check(proxied).reason is None
    other = ws_request(tok, Host="192.168.1.10:8080", Origin="http://proxy.example:9000")
    assert a.check(other).reason is None
    assert a.check(ws_request(tok, Host="proxy.example:9000", Origin="http://x:9000")).reason
    with pytest.raises(GuardError, match="--allow-origin 'ui.example'"):
        admission(allow_origins=("ui.example",))


def test_the_token_comes_from_the_environment_or_is_random() -> None:
    assert resolve_token({TOKEN_ENV: TOKEN}) == TOKEN
    a, b = resolve_token({}), resolve_token({})
    assert a != b and len(a) >= 32
    for bad in ("short", "x" * 20 + " y", "x" * 20 + ";", "é" * 20):
        with pytest.raises(GuardError, match=TOKEN_ENV):
            resolve_token({TOKEN_ENV: bad})


def test_refusal_logs_are_rate_limited() -> None:
    lines: list[str] = []
    log = RateLimitedLog(lines.append, lines=3, per_s=0.3)
    for i in range(50):
        log(f"line {i}")
    assert lines == ["line 0", "line 1", "line 2"]
    time.sleep(0.35)
    log("later")
    assert lines[3:] == ["later (47 similar lines suppressed)"]

    def broken(_line: str) -> None:
        raise OSError("stderr closed")

    RateLimitedLog(broken)("never raises")


class FakeHandle:
    def __init__(self, label: str, value: Any) -> None:
        self.label, self.value = label, value


class FakeNote:
    content = ""


def test_a_checked_number_refuses_and_resets_instead_of_clamping() -> None:
    refusals, note = Refusals(lambda _line: None), FakeNote()
    h = FakeHandle("eta (1/s)", 10.0)
    c = Checked(h, refusals, note, bounds=(0.1, 100.0))
    h.value = 20.0
    assert c.read() == 20.0 and refusals.total == 0
    for bad in (math.inf, -math.inf, math.nan, 1e9, -1.0, "abc", None, True, [1.0]):
        h.value = bad
        assert c.read() == 20.0  # the last good value
        assert h.value == 20.0  # the widget reset to it
    assert refusals.counts() == {"eta (1/s)": 9}
    refusals.show_notes()
    assert note.content.startswith("**refused** eta \\(1/s\\) = ") and "last good" in note.content
    d = Checked(FakeHandle("profile", "none"), refusals, note, options=("none", "custom"))
    d.handle.value = "<img src=x onerror=alert(1)>"
    assert d.read() == "none" and refusals.counts()["profile"] == 1
    refusals.show_notes()
    assert "<" not in note.content  # viser renders raw HTML in markdown: never echo it
    b = Checked(FakeHandle("mass adaptation", True), refusals, note, boolean=True)
    b.handle.value = "yes"
    assert b.read() is True
    t = Checked(FakeHandle("name", "a"), refusals, note, max_len=5)
    t.handle.value = "abcdefgh"
    assert t.read() == "a"


def test_positions_and_recording_lists_from_the_network() -> None:
    assert finite_vec3([1, 2, 3]) == (1.0, 2.0, 3.0)
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [1, 2], ["a", 0, 0], None, "abc"):
        assert finite_vec3(bad) is None
    assert clip_to_sphere((1e308, 1e308, 1e308), 0.08) == pytest.approx((0.0462,) * 3, rel=1e-3)
    assert recordings_list(["b.csv", "a-1_2.csv"]) == ("b.csv", "a-1_2.csv")
    assert recordings_list([]) == ()
    for bad in (
        "a.csv",
        ["../x.csv"],
        ["a.txt"],
        [".a.csv"],
        ["a b.csv"],
        [1],
        ["x.csv"] * 51,
        ["a" * 122 + ".csv"],
        {"a.csv": 1},
    ):
        assert recordings_list(bad) is None, bad


def test_the_status_shows_what_the_nodes_rejected_and_refused() -> None:
    master = Link(
        {
            "device": "stylus",
            "feedback": int(Feedback.STALE),
            "y_age_s": 2.34,
            "rejects": {"y": {"seq_jump": 2, "range": 1}, "hand": {"non_finite": 4}},
            "hand_clamped": 7,
            "refused": {"cmd": "record", "reason": "path not allowed"},
            "refusals": 2,
            "recording": "op-20240101.csv",
        },
        0.2,
    )
    slave = Link({"rejects": {"q": {"seq_jump": 2, "range": 1}}, "q_clamped": 3}, 0.2)
    channel = Link({"rejects": {"bad_magic": 5}, "overflow": 6, "in_flight": 12}, 0.2)
    text = status_markdown(
        master,
        slave,
        channel,
        0.1,
        0,
        ui_refused={"origin": 2, "host": 1},
        gui_refused={"eta (1/s)": 4},
    )
    assert text.startswith("**FEEDBACK STALE for 2.3 s**")
    assert "y: 3 rejected (seq\\_jump 2, range 1)" in text
    assert "hand: 4 rejected (non\\_finite 4)" in text and "hand targets clamped 7" in text
    assert "**master refused** 2 commands, latest record: path not allowed" in text
    assert "**slave** q: 3 rejected (seq\\_jump 2, range 1); q clamped 3" in text
    assert "**channel** 5 rejected (bad\\_magic 5); overflow 6" in text
    assert "12 samples held for their delay" in text and "recording op\\-20240101\\.csv" in text
    assert "**this UI refused** 3 connections (origin 2, host 1); 4 GUI values" in text
    assert "no y" in status_markdown(
        Link({"feedback": int(Feedback.NONE)}, 0.1), slave, channel, 0.1, 0
    )


JUNK: list[Any] = [
    None,
    True,
    -1,
    1.5,
    math.nan,
    math.inf,
    "<script>alert(1)</script>",
    [1, "a", None],
    {"a": "b"},
    {"q": {"x": "y", "z": -3, "w": math.nan, "ok": 2}},
    {1: 2},
]
FIELDS = (
    "rejects",
    "feedback",
    "y_age_s",
    "hand_clamped",
    "q_clamped",
    "refused",
    "refusals",
    "overflow",
    "in_flight",
    "recording",
    "replay_done",
    "device",
    "timing",
    "profile",
    "q",
    "y",
    "final",
)


def test_status_fields_of_the_wrong_type_are_ignored_never_raise() -> None:
    for junk in JUNK:
        body = dict.fromkeys(FIELDS, junk)
        link = Link(body, 0.1)
        text = status_markdown(link, link, link, 0.1, 1, gui_refused={"x": 1})
        assert "<script>" not in text and "**this UI refused**" in text
    assert plain("<b>a_b</b>") == "&lt;b&gt;a\\_b&lt;/b&gt;"  # no markup, the text kept


# ---------------------------------------------------------------- the hook in viser


def test_the_guard_stands_in_front_of_vísers_only_server() -> None:
    """Fails if a viser upgrade serves its page or websocket some other way."""
    port = free_port()
    a = admission(port=port)
    server = start_viser("127.0.0.1", port, label="guard test", admission=a)
    try:
        assert guard_of(server) is a
        loop = server._websock_server._background_event_loop
        import gc

        servers = [
            o
            for o in gc.get_objects()
            if isinstance(o, websockets.asyncio.server.Server) and o.loop is loop
        ]
        assert len(servers) == 1 and servers[0].process_request.quadteleop_guard is a
        with pytest.raises(InvalidStatus) as exc:
            connect(f"ws://127.0.0.1:{port}/", origin="http://evil.example", open_timeout=5)
        assert exc.value.response.status_code == 403
        with connect(
            f"ws://127.0.0.1:{port}/",
            origin=f"http://127.0.0.1:{port}",
            open_timeout=5,
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
        ):
            pass
        status, _ = http_get(port, "/", Host=f"evil.example:{port}")
        assert status == 403
        assert http_get(port, "/")[0] == 200
        assert a.counts() == {"origin": 1, "host": 1}
    finally:
        server.stop()


def test_when_the_guard_cannot_be_installed_the_ui_does_not_start(monkeypatch) -> None:
    """Fail closed: if viser's server cannot be found (a viser upgrade), no UI at all."""
    import webui.guard

    monkeypatch.setattr(webui.guard, "_servers_of", lambda loop: [])
    port = free_port()
    with pytest.raises(WebUIError, match="cannot guard viser's web server"):
        start_viser("127.0.0.1", port, label="x", admission=admission(port=port))
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0  # stopped, nothing listens


# ---------------------------------------------------------------- a web UI process


def http_get(port: int, path: str, **headers: str) -> tuple[int, dict[str, str]]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers={k.replace("_", "-"): v for k, v in headers.items()})
        r = conn.getresponse()
        r.read()
        return r.status, {k.lower(): v for k, v in r.getheaders()}
    finally:
        conn.close()


class Collector:
    """Every JSON message published on one key."""

    def __init__(self, session, key: str) -> None:
        self.messages: list[dict] = []
        self._lock = threading.Lock()

        def on_sample(sample) -> None:
            msg = decode_json(sample.payload.to_bytes(), Rejects())
            if msg is not None:
                with self._lock:
                    self.messages.append(msg.body)

        self.subscriber = session.declare_subscriber(key, on_sample)

    def all(self) -> list[dict]:
        with self._lock:
            return list(self.messages)

    def wait_for(self, predicate, timeout_s: float = 10.0) -> dict | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.all():
                if predicate(m):
                    return m
            time.sleep(0.05)
        return None


class UiProcess:
    """`quadteleop webui` alone, zenoh listening on a free port; the test's session on it."""

    def __init__(self, tmp: Path, *extra: str, token: str | None = None) -> None:
        self.port, self.zport = free_ports(2)
        self.prefix = session_prefix(f"sec{self.zport}")
        self.log_path = tmp / "webui.log"
        env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
        if token is not None:
            env[TOKEN_ENV] = token
        else:
            extra = ("--no-token", *extra)  # the origin and GUI checks on their own
        cmd = [PYTHON, "-m", "quadteleop", "webui", "--listen", f"tcp/127.0.0.1:{self.zport}",
               "--port", str(self.port), "--prefix", self.prefix, *extra]  # fmt: skip
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env
            )
        deadline = time.monotonic() + 30.0
        while "webui: open" not in self.log():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"the web UI did not start\n{self.log()}")
            time.sleep(0.05)
        cfg = TransportConfig(connect=(f"tcp/127.0.0.1:{self.zport}",), prefix=self.prefix)
        self.session = open_session(cfg)
        self.keys = cfg.keys
        self.master_control = Collector(self.session, self.keys.master_control)
        self.slave_control = Collector(self.session, self.keys.slave_control)
        self.profiles = Collector(self.session, self.keys.channel_profile)
        self.same_origin = f"http://127.0.0.1:{self.port}"

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        self.session.close()
        if self.proc.poll() is None:
            self.proc.send_signal(2)
        try:
            return self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def decode_frame(frame: bytes) -> list[dict]:
    inner = int.from_bytes(frame[0:8], "little")
    size = int.from_bytes(frame[8:16], "little")
    raw = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + size], max_output_size=inner)
    return msgspec.msgpack.decode(raw)["messages"]


class RawClient:
    """A websocket client speaking viser's protocol, as a crafted page or script would."""

    def __init__(self, port: int, path: str = "/", **kw: Any) -> None:
        self.ws = connect(
            f"ws://127.0.0.1:{port}{path}",
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
            open_timeout=10,
            max_size=None,
            **kw,
        )
        self.uuid: dict[str, str] = {}  # label -> uuid
        self.values: dict[str, Any] = {}  # uuid -> value as the server last sent it
        self.updates: dict[str, int] = {}  # uuid -> value updates received
        self.markdown: dict[str, str] = {}  # uuid -> content
        self.handle_name: str | None = None
        self.pump(until=lambda: "eta (1/s)" in self.uuid and self.handle_name, timeout_s=15)
        # As a browser does first: viser counts a client (and runs button callbacks for it)
        # once it has reported its camera.
        self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": [0.0, 0.0, 5.0],
                "fov": 1.3,
                "near": 0.01,
                "far": 1000.0,
                "image_height": 720,
                "image_width": 1200,
                "look_at": [0.0, 0.0, 0.0],
                "up_direction": [0.0, 0.0, -1.0],
            }
        )

    def pump(self, until=None, timeout_s: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            try:
                frame = self.ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            for m in decode_frame(frame):  # type: ignore[arg-type]
                self._take(m)
        return until is not None and bool(until())

    def _take(self, m: dict) -> None:
        kind, props = m.get("type", ""), m.get("props")
        if kind == "TransformControlsMessage":
            self.handle_name = m["name"]
        if isinstance(props, dict) and "uuid" in m:
            if "label" in props:
                self.uuid[props["label"]] = m["uuid"]
            if "value" in m:
                self.values[m["uuid"]] = m["value"]
            if kind == "GuiMarkdownMessage":
                self.markdown[m["uuid"]] = props.get("_markdown", "")
        if kind == "GuiUpdateMessage":
            u = m["updates"]
            if "value" in u:
                self.values[m["uuid"]] = u["value"]
                self.updates[m["uuid"]] = self.updates.get(m["uuid"], 0) + 1
            if "_markdown" in u:  # viser's name of a markdown's (parsed) content
                self.markdown[m["uuid"]] = u["_markdown"]

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def set(self, label: str, updates: dict) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": self.uuid[label], "updates": updates})

    def refused_echo(self, label: str, value: Any) -> None:
        """Send `value` for `label`; when viser can store it, wait for the reset echo."""
        uuid = self.uuid[label]
        n0 = self.updates.get(uuid, 0)
        self.set(label, {"value": value})
        # A string never reaches viser's cast now (refused as the wrong type): no reset echo.
        castable = isinstance(value, float) and label in NUMBER_FIELDS
        if castable:
            assert self.pump(until=lambda: self.updates.get(uuid, 0) > n0, timeout_s=5.0), (
                f"{label} = {value!r} was not reset"
            )
        else:
            self.pump(timeout_s=0.05)

    def drag(self, position: list[Any]) -> None:
        self.send(
            {
                "type": "TransformControlsUpdateMessage",
                "name": self.handle_name,
                "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": position,
                "owner": "",
            }
        )

    def status(self) -> str:
        for text in self.markdown.values():
            if "| | link |" in text:  # the status's table of links (its details are folded)
                return text
        return ""

    def close(self) -> None:
        self.ws.close()


def refused_counts(text: str) -> tuple[int, int]:
    """(connections, GUI values) this UI refused, from its status text."""
    c = re.search(r"(\d+) connections", text)
    v = re.search(r"(\d+) GUI values", text)
    return int(c.group(1)) if c else 0, int(v.group(1)) if v else 0


def ws_status(port: int, path: str = "/", **kw: Any) -> int:
    """101 if the websocket opens, else the HTTP status of the refusal."""
    try:
        with connect(
            f"ws://127.0.0.1:{port}{path}",
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
            open_timeout=10,
            **kw,
        ):
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code


def rebound_ws_status(port: int, host: str) -> int:
    """A websocket as a DNS-rebound page opens it: to this server, naming `host`."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    try:
        with connect(
            f"ws://{host}/",
            sock=sock,
            origin=f"http://{host}",
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
            open_timeout=10,
        ):
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code


@pytest.fixture(scope="module")
def ui(tmp_path_factory) -> Iterator[UiProcess]:
    p = UiProcess(
        tmp_path_factory.mktemp("webui_sec"), "--allow-origin", "http://proxy.example:9000"
    )
    try:
        yield p
        assert p.alive(), p.log()
    finally:
        code = p.stop()
    assert code == 0, p.log()


def test_a_foreign_origin_is_refused_and_the_same_origin_served(ui: UiProcess) -> None:
    port = ui.port
    assert ws_status(port, origin="http://evil.example") == 403
    assert ws_status(port, origin=f"http://evil.example:{port}") == 403
    assert ws_status(port, origin=ui.same_origin) == 101
    assert ws_status(port, origin=f"http://localhost:{port}") == 403  # Host 127.0.0.1
    assert ws_status(port, origin="http://proxy.example:9000") == 101  # --allow-origin
    assert ws_status(port) == 403  # no Origin, no token
    assert "refused websocket from 127.0.0.1: Origin 'http://evil.example'" in ui.log()


def test_a_rebinding_host_is_refused_for_the_page_and_the_websocket(ui: UiProcess) -> None:
    port = ui.port
    assert rebound_ws_status(port, f"evil.example:{port}") == 403
    assert http_get(port, "/", Host=f"evil.example:{port}")[0] == 403
    assert http_get(port, "/")[0] == 200
    assert rebound_ws_status(port, f"localhost:{port}") == 101
    assert rebound_ws_status(port, "proxy.example:9000") == 101  # the allowed origin's host


def test_another_local_user_with_a_forged_origin_needs_the_token(tmp_path) -> None:
    """Red-team finding: a script of another user sent the UI's own Origin and flew; the
    token is now required on loopback too (only --no-token drops it, on loopback only)."""
    p = UiProcess(tmp_path, token=TOKEN)
    try:
        same = f"http://127.0.0.1:{p.port}"
        assert ws_status(p.port, origin=same) == 403
        assert ws_status(p.port, f"/?token={TOKEN}", origin=same) == 101
    finally:
        assert p.stop() == 0, p.log()


def test_a_client_without_origin_needs_the_token(tmp_path) -> None:
    p = UiProcess(tmp_path, token=TOKEN)
    try:
        assert ws_status(p.port) == 403
        assert ws_status(p.port, f"/?token={TOKEN}") == 101
        assert ws_status(p.port, "/?token=not-the-token") == 403
        assert ws_status(p.port, f"/{TOKEN}") == 101
        cookie = {"Cookie": f"quadteleop-token-{p.port}={TOKEN}"}
        assert ws_status(p.port, additional_headers=cookie) == 403  # never by a cookie
        assert http_get(p.port, "/")[0] == 403  # the page needs it too, also on loopback
        assert http_get(p.port, f"/?token={TOKEN}")[0] == 303
        assert http_get(p.port, f"/{TOKEN}/")[0] == 200
    finally:
        assert p.stop() == 0, p.log()


NUMBER_FIELDS = (
    "eta (1/s)",
    "K (N/m)",
    "K1 (N/m)",
    "B (N s/m)",
    "delay (ms)",
    "jitter (ms)",
    "loss (%)",
    "burst (samples)",
    "key step (mm)",
)
BAD_NUMBERS: tuple[Any, ...] = (
    math.inf,
    -math.inf,
    math.nan,
    1e9,
    -1e9,
    "abc",
    "inf",
    "12",  # viser would cast it to 12.0, in range: refused as the wrong type (red team)
    True,  # viser would cast it to 1.0
    [1.0],
    None,
)


def test_crafted_gui_values_are_refused_counted_and_never_end_the_process(
    ui: UiProcess,
) -> None:
    c = RawClient(ui.port, origin=ui.same_origin)
    try:
        sent = 0
        for label in NUMBER_FIELDS:
            good = c.values[c.uuid[label]]
            for bad in BAD_NUMBERS:
                c.refused_echo(label, bad)
                sent += 1
            assert c.values[c.uuid[label]] == good, label  # shown again as it was
            assert ui.alive(), ui.log()
        # Dropdowns, button groups, other properties than the value.
        for label, value in (("profile", "no-such-profile"), ("profile", 5.0)):
            c.refused_echo(label, value)
            sent += 1
        for label, value in (("operator", "rm -rf"), ("replay", "../../etc/passwd")):
            c.set(label, {"value": value})
            sent += 1
        for updates in ({"max": 1e9, "value": 1e9}, {"update_cb": []}, {"min": -1.0}):
            c.set("eta (1/s)", updates)
            sent += 1
        # The drag handle: non-finite poses are refused, far ones clamped to the workspace.
        for position in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0]):
            c.drag(position)
            sent += 1
        c.drag([1e300, 1e300, -1e300])
        hand = subscribe_samples(ui.session, ui.keys.master_hand, Kind.HAND_TARGET)
        assert hand.wait_for(lambda m: math.dist(m.values, (0, 0, 0)) > 0.07, 5.0)
        assert math.dist(hand.get().values, (0, 0, 0)) <= WORKSPACE_RADIUS_M + 1e-12  # type: ignore[union-attr]
        assert ui.alive(), ui.log()

        # Nothing out of bounds went out: no gains, no profile, no odd command at all.
        assert [m for m in ui.slave_control.all() if m.get("type") == "set_eta"] == []
        assert [m for m in ui.master_control.all() if m.get("type") == "set_coupling"] == []
        assert ui.profiles.all() == []
        assert all(m.get("type") in ("start_recording", "stop_recording", "replay", "stop_replay")
                   for m in ui.master_control.all()) and not any(
            "name" in m or "path" in m for m in ui.master_control.all()
        )  # fmt: skip

        # Counted, on the panel and in the log.
        assert c.pump(until=lambda: refused_counts(c.status())[1] >= sent, timeout_s=5.0), (
            sent,
            c.status(),
        )
        assert refused_counts(c.status())[1] == sent, (sent, c.status())
        assert "refused GUI value eta (1/s) = inf: not finite" in ui.log()

        # And the panel still works: a good eta is sent to the slave.
        c.set("eta (1/s)", {"value": 20.0})
        assert ui.slave_control.wait_for(lambda m: m == to_json(SetEta(20.0))), (
            ui.slave_control.all()
        )
        c.set("eta (1/s)", {"value": WORLD_ETA})
    finally:
        c.close()
    # What viser itself cannot decode closes that one connection, never the process.
    for frame in (
        {"type": "TransformControlsUpdateMessage", "name": "x", "wxyz": [1, 0, 0, 0],
         "position": ["a", 0.0, 0.0], "owner": ""},
        {"type": "NoSuchMessage"},
    ):  # fmt: skip
        bad = RawClient(ui.port, origin=ui.same_origin)
        bad.send(frame)
        with pytest.raises(ConnectionClosed):
            bad.pump(timeout_s=5.0)
        bad.close()
    with RawClient(ui.port, origin=ui.same_origin).ws as ws:
        ws.send(b"not msgpack")
        with pytest.raises(ConnectionClosed):
            for _ in range(100):
                ws.recv(timeout=5.0)
    time.sleep(0.5)
    assert ui.alive(), ui.log()


# ---------------------------------------------------------------- the token, in chromium


@pytest.fixture(scope="module")
def tokened(tmp_path_factory) -> Iterator[UiProcess]:
    p = UiProcess(tmp_path_factory.mktemp("webui_token"), token=TOKEN)  # the default
    try:
        yield p
        assert p.alive(), p.log()
    finally:
        code = p.stop()
    assert code == 0, p.log()


def test_with_require_token_the_page_and_websocket_need_it(tokened: UiProcess) -> None:
    port, same = tokened.port, tokened.same_origin
    assert f"webui: open http://127.0.0.1:{port}/?token={TOKEN}" in tokened.log()
    # printed once, with its token (viser's banner, which shows it without, is not)
    assert tokened.log().count(f"127.0.0.1:{port}") == 1, tokened.log()
    assert http_get(port, "/")[0] == 403
    assert http_get(port, "/?token=wrong-token-wrong-token")[0] == 403
    # The printed URL's page is sent to the token's path (no cookie: it would reach every
    # server of the host), where the UI is served.
    status, headers = http_get(port, f"/?token={TOKEN}")
    assert status == 303 and headers["location"] == f"./{TOKEN}/"
    assert "set-cookie" not in headers and headers["cache-control"] == "no-store"
    assert headers["referrer-policy"] == "no-referrer"
    status, headers = http_get(port, f"/{TOKEN}/")
    assert status == 200 and headers["content-type"].startswith("text/html")
    assert "set-cookie" not in headers
    assert http_get(port, f"/{TOKEN}/no-such-file")[0] == 404  # viser's own answer
    # Never framed by another site (clickjacking), the token never in a Referer.
    assert headers["x-frame-options"] == "DENY"
    assert headers["content-security-policy"] == "frame-ancestors 'none'"
    assert headers["referrer-policy"] == "no-referrer"
    assert ws_status(port, origin=same) == 403
    assert ws_status(port, f"/?token={TOKEN}", origin=same) == 101
    assert ws_status(port, f"/{TOKEN}", origin=same) == 101
    cookie = {"Cookie": f"quadteleop-token-{port}={TOKEN}"}
    assert ws_status(port, origin=same, additional_headers=cookie) == 403
    assert ws_status(port, f"/?token={TOKEN}", origin="http://evil.example") == 403
    assert ws_status(port, f"/{TOKEN}", origin="http://evil.example") == 403


@pytest.mark.browser
def test_the_tokened_page_works_in_chromium_record_and_replay_by_name(
    tokened: UiProcess, tmp_path
) -> None:
    from playwright.sync_api import sync_playwright

    port = tokened.port
    status_pub = StreamPublisher(
        declare_control_publisher(tokened.session, tokened.keys.master_status)
    )
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = launch_browser(pw, profile)
        ctx.set_default_timeout(90_000)  # swiftshader on two shared cores: screenshots too
        try:
            page = ctx.new_page()
            sockets: list[str] = []
            page.on("websocket", lambda ws: sockets.append(ws.url))
            assert page.goto(f"http://127.0.0.1:{port}/").status == 403  # type: ignore[union-attr]
            assert page.goto(f"http://127.0.0.1:{port}/?token={TOKEN}").status == 200  # type: ignore[union-attr]
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("Browser stylus").wait_for(timeout=60_000)
            colours = wait_rendered(page, timeout_s=60.0)
            assert colours > 200, f"canvas shows {colours} colours"
            # viser's client opens its websocket at the page's URL, under the token's path;
            # no cookie holds the token.
            assert page.url.startswith(f"http://127.0.0.1:{port}/{TOKEN}/"), page.url
            assert sockets and all(u == f"ws://127.0.0.1:{port}/{TOKEN}" for u in sockets)
            assert ctx.cookies() == []

            # A control works: eta typed into the panel reaches the slave.
            field = page.get_by_label("eta (1/s)", exact=True)
            field.fill("12.5")
            field.press("Tab")
            release_focus(page)
            assert tokened.slave_control.wait_for(lambda m: m == to_json(SetEta(12.5)))

            # Record and stop: commands without a path.
            page.get_by_role("button", name="record", exact=True).click()
            assert tokened.master_control.wait_for(lambda m: m == to_json(StartRecording()))
            page.get_by_role("button", name="stop recording", exact=True).click()
            assert tokened.master_control.wait_for(lambda m: m == to_json(StopRecording()))

            # The master lists its recordings; the dropdown follows; Replay sends the name.
            names = ["op-2.csv", "op-1.csv"]
            bad = to_json(master_status(recordings=("../../etc/passwd.csv",)))
            for _ in range(3):
                status_pub.put_json(to_json(master_status(recordings=tuple(names))))
                time.sleep(0.2)
            dropdown = page.get_by_label("recordings", exact=True)
            deadline = time.monotonic() + 10.0
            while dropdown.input_value() != "op-2.csv" and time.monotonic() < deadline:
                time.sleep(0.1)
            assert dropdown.input_value() == "op-2.csv"  # newest first
            status_pub.put_json(bad)  # a malformed list is ignored
            time.sleep(0.5)
            dropdown.click()
            page.get_by_role("option", name="op-1.csv", exact=True).click()
            release_focus(page)
            time.sleep(0.5)
            page.get_by_role("button", name="replay", exact=True).click()
            assert tokened.master_control.wait_for(lambda m: m == to_json(Replay("op-1.csv"))), (
                tokened.master_control.all()
            )
            page.get_by_role("button", name="stop replay", exact=True).click()
            assert tokened.master_control.wait_for(lambda m: m == to_json(StopReplay()))
            assert not any("path" in m for m in tokened.master_control.all())
            page.screenshot(path=str(tmp_path / "tokened.png"))
        finally:
            ctx.close()
    assert NO_RECORDINGS not in [m.get("name") for m in tokened.master_control.all()]


def test_huge_and_undecodable_messages_cost_a_bounded_log_and_no_memory(tmp_path) -> None:
    """Red-team findings: 10 MB messages grew the UI by 80 MB each, for good, and each
    undecodable message wrote a 13-line traceback."""
    p = UiProcess(tmp_path, token=TOKEN)
    try:
        rss0 = _rss_kb(p.proc.pid)
        url = f"ws://127.0.0.1:{p.port}/?token={TOKEN}"
        for _ in range(5):
            with connect(url, subprotocols=[PROTOCOL], open_timeout=10, max_size=None) as ws:  # type: ignore[list-item]
                try:
                    ws.send(b"\x91" + b"\xc0" * (10 * 1024 * 1024))  # a 10 MB msgpack array
                    ws.recv(timeout=5.0)
                except (ConnectionClosed, TimeoutError):
                    pass
        log_before = p.log().count("\n")
        for _ in range(200):
            with connect(url, subprotocols=[PROTOCOL], open_timeout=10) as ws:  # type: ignore[list-item]
                try:
                    ws.send(b"\xff\xfe not msgpack")
                    ws.recv(timeout=0.2)
                except (ConnectionClosed, TimeoutError):
                    pass
        assert p.alive(), p.log()
        assert p.log().count("\n") - log_before <= 20, p.log()[-2000:]
        assert "Traceback" not in p.log()
        assert _rss_kb(p.proc.pid) - rss0 < 100_000  # < 100 MB, after 50 MB offered
    finally:
        assert p.stop() == 0, p.log()


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")
