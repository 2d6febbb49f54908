"""The UI's token reaches the UI only: another local server, loaded in the same browser after
the UI, never receives it (issue 19, item 3).

Cookies are scoped by host, not port: a token kept in a cookie for 127.0.0.1 is sent to every
server on 127.0.0.1, and the pages that server serves make the browser's own images and
fetches same-site, so SameSite=Strict does not hold it back. The test loads the tokened UI in
Debian's chromium as an operator does (the printed URL), lets it run, then loads pages of a
second server on another port of 127.0.0.1, a plain http.server that records every request
line and header it receives: a navigation typed in a new tab, an <img> and a fetch of that
page, and a link clicked in the UI's own page that the other server redirects.
"""

from __future__ import annotations

import http.server
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from tests.test_webui import free_port, launch_browser
from tests.test_webui_security import TOKEN, UiProcess

pytestmark = pytest.mark.browser  # a tier: `make test-fast` leaves it out

PNG_1X1 = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082"
)
OTHER_PAGE = b"""<!doctype html><html><head><title>other</title></head><body>
<img id="img" src="/img.png" onload="document.body.dataset.img = 'loaded'">
<script>
fetch("/fetch", {credentials: "include"})
  .then((r) => r.text())
  .then((t) => { document.body.dataset.fetched = t; });
</script></body></html>"""


@dataclass(frozen=True)
class Seen:
    """One request the other server received."""

    request_line: str  # method, URL (path and query) and version, as sent
    headers: tuple[tuple[str, str], ...]  # every header, in order


class OtherServer(http.server.ThreadingHTTPServer):
    """Another local user's web server: it records every request it receives."""

    def __init__(self, port: int) -> None:
        super().__init__(("127.0.0.1", port), _Recording)
        self.seen: list[Seen] = []
        self.lock = threading.Lock()

    def requests(self) -> list[Seen]:
        with self.lock:
            return list(self.seen)

    def paths(self) -> list[str]:
        return [s.request_line.split(" ")[1] for s in self.requests()]


class _Recording(http.server.BaseHTTPRequestHandler):
    server: OtherServer

    def do_GET(self) -> None:
        with self.server.lock:
            self.server.seen.append(Seen(self.requestline, tuple(self.headers.items())))
        path = self.path.partition("?")[0]
        if path == "/redirect":
            self._reply(302, b"", "text/plain", Location="/page?via=redirect")
        elif path == "/page":
            self._reply(200, OTHER_PAGE, "text/html")
        elif path == "/img.png":
            self._reply(200, PNG_1X1, "image/png")
        elif path == "/fetch":
            self._reply(200, b"fetched", "text/plain")
        else:
            self._reply(404, b"", "text/plain")

    def _reply(self, status: int, body: bytes, mime: str, **headers: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", mime)
        self.send_header("Content-Length", str(len(body)))
        for name, value in headers.items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture()
def other() -> Iterator[OtherServer]:
    server = OtherServer(free_port())
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


@pytest.fixture(scope="module")
def ui(tmp_path_factory) -> Iterator[UiProcess]:
    p = UiProcess(tmp_path_factory.mktemp("webui_token_scope"), token=TOKEN)
    try:
        yield p
        assert p.alive(), p.log()
    finally:
        code = p.stop()
    assert code == 0, p.log()


def wait_until(predicate, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return bool(predicate())


def leaks(seen: list[Seen], token: str) -> list[str]:
    """Where the token (or a cookie of this UI) shows in what the other server received."""
    found = []
    for s in seen:
        if token in s.request_line:
            found.append(f"URL: {s.request_line}")
        for name, value in s.headers:
            if token in value or "quadteleop" in value.lower():
                found.append(f"{s.request_line.split(' ')[1]}: {name}: {value}")
    return found


def load_other_page(page, other: OtherServer, path: str) -> None:
    page.goto(f"http://127.0.0.1:{other.server_port}{path}")
    page.wait_for_selector("body[data-img='loaded'][data-fetched='fetched']", timeout=60_000)


def test_another_local_server_never_receives_the_token(ui: UiProcess, other: OtherServer) -> None:
    from playwright.sync_api import sync_playwright

    port = ui.port
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = launch_browser(pw, profile)
        ctx.set_default_timeout(90_000)  # two cores shared with other browsers and servers
        try:
            page = ctx.new_page()
            sockets: list[str] = []
            page.on("websocket", lambda ws: sockets.append(ws.url))
            ui_failed: list[str] = []  # whatever the UI's page loads from the UI must load
            page.on(
                "response",
                lambda r: (
                    ui_failed.append(f"{r.status} {r.url}")
                    if r.url.startswith(f"http://127.0.0.1:{port}/") and r.status >= 400
                    else None
                ),
            )
            response = page.goto(f"http://127.0.0.1:{port}/?token={TOKEN}")  # as printed
            assert response is not None and response.status == 200
            page.get_by_text("Browser stylus").wait_for(timeout=60_000)  # over the websocket
            assert sockets and all(u.startswith(f"ws://127.0.0.1:{port}/") for u in sockets)
            assert ui_failed == []
            assert "refused" not in ui.log(), ui.log()  # the UI's own page was not refused

            # The operator opens another local server's page in a new tab: the navigation,
            # its <img> and its fetch (same-site requests, cookies included).
            tab = ctx.new_page()
            load_other_page(tab, other, "/page")
            # A link in the UI's own page, redirected by the other server to its page.
            page.evaluate(
                """(url) => {
                    const a = document.createElement("a");
                    a.href = url;
                    a.textContent = "elsewhere";
                    document.body.appendChild(a);
                    a.click();
                }""",
                f"http://127.0.0.1:{other.server_port}/redirect",
            )
            page.wait_for_url(
                f"http://127.0.0.1:{other.server_port}/page?via=redirect", timeout=60_000
            )
            page.wait_for_selector(
                "body[data-img='loaded'][data-fetched='fetched']", timeout=60_000
            )
        finally:
            ctx.close()

    paths = other.paths()
    for expected in ("/page", "/redirect", "/page?via=redirect"):
        assert expected in paths, paths
    assert paths.count("/img.png") >= 1 and paths.count("/fetch") >= 1, paths
    found = leaks(other.requests(), TOKEN)
    assert found == [], "the other server received:\n" + "\n".join(found)


def test_a_token_cookie_left_by_an_earlier_version_is_cleared(
    ui: UiProcess, other: OtherServer
) -> None:
    """A browser that ran the UI when it kept the token in a host-wide cookie still holds
    that cookie: loading the UI again removes it, before any other server can receive it."""
    from playwright.sync_api import sync_playwright

    port = ui.port
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = launch_browser(pw, profile)
        ctx.set_default_timeout(90_000)  # two cores shared with other browsers and servers
        try:
            ctx.add_cookies(
                [
                    {
                        "name": f"quadteleop-token-{port}",
                        "value": TOKEN,
                        "domain": "127.0.0.1",
                        "path": "/",
                        "httpOnly": True,
                        "sameSite": "Strict",
                    }
                ]
            )
            page = ctx.new_page()
            response = page.goto(f"http://127.0.0.1:{port}/?token={TOKEN}")
            assert response is not None and response.status == 200
            page.get_by_text("Browser stylus").wait_for(timeout=60_000)
            assert [c for c in ctx.cookies() if "quadteleop" in c["name"]] == []
            load_other_page(page, other, "/page")
        finally:
            ctx.close()
    assert "/page" in other.paths()
    found = leaks(other.requests(), TOKEN)
    assert found == [], "the other server received:\n" + "\n".join(found)
