"""Run the whole node graph for a scenario: ``scripts/run_graph.sh`` calls this (``python -m
guidewire_bringup.run_graph``).

Starts every node of the scenario (:mod:`guidewire_bringup.core.graph_scenario`) with the merged parameter file
in ``OUT/params.yaml``, each logging to ``OUT/logs/<node>.log``; waits until each is on the graph (a node that
exits first ends the run with its last log lines, exit 1); prints one line per episode outcome; after N episodes
(N = 0: until Ctrl-C) prints the success rate with its 95 % interval and writes ``OUT/summary.json`` and
``OUT/run.png``; on exit, error, Ctrl-C or SIGTERM stops every process it started, by PID. A node that dies
during the run is reported and ends it (exit 1). Discovery stays on this host unless ``ROS_AUTOMATIC_DISCOVERY_RANGE``
says otherwise; the domain is ``ROS_DOMAIN_ID`` (default 0).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

NODE_START_TIMEOUT_S = 180.0
#: the simulated C-arm renders a frame in 25-40 ms of CPU at 15 Hz: it runs at a lower CPU priority so that on a
#: busy machine the control loop (simulator, FBG shape, motion network, controller) keeps its pace and a late
#: frame waits instead (the real C-arm is a machine of its own)
FRAME_RATE_NODES = ('carm_sim_node', 'carm_b_sim_node')
DEFAULT_FRAME_NICE = 8
#: the device (robot + wire) steps on a 10 ms wall timer: above the default priority where the system permits it,
#: as a robot's driver runs, so that the nodes it wakes with every step do not hold it back. Measured on this
#: project's 2-core VM (liver, 120 s, catch-up 4 / backlog 10 s, 2026-12-25): at nice 0 the simulator waited on
#: the run queue 29-46 % of the time and the graph ran at 0.89x real time; at -5, 7-16 % and 1.00x
DEVICE_NODE = 'guidewire_sim_node'
DEFAULT_DEVICE_NICE = -5


class RunError(RuntimeError):
    pass


def parse_args(argv):
    from guidewire_bringup.core.graph_scenario import CENTERLINES, CONDITIONS, FBG_RECONSTRUCTIONS, FBG_SENSORS, SHAPES
    p = argparse.ArgumentParser(prog='run_graph.sh', description=__doc__.split('\n\n')[0].replace('\n', ' '),
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--anatomy', default='liver', help='heart | liver | ybif | FILE.json (guidewire-anatomy/1)')
    p.add_argument('--episodes', type=int, default=5, help='episodes to run; 0 = until Ctrl-C (or --duration)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many wall seconds of episodes (0: no limit); a soak run: '
                        '--episodes 0 --duration 1800')
    p.add_argument('--condition', default='dynamic-update', choices=CONDITIONS, help="Table I's condition")
    p.add_argument('--shape', default='fbg', choices=SHAPES, help='shape the controller sees: FBG or truth')
    p.add_argument('--centerlines', default=None, choices=CENTERLINES,
                   help='centerlines the controller sees (default: predicted for the liver\'s dynamic-update, '
                        'truth for the other dynamic-update scenes, rest otherwise)')
    p.add_argument('--rate-factor', type=float, default=1.0, help='sim seconds per wall second')
    p.add_argument('--catch-up-steps', type=int, default=0,
                   help="steps the simulator may add to a late tick to keep sim time to the wall clock (0: a loaded "
                        "machine runs slower than --rate-factor, and the controller keeps its 10 ms loop; with "
                        "catch-up on a starved machine the controller lags its steps)")
    p.add_argument('--catch-up-backlog', type=float, default=0.5,
                   help='wall seconds of late steps the catch-up may owe before it gives the oldest up')
    p.add_argument('--frame-nice', type=int, default=DEFAULT_FRAME_NICE,
                   help=f"nice value of the frame-rate nodes ({', '.join(FRAME_RATE_NODES)}): the 100 Hz loop "
                        "device -> shape -> controller goes first, the images take the CPU left (0: equal shares)")
    p.add_argument('--device-nice', type=int, default=DEFAULT_DEVICE_NICE,
                   help=f'nice value of {DEVICE_NODE} (-20..0; below 0 needs root or CAP_SYS_NICE, else a warning and '
                        'the default priority; 0: as every other node)')
    p.add_argument('--seed', type=int, default=0, help="seed of initial rotations, targets, noise and (heart, liver) "
                                                       "the tree's growth (0: Table I's trees)")
    p.add_argument('--biplane', action='store_true',
                   help='a second C-arm (frontal, fluoro_b/*) and the biplane motion network (predicted centerlines)')
    p.add_argument('--fbg-sensor', default=None, choices=FBG_SENSORS,
                   help="the shape-sensing fibre, in the simulator and fbg_shape_node: fbg-array (7 cores, 4 mm "
                        "gratings every 5 mm), ofdr (distributed sensing), legacy-dense (1 mm gratings every 1 mm) "
                        "(default: the scenario file's)")
    p.add_argument('--fbg-reconstruction', default=None, choices=FBG_RECONSTRUCTIONS,
                   help="fbg_shape_node's reconstruction: mechanics (the wire's rest shape and stiffness between "
                        "the gratings) or interpolation (default: the scenario file's)")
    p.add_argument('--policy', default=None, help='policy of nav_policy_node (default: the shipped one)')
    p.add_argument('--driver', default=None, help='insertion driver of nav_policy_node (default: its default)')
    p.add_argument('--out', default='out/graph', help='output folder')
    p.add_argument('--record', action='store_true', help='record every topic to OUT/bag (gwnav bag record --all)')
    p.add_argument('--frames', type=int, default=4, help='frames of the first episode in run.png')
    p.add_argument('--json', action='store_true', help='print summary.json on stdout at the end')
    a = p.parse_args(argv)
    if a.episodes < 0:
        p.error('--episodes must be >= 0')
    if not (a.duration >= 0 and a.duration < 1e6):
        p.error('--duration must be in [0, 1e6) s')
    if not 0 <= a.frame_nice <= 19:
        p.error('--frame-nice must be in 0..19')
    if not -20 <= a.device_nice <= 0:
        p.error('--device-nice must be in -20..0')
    if not 0 <= a.frames <= 12:
        p.error('--frames must be in 0..12')
    return a


def _niceness(node: str, a) -> int:
    if node in FRAME_RATE_NODES:
        return a.frame_nice
    return a.device_nice if node == DEVICE_NODE else 0


def _say(msg: str) -> None:
    print(msg, flush=True)


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    from guidewire_bringup.core.graph_scenario import GraphOptions, ScenarioError, plan_graph
    try:
        options = GraphOptions(anatomy=a.anatomy, condition=a.condition, shape=a.shape, centerlines=a.centerlines,
                               rate_factor=a.rate_factor, catch_up_steps=a.catch_up_steps,
                               catch_up_backlog_s=a.catch_up_backlog, seed=a.seed,
                               policy=a.policy, driver=a.driver, biplane=a.biplane, fbg_sensor=a.fbg_sensor,
                               fbg_reconstruction=a.fbg_reconstruction)
        plan = plan_graph(options)
    except ScenarioError as exc:
        print(f'run_graph: {exc}', file=sys.stderr)
        return 2
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f'run_graph: cannot create {out}: {exc}', file=sys.stderr)
        return 2

    def on_term(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    # Python leaves SIGINT ignored when it started so (a background job of a non-interactive shell): Ctrl-C /
    # SIGINT must always stop the graph
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return _run(a, plan, out)
    except RunError as exc:
        print(f'run_graph: {exc}', file=sys.stderr)
        return 1


def _run(a, plan, out: Path) -> int:
    import rclpy
    import yaml
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from guidewire_bringup.core.graph_report import plot_run, plot_soak, summarize_run
    from guidewire_bringup.core.processes import NodeProcess, stop_all
    from guidewire_bringup.ros.graph_monitor import GraphMonitor
    from guidewire_common.ros import conversions as conv
    from guidewire_sim.core.scenes import build_tree, make_motion

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    params_path = out / 'params.yaml'
    params_path.write_text(yaml.safe_dump(plan.params_file(), sort_keys=False))
    bindir = Path(sys.executable).parent
    procs = [NodeProcess(n, plan.command(n, bindir, params_path), out / 'logs' / f'{n}.log',
                         niceness=_niceness(n, a)) for n in plan.nodes]

    tree = build_tree(a.anatomy, a.seed)
    motion = make_motion(tree, plan.motion)
    slices = conv.branch_slices(tree)
    sim_p = plan.params['guidewire_sim_node']
    frame_period = 1.0 / float(plan.params['carm_sim_node']['rate_hz'])
    shape_topic = 'guidewire/shape_truth' if a.shape == 'truth' else 'guidewire/tip_shape'

    # no rclpy signal handlers: SIGINT is the runner's KeyboardInterrupt (it stops the nodes, then shuts down)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    monitor = GraphMonitor(tree=tree, dt_s=float(sim_p['dt']), frame_period_s=frame_period, shape_topic=shape_topic,
                           truth_points=motion.points_at if plan.centerlines == 'predicted' else None,
                           frames=a.frames)
    # the monitor takes ~700 messages/s; rclpy's C++ events executor spends a fraction of the Python executor's
    # CPU per message, and that CPU is the graph's (2 cores at 1x real time)
    executor = EventsExecutor()
    executor.add_node(monitor)
    recorder = None
    samples: list[tuple[float, dict]] = []       # (s since the episodes began, rss MiB per node), with --duration
    t_start = time.monotonic()
    wall_episodes = None
    interrupted = False
    try:
        desc = (f"{a.anatomy} {a.condition}, shape {a.shape}, centerlines {plan.centerlines}, motion {plan.motion}, "
                f"rate x{a.rate_factor}, {a.episodes or 'unlimited'} episodes")
        _say(f'run_graph: {desc}; nodes {", ".join(plan.nodes)}; logs in {out / "logs"}')
        for proc in procs:
            proc.start(env)
            _wait_on_graph(executor, monitor, proc, procs)
            _say(f'run_graph: {proc.name} up (pid {proc.pid}){f" at nice {proc.niceness}" if proc.niceness else ""}')
            if proc.priority_error:
                _say(f'run_graph: warning: {proc.name}: {proc.priority_error}; it runs at the default priority')
        if a.record:
            recorder = NodeProcess('bag_recorder', [str(bindir / 'gwnav'), 'bag', 'record', '--all', '--out',
                                                    str(out / 'bag')], out / 'logs' / 'bag_recorder.log')
            recorder.start(env)
        for proc in procs:
            proc.mark_cpu()
        wall_episodes = time.monotonic()
        last_usage, soak_period_s = wall_episodes, max(5.0, a.duration / 20.0)
        reported = 0
        while a.episodes == 0 or len(monitor.stats.episodes) < a.episodes:
            if a.duration and time.monotonic() - wall_episodes >= a.duration:
                _say(f'run_graph: {a.duration:g} s elapsed, stopping the graph')
                break
            if a.duration and time.monotonic() - last_usage >= soak_period_s:
                samples.append((time.monotonic() - wall_episodes,
                                {p.name: p.usage().get('rss_mb') for p in procs}))
                last_usage = time.monotonic()
            _spin_for(executor, 0.1)
            eps = monitor.stats.episodes
            while reported < len(eps):
                e = eps[reported]
                reported += 1
                ok = sum(x['outcome'] == 'success' for x in eps[:reported])
                _say(f"episode {e['episode']}: {e['outcome']:<7} target {e['target']}  {float(e['time_s']):6.2f} s sim"
                     f"  ({ok}/{reported} successes){'  ' + e['reason'] if e['outcome'] != 'success' else ''}")
            dead = [p for p in procs if not p.alive()]
            if dead:
                p = dead[0]
                raise RunError(f'{p.name} (pid {p.pid}) died with exit code {p.popen.returncode}; last lines of '
                               f'{p.log_path}:\n{p.log_tail()}')
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
        _say('run_graph: interrupted, stopping the graph')
    finally:
        usage = {p.name: dict(p.usage(), pid=p.pid if p.popen else None) for p in procs}
        rtf = monitor.real_time_factor()
        wall_s = time.monotonic() - (wall_episodes or t_start)
        if recorder is not None:
            recorder.stop()
        stop_all(procs)
        monitor.finish_frames()
        stats = monitor.stats
        executor.shutdown()
        monitor.destroy_node()
        rclpy.try_shutdown()
    options = {'anatomy': a.anatomy, 'condition': a.condition, 'shape': a.shape, 'centerlines': plan.centerlines,
               'motion': plan.motion, 'rate_factor': a.rate_factor,
               'catch_up_steps': a.catch_up_steps, 'catch_up_backlog_s': a.catch_up_backlog,
               'frame_nice': a.frame_nice, 'device_nice': a.device_nice,
               'device_nice_applied': bool(a.device_nice) and not any(
                   p.priority_error for p in procs if p.name == DEVICE_NODE), 'seed': a.seed, 'biplane': a.biplane,
               'policy': a.policy or 'shipped',
               'driver': a.driver or 'default', 'nodes': plan.nodes,
               'ros_domain_id': int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)}
    summary = summarize_run(stats, options=options, rtf=rtf, wall_s=wall_s, usage=usage, episodes_wanted=a.episodes)
    summary['interrupted'] = interrupted
    if a.duration:
        summary['soak'] = soak_figures(stats, usage, samples, wall_s)
        plot_soak(summary['soak'], out / 'soak.png', f'{a.anatomy} {a.condition} soak')
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    png = plot_run(stats.frames, stats.camera, slices, out / 'run.png',
                   f"{a.anatomy} {a.condition}: shape {a.shape}, centerlines {plan.centerlines} "
                   f"(red true, cyan predicted, yellow wire)")
    n = summary['episodes']
    if n:
        lo, hi = summary['success_ci95']
        rtf_s = f"{summary['real_time_factor']:.2f}" if summary['real_time_factor'] is not None else 'n/a'
        _say(f"run_graph: {summary['outcomes']['success']}/{n} successes = {100 * summary['success_rate']:.0f} % "
             f"(95 % CI {100 * lo:.0f}-{100 * hi:.0f} %); real-time factor {rtf_s}; "
             f"{out / 'summary.json'}" + (f', {png}' if png else ''))
    else:
        _say(f"run_graph: no episode ended; {out / 'summary.json'}")
    if a.json:
        print(json.dumps(summary))
    return 0


def soak_figures(stats, usage: dict, samples: list, wall_s: float) -> dict:
    """Memory growth per node (last sample / first sample after warm-up) and the frame -> centerlines latency
    p99 in the first and last fifth of the frames."""
    import numpy as np
    lat = np.asarray(stats.latency_ms)
    fifth = max(1, len(lat) // 5)
    growth = {}
    if samples:
        first = samples[0][1]
        for name, u in usage.items():
            start, end = first.get(name), u.get('rss_mb')
            growth[name] = round(100.0 * (end - start) / start, 2) if start and end else None
    return {'wall_s': round(wall_s, 1), 'episodes': len(stats.episodes),
            'rss_growth_percent': growth, 'rss_samples': samples,
            'latency_p99_first_ms': round(float(np.percentile(lat[:fifth], 99)), 3) if len(lat) else None,
            'latency_p99_last_ms': round(float(np.percentile(lat[-fifth:], 99)), 3) if len(lat) else None}


def _spin_for(executor, wall_s: float) -> None:
    """Take callbacks for about ``wall_s`` seconds (the checks between them cost more than the callbacks)."""
    end = time.monotonic() + wall_s
    while (left := end - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=left)


def _wait_on_graph(executor, monitor, proc, procs) -> None:
    """Until ``proc``'s node is on the graph and has logged ``<name> ready`` (its constructor finished: models
    loaded); RunError with its log if it exits first or the deadline passes."""
    deadline = time.monotonic() + NODE_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if not proc.alive():
            raise RunError(f'{proc.name} failed to start (exit code {proc.popen.returncode}); last lines of '
                           f'{proc.log_path}:\n{proc.log_tail()}')
        if proc.name in monitor.get_node_names() and f'{proc.name} ready' in proc.log_tail(200):
            return
        executor.spin_once(timeout_sec=0.1)
    raise RunError(f'{proc.name} did not appear on the graph within {NODE_START_TIMEOUT_S:.0f} s; last lines of '
                   f'{proc.log_path}:\n{proc.log_tail()}')


if __name__ == '__main__':
    raise SystemExit(main())
