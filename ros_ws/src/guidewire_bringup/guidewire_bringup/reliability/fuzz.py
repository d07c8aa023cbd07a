"""The malformed-message fuzzer over real DDS: publish malformed messages on every topic a node subscribes to,
then check that the node is alive (its process and its presence in the graph) and still publishes.

The node is found by name in the graph (``node``); with ``command`` the fuzzer starts it itself (and
``companions``, e.g. the simulator that feeds a controller valid traffic), in their own process groups, and stops
them at the end. Its subscriptions are discovered with ``get_subscriber_names_and_types_by_node`` (``/rosout``
and ``/parameter_events`` excluded), its publications with ``get_publisher_names_and_types_by_node``. For each
subscribed topic the base message is the newest real one seen on the graph (another node publishing it), else
:func:`~guidewire_bringup.reliability.bases.default_base`; the malformed variants are
:func:`~guidewire_bringup.reliability.malformed.cases`, sent round-robin over topics and cases at ``rate_hz``,
stamped with the newest ``/clock`` (or wall) time. The publishers match the subscription's QoS (reliable, the
subscription's durability).

Verdicts: **crash** (the process exited, or the node left the graph), **silent** (a topic it published
periodically before the fuzzing -- 3 or more messages in the ``check_s`` window -- got none in the window after).
On a failure, with ``command``, the last ``isolate`` messages are replayed one by one into a fresh node to find the
one that does it alone (``culprit``).
"""
from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from guidewire_bringup.reliability.bases import default_base, restamp
from guidewire_bringup.reliability.malformed import SPECIFIC, cases, clone, describe, message_class

INFRA_TOPICS = ('/rosout', '/parameter_events')
#: the node's presence in the graph is checked every this many messages (its process after every one); on a
#: failure, at least the messages since the last check (+2 in flight) are replayed one by one
PRESENCE_EVERY = 5
#: after a publisher matched, the subscriber's side of the discovery may lag: a best-effort reader drops what
#: arrives before it knows the writer, so the first message waits this long
MATCH_SETTLE_S = 0.5


@dataclass
class FuzzConfig:
    count: int = 200
    rate_hz: float = 200.0
    seed: int = 0
    start_timeout_s: float = 120.0
    discover_s: float = 2.0        # subscriptions must stay unchanged this long before fuzzing
    check_s: float = 3.0           # window of the publishing check, before and after
    isolate: int = 8               # on a failure, replay this many of the last messages one by one (0: don't)
    exclude_topics: tuple[str, ...] = INFRA_TOPICS
    topics: tuple[str, ...] = ()   # only these (default: every subscribed topic)
    exclude_cases: tuple[str, ...] = ()   # leave out the cases whose name contains one of these (known culprits)

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f'count must be >= 1, got {self.count}')
        if not self.rate_hz > 0:
            raise ValueError(f'rate_hz must be > 0, got {self.rate_hz}')
        if not (self.check_s > 0 and self.start_timeout_s > 0 and self.discover_s >= 0):
            raise ValueError('check_s and start_timeout_s must be > 0, discover_s >= 0')
        if self.isolate < 0:
            raise ValueError(f'isolate must be >= 0, got {self.isolate}')


# ------------------------------------------------------------------------------------------------ processes
@dataclass
class Proc:
    argv: list[str]
    popen: subprocess.Popen
    log: Path

    @property
    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, n: int = 3000) -> str:
        try:
            return self.log.read_text(errors='replace')[-n:]
        except FileNotFoundError:
            return ''

    def stop(self, timeout_s: float = 5.0) -> int | None:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.popen.poll() is not None:
                break
            try:
                os.killpg(self.popen.pid, sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                continue
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)   # anything the leader left behind in its group
        except (ProcessLookupError, PermissionError):
            pass
        return self.popen.poll()


def start(argv: Sequence[str], log_dir: Path, env: dict) -> Proc:
    log = log_dir / f'{Path(argv[0]).name}-{time.monotonic_ns()}.log'
    with open(log, 'wb') as fh:
        popen = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                 start_new_session=True)
    return Proc(list(argv), popen, log)


# ------------------------------------------------------------------------------------------------ graph
class Graph:
    """The fuzzer's own rclpy node (a private context) and the graph queries it needs."""

    def __init__(self, domain_id: int | None) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        self.context = Context()
        kwargs = {} if domain_id is None else {'domain_id': domain_id}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self.node = Node(f'gwnav_fuzzer_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock_s = None
        self._clock_sub = None

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self.context.ok():
            rclpy.shutdown(context=self.context)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(0.01, left))

    def present(self, name: str, ns: str = '/') -> bool:
        return (name, ns) in self.node.get_node_names_and_namespaces()

    def subscriptions(self, name: str, ns: str = '/') -> dict[str, str]:
        return {t: types[0] for t, types in self.node.get_subscriber_names_and_types_by_node(name, ns)}

    def publications(self, name: str, ns: str = '/') -> dict[str, str]:
        return {t: types[0] for t, types in self.node.get_publisher_names_and_types_by_node(name, ns)}

    def track_clock(self) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        def on_clock(msg):
            self.clock_s = msg.clock.sec + msg.clock.nanosec * 1e-9
        self._clock_sub = self.node.create_subscription(
            Clock, '/clock', on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    def freeze_clock(self) -> None:
        """Stop following ``/clock`` (the fuzzer's own malformed clocks must not become its stamps): from now on
        :meth:`now_s` is the last time seen plus the wall time since."""
        if self._clock_sub is not None:
            self.node.destroy_subscription(self._clock_sub)
            self._clock_sub = None
        self._frozen = (self.clock_s, time.monotonic())

    def now_s(self) -> float:
        frozen = getattr(self, '_frozen', None)
        if frozen is not None:
            return (frozen[0] if frozen[0] is not None else time.time()) + (time.monotonic() - frozen[1])
        return self.clock_s if self.clock_s is not None else time.time()


def _publisher_qos(graph: Graph, topic: str, node: str):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    durability = DurabilityPolicy.VOLATILE
    for info in graph.node.get_subscriptions_info_by_topic(topic):
        if info.node_name == node and info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


class Watch:
    """Counts the messages on the target's published topics (raw, best effort: matches every publisher) and keeps
    the newest real message of the topics it will fuzz (their base messages, :meth:`capture`)."""

    def __init__(self, graph: Graph, published: dict[str, str]) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self._qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.counts = {t: 0 for t in published}
        self.latest: dict[str, object] = {}
        self._subs = []
        for t, ty in published.items():
            self._subs.append(graph.node.create_subscription(
                message_class(ty), t, lambda m, t=t: self._count(t), self._qos, raw=True))

    def capture(self, graph: Graph, fuzzed: dict[str, str], target: str) -> None:
        """Keep the newest message other nodes publish on each of ``fuzzed``."""
        for t, ty in fuzzed.items():
            others = [i for i in graph.node.get_publishers_info_by_topic(t)
                      if i.node_name not in (target, graph.node.get_name())]
            if others and t not in self.counts:
                self._subs.append(graph.node.create_subscription(
                    message_class(ty), t, lambda m, t=t: self.latest.__setitem__(t, m), self._qos))

    def close(self, graph: Graph) -> None:
        for sub in self._subs:
            graph.node.destroy_subscription(sub)
        self._subs = []

    def _count(self, topic: str) -> None:
        self.counts[topic] += 1

    def window(self, graph: Graph, seconds: float) -> dict[str, int]:
        before = dict(self.counts)
        graph.spin(seconds)
        return {t: self.counts[t] - before[t] for t in self.counts}


def _ready(graph: Graph, node: str, cfg: FuzzConfig, proc: Proc | None) -> tuple[Watch, dict, dict[str, int]]:
    """Wait for the node to publish (its constructor done; a controller needs its inputs first): (watch of its
    published topics, those topics, the baseline window's counts)."""
    _wait(lambda: graph.present(node), cfg.start_timeout_s, graph, f'node {node} in the graph', proc)
    end = time.monotonic() + cfg.start_timeout_s

    def own_pubs():
        return {t: ty for t, ty in graph.publications(node).items() if t not in INFRA_TOPICS}
    published = own_pubs()
    watch = Watch(graph, published)
    before = watch.window(graph, cfg.check_s)
    while not _live(before) and time.monotonic() < end and (proc is None or proc.alive):
        if own_pubs() != published:            # publishers still being created
            watch.close(graph)
            published = own_pubs()
            watch = Watch(graph, published)
        before = watch.window(graph, cfg.check_s)
    return watch, published, before


def _wait(pred, timeout_s: float, graph: Graph, what: str, proc: Proc | None = None) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if proc is not None and not proc.alive:
            raise RuntimeError(f'{what}: the process exited with {proc.popen.returncode}:\n{proc.tail()}')
        if time.monotonic() > end:
            raise TimeoutError(f'timed out after {timeout_s:.0f} s waiting for {what}')
        graph.spin(0.05)


# ------------------------------------------------------------------------------------------------ fuzzing
@dataclass
class Sent:
    index: int
    topic: str
    case: str
    message: object = field(repr=False)


def _discover(graph: Graph, node: str, cfg: FuzzConfig, proc: Proc | None) -> dict[str, str]:
    """The node's subscriptions (infrastructure topics left out), once unchanged for ``discover_s``."""
    def own(subs):
        return {t: ty for t, ty in subs.items() if t not in cfg.exclude_topics}
    _wait(lambda: own(graph.subscriptions(node)), cfg.start_timeout_s, graph, f'a subscription of node {node}', proc)
    subs, since = own(graph.subscriptions(node)), time.monotonic()
    while time.monotonic() - since < cfg.discover_s:
        graph.spin(0.1)
        now = own(graph.subscriptions(node))
        if now != subs:
            subs, since = now, time.monotonic()
    if cfg.topics:
        missing = sorted(set(cfg.topics) - set(subs))
        if missing:
            raise ValueError(f'node {node} does not subscribe to {missing} (it does to {sorted(subs)})')
        subs = {t: subs[t] for t in cfg.topics}
    return subs


def _plan(subs: dict[str, str], watch: Watch, rng, t_s: float, exclude=()) -> list[tuple[str, object, list]]:
    """Per topic: (topic, base message, cases)."""
    plan = []
    for topic, ty in sorted(subs.items()):
        base = watch.latest.get(topic)
        base = clone(base) if base is not None else default_base(ty, t_s, rng)
        cs = cases(ty, base)
        n_specific = len(SPECIFIC[ty]()) if ty in SPECIFIC else 0
        generic = cs[n_specific:]
        order = rng.permutation(len(generic))
        cs = [c for c in cs[:n_specific] + [generic[i] for i in order]
              if not any(x in c[0] for x in exclude)]
        if cs:
            plan.append((topic, base, cs))
    return plan


def _live(before: dict[str, int]) -> list[str]:
    return sorted(t for t, n in before.items() if n >= 3)


def _check(graph, node, proc, watch, cfg, live) -> dict:
    alive = proc.alive if proc is not None else None
    present = graph.present(node)
    after = watch.window(graph, cfg.check_s) if present else {t: 0 for t in live}
    silent = [t for t in live if after.get(t, 0) == 0]
    crashed = (alive is False) or not present
    return {'alive': alive, 'in_graph': present, 'after': after, 'silent': silent,
            'verdict': 'crash' if crashed else ('silent' if silent else 'ok')}


def run_fuzz(node: str, cfg: FuzzConfig = FuzzConfig(), command: Sequence[str] | None = None,
             companions: Sequence[Sequence[str]] = (), domain_id: int | None = None, progress: bool = False) -> dict:
    """Fuzz node ``node`` (see the module doc); returns the figures and the verdict."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    log_dir = Path(tempfile.mkdtemp(prefix='gwnav-fuzz-'))
    procs: list[Proc] = []
    graph = Graph(domain_id)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.monotonic()
    try:
        for c in companions:
            procs.append(start(c, log_dir, env))
        proc = start(command, log_dir, env) if command else None
        if proc is not None:
            procs.append(proc)
        graph.track_clock()
        watch, published, before = _ready(graph, node, cfg, proc)
        subs = _discover(graph, node, cfg, proc)
        watch.capture(graph, subs, node)
        graph.spin(min(cfg.check_s, 1.0))
        live = _live(before)
        plan = _plan(subs, watch, rng, graph.now_s(), cfg.exclude_cases)
        if not plan:
            raise ValueError(f'nothing to fuzz: node {node} subscribes to no topic (besides {cfg.exclude_topics}) '
                             'or every case is excluded')
        pubs = {topic: graph.node.create_publisher(message_class(subs[topic]), topic,
                                                   _publisher_qos(graph, topic, node)) for topic, _, _ in plan}
        for topic, pub in pubs.items():
            _wait(lambda pub=pub: pub.get_subscription_count() >= 1, 10.0, graph, f'a match on {topic}')
        graph.spin(MATCH_SETTLE_S)
        graph.freeze_clock()
        sent, failure, history = _send(graph, node, proc, plan, pubs, cfg, rng, progress)
        check = _check(graph, node, proc, watch, cfg, live)
        if failure is None and check['verdict'] != 'ok':
            failure = {'verdict': check['verdict'], 'after_message': sent}
        for p in pubs.values():
            graph.node.destroy_publisher(p)
        watch.close(graph)
        log = proc.tail(10 ** 7) if proc is not None else ''
        out = {'node': node, 'command': list(command) if command else None, 'messages_sent': sent,
               'topics': {topic: {'type': subs[topic], 'cases': len(cs),
                                  'sent': sum(1 for s in history if s.topic == topic)} for topic, _, cs in plan},
               'cases_total': sum(len(cs) for _, _, cs in plan), 'published': sorted(published),
               'live_topics': live, 'before': before, **{k: check[k] for k in ('alive', 'in_graph', 'after',
                                                                              'silent')},
               'crashes': int(check['verdict'] == 'crash' or (failure or {}).get('verdict') == 'crash'),
               'verdict': failure['verdict'] if failure else 'ok', 'failure': failure,
               'warnings_logged': log.count('[WARN]'), 'errors_logged': log.count('[ERROR]'), 'seconds': 0.0}
        if failure is not None:
            out['last_messages'] = [{'index': s.index, 'topic': s.topic, 'case': s.case,
                                     'message': describe(s.message)} for s in history[-max(cfg.isolate, 5):]]
            out['node_log_tail'] = proc.tail() if proc is not None else ''
            if proc is not None and cfg.isolate:
                proc.stop()
                window = max(cfg.isolate, PRESENCE_EVERY + 2)
                iso = _Isolation(graph, node, command, env, log_dir, subs, cfg, procs)
                out['culprit'] = iso.single(history[-window:]) or iso.bisect(history)
                out['isolation_replays'] = iso.replays
        out['seconds'] = time.monotonic() - t0
        return out
    finally:
        for p in reversed(procs):
            p.stop()
        graph.close()


def _send(graph, node, proc, plan, pubs, cfg, rng, progress):
    history: list[Sent] = []
    period = 1.0 / cfg.rate_hz
    cursors = [0] * len(plan)
    prev_stamp = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.count, unit='msg', desc=f'fuzz {node}', mininterval=1.0)
    failure = None
    next_t = time.monotonic()
    try:
        for i in range(cfg.count):
            k = i % len(plan)
            topic, base, cs = plan[k]
            name, make = cs[cursors[k] % len(cs)]
            cursors[k] += 1
            restamp(base, graph.now_s())
            try:
                msg = make(base, rng, prev_stamp.get(topic))
            except (ValueError, TypeError, AssertionError, AttributeError, IndexError):
                continue   # a variant this base cannot take (e.g. a field the real message lacks)
            hdr = getattr(msg, 'header', None)
            prev_stamp[topic] = hdr.stamp if hdr is not None else None
            pubs[topic].publish(msg)
            history.append(Sent(i, topic, name, msg))
            if bar is not None:
                bar.update(1)
            next_t += period
            graph.spin(max(0.0, next_t - time.monotonic()))
            if (proc is not None and not proc.alive) or (i % PRESENCE_EVERY == PRESENCE_EVERY - 1
                                                          and not graph.present(node)):
                failure = {'verdict': 'crash', 'after_message': len(history)}
                break
    finally:
        if bar is not None:
            bar.close()
    return len(history), failure, history


class _Isolation:
    """Replays of sent messages into a fresh node (started again with ``command``; the companions keep running),
    to find the message that crashes or silences it."""

    def __init__(self, graph, node, command, env, log_dir, subs, cfg, procs) -> None:
        self.graph, self.node, self.command, self.env, self.log_dir = graph, node, command, env, log_dir
        self.subs, self.cfg, self.procs = subs, cfg, procs
        self.replays = 0

    def replay(self, msgs: list[Sent]) -> dict | None:
        """The check's verdict after ``msgs`` (None: the node survived them)."""
        graph, cfg = self.graph, self.cfg
        self.replays += 1
        proc = start(self.command, self.log_dir, self.env)
        self.procs.append(proc)
        watch = None
        pubs = {}
        try:
            watch, _, before = _ready(graph, self.node, cfg, proc)
            _discover(graph, self.node, cfg, proc)
            live = _live(before)
            for topic in sorted({m.topic for m in msgs}):
                pubs[topic] = graph.node.create_publisher(message_class(self.subs[topic]), topic,
                                                          _publisher_qos(graph, topic, self.node))
                _wait(lambda p=pubs[topic]: p.get_subscription_count() >= 1, 10.0, graph, f'a match on {topic}')
            graph.spin(MATCH_SETTLE_S)
            for m in msgs:
                pubs[m.topic].publish(m.message)
                graph.spin(1.0 / cfg.rate_hz)
            graph.spin(0.5)
            check = _check(graph, self.node, proc, watch, cfg, live)
            if check['verdict'] == 'ok':
                return None
            return {'verdict': check['verdict'], 'node_log_tail': proc.tail(1500)}
        except (RuntimeError, TimeoutError) as exc:
            return {'verdict': 'crash', 'error': str(exc)[:500]}
        finally:
            for p in pubs.values():
                graph.node.destroy_publisher(p)
            if watch is not None:
                watch.close(graph)
            proc.stop()

    def _culprit(self, m: Sent, found: dict) -> dict:
        return {'topic': m.topic, 'case': m.case, 'message': describe(m.message, 2000), **found}

    def single(self, candidates: list[Sent]) -> dict | None:
        """The first of ``candidates`` that does it alone."""
        for m in candidates:
            found = self.replay([m])
            if found:
                return self._culprit(m, found)
        return None

    def bisect(self, history: list[Sent], max_replays: int = 24) -> dict | None:
        """Halve the whole history while one half alone still does it; a single message at the end is the culprit,
        else the smallest failing run of messages (``messages``: their cases)."""
        cands = list(history)
        if not cands or not self.replay(cands):
            return None
        while len(cands) > 1 and self.replays < max_replays:
            half = len(cands) // 2
            first, second = cands[:half], cands[half:]
            if self.replay(first):
                cands = first
            elif self.replay(second):
                cands = second
            else:
                break   # it takes messages of both halves together
        if len(cands) == 1:
            return self._culprit(cands[0], {'verdict': 'crash or silent', 'found_by': 'bisection'})
        return {'verdict': 'needs several messages', 'found_by': 'bisection', 'messages': len(cands),
                'cases': [f'{m.topic}: {m.case}' for m in cands[:50]]}
