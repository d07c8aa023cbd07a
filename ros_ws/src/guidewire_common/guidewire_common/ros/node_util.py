"""What every node of the workspace shares: read-only parameter descriptors with ranges, and the Jazzy ``main``.

``run_node(factory, name)`` is ros2/demos' pattern (``rclpy.init``; ``spin``; ``KeyboardInterrupt`` /
``ExternalShutdownException`` end it quietly; ``destroy_node`` and ``try_shutdown`` always), plus:

- a node whose configuration is bad (``factory`` raising ``ValueError``, ``KeyError``, ``OSError`` or a
  ``ParameterException``) logs one ``cannot start: ...`` line and exits with 2;
- it spins in a :class:`~.executor.TolerantExecutor`: rclpy's single-threaded semantics at less CPU per message
  (its wait set is kept between spins), and a message rclpy cannot turn into a Python message costs that one
  message and a throttled warning naming the topic, not the node. An exception in a callback still ends the node.
"""
from __future__ import annotations

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from guidewire_common.ros.executor import TolerantExecutor

__all__ = ['TolerantExecutor', 'descriptor', 'run_node', 'spin_tolerant']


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
