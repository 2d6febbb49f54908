"""What a refactor must not change: every metric of the paper task on each packaged channel
profile and of both flight experiments, in both runtimes (compiled and CPython).

    .venv/bin/python tools/identity.py --save before.json     # on the old tree
    .venv/bin/python tools/identity.py --check before.json    # on the new one: exit 1 on a change

Wall-clock fields (wall_*, real_time_factor, jit) are left out; every other value is compared
exactly (floats to the last bit).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CLOCK = ("wall_time_s", "wall_loop_s", "wall_draws_s", "real_time_factor", "jit")


def _run(args: list[str], jit: bool) -> dict[str, object]:
    env = dict(os.environ, QUADTELEOP_JIT="1" if jit else "0")
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", *args, "--json"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    metrics = json.loads(out.strip().splitlines()[-1])
    return {k: v for k, v in metrics.items() if k not in CLOCK}


def measure() -> dict[str, object]:
    from link.profiles import profile_names

    runs: dict[str, list[str]] = {
        f"teleop/{name}": ["sim", "teleop", "--scenario", "paper-task", "--channel", name]
        for name in profile_names()
    }
    runs["trajectory"] = ["sim", "trajectory"]
    runs["velocity-field"] = ["sim", "velocity-field"]
    return {
        f"{key}/{'jit' if jit else 'cpython'}": _run(args, jit)
        for key, args in runs.items()
        for jit in (True, False)
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path, help="write the metrics here")
    group.add_argument("--check", type=Path, help="compare with the metrics saved here")
    args = ap.parse_args()
    now = measure()
    if args.save:
        args.save.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"saved {len(now)} runs to {args.save}")
        return 0
    before = json.loads(args.check.read_text())
    changed = [
        f"{run}: {key} {before[run].get(key)!r} -> {now.get(run, {}).get(key)!r}"
        for run in sorted(before)
        for key in sorted(set(before[run]) | set(now.get(run, {})))
        if before[run].get(key) != now.get(run, {}).get(key)
    ]
    for line in changed:
        print(line)
    print(
        f"{len(before)} runs compared: {'identical' if not changed else f'{len(changed)} changes'}"
    )
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
