"""``gwnav policy``: SAC training, evaluation and the paper's Table I."""
from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

from .arguments import check_finite, cli_errors, positive_int
from .ceiling_cli import add_ceiling_command
from .core.driver import DEFAULT_DRIVER, DRIVER_HELP, DRIVERS
from .core.policies import DEFAULT_POLICY  # noqa: F401  (re-exported: the node and tests take it from here)
from .core.precision import MATMUL_PRECISIONS, SAC_UPDATES
from .evaluation_cli import add_eval_commands
from .learn_cli import add_learn_commands


def register_policy(subparsers) -> None:
    p = subparsers.add_parser('policy', help='navigation policy: SAC training, evaluation, Table I, validation trees',
                              description='SAC navigation controller of the paper (section II-A).')
    sub = p.add_subparsers(dest='policy_command', required=True,
                           metavar='{train,learn,eval,table,validate,heldout,trees,ceiling,bench}')

    t = sub.add_parser('train', help='train SAC on the procedural bifurcations (paper settings)',
                       description='Train the SAC policy on procedural Y bifurcations with continuous shape '
                                   'variation; writes policy.zip, logs, training.json and learning_curve.png.')
    t.add_argument('--out', default='out/policy_train', help='output folder (default: %(default)s)')
    t.add_argument('--steps', type=positive_int, default=175_000, help='environment steps (default: %(default)s)')
    t.add_argument('--seed', type=int, default=0, help='seed (default: %(default)s)')
    t.add_argument('--threads', type=positive_int, default=1,
                   help='torch threads of the learner (default: %(default)s; 2 only on an otherwise idle machine)')
    t.add_argument('--eval-every', type=positive_int, default=12_500,
                   help='steps between held-out evaluations (default: %(default)s)')
    t.add_argument('--eval-episodes', type=int, default=10, help='episodes per held-out evaluation')
    t.add_argument('--learning-starts', type=int, default=1_000, help='random steps before learning')
    t.add_argument('--learning-rate', type=float, default=1e-4, help="SAC learning rate (default 1e-4, the paper's)")
    t.add_argument('--chain-probability', type=float, default=None,
                   help='fraction of training episodes on two Ys in series, a bifurcation behind a bend '
                        '(default: ProceduralConfig, 0 = the paper\'s single Ys)')
    t.add_argument('--period-range-s', type=float, nargs=2, default=None, metavar=('LO', 'HI'),
                   help='range of the period of the training shape variation, drawn per episode (default: '
                        'ProceduralConfig, 2 to 6 s)')
    t.add_argument('--inlet-mm', type=float, default=None,
                   help='inlet chord length of the training Ys (default: BifurcationGeometry, 40 mm)')
    t.add_argument('--outlet-mm', type=float, default=None,
                   help='outlet chord length of the training Ys (default: BifurcationGeometry, 35 mm)')
    t.add_argument('--nu-max-deg', type=float, default=None,
                   help='largest endpoint-tangent deviation nu of the shape set, i.e. how curved the branches get '
                        '(default: ShapeSetConfig, 40 deg)')
    t.add_argument('--warm-start', action='store_true',
                   help='start SAC from the fixed omega rule: rule demonstrations in the replay buffer, behaviour '
                        'cloning of the actor, critic-only first steps (core/warm_start.py; not the paper\'s method)')
    t.add_argument('--demo-steps', type=positive_int, default=10_000,
                   help='with --warm-start: rule steps in the replay buffer, counted in --steps (default %(default)s)')
    t.add_argument('--critic-only-steps', type=int, default=10_000,
                   help='with --warm-start: first SAC steps with the actor held still (default %(default)s)')
    t.add_argument('--bc-weight', type=float, default=6.0,
                   help='with --warm-start: weight of the pull of the actor towards the rule (default %(default)s)')
    t.add_argument('--bc-hold-weight', type=float, default=None,
                   help='with --warm-start: that weight on the states where the rule holds still (omega below its '
                        'threshold; default: --bc-weight)')
    t.add_argument('--warm-start-rule', default='rule:-0.15', metavar='rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]',
                   help='with --warm-start: the teacher, the Omega rule turning while omega > THRESHOLD, and with ZETA '
                        'also while zeta_t[0] < ZETA, at ZETA_RATE (default full speed) (default %(default)s)')
    t.add_argument('--matmul-precision', choices=MATMUL_PRECISIONS, default='auto',
                   help="fp32 matmuls of the learner: ieee (float32), bf16 (bfloat16 products, float32 "
                        "accumulation; CPUs with AVX512-BF16/AMX) or auto (bf16 where native, else ieee; the "
                        "default); see gwnav policy bench")
    t.add_argument('--fused-adam', action=argparse.BooleanOptionalAction, default=True,
                   help="torch's fused CPU Adam for the actor and critics (same update rule, faster; the default; "
                        "see gwnav policy bench)")
    t.add_argument('--update', choices=SAC_UPDATES, default='fused',
                   help="how the SAC gradient step is computed: fused (core/sac_update.py, the same update as "
                        "SB3's without autograd; the default) or sb3 (SAC.train); see gwnav policy bench")
    t.add_argument('--driver', choices=DRIVERS, default=DEFAULT_DRIVER, help=DRIVER_HELP)
    t.add_argument('--json', action='store_true', help='print the summary as JSON')
    t.set_defaults(func=cli_errors(_train))

    b = sub.add_parser('bench', help='time the environment step and the SAC update; project the 175k-step run',
                       description='Time the training environment step (simulator + observation) and one SAC '
                                   'update with the paper\'s settings, and project the wall time of the '
                                   '175,000-step run against the 60 min bar. Prints JSON with --json.')
    b.add_argument('--threads', type=positive_int, default=1, help='torch threads (default: %(default)s)')
    b.add_argument('--matmul-precision', choices=MATMUL_PRECISIONS, default='auto',
                   help='fp32 matmul mode (default: %(default)s, bf16 where native)')
    b.add_argument('--fused-adam', action=argparse.BooleanOptionalAction, default=True,
                   help="torch's fused CPU Adam (SacConfig.fused_adam; default on)")
    b.add_argument('--update', choices=SAC_UPDATES, default='fused',
                   help='the SAC gradient step timed: fused (core/sac_update.py; the default) or sb3 (SAC.train)')
    b.add_argument('--env-steps', type=int, default=2_000, help='environment steps timed (default: %(default)s)')
    b.add_argument('--updates', type=positive_int, default=300, help='SAC updates timed (default: %(default)s)')
    b.add_argument('--seed', type=int, default=0, help='seed (default: %(default)s)')
    b.add_argument('--json', action='store_true', help='print the result as JSON')
    b.set_defaults(func=cli_errors(_bench))

    add_eval_commands(sub)
    add_learn_commands(sub)
    add_ceiling_command(sub)


def _train(args) -> int:
    # every float option, used or not (--bc-weight without --warm-start too): a NaN must not start a training run
    check_finite(args, 'learning_rate', 'chain_probability', 'period_range_s', 'inlet_mm', 'outlet_mm', 'nu_max_deg',
                 'bc_weight', 'bc_hold_weight')
    for name in ('inlet_mm', 'outlet_mm'):
        if getattr(args, name) is not None and getattr(args, name) <= 0:
            raise ValueError(f'--{name.replace("_", "-")} must be > 0, got {getattr(args, name)}')
    from .core.scenarios import ProceduralConfig
    from .core.training import SacConfig, TrainConfig, train
    if args.eval_episodes < 0 or args.learning_starts < 0:
        raise ValueError('--eval-episodes and --learning-starts must be >= 0')
    sac = SacConfig(total_steps=args.steps, seed=args.seed, torch_threads=args.threads,
                    eval_every_steps=args.eval_every, eval_episodes=args.eval_episodes,
                    learning_starts=args.learning_starts, learning_rate=args.learning_rate,
                    matmul_precision=args.matmul_precision, fused_adam=args.fused_adam,
                    update=args.update)
    procedural = ProceduralConfig()
    if args.chain_probability is not None:
        procedural = dataclasses.replace(procedural, chain_probability=args.chain_probability)
    if args.period_range_s is not None:
        procedural = dataclasses.replace(procedural, period_range_s=tuple(args.period_range_s))
    geometry = procedural.geometry
    if args.inlet_mm is not None:
        geometry = dataclasses.replace(geometry, inlet_length_mm=args.inlet_mm)
    if args.outlet_mm is not None:
        geometry = dataclasses.replace(geometry, outlet_lengths_mm=(args.outlet_mm, args.outlet_mm))
    shapes = procedural.shapes
    if args.nu_max_deg is not None:
        shapes = dataclasses.replace(shapes, nu_max_deg=args.nu_max_deg)
    procedural = dataclasses.replace(procedural, geometry=geometry, shapes=shapes)
    warm = None
    if args.warm_start:
        from .core.warm_start import WarmStartConfig
        if args.critic_only_steps < 0:
            raise ValueError('--critic-only-steps must be >= 0')
        warm = WarmStartConfig(demo_steps=args.demo_steps, critic_only_steps=args.critic_only_steps,
                               bc_weight=args.bc_weight, bc_hold_weight=args.bc_hold_weight,
                               rule=args.warm_start_rule)
    from .core.env import EnvConfig
    cfg = TrainConfig(sac=sac, env=EnvConfig.with_driver(args.driver), procedural=procedural, warm_start=warm)
    command = 'gwnav ' + ' '.join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ''
    summary = train(cfg, args.out, progress=True, command=command)
    brief = {k: v for k, v in summary.items() if k != 'config'}
    brief['out'] = str(Path(args.out).resolve())
    if args.json:
        print(json.dumps(brief))
    else:
        print(f"trained {summary['steps']} steps in {summary['wall_time_s'] / 60:.1f} min "
              f"(env {summary['env_time_s']:.0f} s, learner {summary['learner_time_s']:.0f} s); "
              f"policy in {Path(args.out) / 'policy.zip'}")
    return 0


def _bench(args) -> int:
    from tqdm import tqdm

    from .core.bench import PolicyBenchConfig, bench_training_step, format_bench
    cfg = PolicyBenchConfig(env_steps=args.env_steps, updates=args.updates, torch_threads=args.threads,
                            matmul_precision=args.matmul_precision, fused_adam=args.fused_adam,
                            update=args.update, seed=args.seed)
    with tqdm(total=1 + cfg.blocks, desc='policy bench', unit='part', file=sys.stderr) as bar:
        res = bench_training_step(cfg, progress=bar)
    print(json.dumps(res) if args.json else format_bench(res))
    return 0
