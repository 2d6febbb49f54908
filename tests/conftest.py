"""Test-suite options."""


def pytest_addoption(parser):
    parser.addoption(
        "--omega3-hardware",
        action="store_true",
        default=False,
        help="also run the test that opens a real Force Dimension Omega.3 (connected, "
        "calibrated, handle free to move) and arms it at zero force",
    )
