"""The closed loop over real DDS: ``guidewire_sim_node`` -> ``nav_policy_node`` -> ``guidewire_sim_node``, N episodes.

    .venv/bin/python scripts/closed_loop_eval.py --anatomy heart --motion heart --episodes 30 --out out/closed_loop

Starts both nodes as subprocesses in their own ROS domain (localhost only), the controller on the simulator's
truth topics (``guidewire/shape_truth``; ``vessels/centerlines_truth`` with ``--centerlines truth``, the
``dynamic-update`` condition; with ``--centerlines rest`` it gets none and keeps the anatomy's rest centerlines,
the ``dynamic`` condition), counts the outcomes on ``navigation/episode``, stops both, and writes
``closed_loop.json`` (success rate with its 95 % Wilson interval, per target, outcomes, wall time) and
``closed_loop.png``. Unlike ``gwnav policy eval`` the two nodes run side by side in real time (``--rate-factor``
sim seconds per wall second), so the controller acts on messages as a robot's would: what the env's evaluation
cannot show (latency, dropped best-effort messages, episode hand-over) shows here.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

MOTIONS = ('none', 'sway', 'heart', 'breathing')


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--anatomy', default='heart', help='ybif | heart | liver | FILE.json (default heart)')
    p.add_argument('--motion', default='heart', choices=MOTIONS, help='vessel motion of the simulator (default heart)')
    p.add_argument('--centerlines', default='truth', choices=('truth', 'rest'),
                   help="the controller's centerlines: the simulator's current ones (truth) or none (rest)")
    p.add_argument('--episodes', type=int, default=20, help='episodes to count (default 20)')
    p.add_argument('--seed', type=int, default=0,
                   help="the simulator's seed: its initial rotations and targets, and for heart and liver the growth "
                        "seed of the tree (0: Table I's trees); the controller gets the same tree")
    p.add_argument('--rate-factor', type=float, default=1.0, help='sim seconds per wall second (default 1.0)')
    p.add_argument('--policy', default=None, help='policy of nav_policy_node (default: the shipped one)')
    p.add_argument('--driver', default=None, help='insertion driver of nav_policy_node (default: its default)')
    p.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', '0') or 0) or 91,
                   help='ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else 91)')
    p.add_argument('--out', default='out/closed_loop', help='output folder (default out/closed_loop)')
    p.add_argument('--json', action='store_true', help='print the summary as JSON')
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error('--episodes must be >= 1')
    if not 0.01 <= a.rate_factor <= 100:
        p.error('--rate-factor must be in [0.01, 100]')
    if a.seed < 0:
        p.error('--seed must be >= 0')
    if not 1 <= a.domain_id <= 101:
        p.error('--domain-id must be in 1..101')
    return a


def _start(cmd, env, log_path):
    log = open(log_path, 'wb')
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    # this process's own subscriber (rclpy reads os.environ) and the two nodes share the domain
    os.environ.update(ROS_DOMAIN_ID=str(a.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    bindir = Path(sys.executable).parent
    nav_cmd = [str(bindir / 'nav_policy_node'), '--ros-args', '-p', f'anatomy:={a.anatomy}',
               '-p', f'anatomy_seed:={a.seed}',
               '-r', 'guidewire/tip_shape:=guidewire/shape_truth']
    if a.centerlines == 'truth':
        nav_cmd += ['-r', 'vessels/centerlines:=vessels/centerlines_truth']
    for name, value in (('policy', a.policy), ('driver', a.driver)):
        if value is not None:
            nav_cmd += ['-p', f'{name}:={value}']
    sim_cmd = [str(bindir / 'guidewire_sim_node'), '--ros-args', '-p', f'anatomy:={a.anatomy}',
               '-p', f'motion:={a.motion}', '-p', 'target:=random', '-p', f'seed:={a.seed}',
               '-p', f'rate_factor:={a.rate_factor}']

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from tqdm import tqdm

    from guidewire_bringup.ros import qos
    from guidewire_bringup.ros.conversions import episode_fields
    from guidewire_sim.core.scenes import build_tree
    from nav_policy.core.evaluation import EvalSpec, summarize
    from nav_policy.evaluation_cli import plot_targets

    rclpy.init()
    node = rclpy.create_node('closed_loop_eval')
    ended = []
    bar = tqdm(total=a.episodes, desc='closed loop', unit='ep')

    def on_episode(msg):
        f = episode_fields(msg)
        if f['outcome'] != 'running' and len(ended) < a.episodes:
            ended.append(f)
            bar.update(1)
            bar.set_postfix(success=f"{sum(e['outcome'] == 'success' for e in ended) / len(ended):.2f}")

    node.create_subscription(DiagnosticArray, 'navigation/episode', on_episode, qos.EPISODE)
    procs = []
    t0 = time.monotonic()
    try:
        procs.append(_start(nav_cmd, env, out / 'nav_policy_node.log'))
        # the controller first, so it is up (policy loaded) before the simulator's first episode starts
        deadline = time.monotonic() + 180
        while b'nav_policy_node ready' not in (out / 'nav_policy_node.log').read_bytes():
            if procs[0].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('nav_policy_node did not start: '
                                   + (out / 'nav_policy_node.log').read_text(errors='replace')[-2000:])
            time.sleep(0.1)
        procs.append(_start(sim_cmd, env, out / 'guidewire_sim_node.log'))
        t_sim = time.monotonic()
        while len(ended) < a.episodes:
            rclpy.spin_once(node, timeout_sec=0.1)
            if any(p.poll() is not None for p in procs):
                raise RuntimeError(f'a node exited early; see the logs in {out}')
    finally:
        bar.close()
        _stop(procs)
        node.destroy_node()
        rclpy.try_shutdown()
    wall_s = time.monotonic() - t0
    # the env's evaluation summary (Wilson interval, per target, failure kinds, random baseline) of these episodes
    condition = 'static' if a.motion == 'none' else ('dynamic-update' if a.centerlines == 'truth' else 'dynamic')
    results = [{'outcome': e['outcome'], 'target': e['target'], 'reason': e['reason'], 'time_s': float(e['time_s'])}
               for e in ended]
    summary = summarize(results, build_tree(a.anatomy, a.seed),
                        EvalSpec(a.anatomy, condition, len(ended), a.seed, anatomy_seed=a.seed))
    summary.update({'motion': a.motion, 'centerlines': a.centerlines, 'rate_factor': a.rate_factor,
                    'policy': a.policy or 'shipped', 'driver': a.driver or 'default',
                    'misses': [{k: e[k] for k in ('episode', 'target', 'outcome', 'reason', 'time_s')}
                               for e in ended if e['outcome'] != 'success'],
                    'wall_s': round(wall_s, 1), 'wall_s_episodes': round(time.monotonic() - t_sim, 1)})
    (out / 'closed_loop.json').write_text(json.dumps(summary, indent=2) + '\n')
    plot_targets(summary, out / 'closed_loop.png')
    if a.json:
        print(json.dumps(summary))
    else:
        lo, hi = summary['success_ci95']
        print(f"{a.anatomy} motion={a.motion} centerlines={a.centerlines}: {summary['outcomes']['success']}/"
              f"{len(ended)} successes ({100 * summary['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f}); "
              f"{out / 'closed_loop.json'}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
