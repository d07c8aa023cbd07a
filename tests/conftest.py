"""Session-wide test setup: an own ROS domain, localhost-only discovery, and fixtures for ROS tests.

At import (before any test module can import rclpy) this sets, in ``os.environ`` and therefore in every
subprocess: ``ROS_DOMAIN_ID`` = an id in 1..101 reserved for this pytest process by a lock file (so concurrent
sessions on one machine never share a domain; ``GWNAV_TEST_ROS_DOMAIN_ID`` picks a preferred id) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

Fixtures (helpers themselves: ``from ros_helpers import wait_for_message, ...``):

- ``ros_domain_id`` (session): the reserved domain id.
- ``spare_domain_id`` (session): a second reserved id, for isolation tests.
- ``ros_context``: an rclpy ``Context`` initialised in ``ros_domain_id`` (no signal handlers), shut down after.
- ``ros_node``: a helper ``Node`` in ``ros_context`` with its own ``SingleThreadedExecutor`` (the wait helpers spin
  it), destroyed after.
- ``ros_node_factory(name=None, domain_id=None)``: more helper nodes, in the session domain or another one (a
  context per extra domain); all destroyed after.
- ``start_process(cmd, name=None, env=None, cwd=None, domain_id=None)``: a ``ros_helpers.ManagedProcess`` in its
  own process group with the ROS env; every one is stopped at teardown (SIGINT, then SIGTERM, then SIGKILL) and
  its output is printed when the test failed.

Tests that use a ROS fixture get the ``ros`` marker automatically; mark other DDS tests ``@pytest.mark.ros``.
"""
from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ros_helpers  # noqa: E402  (needs the sys.path entry above; imports no rclpy)

SESSION_DOMAIN_ID = ros_helpers.allocate_domain_id()
os.environ['ROS_DOMAIN_ID'] = str(SESSION_DOMAIN_ID)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
for _key in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
    os.environ.pop(_key, None)

ROS_FIXTURES = {'ros_context', 'ros_node', 'ros_node_factory', 'start_process'}
_phase_reports = pytest.StashKey[dict]()
_node_names = itertools.count()


def pytest_configure(config):
    config.addinivalue_line('markers', 'ros: tests over real DDS (own ROS_DOMAIN_ID, localhost only)')
    # rosidl's message support imports lark, which imports the deprecated sre_* modules: not ours to fix.
    config.addinivalue_line('filterwarnings', r'ignore:module .sre_\w+. is deprecated:DeprecationWarning')


def pytest_report_header(config):
    return f'ROS_DOMAIN_ID={SESSION_DOMAIN_ID} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST'


def pytest_collection_modifyitems(config, items):
    for item in items:
        if ROS_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.ros)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    item.stash.setdefault(_phase_reports, {})[report.when] = report


def _test_failed(request) -> bool:
    reports = request.node.stash.get(_phase_reports, {})
    return any(r.failed for r in reports.values())


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return SESSION_DOMAIN_ID


@pytest.fixture(scope='session')
def spare_domain_id() -> int:
    return ros_helpers.allocate_domain_id()


def _init_context(domain_id: int):
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    return context


def _shutdown_context(context) -> None:
    import rclpy
    if context.ok():
        rclpy.shutdown(context=context)


@pytest.fixture
def ros_context(ros_domain_id):
    context = _init_context(ros_domain_id)
    yield context
    _shutdown_context(context)


@pytest.fixture
def ros_node_factory(ros_context, ros_domain_id):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    contexts = {ros_domain_id: ros_context}
    created = []   # (node, executor)

    def make(name: str | None = None, domain_id: int | None = None):
        domain_id = ros_domain_id if domain_id is None else domain_id
        if domain_id not in contexts:
            contexts[domain_id] = _init_context(domain_id)
        context = contexts[domain_id]
        node = Node(name or f'gwnav_test_{os.getpid()}_{next(_node_names)}', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        created.append((node, executor))
        return node

    yield make
    for node, executor in reversed(created):
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    for domain_id, context in contexts.items():
        if domain_id != ros_domain_id:
            _shutdown_context(context)


@pytest.fixture
def ros_node(ros_node_factory):
    return ros_node_factory()


@pytest.fixture
def start_process(request, ros_domain_id, tmp_path):
    procs: list[ros_helpers.ManagedProcess] = []

    def start(cmd, *, name=None, env=None, cwd=None, domain_id=None):
        proc = ros_helpers.start_process(cmd, domain_id=ros_domain_id if domain_id is None else domain_id,
                                         log_dir=tmp_path / 'proc-logs', name=name, env=env, cwd=cwd)
        procs.append(proc)
        return proc

    yield start
    ros_helpers.stop_processes(procs)
    if _test_failed(request):
        for proc in procs:
            print(f'----- {proc.name} (pid {proc.pid}, rc {proc.returncode}): {" ".join(proc.cmd)}\n{proc.output()}')
