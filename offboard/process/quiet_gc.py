"""The garbage collector kept off a loop's deadlines (the controller's loop in ``fly`` and
the bundled vehicle's physics loop)."""

from __future__ import annotations

import gc


class QuietGC:
    """Keep CPython's cyclic garbage collector off the loop's deadlines.

    A full (generation 2) collection walks every live object; with a flight log growing by
    a few dozen arrays per cycle it takes tens of milliseconds and shows up as missed
    deadlines. Inside ``with QuietGC() as gc_:`` automatic collection is off (what exists
    at entry is frozen out of future collections), and the loop calls ``gc_.idle(slack_s)``
    after each cycle: the young generation is collected only when the cycle left at least
    ``min_slack_s`` before the next deadline. Reference counting still frees everything
    that is not in a cycle at once.
    """

    def __init__(self, min_slack_s: float = 0.004) -> None:
        self.min_slack_s = min_slack_s
        self.collections = 0

    def __enter__(self) -> "QuietGC":
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def idle(self, slack_s: float) -> None:
        if slack_s >= self.min_slack_s:
            gc.collect(0)
            self.collections += 1

    def __exit__(self, *exc) -> None:
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
