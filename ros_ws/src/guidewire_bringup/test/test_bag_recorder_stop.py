"""A signal that shuts the context down while the recorder's executor builds its wait set is a normal stop."""
import pytest
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from guidewire_bringup.ros.bag_recorder import BagRecorder


class _Context:
    def __init__(self):
        self.valid = True

    def ok(self):
        return self.valid


class _Recorder:
    stop_reason = None

    def __init__(self):
        self.context = _Context()


class _Executor:
    """Spins ``n`` times, then behaves as rclpy does when SIGTERM shut the context down mid-spin."""

    def __init__(self, recorder, n, shut_down=True):
        self.recorder, self.n, self.shut_down, self.spins = recorder, n, shut_down, 0

    def spin_once(self, timeout_sec=None):
        self.spins += 1
        if self.spins > self.n:
            if self.shut_down:
                self.recorder.context.valid = False
            raise _rclpy.RCLError('failed to initialize wait set: the given context is not valid')


def test_shutdown_between_check_and_wait_ends_the_spin():
    rec = _Recorder()
    ex = _Executor(rec, 3)
    BagRecorder.spin_until_done(rec, ex)
    assert ex.spins == 4


def test_rcl_error_with_a_live_context_is_raised():
    rec = _Recorder()
    with pytest.raises(_rclpy.RCLError):
        BagRecorder.spin_until_done(rec, _Executor(rec, 2, shut_down=False))
