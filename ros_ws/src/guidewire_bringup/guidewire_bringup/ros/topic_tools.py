"""``gwnav topic list | echo | hz`` for a running graph (ros2cli is not available as wheels).

- :func:`list_topics`: names, types and publisher/subscriber counts after a discovery wait.
- :func:`message_to_data`: a message as plain data for YAML-ish or JSON output; arrays longer than
  ``max_items`` are summarised (length, dtype, min/max, the first items), so a 256x256 image prints in one line.
- :class:`RateMeter`: rate and the min/max/std of the period over a sliding window of receive times (what
  ``ros2 topic hz`` prints), fed by a raw subscription (nothing is decoded).
"""
from __future__ import annotations

import array
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile

from .bag_qos import message_class, subscription_qos


def wait_for_graph(node: Node, executor, wait_s: float, topic: str | None = None) -> None:
    """Spin ``wait_s`` seconds so discovery sees the graph (returns early once ``topic`` has a publisher)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if topic is not None and node.count_publishers(topic) > 0:
            return
        executor.spin_once(timeout_sec=0.05)


def list_topics(node: Node) -> list[dict]:
    """Every topic: ``name``, ``types``, ``publishers``, ``subscribers``; sorted by name."""
    return [{'name': name, 'types': list(types), 'publishers': node.count_publishers(name),
             'subscribers': node.count_subscribers(name)}
            for name, types in sorted(node.get_topic_names_and_types())]


def topic_type(node: Node, topic: str) -> str | None:
    for name, types in node.get_topic_names_and_types():
        if name == topic and types:
            return types[0]
    return None


def offered_qos(node: Node, topic: str) -> QoSProfile:
    """A subscription QoS that matches every publisher of ``topic`` (as the recorder does)."""
    return subscription_qos([i.qos_profile for i in node.get_publishers_info_by_topic(topic)], 10)


def resolve_message_class(msgtype: str):
    return message_class(msgtype)


# ------------------------------------------------------------------------------------------------ echo
def _summarise_sequence(values, max_items: int):
    arr = np.asarray(values) if not isinstance(values, (bytes, bytearray)) else np.frombuffer(values, np.uint8)
    if arr.dtype == object or len(arr) <= max_items:
        return None
    head = arr[:max_items].tolist()
    summary = {'len': int(len(arr)), 'dtype': str(arr.dtype), 'first': head}
    if arr.dtype.kind in 'biuf' and len(arr):
        summary['min'] = arr.min().item()
        summary['max'] = arr.max().item()
    return summary


def message_to_data(msg, max_items: int = 16):
    """Plain dicts/lists/numbers/strings of a ROS message; long numeric arrays and long lists summarised."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_data(getattr(msg, name), max_items) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray, array.array, np.ndarray)):
        summary = _summarise_sequence(msg, max_items)
        if summary is not None:
            return {'<array>': summary}
        return [v.item() if hasattr(v, 'item') else v for v in (list(msg) if not isinstance(msg, np.ndarray)
                                                              else msg.tolist())]
    if isinstance(msg, (list, tuple)):
        if len(msg) > max_items and not (msg and hasattr(msg[0], 'get_fields_and_field_types')):
            return {'<array>': _summarise_sequence(list(msg), max_items) or {'len': len(msg)}}
        items = [message_to_data(v, max_items) for v in msg[:max_items]]
        if len(msg) > max_items:
            items.append(f'... {len(msg) - max_items} more ({len(msg)} in all)')
        return items
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def _inline(v) -> bool:
    """A list of numbers/strings/bools: printed on one line as ``[a, b, c]``."""
    return isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v)


def to_yaml_lines(data, indent: int = 0) -> list[str]:
    """A YAML-ish rendering (``key: value``, nested blocks indented by two spaces, flat lists inline)."""
    pad = '  ' * indent
    lines = []
    if isinstance(data, dict):
        for k, v in data.items():
            if _inline(v):
                lines.append(f'{pad}{k}: [{", ".join(_scalar(x) for x in v)}]')
            elif isinstance(v, (dict, list)) and v:
                lines.append(f'{pad}{k}:')
                lines.extend(to_yaml_lines(v, indent + 1))
            else:
                lines.append(f'{pad}{k}: {_scalar(v)}')
    elif isinstance(data, list):
        for v in data:
            if isinstance(v, (dict, list)) and v:
                sub = to_yaml_lines(v, indent + 1)
                lines.append(f'{pad}- {sub[0].lstrip()}')
                lines.extend(sub[1:])
            else:
                lines.append(f'{pad}- {_scalar(v)}')
    else:
        lines.append(f'{pad}{_scalar(data)}')
    return lines


def _scalar(v) -> str:
    if isinstance(v, str):
        return repr(v) if v == '' or v.strip() != v or ':' in v else v
    if isinstance(v, (dict, list)):
        return '{}' if isinstance(v, dict) else '[]'
    return str(v)


# ------------------------------------------------------------------------------------------------ hz
@dataclass(frozen=True)
class RateStats:
    rate_hz: float
    min_s: float
    max_s: float
    std_s: float
    window: int
    count: int


class RateMeter:
    """Receive times (s) in a window of ``window`` periods."""

    def __init__(self, window: int = 100) -> None:
        if window < 2:
            raise ValueError(f'window must be >= 2, got {window}')
        self.times: deque[float] = deque(maxlen=window + 1)
        self.count = 0

    def tick(self, t_s: float | None = None) -> None:
        self.times.append(time.monotonic() if t_s is None else float(t_s))
        self.count += 1

    def stats(self) -> RateStats | None:
        if len(self.times) < 2:
            return None
        periods = np.diff(np.asarray(self.times))
        mean = float(periods.mean())
        return RateStats(1.0 / mean if mean > 0 else math.inf, float(periods.min()), float(periods.max()),
                         float(periods.std()), len(periods), self.count)


def format_rate(s: RateStats) -> str:
    return (f'average rate: {s.rate_hz:.3f}\n\tmin: {s.min_s:.4f}s max: {s.max_s:.4f}s std dev: {s.std_s:.5f}s '
            f'window: {s.window}')
