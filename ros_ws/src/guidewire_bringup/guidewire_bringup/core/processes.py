"""The graph's processes: start each node with its log file, watch them, stop them by PID (no ROS here).

Every child runs in its own session (a Ctrl-C in the terminal reaches the runner only, which then stops the
nodes in order) and gets ``SIGTERM`` from the kernel if the runner dies (``PR_SET_PDEATHSIG``), so no node
outlives the run even when the runner is killed with ``SIGKILL``.

A new session is also a new scheduler autogroup on Linux (``/proc/sys/kernel/sched_autogroup_enabled``): the
CPU is shared between autogroups first, by the group's nice value, and a process's own nice value only weighs
against the other processes of its group. So a child's ``niceness`` is given to its autogroup too
(``/proc/self/autogroup``); set on the process alone it changed nothing (measured on this VM, 2026-12-25: the
C-arm at nice 8 in its own group took 50 % of a core while the simulator waited on the run queue 56 % of the
time).
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil

PR_SET_PDEATHSIG = 1
STOP_TIMEOUT_S = 5.0


AUTOGROUP_PATH = '/proc/self/autogroup'


def _lower_priority(niceness: int, autogroup_path: str = AUTOGROUP_PATH) -> None:
    """Add ``niceness`` to this process's nice value, and set its autogroup's nice to the result (runs in the
    child between fork and exec, after ``setsid``; a kernel without autogroups has no such file: nothing more
    to do there)."""
    value = os.nice(niceness)
    try:
        with open(autogroup_path, 'w') as f:
            f.write(f'{value}\n')
    except OSError:
        pass


def raise_priority(pid: int, nice: int, autogroup_path: str | None = None) -> str | None:
    """Give process ``pid`` (and its autogroup) the nice value ``nice`` < 0, a higher CPU priority than the
    default 0: that takes ``CAP_SYS_NICE`` (root) or an ``RLIMIT_NICE`` that allows it. None when done, else
    why not (one line; the process runs on at its old priority)."""
    if not -20 <= nice < 0:
        raise ValueError(f'nice must be in [-20, 0), got {nice}')
    path = autogroup_path if autogroup_path is not None else f'/proc/{pid}/autogroup'
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        if os.path.exists(path):
            with open(path, 'w') as f:
                f.write(f'{nice}\n')
    except OSError as exc:
        return f'could not set nice {nice} on pid {pid} ({exc.strerror or exc}); it needs root or CAP_SYS_NICE'
    return None


def _die_with_parent() -> None:   # runs in the child between fork and exec
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class NodeProcess:
    name: str
    cmd: list[str]
    log_path: Path
    #: > 0: added to the child's nice value before it runs (lower CPU priority); < 0: the nice value it gets
    #: right after it started, where permitted (:func:`raise_priority`; ``priority_error`` says why not)
    niceness: int = 0
    priority_error: str | None = None
    popen: subprocess.Popen | None = None
    cpu_start: tuple[float, float] | None = None        # (wall, cpu seconds) when the measurement started
    peak_rss_mb: float = 0.0
    rss_start_mb: float = field(default=0.0)

    def start(self, env: dict) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, 'wb')
        try:
            self.popen = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                          env=env, start_new_session=True, preexec_fn=self._prepare_child)
        finally:
            log.close()
        if self.niceness < 0:
            self.priority_error = raise_priority(self.popen.pid, self.niceness)

    def _prepare_child(self) -> None:   # runs in the child between fork and exec
        _die_with_parent()
        if self.niceness > 0:
            _lower_priority(self.niceness)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.strip().splitlines()[-lines:])

    def _proc_cpu(self) -> tuple[float, float]:
        p = psutil.Process(self.pid)
        t = p.cpu_times()
        rss = p.memory_info().rss / 2 ** 20
        self.peak_rss_mb = max(self.peak_rss_mb, rss)
        return t.user + t.system, rss

    def mark_cpu(self) -> None:
        """Start the CPU and memory measurement now."""
        try:
            cpu, rss = self._proc_cpu()
        except psutil.Error:
            return
        self.cpu_start = (time.monotonic(), cpu)
        self.rss_start_mb = rss

    def usage(self) -> dict:
        """CPU (% of one core) since :meth:`mark_cpu`, resident memory now and at the mark (MiB)."""
        if self.cpu_start is None or not self.alive():
            return {'cpu_percent': None, 'rss_mb': None, 'rss_start_mb': self.rss_start_mb or None}
        try:
            cpu, rss = self._proc_cpu()
        except psutil.Error:
            return {'cpu_percent': None, 'rss_mb': None, 'rss_start_mb': self.rss_start_mb or None}
        wall = max(time.monotonic() - self.cpu_start[0], 1e-9)
        return {'cpu_percent': round(100.0 * (cpu - self.cpu_start[1]) / wall, 1), 'rss_mb': round(rss, 1),
                'rss_start_mb': round(self.rss_start_mb, 1), 'rss_peak_mb': round(self.peak_rss_mb, 1)}

    def stop(self) -> None:
        """SIGINT (the node's clean exit), then SIGKILL after :data:`STOP_TIMEOUT_S`."""
        if self.popen is None or self.popen.poll() is not None:
            return
        try:
            os.kill(self.pid, signal.SIGINT)
        except ProcessLookupError:
            return
        try:
            self.popen.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()


def stop_all(procs: list[NodeProcess]) -> None:
    """Stop every process, all at once (SIGINT to each, then wait, SIGKILL what is left)."""
    live = [p for p in procs if p.alive()]
    for p in live:
        try:
            os.kill(p.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in live:
        try:
            p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait()
