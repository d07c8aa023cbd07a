"""Helpers for tests over real DDS: domain-id allocation, polling waits with deadlines, managed subprocesses.

Importing this module does not import rclpy (the functions that need it import it lazily), so it is cheap
for test sessions that run no ROS test. ``tests/conftest.py`` wraps these helpers in fixtures and puts this
directory on ``sys.path`` (``from ros_helpers import wait_for_message``).

Every wait polls with a deadline (no fixed sleeps): it spins the node's executor (or sleeps a short poll
period when there is nothing to spin) until the condition holds, and raises ``TimeoutError`` with the last
observed state when the deadline passes.
"""
from __future__ import annotations

import atexit
import errno
import fcntl
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.prefix) / 'bin'   # the venv that runs pytest: node executables and gwnav live here
DOMAIN_ID_RANGE = range(1, 102)       # 0 (the default domain) is never used by tests
DOMAIN_ID_ENV = 'GWNAV_TEST_ROS_DOMAIN_ID'
POLL_S = 0.02

# ---------------------------------------------------------------------------------------------------------------
# ROS domain ids

_domain_locks: dict[int, int] = {}   # domain id -> fd holding its lock (released when the process ends)


def allocate_domain_id(preferred: int | None = None) -> int:
    """Reserve a ROS domain id no other process on this machine holds, for the life of this process.

    Uses one ``flock``-ed file per id under the temp directory; ids are tried starting from one derived from the
    pid so concurrent sessions rarely contend. ``GWNAV_TEST_ROS_DOMAIN_ID`` (if set) is taken as the preferred id.
    Each call returns a new id (call twice for a second, isolated domain).
    """
    if preferred is None and os.environ.get(DOMAIN_ID_ENV):
        preferred = int(os.environ[DOMAIN_ID_ENV])
    ids = list(DOMAIN_ID_RANGE)
    start = ids.index(preferred) if preferred in ids else os.getpid() % len(ids)
    lock_dir = Path(tempfile.gettempdir())
    for domain_id in ids[start:] + ids[:start]:
        if domain_id in _domain_locks:
            continue
        fd = os.open(lock_dir / f'gwnav-ros-domain-{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                continue
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
        _domain_locks[domain_id] = fd
        return domain_id
    raise RuntimeError(f'no free ROS domain id in {DOMAIN_ID_RANGE.start}..{DOMAIN_ID_RANGE.stop - 1}')


def ros_env(domain_id: int, extra: Mapping[str, str] | None = None, base: Mapping[str, str] | None = None) -> dict:
    """Environment for a ROS process of the test session: own domain, localhost-only discovery."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    for key in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):   # deprecated / would widen discovery
        env.pop(key, None)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    if extra:
        env.update(extra)
    return env


# ---------------------------------------------------------------------------------------------------------------
# Polling waits


def spin_until(predicate: Callable[[], Any], timeout_s: float, node: Any = None, what: str = 'condition') -> Any:
    """Spin ``node`` (its executor, or a temporary one) until ``predicate()`` is truthy; return that value.

    Without a node it polls every ``POLL_S``. Raises ``TimeoutError`` after ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    executor, temporary = _executor_for(node)
    try:
        while True:
            value = predicate()
            if value:
                return value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f'timed out after {timeout_s:.1f} s waiting for {what}')
            if executor is not None:
                executor.spin_once(timeout_sec=min(POLL_S, remaining))
            else:
                time.sleep(min(POLL_S, remaining))
    finally:
        if temporary:
            executor.remove_node(node)
            executor.shutdown(timeout_sec=0)


def _executor_for(node: Any):
    if node is None:
        return None, False
    if node.executor is not None:
        return node.executor, False
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor, True


def _is_node(obj: Any) -> bool:
    from rclpy.node import Node
    return isinstance(obj, Node)


def wait_for_subscription_count(node_or_pub: Any, n: int = 1, timeout_s: float = 10.0, topic: str | None = None) -> int:
    """Wait until a publisher (or ``topic`` as seen by a node) has at least ``n`` matched subscriptions."""
    if _is_node(node_or_pub):
        if topic is None:
            raise ValueError('topic is required when passing a node')
        node, count, name = node_or_pub, (lambda: node_or_pub.count_subscribers(topic)), topic
    else:
        node, count, name = None, node_or_pub.get_subscription_count, node_or_pub.topic_name
    return _wait_count(count, n, timeout_s, node, f'{n} subscription(s) on {name}')


def wait_for_publisher_count(node_or_sub: Any, n: int = 1, timeout_s: float = 10.0, topic: str | None = None) -> int:
    """Wait until a subscription (or ``topic`` as seen by a node) has at least ``n`` matched publishers."""
    if _is_node(node_or_sub):
        if topic is None:
            raise ValueError('topic is required when passing a node')
        node, count, name = node_or_sub, (lambda: node_or_sub.count_publishers(topic)), topic
    else:
        node, count, name = None, node_or_sub.get_publisher_count, node_or_sub.topic_name
    return _wait_count(count, n, timeout_s, node, f'{n} publisher(s) on {name}')


def _wait_count(count: Callable[[], int], n: int, timeout_s: float, node: Any, what: str) -> int:
    last = [0]

    def reached():
        last[0] = count()
        return last[0] >= n
    try:
        spin_until(reached, timeout_s, node, what)
    except TimeoutError as exc:
        raise TimeoutError(f'{exc} (last count {last[0]})') from None
    return last[0]


def wait_for_messages(node: Any, topic: str, msg_type: Any, count: int, timeout_s: float = 10.0,
                      qos: Any = 10) -> list:
    """Subscribe to ``topic`` on ``node``, spin until ``count`` messages arrived, return them (subscription removed)."""
    received: list = []
    sub = node.create_subscription(msg_type, topic, received.append, qos)
    try:
        what = f'{count} {msg_type.__name__} message(s) on {topic}'
        spin_until(lambda: len(received) >= count, timeout_s, node, what)
    except TimeoutError as exc:
        raise TimeoutError(f'{exc} (got {len(received)}; matched publishers: {sub.get_publisher_count()})') from None
    finally:
        node.destroy_subscription(sub)
    return received[:count]


def wait_for_message(node: Any, topic: str, msg_type: Any, timeout_s: float = 10.0, qos: Any = 10) -> Any:
    """The first message on ``topic`` received by ``node`` within ``timeout_s``."""
    return wait_for_messages(node, topic, msg_type, 1, timeout_s, qos)[0]


# ---------------------------------------------------------------------------------------------------------------
# Managed subprocesses

_live: weakref.WeakSet = weakref.WeakSet()
_live_lock = threading.Lock()


class ManagedProcess:
    """A child process in its own process group, output (stdout + stderr) in a log file."""

    def __init__(self, cmd: Sequence[str], popen: subprocess.Popen, log_path: Path, name: str):
        self.cmd = list(cmd)
        self.popen = popen
        self.log_path = log_path
        self.name = name

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    @property
    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        try:
            return self.log_path.read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def wait_for_output(self, pattern: str, timeout_s: float = 10.0) -> re.Match:
        """Poll the log until ``pattern`` (a regex) appears; fail early if the process exits first."""
        regex = re.compile(pattern, re.MULTILINE)
        deadline = time.monotonic() + timeout_s
        while True:
            match = regex.search(self.output())
            if match:
                return match
            if not self.alive:
                raise RuntimeError(f'{self.name} exited with {self.returncode} before printing {pattern!r}:\n'
                                   f'{self.output()[-4000:]}')
            if time.monotonic() > deadline:
                raise TimeoutError(f'{self.name} did not print {pattern!r} within {timeout_s:.1f} s:\n'
                                   f'{self.output()[-4000:]}')
            time.sleep(POLL_S)

    def wait(self, timeout_s: float) -> int:
        return self.popen.wait(timeout=timeout_s)

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGINT to the process group; SIGTERM after ``timeout_s``; SIGKILL after another ``timeout_s``.

        Returns the exit code (negative: the signal that ended it). Stragglers left in the group are killed.
        """
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.popen.poll() is not None:
                break
            _signal_group(self.popen.pid, sig)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                continue
        if self.popen.poll() is None:   # SIGKILL not yet reaped
            self.popen.wait(timeout=timeout_s)
        _signal_group(self.popen.pid, signal.SIGKILL)   # grandchildren that outlived the leader
        with _live_lock:
            _live.discard(self)
        return self.popen.returncode

    def __repr__(self) -> str:
        return f'<ManagedProcess {self.name} pid={self.pid} rc={self.returncode}>'


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def resolve_command(cmd: Sequence[str] | str) -> list[str]:
    """``['python', ...]`` -> this interpreter; a bare executable name found in the venv's bin -> its path."""
    cmd = [cmd] if isinstance(cmd, str) else list(cmd)
    if not cmd:
        raise ValueError('empty command')
    head = cmd[0]
    if head in ('python', 'python3'):
        cmd[0] = sys.executable
    elif os.sep not in head and (VENV_BIN / head).exists():
        cmd[0] = str(VENV_BIN / head)
    return cmd


def start_process(cmd: Sequence[str] | str, *, domain_id: int, log_dir: Path | str | None = None,
                  name: str | None = None, env: Mapping[str, str] | None = None,
                  cwd: Path | str | None = None) -> ManagedProcess:
    """Launch ``cmd`` (node executables resolve to ``.venv/bin``) in its own process group with the ROS env of
    ``domain_id`` plus ``env``. Output goes to ``<log_dir>/<name>-<pid>.log``. Every process started here is
    stopped at interpreter exit if nobody stopped it before."""
    argv = resolve_command(cmd)
    name = name or Path(argv[0]).name
    log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix='gwnav-proc-'))
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f'{name}-{time.monotonic_ns()}.log'
    with open(log_path, 'wb') as log:
        popen = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                 env=ros_env(domain_id, env), cwd=str(cwd or ROOT), start_new_session=True)
    proc = ManagedProcess(argv, popen, log_path, name)
    with _live_lock:
        _live.add(proc)
    return proc


def stop_processes(procs: Iterable[ManagedProcess], timeout_s: float = 5.0) -> None:
    """Stop several processes: SIGINT to all first, so they shut down in parallel, then escalate one by one."""
    procs = [p for p in procs if p.alive]
    for p in procs:
        _signal_group(p.pid, signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        p.stop(timeout_s)


@atexit.register
def _stop_all_at_exit() -> None:
    with _live_lock:
        procs = list(_live)
    stop_processes(procs, timeout_s=2.0)
