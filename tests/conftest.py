"""Test-suite options."""

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--omega3-hardware",
        action="store_true",
        default=False,
        help="also run the test that opens a real Force Dimension Omega.3 (connected, "
        "calibrated, handle free to move) and arms it at zero force",
    )
