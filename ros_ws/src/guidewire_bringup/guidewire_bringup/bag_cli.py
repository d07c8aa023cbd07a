"""``gwnav bag record | play | info | repair | bench``: rosbag2 (MCAP) bags of the graph's traffic.

Registration is argparse only; rclpy and the bag modules are imported when a command runs.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_USAGE = 2


def _error(message: str) -> int:
    print(f'gwnav: error: {message}', file=sys.stderr)
    return EXIT_USAGE


def register_bag(subparsers) -> None:
    group = subparsers.add_parser('bag', help='record, play and inspect rosbag2 (MCAP) bags',
                                  description='Record, play and inspect rosbag2 bags (metadata v9, MCAP storage).')
    sub = group.add_subparsers(title='commands')

    rec = sub.add_parser('record', help='record topics of the running graph into a new bag directory',
                         description='Subscribe (raw bytes, offered QoS) and write a rosbag2 MCAP bag. '
                                     'Ctrl-C / SIGTERM / --duration / --max-mb stop it and close the bag.')
    rec.add_argument('--out', '-o', required=True, type=Path, help='bag directory to create (must not exist)')
    rec.add_argument('--topics', nargs='+', default=[], metavar='T', help='topics to record')
    rec.add_argument('--all', '-a', action='store_true', dest='all_topics',
                     help='record every topic with a publisher (not /rosout, /parameter_events); new ones too')
    rec.add_argument('--duration', type=float, default=None, metavar='S', help='stop after S seconds')
    rec.add_argument('--max-mb', type=float, default=None, metavar='M', help='stop once the file holds M MB')
    rec.add_argument('--discovery-timeout', type=float, default=10.0, metavar='S',
                     help='wait this long for the requested topics to have publishers (default 10)')
    rec.add_argument('--queue-depth', type=int, default=100, help='subscription queue depth (default 100)')
    rec.add_argument('--flush-interval', type=float, default=1.0, metavar='S',
                     help='close and flush a chunk at least this often: what a SIGKILL can lose (default 1)')
    rec.add_argument('--json', action='store_true', help='print the result as one JSON object')
    rec.set_defaults(func=run_record)

    play = sub.add_parser('play', help='publish a bag with its recorded QoS and timing',
                          description='Publish the recorded serialized messages at the recorded timing / --rate.')
    play.add_argument('bag', type=Path, help='bag directory')
    play.add_argument('--rate', '-r', type=float, default=1.0, help='speed factor (default 1.0)')
    play.add_argument('--topics', nargs='+', default=None, metavar='T', help='play only these topics')
    play.add_argument('--clock', action='store_true',
                      help="publish /clock from the bag's stamps (the bag's own /clock if it has one)")
    play.add_argument('--clock-hz', type=float, default=100.0, help='rate of the generated /clock (default 100)')
    play.add_argument('--loop', '-l', action='store_true', help='play again and again until Ctrl-C')
    play.add_argument('--wait-for-subscribers', action='store_true',
                      help='start only once every played topic has a subscriber')
    play.add_argument('--min-subscribers', nargs='+', default=['1'], metavar='N|TOPIC=N',
                      help='with --wait-for-subscribers: N matched subscribers on every played topic (default 1), '
                           'TOPIC=N on that one')
    play.add_argument('--wait-timeout', type=float, default=10.0, metavar='S',
                      help='deadline of --wait-for-subscribers (default 10 s)')
    play.add_argument('--delay', type=float, default=0.0, metavar='S', help='sleep S seconds before playing')
    play.add_argument('--queue-depth', type=int, default=100,
                      help='publisher queue of volatile topics (default 100; latched ones keep the recorded depth)')
    play.add_argument('--recover', action='store_true',
                      help='play a truncated bag (killed recorder) up to its last complete chunk')
    play.add_argument('--json', action='store_true', help='print the result as one JSON object')
    play.set_defaults(func=run_play)

    info = sub.add_parser('info', help='topics, counts, rates, types, size, duration of a bag',
                          description='Print what a bag holds; a bag cut short by a killed recorder is recovered '
                                      'up to its last complete chunk and reported as truncated.')
    info.add_argument('bag', type=Path, help='bag directory')
    info.add_argument('--json', action='store_true', help='print one JSON object')
    info.set_defaults(func=run_info)

    rep = sub.add_parser('repair', help='rewrite a truncated bag as a complete one',
                         description='Recover a truncated bag up to its last complete chunk into a new bag.')
    rep.add_argument('bag', type=Path, help='the truncated bag directory')
    rep.add_argument('--out', '-o', required=True, type=Path, help='new bag directory (must not exist)')
    rep.add_argument('--json', action='store_true', help='print the new bag as one JSON object')
    rep.set_defaults(func=run_repair)

    bench = sub.add_parser('bench', help='record and play throughput on this machine',
                           description='Publish 256x256 mono16 images at 15 Hz plus small topics (and a burst), '
                                       'record them, play them back, count and time what arrives.')
    bench.add_argument('--duration', type=float, default=10.0, metavar='S', help='streaming phase (default 10)')
    bench.add_argument('--burst', type=int, default=300, metavar='N', help='images in the burst (default 300)')
    bench.add_argument('--json', action='store_true', help='print one JSON object')
    bench.set_defaults(func=run_bench)


def _positive_bytes(mb: float) -> int:
    if not 0 < mb < 1e9:
        raise ValueError(f'--max-mb must be > 0, got {mb}')
    return int(mb * 1e6)


def run_info(args: argparse.Namespace) -> int:
    from .core.bag_info import format_text, summarize
    from .core.bag_read import open_bag
    from .core.bag_write import BagError
    try:
        with open_bag(args.bag) as bag:
            summary = summarize(bag)
    except BagError as exc:
        return _error(str(exc))
    print(json.dumps(summary) if args.json else format_text(summary))
    return 0


def run_repair(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .core.bag_info import format_text, repair_bag
    from .core.bag_read import open_bag
    from .core.bag_write import BagError
    try:
        with open_bag(args.bag) as bag:
            total = bag.size_bytes
        with tqdm(total=total, unit='B', unit_scale=True, desc='repair', disable=None, file=sys.stderr) as bar:
            summary = repair_bag(args.bag, args.out, progress=bar.update)
    except BagError as exc:
        return _error(str(exc))
    print(json.dumps(summary) if args.json else format_text(summary))
    return 0


def run_record(args: argparse.Namespace) -> int:
    from .core.bag_write import BagError, WriterConfig
    try:
        from .ros.bag_recorder import RecordConfig, record
        config = RecordConfig(
            out=args.out, topics=tuple(args.topics), all_topics=args.all_topics, duration_s=args.duration,
            max_bytes=None if args.max_mb is None else _positive_bytes(args.max_mb),
            discovery_timeout_s=args.discovery_timeout, queue_depth=args.queue_depth,
            writer=WriterConfig(flush_interval_s=args.flush_interval))
        if config.out.exists():
            return _error(f'{config.out} exists already (bags are never overwritten)')
        if not config.out.resolve().parent.is_dir():
            return _error(f'parent directory of {config.out} does not exist')
        result = record(config, on_started=lambda node: print(
            f'gwnav: bag record: recording {", ".join(sorted(node.per_topic))} to {config.out}',
            file=sys.stderr, flush=True))
    except (BagError, ValueError) as exc:
        return _error(str(exc))
    summary = {'path': str(result.path), 'messages': result.messages, 'payload_bytes': result.payload_bytes,
               'file_bytes': result.file_bytes, 'elapsed_s': round(result.elapsed_s, 3),
               'stop_reason': result.stop_reason, 'topics': result.per_topic}
    print(f'gwnav: bag record: {result.messages} messages, {result.file_bytes / 1e6:.2f} MB in '
          f'{result.elapsed_s:.1f} s ({result.stop_reason}) -> {result.path}', file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0


def _min_subscribers(specs) -> tuple[int, tuple[tuple[str, int], ...]]:
    """``--min-subscribers`` values (``N`` for every topic, ``TOPIC=N`` for one) -> (N, ((topic, N), ...))."""
    every, by_topic = 1, {}
    for spec in specs:
        topic, _, count = spec.rpartition('=')
        try:
            n = int(count)
        except ValueError:
            raise ValueError(f'--min-subscribers takes N or TOPIC=N, got {spec!r}') from None
        if topic:
            by_topic[topic] = n
        else:
            every = n
    return every, tuple(sorted(by_topic.items()))


def run_play(args: argparse.Namespace) -> int:
    from .core.bag_write import BagError
    try:
        from .ros.bag_player import PlayConfig, play
        every, by_topic = _min_subscribers(args.min_subscribers)
        config = PlayConfig(bag=args.bag, rate=args.rate, topics=None if args.topics is None else tuple(args.topics),
                            clock=args.clock, clock_hz=args.clock_hz, loop=args.loop,
                            wait_for_subscribers=args.wait_for_subscribers, min_subscribers=every,
                            min_subscribers_by_topic=by_topic,
                            wait_timeout_s=args.wait_timeout, delay_s=args.delay, recover=args.recover,
                            queue_depth=args.queue_depth)
        result = play(config)
    except (BagError, ValueError) as exc:
        return _error(str(exc))
    except TimeoutError as exc:
        print(f'gwnav: error: {exc}', file=sys.stderr)
        return 1
    summary = {'messages': result.messages, 'payload_bytes': result.payload_bytes,
               'elapsed_s': round(result.elapsed_s, 3), 'loops': result.loops,
               'clock_source': result.clock_source, 'clock_messages': result.clock_messages,
               'interrupted': result.interrupted}
    print(f'gwnav: bag play: {result.messages} messages in {result.elapsed_s:.2f} s'
          + (' (interrupted)' if result.interrupted else ''), file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0


def run_bench(args: argparse.Namespace) -> int:
    from .ros.bag_bench import BenchConfig, run
    try:
        config = BenchConfig(duration_s=args.duration, burst=args.burst)
    except ValueError as exc:
        return _error(str(exc))
    result = run(config)
    print(json.dumps(result) if args.json else '\n'.join(f'{k}: {v}' for k, v in result.items()))
    return 0
