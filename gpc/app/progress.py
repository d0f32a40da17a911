"""A terminal progress observer: a bar within each episode and a line per finished episode."""

from __future__ import annotations

import sys
import time
from typing import TextIO

import numpy as np

from gpc.loop import EpisodeRecord, History, Observer, SessionInfo, StepEvent

__all__ = ["ProgressBar", "summary_table"]


class ProgressBar(Observer):
    """Shows the session's progress on a terminal (plain lines when the stream is not a terminal).

    Args:
        stream: where to write (stderr by default, so that stdout stays for results).
        width: the bar's width in characters.
    """

    def __init__(self, stream: TextIO | None = None, width: int = 24) -> None:
        self.stream = stream or sys.stderr
        self.width = width
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._episodes = 0
        self._limit = 0
        self._ret = 0.0
        self._corrections = 0
        self._last_draw = 0.0

    def on_session_start(self, info: SessionInfo) -> None:
        """Remember the episode count and the env's time limit."""
        self._episodes = info.episodes
        spec = getattr(info.env, "spec", None)
        self._limit = int(spec.max_episode_steps) if spec is not None and spec.max_episode_steps else 0

    def on_episode_start(self, episode: int, state: np.ndarray) -> None:
        """Reset the running numbers."""
        self._ret, self._corrections = 0.0, 0

    def on_step(self, event: StepEvent) -> None:
        """Redraw the bar at most ten times a second."""
        self._ret += event.reward
        self._corrections += int(np.count_nonzero(event.h))
        now = time.monotonic()
        if not self._tty or now - self._last_draw < 0.1:
            return
        self._last_draw = now
        frac = (event.t + 1) / self._limit if self._limit else 0.0
        filled = int(self.width * min(frac, 1.0))
        bar = "█" * filled + "·" * (self.width - filled)
        self.stream.write(
            f"\r  episode {event.episode + 1}/{self._episodes} {bar} step {event.t + 1:4d}  "
            f"return {self._ret:9.1f}  corrections {self._corrections:4d}"
        )
        self.stream.flush()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """One line per episode."""
        if self._tty:
            self.stream.write("\r\033[K")
        rate = "   —  " if np.isnan(record.mean_rate) else f"{record.mean_rate:6.3f}"
        note = "  (interrupted)" if record.interrupted else ""
        self.stream.write(
            f"  episode {record.episode + 1:3d}/{self._episodes}  return {record.ret:9.1f}  steps {record.steps:4d}"
            f"  corrections {int(record.corrections.sum()):4d}  dictionary {record.dictionary_size:5d}"
            f"  mean rate {rate}  {record.wall_time:5.1f} s{note}\n"
        )
        self.stream.flush()


def summary_table(history: History, eval_returns: np.ndarray | None = None) -> str:
    """A short markdown-style summary of a session.

    "corrections per step" is the fraction of steps with any feedback, which the oracle's γ bounds from above
    (it corrects only wrong actions); the mean return over the last episodes covers five of them, or as many as
    there were.
    """
    eps = history.episodes
    if not eps:
        return "no episode was run"
    returns = history.returns
    n_last = min(5, len(returns))
    last = returns[-n_last:]
    corrections = int(sum(int(e.corrections.sum()) for e in eps))
    steps = int(sum(e.steps for e in eps))
    last_label = "last-5 mean return" if n_last == 5 else ("mean return" if n_last == len(returns) else
                                                            f"last-{n_last} mean return")
    lines = [
        f"| episodes | steps | corrections | corrections per step | dictionary | first return | {last_label} |"
        " best return | time |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {len(eps)}{' (interrupted)' if history.interrupted else ''} | {steps} | {corrections} | "
        f"{sum(e.feedback_steps for e in eps) / max(steps, 1):.3f} | {eps[-1].dictionary_size} | {returns[0]:.1f} | "
        f"{last.mean():.1f} | {returns.max():.1f} | {sum(e.wall_time for e in eps):.1f} s |",
    ]
    if eval_returns is not None and len(eval_returns):
        n = len(eval_returns)
        lines.append(
            f"\nno-feedback evaluation over {n} {'episode' if n == 1 else 'episodes'}: "
            f"{eval_returns.mean():.1f} ± {eval_returns.std():.1f}"
        )
    return "\n".join(lines)
