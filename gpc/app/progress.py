"""A terminal progress observer: a bar within each episode and a line per finished episode."""

from __future__ import annotations

import sys
import time
from typing import TextIO

import numpy as np

from gpc.loop import EpisodeRecord, History, Observer, SessionInfo, StepEvent
from gpc.stats import sample_sd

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
        """Remember the episode count (None: until a step budget is spent) and the env's time limit."""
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
            f"\r  episode {self._of(event.episode)} {bar} step {event.t + 1:4d}  "
            f"return {self._ret:9.1f}  corrections {self._corrections:4d}"
        )
        self.stream.flush()

    def on_episode_end(self, record: EpisodeRecord) -> None:
        """One line per episode."""
        if self._tty:
            self.stream.write("\r\033[K")
        rate = "   —  " if np.isnan(record.mean_rate) else f"{record.mean_rate:6.3f}"
        note = "  (interrupted)" if record.interrupted else "  (cut by the step budget)" if record.cut_by_budget else ""
        self.stream.write(
            f"  episode {self._of(record.episode, 3)}  return {record.ret:9.1f}  steps {record.steps:4d}"
            f"  corrections {int(record.corrections.sum()):4d}  dictionary {record.dictionary_size:5d}"
            f"  mean rate {rate}  {record.wall_time:5.1f} s{note}\n"
        )
        self.stream.flush()

    def _of(self, episode: int, width: int = 0) -> str:
        """"3/10", or "3" when the session runs until a step budget is spent."""
        number = f"{episode + 1:{width}d}"
        return number if self._episodes is None else f"{number}/{self._episodes}"


def summary_table(history: History, eval_returns: np.ndarray | None = None) -> str:
    """A short markdown-style summary of a session.

    "corrections per step" is the fraction of steps with any feedback, which the oracle's γ bounds from above
    (it corrects only wrong actions). The returns (the first, the mean over the last five complete episodes, or as
    many as there were, and the best) are those of complete episodes: an episode that was interrupted (or cut by a
    step budget) ran only part of its course, so it is named below the table and left out of them. The no-feedback
    evaluation is its mean ± sample sd, as ``gpc evaluate`` and ``gpc reproduce`` give it.
    """
    eps = history.episodes
    if not eps:
        return "no episode was run"
    partial = [e for e in eps if e.interrupted or e.cut_by_budget]
    returns = np.array([e.ret for e in eps if not (e.interrupted or e.cut_by_budget)])
    n_last = min(5, len(returns))
    corrections = int(sum(int(e.corrections.sum()) for e in eps))
    steps = int(sum(e.steps for e in eps))
    last_label = "last-5 mean return" if n_last == 5 else ("mean return" if n_last == len(returns) else
                                                            f"last-{n_last} mean return")
    first, last, best = (f"{returns[0]:.1f}", f"{returns[-n_last:].mean():.1f}", f"{returns.max():.1f}") \
        if returns.size else ("—", "—", "—")
    lines = [
        f"| episodes | steps | corrections | corrections per step | dictionary | first return | {last_label} |"
        " best return | time |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {len(eps)}{' (interrupted)' if history.interrupted else ''} | {steps} | {corrections} | "
        f"{sum(e.feedback_steps for e in eps) / max(steps, 1):.3f} | {eps[-1].dictionary_size} | {first} | "
        f"{last} | {best} | {sum(e.wall_time for e in eps):.1f} s |",
    ]
    for e in partial:
        how = "was interrupted" if e.interrupted else "was cut by the step budget"
        lines.append(f"\nepisode {e.episode + 1} {how} after {e.steps} steps (return {e.ret:.1f}): left out of "
                     "the returns above")
    if eval_returns is not None and len(eval_returns):
        n = len(eval_returns)
        sd = sample_sd(eval_returns)
        spread = f" ± {sd:.1f}" if np.isfinite(sd) else ""
        lines.append(f"\nno-feedback evaluation over {n} {'episode' if n == 1 else 'episodes'}: "
                     f"{np.mean(eval_returns):.1f}{spread}")
    return "\n".join(lines)
