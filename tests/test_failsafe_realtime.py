"""Virtual time against real time on one profile: the failsafe's timeline through an outage.

`outage-demo` cuts both directions from 5 s to 13 s after the link started. The co-simulation
(`sim teleop`) and the real processes behind the relay (`run --headless --replay`, over zenoh on
loopback with the credentials and access control users run) run the same `slave_tick`, so the
slave must enter hover, then land, then resume at the same times after the link's start,
within the real stack's jitter: the last q(k)'s delay (20-50 ms) and scheduling (a few ms).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.test_attacks import ENV, QT
from tests.test_realtime import free_port

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

PROFILE = "outage-demo"
TOLERANCE_S = 0.06  # "a few tens of milliseconds": the delay's 30 ms spread and scheduling


def test_the_failsafe_timeline_is_the_same_in_virtual_and_real_time(tmp_path: Path) -> None:
    rec = tmp_path / "op.csv"
    vt = subprocess.run(
        [*QT, "sim", "teleop", "--channel", PROFILE, "--duration", "16", "--record", str(rec)]
        + ["--json"],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    assert vt.returncode == 0, vt.stderr
    virtual = json.loads(vt.stdout)
    rt = subprocess.run(
        [*QT, "run", "--headless", "--replay", str(rec), "--channel", PROFILE]
        + ["--zenoh-port", str(free_port()), "--recordings", str(tmp_path / "rec")],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    # 16 s of the task is not the task: the replay says so and exits 3, its figures printed
    assert rt.returncode == 3 and "task not completed" in rt.stderr, rt.stderr[-3000:]
    assert not virtual["task_completed"]
    real = json.loads(rt.stdout)
    timeline = {
        k: (virtual[k], real[k])
        for k in ("failsafe_hover_s", "failsafe_land_s", "failsafe_resume_s")
    }
    print(f"\nfailsafe timeline (virtual, real), s after the link started: {timeline}")
    assert 6.5 <= virtual["failsafe_hover_s"] <= 6.56, virtual
    for key, (v, r) in timeline.items():
        assert r is not None, (key, real, rt.stderr[-3000:])
        assert abs(r - v) < TOLERANCE_S, (key, v, r)
