"""Probe one bifurcation of an anatomy: which wire rolls enter the right branch, and how controllers do there.

    .venv/bin/python scripts/junction_probe.py sweep --anatomy heart --parent 1 --good 4 --bad 3
    .venv/bin/python scripts/junction_probe.py subtree --anatomy heart --target T4 --roots 4 1 0 \
        --controllers ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip rule

A diagnostic, not an evaluation command (prints one JSON object per result line).

``sweep``: the junction where ``good`` and ``bad`` leave ``parent`` is cut out of the tree (the parent re-rooted,
its two daughters), and the wire, held at a fixed roll (no rotation, constant insertion speed), is advanced from
the parent's start for each of ``--rolls`` initial rotations. It prints the daughters' angles off the parent and
the azimuth between them, and per roll the outcome (``s``: into ``good``, ``f``: into ``bad``, ``t``: timeout)
and the most negative omega seen: where the roll window that reaches ``good`` lies against omega's minimum
(the paper's "tip away from the wrong branch"); and the means of zeta_t[0] (the distal tip tangent against the
path's centerline one diameter ahead) and of omega over the last diameter before the bifurcation.

``subtree``: each controller on the subtree rooted at each of ``--roots`` (the root branch and all its
descendants, the insertion at the root's start) towards ``--target``, ``--episodes`` episodes with the
environment's random initial rotation and insertion driver; failures are listed by the original branch id the
tip entered. Rooting at the target path's branches one by one shows whether a junction fails on its own or only
after the wire has passed the junctions before it.
"""
import argparse
import json
import math
import re
import sys

import numpy as np
from bestof_controllers import make_controller  # scripts/: policy files, rule[:T], const:A, random:S, oracle:G,L

from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
from nav_policy.core.driver import DriverConfig
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios
from nav_policy.core.scenarios import AnatomyScenarios
from nav_policy.core.training import run_policy_episode


def subtree(tree: VesselTree, root: int, keep_only: set[int] | None = None,
            targets: tuple[Target, ...] = ()) -> tuple[VesselTree, dict[int, int]]:
    """The tree below ``root`` (or only the branches ``keep_only``), re-rooted, and the old -> new id map."""
    keep, stack = [], [root]
    while stack:
        b = stack.pop()
        if keep_only is None or b in keep_only:
            keep.append(b)
            stack += tree.children(b)
    keep.sort()
    new = {old: i for i, old in enumerate(keep)}
    branches = tuple(Branch(new[b], None if b == root else new[tree.branch(b).parent], tree.branch(b).points,
                            tree.branch(b).radius) for b in keep)
    pts = tree.branch(root).points
    moved = tuple(Target(t.name, new[t.branch], t.point) for t in targets)
    return VesselTree(f'{tree.name}-below-{root}', Insertion(pts[0], pts[1] - pts[0]), branches, moved), new


def daughter_angles(tree: VesselTree, parent: int, good: int, bad: int) -> dict:
    """Angles (deg) of the two daughters off the parent's end tangent (chords over 3 radii), and their azimuth."""
    par = tree.branch(parent).points
    axis = par[-1] - par[-4]
    axis /= np.linalg.norm(axis)
    out, perps = {}, []
    for name, bid in (('good', good), ('bad', bad)):
        b = tree.branch(bid)
        k = int(min(np.searchsorted(b.arc_length, 3.0 * b.radius[0]), len(b.points) - 1))
        d = b.points[k] - b.points[0]
        d /= np.linalg.norm(d)
        out[f'{name}_deg'] = round(math.degrees(math.acos(np.clip(d @ axis, -1.0, 1.0))), 1)
        p = d - (d @ axis) * axis
        perps.append(p / max(np.linalg.norm(p), 1e-12))
    out['azimuth_deg'] = round(math.degrees(math.acos(np.clip(perps[0] @ perps[1], -1.0, 1.0))), 1)
    return out


class FixedRoll:
    """Scenarios whose episodes all start at the initial rotation ``roll_rad`` (else as ``scenarios``)."""

    def __init__(self, scenarios) -> None:
        self.scenarios, self.roll_rad = scenarios, 0.0

    def sample(self, rng: np.random.Generator):
        episode = self.scenarios.sample(rng)
        episode.initial_rotation_rad = self.roll_rad
        return episode


def sweep(args) -> None:
    base = build_scenarios(EvalSpec(args.anatomy, 'static', 1))
    tree = base.tree
    if args.good == args.bad:
        raise ValueError('--good and --bad must be two different daughters')
    if tree.branch(args.good).parent != args.parent or tree.branch(args.bad).parent != args.parent:
        raise ValueError(f'branches {args.good} and {args.bad} must both be daughters of {args.parent}')
    goal = Target('good', args.good, tree.branch(args.good).points[-3])
    sub, _ = subtree(tree, args.parent, {args.parent, args.good, args.bad}, (goal,))
    scen = FixedRoll(AnatomyScenarios(sub, base.wire, 'static'))
    driver = DriverConfig(insertion_mm_s_range=(args.speed, args.speed), speed_change_rate_hz=0.0)
    env = GuidewireNavEnv(scen, EnvConfig(driver=driver))
    print(json.dumps({'anatomy': args.anatomy, 'parent': args.parent, 'good': args.good, 'bad': args.bad,
                      **daughter_angles(tree, args.parent, args.good, args.bad)}), flush=True)
    hits, zeta0 = 0, env.config.observation.names().index('zeta_t[0]')
    for i in range(args.rolls):
        roll = -math.pi + 2.0 * math.pi * i / args.rolls
        scen.roll_rad = roll
        obs, info = env.reset(seed=i)
        omegas, last_diameter, done = [], [], False
        while not done:
            obs, _, term, trunc, info = env.step(np.zeros(1, np.float32))
            omegas.append(info['omega'])
            if -1.0 <= info['past_junction_diameters'] < 0.0:       # the last diameter before the bifurcation
                last_diameter.append((obs[zeta0], info['omega']))
            done = term or trunc
        hits += info['outcome'] == 'success'
        near = np.mean(last_diameter, axis=0).round(2).tolist() if last_diameter else [None, None]
        print(json.dumps({'roll_deg': round(math.degrees(roll)), 'outcome': info['outcome'],
                          'min_omega': round(float(min(omegas)), 3),
                          'zeta0_last_diameter': near[0], 'omega_last_diameter': near[1]}), flush=True)
    print(json.dumps({'rolls': args.rolls, 'into_good': hits}), flush=True)


def run_subtree(args) -> None:
    base = build_scenarios(EvalSpec(args.anatomy, 'static', 1))
    tree = base.tree
    target = tree.target(args.target)
    path = tree.target_path(args.target)
    for root in args.roots:
        if root not in path:
            raise ValueError(f'root {root} is not on the path to {args.target} ({path})')
    loaded = {}
    for root in args.roots:
        sub, new = subtree(tree, root, targets=(target,))
        old = {v: k for k, v in new.items()}
        env = GuidewireNavEnv(AnatomyScenarios(sub, base.wire, 'static'), EnvConfig())
        for name in args.controllers:
            if name.startswith('oracle:'):     # reads this root's environment
                policy = make_controller(name, env)
            else:                              # a policy file is loaded once for all roots
                if name not in loaded:
                    loaded[name] = make_controller(name, env)
                policy = loaded[name]
            results = [run_policy_episode(env, policy, seed=args.seed + i) for i in range(args.episodes)]
            entered = []
            for r in results:
                if r['outcome'] != 'success':
                    m = re.search(r'branch (\d+)', r['reason'])
                    entered.append(old[int(m.group(1))] if m else r['outcome'])
            print(json.dumps({'target': args.target, 'root': root, 'controller': name, 'episodes': args.episodes,
                              'successes': sum(r['outcome'] == 'success' for r in results),
                              'failures_entered': entered}), flush=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    s = sub.add_parser('sweep', help='fixed-roll sweep of one isolated junction')
    s.add_argument('--anatomy', default='liver', help='heart | liver | FILE.json (default %(default)s)')
    s.add_argument('--parent', type=int, required=True, help='branch id the two daughters leave')
    s.add_argument('--good', type=int, required=True, help='daughter to enter')
    s.add_argument('--bad', type=int, required=True, help='the other daughter')
    s.add_argument('--rolls', type=int, default=16, help='initial rotations over one turn (default %(default)s)')
    s.add_argument('--speed', type=float, default=12.0, help='insertion speed mm/s (default %(default)s)')
    s.set_defaults(func=sweep)
    t = sub.add_parser('subtree', help='controllers on subtrees rooted along a target path')
    t.add_argument('--anatomy', default='liver', help='heart | liver | FILE.json (default %(default)s)')
    t.add_argument('--target', required=True, help='target name (e.g. T4)')
    t.add_argument('--roots', type=int, nargs='+', required=True, help='branch ids on the path to root at')
    t.add_argument('--controllers', nargs='+', required=True,
                   help='SB3 policy .zip, rule[:T], const:A, random:SEED or oracle:GAIN,LOOK_MM '
                        '(as scripts/bestof_controllers.py)')
    t.add_argument('--episodes', type=int, default=16, help='episodes per root and controller (default %(default)s)')
    t.add_argument('--seed', type=int, default=200, help='first episode seed (default %(default)s)')
    t.set_defaults(func=run_subtree)
    args = parser.parse_args(argv)
    if getattr(args, 'rolls', 1) < 1 or getattr(args, 'episodes', 1) < 1:
        parser.error('--rolls and --episodes must be >= 1')
    try:
        args.func(args)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        parser.error(str(exc))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
