"""Test-suite options."""

import os

import pytest
from hypothesis import settings

# The properties draw their examples from a fixed seed by default, so that a run of the
# suite (CI's) gives the same verdict on the same code; `make explore` draws fresh ones
# (HYPOTHESIS_PROFILE=explore) to go looking for new counterexamples, which are then pinned
# with @example. (A random draw in CI once found 5e-324 / 2 == 0 in the plots' axis.)
settings.register_profile("repeatable", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--omega3-hardware",
        action="store_true",
        default=False,
        help="also run the test that opens a real Force Dimension Omega.3 (connected, "
        "calibrated, handle free to move) and arms it at zero force",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The tests marked `omega3_hardware` need the device on this machine: they are skipped,
    with that reason in the summary, unless --omega3-hardware says it is there. Every test is
    given its tier (`_mark_tiers`)."""
    _mark_tiers(items)
    if config.getoption("--omega3-hardware"):
        return
    skip = pytest.mark.skip(reason="needs a real Omega.3 connected: run with --omega3-hardware")
    for item in items:
        if "omega3_hardware" in item.keywords:
            item.add_marker(skip)


# The tiers of the suite (`make test-fast` runs the tests that carry none of these marks). A
# module's `pytestmark` names its tier, a test's own mark overrides nothing but adds one; in
# the modules that mix pure tests with live ones (tests/test_webui.py,
# tests/test_webui_security.py, tests/test_outages.py) the live ones are known by the fixtures
# they use.
LIVE_FIXTURES = {
    "page": "browser",  # chromium on a live stack
    "stack": "realtime",  # master, slave and relay processes
    "watcher": "realtime",
    "relay_stack": "realtime",
    "ui": "realtime",  # a web UI process
    "tokened": "realtime",
}


def _mark_tiers(items: list[pytest.Item]) -> None:
    for item in items:
        for name in getattr(item, "fixturenames", ()):
            tier = LIVE_FIXTURES.get(name)
            if tier is not None and tier not in item.keywords:
                item.add_marker(getattr(pytest.mark, tier))
