"""Key press to vehicle motion, and its breakdown by stage, from a session recorded in MCAP.

Starts `quadteleop run --channel PROFILE --record-mcap FILE` (relay, slave, master, web UI,
authenticated, as a user runs it), opens the page in Debian's chromium (headless,
Playwright), and presses a flight key `--presses` times, each from rest (north, then south
back, alternately, `--gap` s apart), noting each press's time on the monotonic clock the
recording's stamps use. After Ctrl-C (SIGINT to `run`) it reads the recording and gives, per
press, the latency of each stage (`sessions.mcap.latency_breakdown`): key to hand (the
press to the web UI's first new hand target: the browser, its websocket, the UI loop), hand
to q, q to slave, slave to y, y to master, y to force, and key to vehicle (the vehicle 1 mm
from where it was); medians and 10th/90th percentiles over the presses.

    .venv/bin/python bench/bench_key_to_motion.py [--channel paper-35ms] [--presses 20]
        [--json docs/key_to_motion.json] [--figure docs/key_to_motion.png]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the browser harness of the tests

from quadteleop.report import latency_figure  # noqa: E402
from sessions.mcap import latency_breakdown, read_session  # noqa: E402
from tests.browser import launch_browser, wait_rendered  # noqa: E402
from tests.test_realtime import free_ports  # noqa: E402

STAGES = ("key to hand", "hand to q", "q to slave", "slave to y", "y to master", "y to force")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--channel", default="paper-35ms")
    ap.add_argument("--presses", type=int, default=20)
    ap.add_argument("--gap", type=float, default=1.5, help="time between presses, s")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--figure", type=Path)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bench-key-"))
    mcap = tmp / "session.mcap"
    ui_port, z_port = free_ports(2)
    token = f"bench-token-{ui_port}-abcdefgh"
    cmd = [sys.executable, "-m", "quadteleop", "run", "--channel", args.channel,
           "--port", str(ui_port), "--zenoh-port", str(z_port), "--record-mcap", str(mcap),
           "--recordings", str(tmp / "recordings")]  # fmt: skip
    env = {**os.environ, "QUADTELEOP_WEBUI_TOKEN": token}
    err = open(tmp / "run.err", "wb")  # noqa: SIM115
    run = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=err, stdout=subprocess.DEVNULL)
    presses: list[float] = []
    try:
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            ctx = launch_browser(pw, profile)
            page = ctx.new_page()
            deadline = time.monotonic() + 60.0
            while True:
                try:
                    page.goto(f"http://127.0.0.1:{ui_port}/?token={token}")
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.5)
            wait_rendered(page)  # (the 3D canvas laid out, then showing the scene)
            time.sleep(3.0)  # the vehicle airborne, hovering
            page.evaluate("() => document.activeElement && document.activeElement.blur()")
            for n in range(args.presses):
                presses.append(time.monotonic())
                page.keyboard.press("i" if n % 2 == 0 else "k")
                time.sleep(args.gap)
            ctx.close()
    finally:
        run.send_signal(signal.SIGINT)
        run.wait(timeout=30)
        err.close()
    log = read_session(mcap)
    rows = latency_breakdown(log)
    t0 = int(log.meta["t0_monotonic_ns"]) * 1e-9
    per: dict[str, list[float]] = {s: [] for s in (*STAGES, "key to vehicle", "key to force")}
    for press in presses:
        after = [r for r in rows if t0 + r["t_hand_s"] >= press]
        if not after or t0 + after[0]["t_hand_s"] - press > 0.5:
            continue  # this press's motion was not seen
        r = after[0]
        key = t0 + r["t_hand_s"] - press
        per["key to hand"].append(key)
        for s in STAGES[1:]:
            per[s].append(r[s])
        per["key to vehicle"].append(key + r["hand to vehicle"])
        per["key to force"].append(key + r["hand to force"])
    out = {
        "channel": args.channel,
        "presses": len(presses),
        "motions_matched": len(per["key to hand"]),
        "stages_ms": {
            s: {
                "median": float(np.nanmedian(v) * 1e3),
                "p10": float(np.nanpercentile(v, 10) * 1e3),
                "p90": float(np.nanpercentile(v, 90) * 1e3),
            }
            for s, v in per.items()
            if v
        },
    }
    print(f"{out['motions_matched']} of {len(presses)} presses followed, channel {args.channel}")
    for s, st in out["stages_ms"].items():
        print(f"  {s:<15} {st['median']:7.1f} ms  [p10 {st['p10']:.1f}, p90 {st['p90']:.1f}]")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    if args.figure is not None:
        (fig,) = latency_figure(log, tmp)
        args.figure.write_bytes(fig.read_bytes())
    return 0


if __name__ == "__main__":
    sys.exit(main())
