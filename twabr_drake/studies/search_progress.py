"""``design --auto``'s progress and time budget: a tqdm bar of candidates on stderr, and a stop at
``--max-time`` (or Ctrl-C) that keeps what was found.

The bar counts candidates: a stage's candidates are added to its total when the stage starts
(the grid, then the bisection's tree, then the delay check of those that passed), and a batch
run advances it as its samples go, so the bar and its estimate move during a long run.
"""

from __future__ import annotations

import sys
import time


class SearchStopped(Exception):
    """The search stopped before its end: ``why`` is ``"max-time"`` or ``"interrupted"`` (Ctrl-C)."""

    def __init__(self, why: str):
        super().__init__(why)
        self.why = why


class Progress:
    """Candidates done and planned, shown on stderr, and the deadline of ``max_time`` s.

    Parameters
    ----------
    desc : the bar's label.
    max_time : s of search allowed (None: no limit).
    show : draw the bar (stderr).
    clock : the time source (s); tests pass a virtual one.
    """

    def __init__(self, desc: str = "design --auto", max_time: float | None = None, show: bool = True,
                 clock=time.monotonic):
        self._clock = clock
        self.deadline = None if max_time is None else clock() + max_time
        self.done = []  # the candidates evaluated so far, as they finished
        self._bar = None
        if show:
            from tqdm import tqdm  # start-up: tqdm loads only when a search runs

            self._bar = tqdm(total=0, desc=desc, unit="candidate", file=sys.stderr, mininterval=0.5,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} candidates "
                                        "[{elapsed}<{remaining}]", dynamic_ncols=True)

    def expect(self, count: int) -> None:
        """``count`` more candidates are planned."""
        if self._bar is not None and count:
            self._bar.total += count
            self._bar.refresh()

    def advance(self, count: float) -> None:
        """``count`` candidates' worth of work (a fraction during a batch run) is done; stops
        the search past the deadline."""
        if self._bar is not None and count:
            self._bar.update(count)
        self.check()

    def check(self) -> None:
        if self.deadline is not None and self._clock() > self.deadline:
            raise SearchStopped("max-time")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def quiet() -> Progress:
    """No bar, no deadline (the API's default)."""
    return Progress(show=False)
