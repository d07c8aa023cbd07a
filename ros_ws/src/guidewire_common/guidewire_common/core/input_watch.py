"""Which side a missing input is on: no publisher at all, or a publisher that is matched and sends nothing
(ROS-free).

A subscriber that gets no messages cannot tell by itself why. With the number of publishers DDS has matched to
its subscription it can: none matched means the sending node is gone (or not yet discovered); one or more
matched but silent for longer than expected means the sender is paused (its clock stopped) or the transport
between the two has failed (after a node was restarted, for example). :class:`SilenceWatch` turns the receipts
and the matched count into one warning per silence and one note when the messages return, in wall time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SilenceConfig:
    """``warn_after_s``: wall seconds without a message from a matched publisher before the silence is reported."""
    warn_after_s: float = 5.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.warn_after_s) and self.warn_after_s > 0):
            raise ValueError(f'warn_after_s must be finite and > 0, got {self.warn_after_s}')


class SilenceWatch:
    """Receipts of one topic against its matched publishers; times are wall seconds of one monotonic clock."""

    def __init__(self, topic: str, config: SilenceConfig, now_s: float) -> None:
        self.topic = topic
        self.config = config
        self.received = 0
        self._last_s = float(now_s)      # the newest receipt, or the start
        self._silent = False             # a silence has been reported and has not ended
        self._unmatched = False          # the last check saw no matched publisher

    def silent_for_s(self, now_s: float) -> float:
        return max(0.0, float(now_s) - self._last_s)

    def on_message(self, now_s: float) -> str | None:
        """Count a receipt; the note to log when it ends a reported silence, else None."""
        gap_s = self.silent_for_s(now_s)
        self.received += 1
        self._last_s = float(now_s)
        if self._silent:
            self._silent = False
            return f'{self.topic}: messages again after {gap_s:.1f} s'
        return None

    def check(self, now_s: float, matched_publishers: int) -> str | None:
        """The warning for a silence that has just passed ``warn_after_s`` with a publisher matched, else None
        (one warning per silence; a silence without any matched publisher is not this watch's to report, and a
        publisher that matches after one is judged from the check that first saw it)."""
        if matched_publishers < 1:
            self._unmatched = True
            return None
        if self._unmatched:
            self._unmatched = False
            self._last_s = max(self._last_s, float(now_s))
        if self._silent:
            return None
        gap_s = self.silent_for_s(now_s)
        if gap_s <= self.config.warn_after_s:
            return None
        self._silent = True
        since = 'since the start' if self.received == 0 else f'after {self.received} received'
        return (f'{self.topic}: nothing for {gap_s:.1f} s ({since}) although {matched_publishers} publisher(s) '
                'are matched: the sender is paused (its clock stopped) or the transport to it has failed')
