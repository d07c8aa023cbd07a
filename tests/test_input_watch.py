"""SilenceWatch (guidewire_common.core.input_watch): a matched publisher that sends nothing is reported once per
silence, and its return once; no publisher matched is not a silence."""
from __future__ import annotations

import pytest

from guidewire_common.core.input_watch import SilenceConfig, SilenceWatch


@pytest.mark.unit
def test_a_matched_silent_publisher_is_reported_once_and_its_return_once():
    w = SilenceWatch('fluoro/image', SilenceConfig(warn_after_s=5.0), now_s=100.0)
    assert w.check(104.9, matched_publishers=1) is None            # not yet
    msg = w.check(105.5, matched_publishers=1)
    assert msg is not None and 'fluoro/image' in msg and '5.5 s' in msg and 'since the start' in msg
    assert w.check(120.0, matched_publishers=1) is None            # one warning per silence
    assert w.on_message(121.0) == 'fluoro/image: messages again after 21.0 s'
    assert w.received == 1
    assert w.on_message(121.1) is None                              # no silence to end
    assert w.check(125.0, matched_publishers=1) is None             # 3.9 s: within the limit
    msg = w.check(126.2, matched_publishers=2)
    assert msg is not None and 'after 2 received' in msg and '2 publisher(s)' in msg


@pytest.mark.unit
def test_no_matched_publisher_is_not_a_silence():
    w = SilenceWatch('fluoro/image', SilenceConfig(), now_s=0.0)
    assert w.check(60.0, matched_publishers=0) is None
    # a publisher that matches after a long absence is judged from the check that first saw it matched
    assert w.check(61.0, matched_publishers=1) is None
    assert w.check(65.9, matched_publishers=1) is None
    assert w.check(66.1, matched_publishers=1) is not None


@pytest.mark.unit
@pytest.mark.parametrize('bad', [0.0, -1.0, float('nan'), float('inf')])
def test_bad_config_is_a_one_line_error(bad):
    with pytest.raises(ValueError, match='warn_after_s'):
        SilenceConfig(warn_after_s=bad)
