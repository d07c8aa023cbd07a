"""Fixed-step timing against a wall clock: how many steps a periodic tick takes (ROS-free).

A node that steps a simulation on a timer of period ``h`` loses time whenever a tick comes late (the process
was not scheduled, a step or an episode reset took longer than ``h``): the timer skips the missed ticks, so sim
time falls behind the wall clock. :class:`CatchUpClock` keeps the due time of the next step; each tick takes the
steps that came due, at most ``1 + max_catch_up`` (so a backlog is worked off over the next ticks instead of in
one burst), and a backlog beyond ``max_backlog_s`` is given up and counted (on a machine that cannot keep up on
average, catching up without bound would only queue work).
"""
from __future__ import annotations

import math


class CatchUpClock:
    """Steps due per tick for a fixed step of ``period_s`` wall seconds; ``max_catch_up`` extra steps a tick at
    most; a backlog longer than ``max_backlog_s`` is dropped. ``max_catch_up`` 0: one step a tick, nothing is
    made up (the timer's own behaviour)."""

    def __init__(self, period_s: float, max_catch_up: int, max_backlog_s: float = 0.5) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f'period_s must be finite and > 0, got {period_s}')
        if not (isinstance(max_catch_up, int) and max_catch_up >= 0):
            raise ValueError(f'max_catch_up must be an integer >= 0, got {max_catch_up!r}')
        if not (math.isfinite(max_backlog_s) and max_backlog_s >= 0):
            raise ValueError(f'max_backlog_s must be finite and >= 0, got {max_backlog_s}')
        self.period_s = float(period_s)
        self.max_catch_up = max_catch_up
        self.max_backlog_steps = int(max_backlog_s / self.period_s)
        self._due_s: float | None = None
        self.dropped_steps = 0      # steps that came due but were given up (backlog beyond max_backlog_s)

    def steps_at(self, now_s: float) -> int:
        """The steps to take at a tick at ``now_s`` (>= 1, except for a tick a whole period early: 0)."""
        if self._due_s is None or self.max_catch_up == 0:
            self._due_s = now_s
        late_s = now_s - self._due_s
        due = 1 + math.floor(late_s / self.period_s) if late_s >= 0 else (0 if late_s <= -self.period_s else 1)
        limit = 1 + self.max_backlog_steps
        if due > limit:                 # give up the oldest part of the backlog
            self.dropped_steps += due - limit
            self._due_s += (due - limit) * self.period_s
            due = limit
        steps = min(due, 1 + self.max_catch_up)
        self._due_s += steps * self.period_s
        return steps
