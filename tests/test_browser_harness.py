"""The browser tests' harness (tests/browser.py): its waits scale with the machine's load, and
a browser that cannot start fails the test in one line rather than a traceback."""

from __future__ import annotations

import os
import tempfile

import pytest

from tests.browser import launch_browser, load_per_core, patience_s

pytestmark = pytest.mark.browser  # a tier: `make test-fast` leaves it out


def test_the_patience_grows_with_the_load_and_is_bounded() -> None:
    load = load_per_core()
    assert load == pytest.approx(os.getloadavg()[0] / len(os.sched_getaffinity(0)), rel=0.5)
    wait = patience_s(60.0)
    assert 60.0 <= wait <= 300.0
    assert wait == pytest.approx(60.0 * min(5.0, max(1.0, load_per_core())), rel=0.5)


@pytest.mark.parametrize(
    ("executable", "says"),
    [
        ("/no/such/chromium", "is missing: apt-get install -y chromium"),
        ("/bin/false", "did not start (allowed"),
    ],  # fmt: skip
)
def test_a_browser_that_cannot_start_is_one_line(executable: str, says: str) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        with pytest.raises(pytest.fail.Exception) as failed:
            launch_browser(pw, profile, executable=executable)
    message = str(failed.value)
    assert says in message and executable in message
    assert len(message.strip().splitlines()) == 1, message
    assert not failed.value.pytrace  # the report shows the line, not a traceback
