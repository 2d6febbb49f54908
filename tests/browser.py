"""The browser tests' harness: Debian's chromium, headless, under Playwright, with waits that
hold on a loaded machine.

On two cores shared with other work (load 7-26), a software-rendering chromium takes far
longer than Playwright's default 30 s to start, to lay out viser's 3D canvas (React sizes it
a few frames after it is created) and to hand over a screenshot of it: the page's first
canvas is an overlay whose drawing buffer stays `<canvas width="0" height="0">`, and a
screenshot waited on with the default 30 s timed out there. So the waits here look at the
three.js canvas itself and are bounded by `patience_s()`: a generous bound scaled by the
load per core, paid only by a wait that would otherwise fail. A browser that cannot start,
or a canvas that is never laid out, fails the test with one line that says so.
"""

from __future__ import annotations

import io
import os
import time
from typing import Any

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    # a starved renderer must not also be throttled as a background page
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
]
VIEWPORT = {"width": 1200, "height": 720}  # small: swiftshader renders slowly

# The canvas three.js draws the scene on (viser's page has another one, first in the page
# and over it, whose drawing buffer stays 0 x 0), once laid out: it fills its container and
# the renderer has sized its drawing buffer to that shape (at a resolution viser lowers when
# frames are slow). Until then it is the default 300 x 150.
SCENE_CANVAS = "canvas[data-engine^='three.js']"
CANVAS_LAID_OUT = """() => {
    const c = document.querySelector("canvas[data-engine^='three.js']");
    if (!c || !c.parentElement) return false;
    const w = c.clientWidth, h = c.clientHeight;
    return w > 0 && h > 0 && w === c.parentElement.clientWidth && c.width > 0
        && c.height > 0 && Math.abs(c.width / c.height - w / h) < 0.02 * (w / h);
}"""
CANVAS_SIZE = """() => {
    const c = document.querySelector("canvas[data-engine^='three.js']");
    return c ? [c.clientWidth, c.clientHeight, c.width, c.height] : "no three.js canvas";
}"""


def load_per_core() -> float:
    """The 1-minute load average per core this process may run on."""
    return os.getloadavg()[0] / max(1, len(os.sched_getaffinity(0)))


def patience_s(base_s: float = 60.0) -> float:
    """How long a browser wait may take here: `base_s` on an idle machine, that times the
    load per core on a busy one, at most five times `base_s`."""
    return base_s * min(5.0, max(1.0, load_per_core()))


def launch_browser(
    playwright: Any,
    user_data_dir: str,
    viewport: dict[str, int] | None = None,
    executable: str = CHROMIUM,
) -> Any:
    """A persistent chromium context with an explicit viewport (and window of that size), its
    every wait (actions, screenshots, navigation) bounded by `patience_s()`; a chromium that
    is missing or does not start fails the test in one line."""
    from playwright.sync_api import Error as PlaywrightError

    if not os.path.exists(executable):
        pytest.fail(
            f"{executable} is missing: apt-get install -y chromium (make test installs it)",
            pytrace=False,
        )
    size = dict(viewport or VIEWPORT)
    wait_ms = 1000.0 * patience_s()
    failure = ""
    try:
        ctx = playwright.chromium.launch_persistent_context(
            user_data_dir,
            executable_path=executable,
            args=[*CHROMIUM_ARGS, f"--window-size={size['width']},{size['height']}"],
            headless=True,
            viewport=size,
            timeout=wait_ms,
        )
    except PlaywrightError as exc:
        failure = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    if failure:  # (out of the except block: the report shows this line, not the chain)
        pytest.fail(
            f"chromium ({executable}) did not start (allowed {wait_ms / 1000:.0f} s at load "
            f"{load_per_core():.1f} per core): {failure}",
            pytrace=False,
        )
    ctx.set_default_timeout(wait_ms)
    ctx.set_default_navigation_timeout(wait_ms)
    return ctx


def wait_laid_out(page: Any, timeout_s: float | None = None) -> None:
    """Wait until the page's 3D canvas has its size, on screen and in its drawing buffer; a
    canvas not laid out after `timeout_s` (default `patience_s()`) fails the test in one line."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    wait_s = patience_s() if timeout_s is None else timeout_s
    try:
        page.wait_for_function(CANVAS_LAID_OUT, timeout=1000.0 * wait_s, polling=250)
        return
    except PlaywrightTimeout:
        pass
    pytest.fail(
        f"the page's 3D canvas was not laid out within {wait_s:.0f} s (load "
        f"{load_per_core():.1f} per core): client and buffer size {page.evaluate(CANVAS_SIZE)}",
        pytrace=False,
    )


def canvas_colours(page: Any) -> int:
    """How many distinct colours the 3D canvas shows (a blank canvas has one or two)."""
    from PIL import Image

    wait_laid_out(page)
    png = page.locator(SCENE_CANVAS).screenshot()
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))[::4, ::4]
    return len(np.unique(img.reshape(-1, 3), axis=0))


def wait_rendered(page: Any, timeout_s: float | None = None) -> int:
    """Wait until the canvas is laid out and shows a scene (many colours), for at most
    `timeout_s` (default `patience_s()`) after it is laid out; the last colour count."""
    wait_laid_out(page)
    deadline = time.monotonic() + (patience_s() if timeout_s is None else timeout_s)
    n = canvas_colours(page)
    while n <= 200 and time.monotonic() < deadline:
        time.sleep(0.5)
        n = canvas_colours(page)
    return n
