"""What a headless real-time replay (`run --headless --replay`) says when it ends, and its
exit status: the goals reached, the master's skipped ticks, and whether the run stands.

A replay whose task was not completed, or whose master skipped more than MAX_SKIPPED_SHARE of
its periods (it fell behind the recording: the flight is not the recorded one), exits with
REPLAY_FAILED instead of 0, after one line saying which.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

MAX_SKIPPED_SHARE = 0.05  # a master that skipped more of its 2 kHz periods fell behind, -
REPLAY_FAILED = 3  # `run`'s exit status for a replay that ran but does not stand


@dataclass(frozen=True, slots=True)
class ReplayVerdict:
    line: str  # what the replay did, one line
    status: int  # the exit status: 0, or REPLAY_FAILED


def replay_verdict(metrics: Mapping[str, object], goals: int) -> ReplayVerdict:
    """The verdict on a headless replay of a task of `goals` goals from its metrics
    (`launcher.headless_metrics`): `task_completed`, `goals_reached`, `task_time_s` and the
    master's `ticks` and `skipped` (its timing; None when no status of the master came)."""
    done = metrics.get("task_completed") is True
    reached = metrics.get("goals_reached")
    of = f" of {goals}"
    t = metrics.get("task_time_s")
    task = f"task completed in {t:.1f} s" if done and isinstance(t, float) else "task not completed"
    parts = [f"{reached}{of} goals reached, {task}"]
    timing = metrics.get("master_timing")
    behind = False
    if isinstance(timing, Mapping):
        ticks, skipped = timing.get("ticks"), timing.get("skipped")
        if isinstance(ticks, int) and isinstance(skipped, int) and ticks + skipped > 0:
            share = skipped / (ticks + skipped)
            behind = share > MAX_SKIPPED_SHARE
            parts.append(
                f"the master skipped {skipped} of {ticks + skipped} ticks ({100 * share:.2f} %"
                + (f", more than {100 * MAX_SKIPPED_SHARE:g} %: it fell behind)" if behind else ")")
            )
    else:
        behind = True
        parts.append("the master's ticks are not known (no final status)")
    ok = done and not behind
    verdict = "" if ok else f" (exit status {REPLAY_FAILED})"
    return ReplayVerdict(f"replay: {'; '.join(parts)}{verdict}", 0 if ok else REPLAY_FAILED)
