"""The web UI's CPU use and scene update rate, with the whole stack running and a browser.

Starts channel relay, slave, master (`--device stylus`) and web UI as subprocesses (the
harness of tests/test_webui.py), connects Debian's chromium (headless, Playwright), flies the
vehicle back and forth with the browser's keys, and for `--duration` seconds measures:

- the web UI process' CPU time (utime + stime from /proc/<pid>/stat), as % of one core;
- the scene update rate the browser receives: the vehicle's pose messages per second,
  counted in the decoded viser websocket frames (zstd-compressed msgpack);
- the vehicle states the slave publishes per second (the UI's input rate), for comparison.

    .venv/bin/python bench/bench_webui.py [--duration 30] [--scene-hz 60]

Aim: 30 Hz or more at under a quarter of a core.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import zstandard

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the stack and browser harness of the tests

from tests.test_webui import Stack, Watcher, launch_browser, wait_rendered  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """CPU time (user + system) of process `pid` so far, s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15)


class FrameCounter:
    """Counts the viser messages in the websocket frames the browser receives."""

    def __init__(self) -> None:
        self.counts: collections.Counter[tuple[str, str]] = collections.Counter()
        self.frames = 0
        self.bytes = 0
        self._zstd = zstandard.ZstdDecompressor()

    def on_frame(self, payload: str | bytes) -> None:
        if isinstance(payload, str):
            return
        self.frames += 1
        self.bytes += len(payload)
        size = int.from_bytes(payload[0:8], "little")
        compressed = int.from_bytes(payload[8:16], "little")
        inner = self._zstd.decompress(payload[16 : 16 + compressed], max_output_size=size)
        for m in msgspec.msgpack.decode(inner)["messages"]:
            self.counts[(m.get("type", ""), str(m.get("name")))] += 1

    def reset(self) -> None:
        self.counts.clear()
        self.frames = self.bytes = 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="measurement time, s")
    ap.add_argument("--scene-hz", type=float, default=None, help="the UI's --scene-hz")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        stack = Stack(Path(tmp))
        if args.scene_hz is not None:
            stack.commands["webui"] += ["--scene-hz", str(args.scene_hz)]
        stack.start()
        watcher = Watcher(stack)
        counter = FrameCounter()
        try:
            assert watcher.vehicle.wait(20.0), stack.logs()
            with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
                ctx = launch_browser(pw, profile)
                page = ctx.new_page()
                page.on("websocket", lambda ws: ws.on("framereceived", counter.on_frame))
                page.goto(stack.url)
                page.wait_for_selector("canvas", timeout=30_000)
                wait_rendered(page)
                pid = stack.children["webui"].pid
                counter.reset()
                v0 = watcher.vehicle.version
                c0, t0 = cpu_s(pid), time.monotonic()
                leg = 0
                while time.monotonic() - t0 < args.duration:
                    # Fly north for 4 s, south for 4 s: the scene changes all the time.
                    key = "i" if leg % 2 == 0 else "k"
                    page.keyboard.press("h")
                    for _ in range(2):
                        page.keyboard.press(key)
                    leg += 1
                    page.wait_for_timeout(4000)
                c1, t1 = cpu_s(pid), time.monotonic()
                v1 = watcher.vehicle.version
                page.keyboard.press("h")
                ctx.close()
        finally:
            watcher.close()
            codes = stack.stop()
        dt = t1 - t0
        log = (Path(tmp) / "webui.log").read_text(errors="replace")
    poses = counter.counts[("SetPositionMessage", "/vehicle")]
    print(f"web UI, whole stack, one headless chromium, {dt:.1f} s, {os.cpu_count()} CPUs:")
    print(f"  CPU of the web UI process  {100.0 * (c1 - c0) / dt:.1f} % of one core")
    print(f"  scene updates received     {poses / dt:.1f} Hz (vehicle pose messages)")
    print(f"  vehicle states published   {(v1 - v0) / dt:.1f} Hz (slave -> UI)")
    print(
        f"  websocket to the browser   {counter.frames / dt:.1f} frames/s, "
        f"{counter.bytes / dt / 1024:.1f} KiB/s"
    )
    for line in log.splitlines():
        if line.startswith("webui: ") and "scene updates" in line:
            print(f"  {line}")
    if codes.get("webui") != 0:
        print(f"web UI exit code {codes.get('webui')}:\n{log[-2000:]}")


if __name__ == "__main__":
    main()
