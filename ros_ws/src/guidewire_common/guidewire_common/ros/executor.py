"""The executor every node of the workspace spins in: :class:`TolerantExecutor`.

rclpy's ``SingleThreadedExecutor`` builds a new wait set from every entity of every node, and a ``Task`` with a
coroutine for every ready callback, on each wake-up. Measured on this project's 2-core VM (a subscriber of a
2-double message at 200 Hz, process CPU with the DDS threads, three runs each): 0.26-0.37 ms per message there,
0.21-0.22 ms here; the whole graph at half real time (``run_graph.sh --rate-factor 0.5``) went from 87 to 70 % of
a core summed over its five nodes. This executor keeps the entity lists and the wait set until a node's entities
change, and calls plain callbacks directly. What stays as in rclpy:

- timers, subscriptions, guard conditions, clients, services and waitables (QoS events) of every added node,
  timers first; the executor's own guard condition and the SIGINT guard condition wake it;
- coroutine callbacks, waitables and ``create_task`` run as rclpy ``Task``\\s, resumed on later spins until done;
- an exception in a callback propagates out of :meth:`spin_once` (and ends ``rclpy.spin``).

It runs one thread's callbacks only (like ``SingleThreadedExecutor``: callback groups cannot overlap). What it
adds (the reason for the name): a message the middleware delivers but rclpy cannot turn into a Python message
(``take_message`` raising ``RuntimeError: Unable to convert call argument '0' to Python object``, seen once in CI
on ``nav_policy_node``) costs that one message and a throttled warning naming the topic, counted in
``failed_takes``; a ``/clock`` before 0 or beyond int32 seconds (which makes rclpy's sim-time source raise out of
spin) is dropped the same way.
"""
from __future__ import annotations

import inspect
from contextlib import ExitStack
from dataclasses import dataclass

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.task import Task
from rclpy.utilities import timeout_sec_to_nsec

#: a /clock at or beyond this many seconds is dropped: the nodes could not stamp their outputs with it (int32)
MAX_CLOCK_SEC = 2 ** 31 - 2


@dataclass
class _Layout:
    """The entities waited on, in wait-set order, and the wait set sized for them."""
    key: tuple
    timers: list
    subscriptions: list
    guards: list
    clients: list
    services: list
    waitables: list
    wait_set: object


class TolerantExecutor(Executor):
    """Single-threaded executor that keeps its wait set between spins and drops messages it cannot take.

    ``logger``: where the lost-message warnings go (the node's, from :func:`~.node_util.spin_tolerant`)."""

    THROTTLE_S = 2.0
    #: rclpy's ``Executor.__del__`` reads it: a SIGINT inside ``Executor.__init__``, before it is set, otherwise
    #: ends the process with an AttributeError traceback (seen on a node interrupted right after it was ready)
    _sigint_gc = None

    def __init__(self, *, context=None, logger=None) -> None:
        super().__init__(context=context)
        self.failed_takes: dict[str, int] = {}
        self._logger = logger if logger is not None else rclpy.logging.get_logger('tolerant_executor')
        self._layout: _Layout | None = None

    # ------------------------------------------------------------------------------------------ waiting
    def _layout_now(self) -> _Layout:
        nodes = self.get_nodes()
        timers = [t for n in nodes for t in n.timers]
        subs = [s for n in nodes for s in n.subscriptions]
        guards = [g for n in nodes for g in n.guards] + [self._guard, self._sigint_gc]
        clients = [c for n in nodes for c in n.clients]
        services = [s for n in nodes for s in n.services]
        waitables = [w for n in nodes for w in n.waitables]
        key = tuple(map(id, (*timers, None, *subs, None, *guards, None, *clients, None, *services, None, *waitables)))
        if self._layout is not None and self._layout.key == key:
            return self._layout
        extra = [w.get_num_entities() for w in waitables]
        wait_set = _rclpy.WaitSet(len(subs) + sum(e.num_subscriptions for e in extra),
                                  len(guards) + sum(e.num_guard_conditions for e in extra),
                                  len(timers) + sum(e.num_timers for e in extra),
                                  len(clients) + sum(e.num_clients for e in extra),
                                  len(services) + sum(e.num_services for e in extra),
                                  sum(e.num_events for e in extra), self._context.handle)
        self._layout = _Layout(key, timers, subs, guards, clients, services, waitables, wait_set)
        return self._layout

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait up to ``timeout_sec`` (None: forever) for work, then run everything that is ready."""
        if self._is_shutdown:
            return
        self._run_tasks()
        layout = self._layout_now()
        ws = layout.wait_set
        try:
            with ExitStack() as handles:
                for group in (layout.timers, layout.subscriptions, layout.guards, layout.clients, layout.services):
                    for entity in group:
                        handles.enter_context(entity.handle)
                for waitable in layout.waitables:
                    handles.enter_context(waitable)
                handles.enter_context(self._context.handle)
                ws.clear_entities()
                # (wait-set kind, entities, their indices in the wait set, what runs a ready one), timers first
                ready = [(kind, group, [add(e.handle) for e in group], run) for kind, group, add, run in (
                    ('timer', layout.timers, ws.add_timer, self._run_timer),
                    ('subscription', layout.subscriptions, ws.add_subscription, self._take_one),
                    ('guard_condition', layout.guards, ws.add_guard_condition, self._run_guard),
                    ('client', layout.clients, ws.add_client, self._run_client),
                    ('service', layout.services, ws.add_service, self._run_service))]
                for waitable in layout.waitables:
                    waitable.add_to_wait_set(ws)
                ws.wait(timeout_sec_to_nsec(timeout_sec))
                ready_waitables = [w for w in layout.waitables if w.is_ready(ws)]
        except InvalidHandle:
            self._layout = None        # an entity was destroyed meanwhile: rebuild on the next spin
            return
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()
        for kind, group, indices, run in ready:
            for entity, i in zip(group, indices):
                if ws.is_ready(kind, i):
                    run(entity)
        for waitable in ready_waitables:
            for future in waitable._futures:
                future._set_executor(self)
            self._spawn(waitable.execute, waitable.take_data())
        self._run_tasks()

    def spin_once_until_future_complete(self, future, timeout_sec: float | None = None) -> None:
        """One :meth:`spin_once` that also ends when ``future`` completes (rclpy's
        ``spin_until_future_complete`` calls this)."""
        future.add_done_callback(lambda _f: self.wake())
        self.spin_once(timeout_sec)

    # ------------------------------------------------------------------------------------------ running
    def _call(self, callback, *args) -> None:
        if inspect.iscoroutinefunction(callback):
            self._spawn(callback, *args)
        else:
            callback(*args)

    def _spawn(self, callback, *args) -> None:
        task = Task(callback, args, executor=self)
        task()
        if not task.done():
            with self._tasks_lock:
                self._tasks.append((task, None, None))
        elif task.exception() is not None:
            raise task.exception()

    def _run_tasks(self) -> None:
        """Resume the coroutines that wait (``create_task``, async callbacks); a failed one raises here."""
        if not self._tasks:
            return
        with self._tasks_lock:
            tasks = list(self._tasks)
        for task, _entity, _node in tasks:
            if not task.done() and not task.executing():
                task()
            if task.done() and task.exception() is not None:
                with self._tasks_lock:
                    self._tasks = [t for t in self._tasks if not t[0].done()]
                raise task.exception()
        with self._tasks_lock:
            self._tasks = [t for t in self._tasks if not t[0].done() and not t[0].cancelled()]

    @staticmethod
    def _take(entity, take, *args):
        """``take(*args)`` with ``entity``'s handle held; None if the entity was destroyed meanwhile."""
        try:
            with entity.handle:
                return take(*args)
        except InvalidHandle:
            return None

    def _run_guard(self, gc) -> None:
        if gc.callback is not None:
            self._call(gc.callback)

    def _run_timer(self, tmr) -> None:
        def fire() -> bool:
            if not tmr.handle.is_timer_ready():         # rcl reports cancelled timers as ready
                return False
            tmr.handle.call_timer()
            return True
        if self._take(tmr, fire):
            self._call(tmr.callback)

    def _take_one(self, sub) -> None:
        """One message of a ready subscription, as rclpy does (a second one keeps the wait set ready: one more
        wake-up for a burst is cheaper than an empty take after every message)."""
        try:
            msg_info = self._take(sub, sub.handle.take_message, sub.msg_type, sub.raw)
        except RuntimeError as exc:                 # RCLError is one too
            if self._context.ok():                  # shutting down: nothing is lost that anyone waits for
                self._lost(sub.topic_name, str(exc))
            return
        if msg_info is None:
            return
        if sub.topic_name == '/clock' and not sub.raw and not self._valid_clock(msg_info[0].clock):
            return
        if sub._callback_type is Subscription.CallbackType.MessageOnly:
            self._call(sub.callback, msg_info[0])
        else:
            self._call(sub.callback, *msg_info)

    def _valid_clock(self, clock) -> bool:
        if clock.sec < 0 or clock.nanosec >= 1_000_000_000 or clock.sec >= MAX_CLOCK_SEC:
            self._lost('/clock', f'an invalid time (sec {clock.sec}, nanosec {clock.nanosec})', dropped=True)
            return False
        return True

    def _lost(self, topic: str, why: str, dropped: bool = False) -> None:
        self.failed_takes[topic] = self.failed_takes.get(topic, 0) + 1
        if dropped:
            text = f'dropping a {topic} message with {why}'
        else:
            text = f'lost a message on {topic}: rclpy could not take it ({why})'
        self._logger.warning(f'{text}; {self.failed_takes[topic]} lost on this topic so far',
                             throttle_duration_sec=self.THROTTLE_S)

    def _run_service(self, srv) -> None:
        request, header = self._take(srv, srv.handle.service_take_request, srv.srv_type.Request) or (None, None)
        if header is None:
            return

        async def respond():
            response = srv.callback(request, srv.srv_type.Response())
            if inspect.isawaitable(response):
                response = await response
            srv.send_response(response, header)
        self._spawn(respond)

    def _run_client(self, cli) -> None:
        header, response = self._take(cli, cli.handle.take_response, cli.srv_type.Response) or (None, None)
        if header is None:
            return
        try:
            future = cli.get_pending_request(header.request_id.sequence_number)
        except KeyError:
            return                                      # the request was cancelled
        future._set_executor(self)
        future.set_result(response)
