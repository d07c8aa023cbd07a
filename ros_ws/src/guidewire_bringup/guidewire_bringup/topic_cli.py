"""``gwnav topic list | echo TOPIC | hz TOPIC``: inspect a running graph (argparse here, rclpy when run)."""
from __future__ import annotations

import argparse
import json
import sys
import time

EXIT_USAGE = 2


def register_topic(subparsers) -> None:
    group = subparsers.add_parser('topic', help='list, echo and measure topics of a running graph',
                                  description='Inspect the topics of a running graph (ROS_DOMAIN_ID of the shell).')
    sub = group.add_subparsers(title='commands')

    lst = sub.add_parser('list', help='topics with their types', description='List topics with their types.')
    lst.add_argument('--wait', type=float, default=1.0, metavar='S', help='discovery time (default 1 s)')
    lst.add_argument('--verbose', '-v', action='store_true', help='also publisher and subscriber counts')
    lst.add_argument('--json', action='store_true', help='print one JSON object')
    lst.set_defaults(func=run_list)

    echo = sub.add_parser('echo', help='print the messages of a topic',
                          description='Print messages as YAML-ish blocks (or JSON lines); long arrays summarised.')
    echo.add_argument('topic', help='topic name (fluoro/image = /fluoro/image)')
    echo.add_argument('--once', action='store_true', help='print one message and exit')
    echo.add_argument('--count', type=int, default=None, metavar='N', help='exit after N messages')
    echo.add_argument('--json', action='store_true', help='one JSON object per message (one line each)')
    echo.add_argument('--max-items', type=int, default=16, metavar='N',
                      help='summarise arrays longer than N (default 16)')
    echo.add_argument('--timeout', type=float, default=5.0, metavar='S',
                      help='wait this long for a publisher of the topic (default 5 s)')
    echo.set_defaults(func=run_echo)

    hz = sub.add_parser('hz', help='receive rate of a topic',
                        description='Rate and min/max/std of the period over a window (raw bytes, no decode).')
    hz.add_argument('topic', help='topic name (fluoro/image = /fluoro/image)')
    hz.add_argument('--window', '-w', type=int, default=100, help='periods in the window (default 100)')
    hz.add_argument('--duration', type=float, default=None, metavar='S', help='exit after S seconds')
    hz.add_argument('--count', type=int, default=None, metavar='N', help='exit after N messages')
    hz.add_argument('--json', action='store_true', help='print one JSON object at the end (no running output)')
    hz.add_argument('--timeout', type=float, default=5.0, metavar='S',
                    help='wait this long for a publisher of the topic (default 5 s)')
    hz.set_defaults(func=run_hz)


def _error(message: str) -> int:
    print(f'gwnav: error: {message}', file=sys.stderr)
    return EXIT_USAGE


class _Session:
    """rclpy init + one node + executor; ``close`` always (ros2/demos style: try_shutdown)."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        rclpy.init()
        self.node = Node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def run_list(args: argparse.Namespace) -> int:
    from .ros.topic_tools import list_topics, wait_for_graph
    if not args.wait >= 0:
        return _error(f'--wait must be >= 0, got {args.wait}')
    s = _Session('gwnav_topic_list')
    try:
        wait_for_graph(s.node, s.executor, args.wait)
        topics = list_topics(s.node)
    finally:
        s.close()
    if args.json:
        print(json.dumps({'topics': topics}))
    else:
        for t in topics:
            extra = f'  [{t["publishers"]} pub, {t["subscribers"]} sub]' if args.verbose else ''
            print(f'{t["name"]} [{", ".join(t["types"])}]{extra}')
    return 0


def _open_topic(s, topic: str, timeout: float):
    """Full name, type and class of ``topic`` once it has a publisher; raises ValueError (exit 2) otherwise."""
    from .ros.bag_recorder import full_name
    from .ros.topic_tools import resolve_message_class, topic_type, wait_for_graph
    name = full_name(topic)
    wait_for_graph(s.node, s.executor, timeout, topic=name)
    msgtype = topic_type(s.node, name) if s.node.count_publishers(name) else None
    if msgtype is None:
        raise ValueError(f'unknown topic {name} (no publisher within {timeout:g} s)')
    return name, msgtype, resolve_message_class(msgtype)


def _spin(s, done, duration: float | None) -> bool:
    """Spin until ``done()`` or ``duration`` or Ctrl-C / shutdown; True if it ended normally."""
    from rclpy.executors import ExternalShutdownException
    end = None if duration is None else time.monotonic() + duration
    try:
        while not done() and (end is None or time.monotonic() < end):
            s.executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        return False
    return True


def run_echo(args: argparse.Namespace) -> int:
    from .ros.topic_tools import message_to_data, offered_qos, to_yaml_lines
    limit = 1 if args.once else args.count
    if limit is not None and limit < 1:
        return _error(f'--count must be >= 1, got {limit}')
    if not args.timeout >= 0 or args.max_items < 1:
        return _error(f'--timeout must be >= 0 and --max-items >= 1, got {args.timeout}, {args.max_items}')
    s = _Session('gwnav_topic_echo')
    try:
        try:
            name, _, cls = _open_topic(s, args.topic, args.timeout)
        except ValueError as exc:
            return _error(str(exc))
        seen = [0]

        def on_message(msg) -> None:
            if limit is not None and seen[0] >= limit:
                return
            seen[0] += 1
            data = message_to_data(msg, args.max_items)
            if args.json:
                print(json.dumps(data), flush=True)
            else:
                print('\n'.join(to_yaml_lines(data)) + '\n---', flush=True)
        s.node.create_subscription(cls, name, on_message, offered_qos(s.node, name))
        _spin(s, lambda: limit is not None and seen[0] >= limit, None)
    finally:
        s.close()
    return 0


def run_hz(args: argparse.Namespace) -> int:
    from .ros.topic_tools import RateMeter, format_rate, offered_qos
    for flag, value in (('--duration', args.duration), ('--count', args.count)):
        if value is not None and not value > 0:
            return _error(f'{flag} must be > 0, got {value}')
    if not args.timeout >= 0:
        return _error(f'--timeout must be >= 0, got {args.timeout}')
    try:
        meter = RateMeter(args.window)
    except ValueError as exc:
        return _error(str(exc))
    s = _Session('gwnav_topic_hz')
    try:
        try:
            name, msgtype, cls = _open_topic(s, args.topic, args.timeout)
        except ValueError as exc:
            return _error(str(exc))
        s.node.create_subscription(cls, name, lambda _data: meter.tick(), offered_qos(s.node, name), raw=True)
        if not args.json:
            def report() -> None:
                st = meter.stats()
                print(format_rate(st) if st else f'waiting for messages on {name}', flush=True)
            s.node.create_timer(1.0, report)
        _spin(s, lambda: args.count is not None and meter.count >= args.count, args.duration)
        st = meter.stats()
    finally:
        s.close()
    if args.json:
        out = {'topic': name, 'type': msgtype, 'count': meter.count}
        if st is not None:
            out.update(rate_hz=st.rate_hz, min_period_s=st.min_s, max_period_s=st.max_s, std_period_s=st.std_s,
                       window=st.window)
        print(json.dumps(out))
    elif st is not None:
        print(format_rate(st))
    return 0
