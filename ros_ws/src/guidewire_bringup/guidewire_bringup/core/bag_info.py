"""What ``gwnav bag info`` prints, and ``gwnav bag repair`` (a recovered bag rewritten as a complete one), ROS-free."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from .bag_read import Bag, open_bag
from .bag_write import BagError, BagWriter


def qos_summary(profiles) -> str:
    """``reliable/transient_local[/keep_last 1]`` for the first recorded profile (+ how many more publishers)."""
    if not profiles:
        return 'unknown'
    q = profiles[0]
    text = f'{q.reliability.name.lower()}/{q.durability.name.lower()}'
    if q.history.name in ('KEEP_LAST', 'KEEP_ALL'):      # discovery does not carry the history: often unknown
        text += f'/{q.history.name.lower()} {q.depth}'
    return text + (f' (+{len(profiles) - 1} publishers)' if len(profiles) > 1 else '')


def summarize(bag: Bag) -> dict:
    """The bag as one JSON-able dict: ``path``, ``storage``, ``truncated``, ``size_bytes``, ``duration_s``,
    ``start_ns``, ``end_ns``, ``message_count`` and ``topics`` (name -> ``type``, ``count``, ``rate_hz``, ``qos``).

    ``rate_hz`` of a topic is its ``count / bag duration`` (0 for a topic with fewer than two messages)."""
    duration_s = bag.duration_ns * 1e-9
    topics = {}
    for name, t in sorted(bag.topics.items()):
        rate = t.count / duration_s if duration_s > 0 and t.count > 1 else 0.0
        topics[name] = {'type': t.msgtype, 'count': t.count, 'rate_hz': round(rate, 3), 'qos': qos_summary(
            t.qos_profiles)}
    return {
        'path': str(bag.path), 'storage': bag.storage, 'truncated': bag.truncated, 'size_bytes': bag.size_bytes,
        'duration_s': round(duration_s, 6), 'start_ns': bag.start_ns, 'end_ns': bag.end_ns,
        'message_count': bag.message_count, 'topics': topics,
    }


def format_text(summary: dict) -> str:
    """The summary as ``ros2 bag info`` prints it, one topic per line."""
    lines = [
        f"Bag:          {summary['path']}",
        f"Storage:      {summary['storage']}" + ('  TRUNCATED: recovered up to the last complete chunk '
                                                  '(recorder killed?); `gwnav bag repair` rewrites it'
                                                  if summary['truncated'] else ''),
        f"Size:         {summary['size_bytes'] / 2**20:.3f} MiB",
        f"Duration:     {summary['duration_s']:.3f} s",
        f"Start / end:  {summary['start_ns']} / {summary['end_ns']} ns",
        f"Messages:     {summary['message_count']}",
        'Topics:',
    ]
    width = max((len(n) for n in summary['topics']), default=0)
    for name, t in summary['topics'].items():
        lines.append(f"  {name:<{width}}  {t['type']:<36} {t['count']:>7} msgs  {t['rate_hz']:>8.2f} Hz  "
                     f"{t['qos']}")
    return '\n'.join(lines)


def repair_bag(src: Path | str, out: Path | str, progress: Callable[[int], None] | None = None) -> dict:
    """Rewrite the (recovered) bag ``src`` as a complete bag ``out``: same topics, types, definitions, QoS
    profiles, stamps and bytes. Returns ``out``'s summary. ``out`` is removed if anything fails."""
    with open_bag(src) as bag:
        if not bag.topics:
            raise BagError(f'bag {src} has no topics')
        writer = BagWriter(out)
        with writer:
            for t in bag.topics.values():
                writer.add_topic(t.name, t.msgtype, t.qos_profiles, msgdef=t.msgdef or None,
                                 rihs01=t.rihs01 or None)
            for topic, stamp_ns, data in bag.messages():
                writer.write(topic, stamp_ns, data)
                if progress is not None:
                    progress(len(data))
    with open_bag(out) as repaired:
        return summarize(repaired)
