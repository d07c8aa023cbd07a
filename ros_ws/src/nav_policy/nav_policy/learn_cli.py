"""``gwnav policy learn``: train the learned-insertion controller (issue 38), resumable in chunks, and
``gwnav policy trees``: a policy on the procedural validation or held-out test trees."""
from __future__ import annotations

import dataclasses
import json
import shlex
import sys
from pathlib import Path

from .arguments import check_finite, cli_errors, positive_int
from .core.policies import DEFAULT_POLICY


def add_learn_commands(sub) -> None:
    t = sub.add_parser('learn', help='train the learned-insertion controller (insertion and rotation), resumable',
                       description='SAC on procedural vessel trees (chains of bifurcations, curved approaches, '
                                   'daughter angles 20-120 deg, 3-8 mm) and the paper\'s Ys; the policy commands '
                                   'insertion and rotation through the device\'s safety layer. One chunk per call: '
                                   'start with --out DIR, continue with --resume DIR (policy, optimisers, replay '
                                   'buffer and RNG are saved in DIR/state).')
    where = t.add_mutually_exclusive_group()       # one of them (checked after the numbers: errors name those)
    where.add_argument('--out', help='a new run folder')
    where.add_argument('--resume', metavar='DIR', help='continue the run in DIR with its saved config')
    t.add_argument('--steps', type=positive_int, default=None,
                   help='total environment steps of the run, all chunks together (default 1,000,000; with '
                        '--resume: the run\'s, or raised to this)')
    t.add_argument('--chunk-steps', type=positive_int, default=None, help='at most this many steps in this call')
    t.add_argument('--max-hours', type=float, default=2.5,
                   help='end this chunk (saved, resumable) after this many hours (default %(default)s)')
    t.add_argument('--seed', type=int, default=0, help='seed (new runs; default %(default)s)')
    t.add_argument('--envs', type=positive_int, default=2, help='environments in subprocesses (default %(default)s)')
    t.add_argument('--threads', type=positive_int, default=1, help='torch threads of the learner (default 1)')
    t.add_argument('--action-repeat', type=positive_int, default=4,
                   help='control periods each decision is held (default %(default)s: 25 Hz decisions)')
    t.add_argument('--reward', choices=('navigation', 'paper'), default='navigation',
                   help='navigation: path progress, terminal and time terms (default); '
                        'paper: the paper\'s reward alone')
    t.add_argument('--paper-fraction', type=float, default=0.25,
                   help="fraction of training episodes on the paper's B_k Ys (default %(default)s)")
    t.add_argument('--motion-probability', type=float, default=0.5,
                   help='fraction of random-tree episodes with a moving tree (default %(default)s)')
    t.add_argument('--eval-every', type=positive_int, default=25_000,
                   help='steps between validation evaluations (default %(default)s)')
    t.add_argument('--eval-episodes', type=int, default=20, help='episodes per validation evaluation (default 20)')
    t.add_argument('--buffer', type=positive_int, default=300_000, help='replay buffer size (default %(default)s)')
    t.add_argument('--gamma', type=float, default=0.99, help='discount per decision (default %(default)s)')
    t.add_argument('--learning-starts', type=int, default=20_000,
                   help='steps of the teacher\'s demonstrations before learning (default %(default)s)')
    t.add_argument('--json', action='store_true', help='print the summary as one JSON object')
    t.set_defaults(func=cli_errors(_learn))

    e = sub.add_parser('trees', help='a policy on the procedural validation or held-out test trees',
                       description='Episodes on trees of a split of the procedural generator (validation: '
                                   'choosing; test: seeds never used in training or choosing), static or moving; '
                                   'success rate with 95%% CI per tree and in all, and the random baseline of the '
                                   "same action interface (uniform random actions).")
    e.add_argument('--policy', default=str(DEFAULT_POLICY), help='policy .zip (or a rule for the driver interface)')
    e.add_argument('--split', choices=('validation', 'test'), default='validation', help='tree split')
    e.add_argument('--trees', type=positive_int, default=10, help='trees of the split, indices 0.. (default 10)')
    e.add_argument('--episodes', type=positive_int, default=200, help='episodes in all (default %(default)s)')
    e.add_argument('--seed', type=int, default=0, help='seed of the episodes (default %(default)s)')
    e.add_argument('--motion-probability', type=float, default=0.5,
                   help='fraction of episodes with a moving tree (default %(default)s)')
    e.add_argument('--random-episodes', type=int, default=0, help='also measure random actions (episodes)')
    e.add_argument('--driver', default=None,
                   help='insertion driver for a rotation-only policy (default: the default driver)')
    e.add_argument('--out', help='folder for trees.json')
    e.add_argument('--json', action='store_true', help='print one JSON object')
    e.set_defaults(func=cli_errors(_trees))


def _command() -> str:
    return 'gwnav ' + ' '.join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ''


def _learn(args) -> int:
    check_finite(args, 'max_hours', 'paper_fraction', 'motion_probability', 'gamma')
    if not args.max_hours > 0:
        raise ValueError(f'--max-hours must be > 0, got {args.max_hours}')
    if not (args.out or args.resume):
        raise ValueError('give --out DIR (a new run) or --resume DIR (continue one)')
    from .core.learned_training import LearnedTrainConfig, resume_learned, train_learned
    if args.resume:
        summary = resume_learned(args.resume, chunk_steps=args.chunk_steps, max_hours=args.max_hours,
                                 command=_command(), total_steps=args.steps)
        out = args.resume
    else:
        if args.eval_episodes < 0 or args.learning_starts < 0:
            raise ValueError('--eval-episodes and --learning-starts must be >= 0')
        from .core.env import EnvConfig
        from .core.learned_insertion import LearnedInsertion, RewardConfig
        from .core.tree_scenarios import TrainingMix
        base = LearnedTrainConfig()
        sac = dataclasses.replace(base.sac, total_steps=args.steps or base.sac.total_steps, seed=args.seed,
                                  torch_threads=args.threads, eval_every_steps=args.eval_every,
                                  eval_episodes=args.eval_episodes, buffer_size=args.buffer, gamma=args.gamma,
                                  learning_starts=args.learning_starts)
        reward = RewardConfig.navigation() if args.reward == 'navigation' else RewardConfig.paper()
        mix = TrainingMix()
        mix = dataclasses.replace(mix, paper_fraction=args.paper_fraction,
                                  random_trees=dataclasses.replace(mix.random_trees,
                                                                   motion_probability=args.motion_probability))
        cfg = LearnedTrainConfig(sac=sac, env=EnvConfig(learned=LearnedInsertion(action_repeat=args.action_repeat),
                                                        reward=reward),
                                 mix=mix, n_envs=args.envs)
        summary = train_learned(cfg, args.out, chunk_steps=args.chunk_steps, max_hours=args.max_hours,
                                command=_command())
        out = args.out
    summary['out'] = str(Path(out).resolve())
    if args.json:
        print(json.dumps(summary))
    else:
        last = summary['chunks'][-1] if summary.get('chunks') else None
        msg = f"{summary['steps']} of {summary['total_steps']} steps" if 'total_steps' in summary else \
            summary.get('message', '')
        if last:
            msg += f"; this chunk {last['end_step'] - last['start_step']} steps in {last['wall_time_s'] / 60:.1f} min"
        print(f"{msg}; policy in {Path(out) / 'policy.zip'}; continue with gwnav policy learn --resume {out}")
    return 0


def _trees(args) -> int:
    check_finite(args, 'motion_probability')
    if not 0 <= args.motion_probability <= 1:
        raise ValueError(f'--motion-probability must be in [0, 1], got {args.motion_probability}')
    if args.random_episodes < 0:
        raise ValueError('--random-episodes must be >= 0')
    from .core.policies import load_policy
    from .core.tree_evaluation import evaluate_trees
    policy = load_policy(args.policy)
    res = evaluate_trees(policy, args.split, args.trees, args.episodes, args.seed, args.motion_probability,
                         driver=args.driver, random_episodes=args.random_episodes, progress=True)
    res['policy'] = args.policy
    res['command'] = _command()
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / 'trees.json').write_text(json.dumps(res, indent=2))
    if args.json:
        print(json.dumps(res))
    else:
        lo, hi = res['success_ci95']
        line = (f"{args.split} trees 0-{args.trees - 1}: {100 * res['success_rate']:.1f} % "
                f"({100 * lo:.1f}-{100 * hi:.1f}) of {res['episodes']} episodes")
        if 'random' in res:
            line += f"; random actions {100 * res['random']['success_rate']:.1f} %"
        print(line)
    return 0
