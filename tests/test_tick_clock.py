"""CatchUpClock (guidewire_common.core.tick_clock): steps per tick of a fixed-step loop on a wall clock."""
from __future__ import annotations

import math

import numpy as np
import pytest

from guidewire_common.core.tick_clock import CatchUpClock

H = 0.01


@pytest.mark.unit
def test_on_time_ticks_take_one_step_each():
    c = CatchUpClock(H, 4)
    assert [c.steps_at(k * H) for k in range(100)] == [1] * 100
    assert c.dropped_steps == 0


@pytest.mark.unit
def test_jittery_ticks_keep_the_total_to_the_wall_clock():
    """Ticks late by up to 3.5 periods (and never early): the steps taken stay within one of the wall time's."""
    rng = np.random.default_rng(0)
    c = CatchUpClock(H, 4)
    t, total = 0.0, 0
    for _ in range(2000):
        t += H * (1.0 + (3.5 * rng.random() if rng.random() < 0.1 else 0.0))
        total += c.steps_at(t)
    assert abs(total - (math.floor(t / H) + 1)) <= 1
    assert c.dropped_steps == 0


@pytest.mark.unit
def test_without_catch_up_a_late_tick_loses_its_steps():
    c = CatchUpClock(H, 0)
    assert [c.steps_at(t) for t in (0.0, 0.01, 0.05, 0.06)] == [1, 1, 1, 1]


@pytest.mark.unit
def test_a_pause_is_made_up_over_the_next_ticks_at_most_max_catch_up_extra_each():
    """An episode reset of 0.2 s: 20 steps due at the next tick, taken 5 a tick until the clock is caught up."""
    c = CatchUpClock(H, 4)
    assert c.steps_at(0.0) == 1
    t = 0.2
    taken = [c.steps_at(t)]
    while taken[-1] > 1:
        t += H
        taken.append(c.steps_at(t))
    assert taken[0] == 5 and max(taken) == 5
    assert sum(taken) == round(t / H)               # every step from 0 to t taken (the first at 0 too)
    assert c.dropped_steps == 0


@pytest.mark.unit
def test_a_backlog_beyond_the_limit_is_dropped_and_counted():
    c = CatchUpClock(H, 2, max_backlog_s=0.05)
    assert c.steps_at(0.0) == 1
    assert c.steps_at(10.2 * H) == 3                # 10 due: 4 dropped (backlog limit 1 + 5), 3 of 6 taken
    assert c.dropped_steps == 4
    assert c.steps_at(11.2 * H) == 3                # the 3 left + 1 due now, 3 at most
    assert c.steps_at(12.2 * H) == 2
    assert c.steps_at(13.2 * H) == 1


@pytest.mark.unit
def test_a_tick_a_period_early_takes_no_step():
    c = CatchUpClock(H, 4)
    c.steps_at(0.0)
    c.steps_at(H)                                   # next due at 2H
    assert c.steps_at(H * 0.9) == 0
    assert c.steps_at(2 * H) == 1


@pytest.mark.unit
@pytest.mark.parametrize('period, extra, backlog', [(0.0, 1, 0.5), (-1.0, 1, 0.5), (math.nan, 1, 0.5),
                                                    (H, -1, 0.5), (H, 1.5, 0.5), (H, 1, -1.0), (H, 1, math.inf)])
def test_bad_configs_are_refused(period, extra, backlog):
    with pytest.raises(ValueError):
        CatchUpClock(period, extra, backlog)
