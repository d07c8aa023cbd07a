"""What every node of the workspace shares: read-only parameter descriptors with ranges, and the Jazzy ``main``.

``run_node(factory, name)`` is ros2/demos' pattern (``rclpy.init``; ``spin``; ``KeyboardInterrupt`` /
``ExternalShutdownException`` end it quietly; ``destroy_node`` and ``try_shutdown`` always), plus:

- a node whose configuration is bad (``factory`` raising ``ValueError``, ``KeyError``, ``OSError`` or a
  ``ParameterException``) logs one ``cannot start: ...`` line and exits with 2;
- it spins in a :class:`TolerantExecutor`: a message the middleware delivers but rclpy cannot turn into a Python
  message (``take_message`` raising ``RuntimeError: Unable to convert call argument '0' to Python object``, seen
  once in CI on ``nav_policy_node``) costs that one message and a throttled warning in the node's log naming the
  topic, not the node. An exception in a callback still ends the node: only the take is guarded.
"""
from __future__ import annotations

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor, await_or_execute
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription


def descriptor(description: str, ptype: int, *, fp_range=None, int_range=None,
               choices: tuple[str, ...] = ()) -> ParameterDescriptor:
    """A read-only ``ParameterDescriptor`` of type ``ptype`` with an optional float or integer range and the
    allowed values (``choices``) in its ``additional_constraints``."""
    d = ParameterDescriptor(description=description, type=ptype, read_only=True)
    if choices:
        d.additional_constraints = 'one of: ' + ', '.join(choices)
    if fp_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(fp_range[0]), to_value=float(fp_range[1]),
                                                     step=0.0)]
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(int_range[0]), to_value=int(int_range[1]), step=1)]
    return d


#: a /clock at or beyond this many seconds is dropped: the nodes could not stamp their outputs with it (int32)
MAX_CLOCK_SEC = 2 ** 31 - 2


class TolerantExecutor(SingleThreadedExecutor):
    """A ``SingleThreadedExecutor`` whose failed *takes* drop the one message instead of raising out of spin.

    rclpy 7.1 raises a take's ``RuntimeError`` (the C message could not be converted) from ``spin_once``, which
    ends ``rclpy.spin`` and with it the node; here it is logged (throttled) and counted in ``failed_takes``
    per topic, and the subscription goes on with the next message. ``logger``: where the warning goes (the
    node's, from :func:`spin_tolerant`)."""

    THROTTLE_S = 2.0

    def __init__(self, *args, logger=None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.failed_takes: dict[str, int] = {}
        self._logger = logger if logger is not None else rclpy.logging.get_logger('tolerant_executor')

    def _take_subscription(self, sub):
        if sub.topic_name == '/clock' and not sub.raw:
            return self._take_clock(sub)
        try:
            return super()._take_subscription(sub)
        except RuntimeError as exc:                 # RCLError is one too
            if not self._context.ok():
                return None                         # shutting down: nothing is lost that anyone waits for
            topic = sub.topic_name
            self.failed_takes[topic] = self.failed_takes.get(topic, 0) + 1
            self._logger.warning(
                f'lost a message on {topic}: rclpy could not take it ({exc}); '
                f'{self.failed_takes[topic]} lost on this topic so far', throttle_duration_sec=self.THROTTLE_S)
            return None


    def _take_clock(self, sub):
        """rclpy's sim-time source raises out of spin on a ``/clock`` before 0 (``ValueError: Seconds value must
        not be negative``), which ends the node: such a clock message is dropped here, with a warning. The rest is
        rclpy's own take (``Executor._take_subscription``)."""
        try:
            with sub.handle:
                msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
        except InvalidHandle:
            return None
        except RuntimeError as exc:
            if not self._context.ok():
                return None
            self._logger.warning(f'lost a message on /clock: {exc}', throttle_duration_sec=self.THROTTLE_S)
            return None
        if msg_info is None:
            return None
        clock = msg_info[0].clock
        if clock.sec < 0 or clock.nanosec >= 1_000_000_000 or clock.sec >= MAX_CLOCK_SEC:
            self.failed_takes['/clock'] = self.failed_takes.get('/clock', 0) + 1
            self._logger.warning(f'dropping a /clock message with an invalid time (sec {clock.sec}, nanosec '
                                 f'{clock.nanosec})', throttle_duration_sec=self.THROTTLE_S)
            return None
        msg_tuple = (msg_info[0],) if sub._callback_type is Subscription.CallbackType.MessageOnly else msg_info

        async def _execute():
            await await_or_execute(sub.callback, *msg_tuple)
        return _execute


def spin_tolerant(node) -> None:
    """``rclpy.spin(node)`` in a :class:`TolerantExecutor` (until the context shuts down)."""
    executor = TolerantExecutor(context=node.context, logger=node.get_logger())
    try:
        rclpy.spin(node, executor)
    finally:
        executor.shutdown()


def run_node(factory, name: str, args=None) -> int:
    """Create the node with ``factory()`` and spin it until Ctrl-C or shutdown; 2 if it cannot start, else 0."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except (ValueError, KeyError, OSError, ParameterException) as exc:   # AnatomyError is a ValueError
            rclpy.logging.get_logger(name).error(f'cannot start: {exc}')
            return 2
        spin_tolerant(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        # SIGINT shuts the context down while a timer callback may still be publishing: that publish fails
        # with "context is invalid"; only a middleware error with the context still up is a real one
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
