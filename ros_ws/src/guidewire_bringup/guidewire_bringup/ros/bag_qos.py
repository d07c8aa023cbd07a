"""QoS and message types between rclpy and the bag files (``rosbags`` profiles), the way rosbag2 handles them.

- Recording: each publisher's *offered* profile is stored (``offered_qos_profiles``), and the recorder subscribes
  with a profile every offer matches: reliable only if every publisher is reliable, transient local only if every
  publisher is (rosbag2's ``adapt_request_to_offers``), keep last with a deep queue.
- Playing: one publisher per topic offering what the recorded publishers offered (reliable / transient local only
  if all of them were), keep last with the recorded depth for transient-local (latched) topics, so late joiners get
  what they would have got, and a deeper one for volatile topics so a fast replay does not overwrite samples the
  DDS layer has not yet delivered.
"""
from __future__ import annotations

import importlib
from typing import Sequence

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

_INFINITE_NS = 9223372036854775807


def _time(d: Duration) -> QosTime:
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= _INFINITE_NS:
        ns = _INFINITE_NS
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _duration(t: QosTime) -> Duration | None:
    ns = int(t.sec) * 1_000_000_000 + int(t.nsec)
    return None if ns <= 0 or ns >= _INFINITE_NS else Duration(nanoseconds=ns)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """An offered rclpy profile (from ``get_publishers_info_by_topic``) as recorded in metadata.yaml."""
    return Qos(
        history=QosHistory(int(profile.history)), depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)), durability=QosDurability(int(profile.durability)),
        deadline=_time(profile.deadline), lifespan=_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _all(profiles: Sequence[Qos], attr: str, value) -> bool:
    return bool(profiles) and all(getattr(q, attr) == value for q in profiles)


def subscription_qos(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """The recorder's request that every offer in ``offers`` matches (see the module docstring)."""
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(int(depth), 1),
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def publisher_qos(recorded: Sequence[Qos], min_volatile_depth: int = 100) -> QoSProfile:
    """The player's offer for a topic recorded with the publishers' profiles ``recorded`` (module docstring).
    A topic recorded without profiles is played reliable, volatile."""
    reliable = not recorded or _all(recorded, 'reliability', QosReliability.RELIABLE)
    latched = _all(recorded, 'durability', QosDurability.TRANSIENT_LOCAL)
    depth = max([q.depth for q in recorded if q.history == QosHistory.KEEP_LAST] or [1])
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                         depth=max(depth, 1) if latched else max(depth, min_volatile_depth),
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    if recorded:
        first = recorded[0]
        for attr in ('deadline', 'lifespan'):
            d = _duration(getattr(first, attr))
            if d is not None:
                setattr(profile, attr, d)
        if first.liveliness in (QosLiveliness.MANUAL_BY_TOPIC,):
            profile.liveliness = LivelinessPolicy.MANUAL_BY_TOPIC
    return profile


def message_class(msgtype: str):
    """The Python class of ``pkg/msg/Name`` (``ValueError`` if it is not installed)."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a message type name: {msgtype!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {msgtype} is not installed') from None
