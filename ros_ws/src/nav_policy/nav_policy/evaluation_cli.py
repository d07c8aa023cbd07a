"""``gwnav policy eval``, ``gwnav policy table`` (the paper's Table I), and ``gwnav policy validate|heldout`` (the
figures that choose what ships, on other episodes than Table I's: :mod:`.core.validation`)."""
from __future__ import annotations

import json
from pathlib import Path

from .arguments import check_file, check_finite, cli_errors, nonneg_int, positive_int
from .core.driver import DEFAULT_DRIVER, DRIVER_HELP, DRIVERS
from .core.policies import DEFAULT_POLICY, env_config_for, load_policy

ANATOMY_HELP = 'heart, liver, or a guidewire-anatomy/1 JSON file'
POLICY_HELP = ('policy .zip (default: the shipped one), or rule[:THRESHOLD[,ZETA[,ZETA_RATE]]] for the fixed '
               'baseline that turns at full speed while omega > THRESHOLD (default -0.15) and, with ZETA, at '
               'ZETA_RATE (default full speed) while zeta_t[0] < ZETA; A+B+... of those for the mean of their '
               'actions')


def add_eval_commands(sub) -> None:
    from .core.scenarios import CONDITIONS

    e = sub.add_parser('eval', help='evaluate a policy on an anatomy under a condition',
                       description='Evaluate the policy: N episodes with random targets and initial rotations; '
                                   'success rate with 95%% CI, random baseline, time to target, per target.')
    e.add_argument('--policy', default=str(DEFAULT_POLICY), help=POLICY_HELP)
    e.add_argument('--anatomy', required=True, help=ANATOMY_HELP)
    e.add_argument('--condition', choices=CONDITIONS, default='static',
                   help='static, dynamic (preoperative centerlines) or dynamic-update (default: %(default)s)')
    e.add_argument('--episodes', type=positive_int, default=100, help='episodes (default: %(default)s)')
    e.add_argument('--seed', type=int, default=0,
                   help='seed of the targets, initial rotations and motion phases (default: %(default)s)')
    e.add_argument('--anatomy-seed', type=int, default=0, help='seed of the grown CT trees (default 0)')
    e.add_argument('--wire', choices=('heart', 'liver'), help='wire (default: by anatomy; heart for files)')
    e.add_argument('--motion', choices=('none', 'sway', 'heart', 'breathing'), help='motion of a FILE anatomy')
    e.add_argument('--shape', choices=('truth', 'fbg'), default='truth',
                   help="the controller's wire shape: simulator truth or the FBG reconstruction (default truth)")
    e.add_argument('--fbg-noise-pm', type=float, default=1.0, help='interrogator noise of the FBG fibre (pm)')
    e.add_argument('--fbg-sensor', choices=('legacy-dense', 'fbg-array', 'ofdr'), default='legacy-dense',
                   help='with --shape fbg: the shape sensor (legacy-dense: 1 mm gratings; fbg-array: 7 cores, '
                        '4 mm gratings every 5 mm; ofdr: distributed sensing)')
    e.add_argument('--fbg-reconstruction', choices=('interpolation', 'mechanics'), default='interpolation',
                   help='with --shape fbg: curvature between the readings interpolated, or from the wire\'s '
                        'mechanics (rest shape, stiffness)')
    e.add_argument('--centerlines', choices=('truth', 'predicted'), default='truth',
                   help='dynamic-update: the true current centerlines, or the motion network\'s prediction from '
                        'the simulated fluoroscopy frame (default truth)')
    e.add_argument('--motion-model', help='motion-network file for --centerlines predicted (default: the shipped one)')
    e.add_argument('--update-hz', type=float, default=10.0, help='frame rate of the predicted update (default 10)')
    e.add_argument('--random-episodes', type=nonneg_int, default=0,
                   help='also measure the random-action baseline with this many episodes')
    e.add_argument('--driver', choices=DRIVERS, default=DEFAULT_DRIVER, help=DRIVER_HELP)
    e.add_argument('--out', help='folder for eval.json and eval.png')
    e.add_argument('--json', action='store_true', help='print one JSON object')
    e.set_defaults(func=cli_errors(_eval))

    t = sub.add_parser('table', help="the paper's Table I: heart and liver x three conditions",
                       description="Run Table I (heart, liver x static, dynamic, dynamic-update) and write "
                                   "table1.md, table1.json and table1.png beside the paper's numbers.")
    t.add_argument('--policy', default=str(DEFAULT_POLICY), help=POLICY_HELP)
    t.add_argument('--episodes', type=positive_int, default=100, help='episodes per cell (default: %(default)s)')
    t.add_argument('--seed', type=int, default=0, help='seed of every cell (default: %(default)s)')
    t.add_argument('--random-episodes', type=nonneg_int, default=100,
                   help='episodes of the measured random baseline per anatomy (static)')
    t.add_argument('--random-cells', choices=('static', 'all'), default='static',
                   help='the measured random baseline in the static cell of each anatomy (default), or in every '
                        'cell (random actions of the policy\'s interface, the same episodes count)')
    t.add_argument('--anatomies', default='heart,liver', help='comma-separated (default: %(default)s)')
    t.add_argument('--jobs', type=positive_int, default=1, help='cells evaluated in parallel (processes)')
    t.add_argument('--liver-update', choices=('truth', 'predicted'), default='predicted',
                   help="liver dynamic-update centerlines: the motion network's prediction from fluoroscopy "
                        '(default, as the paper) or the truth')
    t.add_argument('--driver', choices=DRIVERS, default=DEFAULT_DRIVER, help=DRIVER_HELP)
    t.add_argument('--out', default='out/table1',
                   help='folder for table1.md, table1.json and table1.png (default: %(default)s)')
    t.add_argument('--json', action='store_true', help='print the table as one JSON object')
    t.set_defaults(func=cli_errors(_table))

    from .core.validation import VALIDATION_CELLS, VALIDATION_CONDITIONS
    v = sub.add_parser('validate', help="policies and drivers on the validation trees (not Table I's)",
                       description='Success of policies on the validation anatomies: CT trees grown with other '
                                   "seeds than Table I's (seed 0), same vessels, sizes and wire; one JSON line per "
                                   'policy with successes, failures and timeouts per tree and in all.')
    v.add_argument('policies', nargs='+', help=POLICY_HELP)
    v.add_argument('--episodes', type=positive_int, default=20, help='episodes per tree (default %(default)s)')
    v.add_argument('--condition', choices=VALIDATION_CONDITIONS, default='static',
                   help='static, or dynamic-update with the true current centerlines (default %(default)s)')
    v.add_argument('--driver', choices=DRIVERS, default=DEFAULT_DRIVER, help=DRIVER_HELP)
    v.add_argument('--cells', default=VALIDATION_CELLS,
                   help='ANATOMY:GROWTH_SEED trees, comma-separated (default %(default)s)')
    v.set_defaults(func=cli_errors(_validate))

    h = sub.add_parser('heldout', help="policies on the training run's held-out Ys",
                       description="Success of policies on the training run's held-out bifurcations (the "
                                   'procedural Ys of shape seed 1, episode seeds 10,000 + i, deterministic '
                                   'actions); one JSON line per policy.')
    h.add_argument('policies', nargs='+', help=POLICY_HELP)
    h.add_argument('--episodes', type=positive_int, default=20, help='episodes per policy (default %(default)s)')
    h.add_argument('--driver', choices=DRIVERS, default=DEFAULT_DRIVER, help=DRIVER_HELP)
    h.set_defaults(func=cli_errors(_heldout))


def _validate(args) -> int:
    from .core.validation import parse_cells, validate
    cells = parse_cells(args.cells)
    policies = [(name, load_policy(name)) for name in args.policies]       # every name checked before any run
    for name, policy in policies:
        env_config = env_config_for(policy, args.driver)
        line = {'policy': name, 'driver': args.driver if env_config.learned is None else 'none (learned insertion)',
                'condition': args.condition, 'episodes': args.episodes}
        line.update(validate(policy, cells, args.episodes, args.condition, env_config))
        print(json.dumps(line), flush=True)
    return 0


def _heldout(args) -> int:
    from .core.validation import heldout
    policies = [(name, load_policy(name)) for name in args.policies]
    for name, policy in policies:
        env_config = env_config_for(policy, args.driver)
        line = {'policy': name, 'driver': args.driver, 'episodes': args.episodes}
        line.update(heldout(policy, args.episodes, env_config))
        print(json.dumps(line), flush=True)
    return 0


def _progress(total: int, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit='ep', leave=False)


def _eval(args) -> int:
    # checked whether or not they are used (--fbg-noise-pm without --shape fbg, --motion-model without
    # --centerlines predicted): a bad value the user gave is an error, never silently ignored
    check_finite(args, 'fbg_noise_pm', 'update_hz')
    if args.fbg_noise_pm < 0:
        raise ValueError(f'--fbg-noise-pm must be >= 0, got {args.fbg_noise_pm}')
    if args.motion_model is not None:
        check_file(args.motion_model, '--motion-model')
        from fluoro_motion.core.model_io import load_model
        try:
            load_model(args.motion_model)
        except ValueError as exc:
            raise ValueError(f'--motion-model {exc}') from None
        except (KeyError, TypeError) as exc:        # a model dict with missing or foreign fields
            raise ValueError(f'--motion-model {args.motion_model}: not a motion-network model file '
                             f'({type(exc).__name__}: {exc})') from None
    from .core.evaluation import EvalSpec, RandomPolicy, build_scenarios, evaluate
    spec = EvalSpec(args.anatomy, args.condition, args.episodes, args.seed, args.anatomy_seed, args.wire,
                    args.motion, args.shape, args.fbg_noise_pm, args.centerlines, args.motion_model, args.update_hz,
                    fbg_sensor=args.fbg_sensor, fbg_reconstruction=args.fbg_reconstruction)
    policy = load_policy(args.policy)
    scen = build_scenarios(spec)
    env_config = env_config_for(policy, args.driver)      # a learned-insertion policy needs no driver
    with _progress(spec.episodes, f'{args.anatomy} {args.condition}') as bar:
        res = evaluate(policy, spec, env_config, progress=bar, scenarios=scen)
    res['policy'] = str(args.policy)
    res['driver'] = args.driver if env_config.learned is None else 'none (learned insertion)'
    if args.random_episodes:
        rspec = EvalSpec(args.anatomy, args.condition, args.random_episodes, args.seed + 1, args.anatomy_seed,
                         args.wire, args.motion)
        with _progress(rspec.episodes, 'random actions') as bar:
            rnd = evaluate(RandomPolicy(args.seed + 1, env_config.action_dim), rspec, env_config, progress=bar,
                           scenarios=scen)
        res['random_measured'] = {'success_rate': rnd['success_rate'], 'success_ci95': rnd['success_ci95'],
                                  'episodes': rnd['episodes']}
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'eval.json').write_text(json.dumps(res, indent=2))
        plot_targets(res, out / 'eval.png')
    if args.json:
        print(json.dumps(res))
    else:
        lo, hi = res['success_ci95']
        print(f"{res['anatomy']} {res['condition']} ({res['shape']} shape): success {100 * res['success_rate']:.0f}% "
              f"(95% CI {100 * lo:.0f}-{100 * hi:.0f}%) over {res['episodes']} episodes; "
              f"random baseline {100 * res['random_baseline']:.1f}%")
        for name, t in res['per_target'].items():
            if t['episodes']:
                print(f"  {name} ({t['bifurcations']} bifurcations): {t['successes']}/{t['episodes']}")
    return 0


def plot_targets(res: dict, png: Path) -> None:
    """Per-target success bars of an evaluation summary (:func:`~.core.evaluation.summarize`), with the overall
    rate and the analytic random baseline."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = [n for n, t in res['per_target'].items() if t['episodes']]
    rates = [100 * res['per_target'][n]['success_rate'] for n in names]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.bar(names, rates, color='C0')
    ax.axhline(100 * res['success_rate'], color='C3', ls='--', label=f"all: {100 * res['success_rate']:.0f}%")
    ax.axhline(100 * res['random_baseline'], color='0.5', ls=':', label='random (analytic)')
    ax.set_ylim(0, 105)
    ax.set_ylabel('success rate [%]')
    ax.set_title(f"{res['anatomy']} {res['condition']} ({res['episodes']} episodes)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _table(args) -> int:
    from .core.evaluation import PAPER_TABLE
    from .core.scenarios import CONDITIONS
    anatomies = [a.strip() for a in args.anatomies.split(',') if a.strip()]
    for a in anatomies:
        if a not in PAPER_TABLE:
            raise ValueError(f'table anatomies must be among {sorted(PAPER_TABLE)}, got {a!r}')
    learned = env_config_for(load_policy(args.policy), args.driver).learned is not None   # fail fast on a bad path
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = []
    for a in anatomies:
        for cond in CONDITIONS:
            source = args.liver_update if (a == 'liver' and cond == 'dynamic-update') else 'truth'
            tasks.append((a, cond, args.episodes, args.seed, args.policy, False, source, args.driver))
        if args.random_episodes:
            for cond in (CONDITIONS if args.random_cells == 'all' else ('static',)):
                source = args.liver_update if (a == 'liver' and cond == 'dynamic-update') else 'truth'
                tasks.append((a, cond, args.random_episodes, args.seed + 1, args.policy, True, source, args.driver))
    cells: dict = {a: {} for a in anatomies}
    from tqdm import tqdm
    with tqdm(total=len(tasks), desc='Table I cells', unit='cell') as bar:
        if args.jobs > 1:
            import multiprocessing as mp
            with mp.get_context('spawn').Pool(min(args.jobs, len(tasks))) as pool:
                for key, res in pool.imap_unordered(_table_cell, tasks):
                    cells[key[0]][key[1]] = res
                    bar.update(1)
        else:
            for task in tasks:
                key, res = _table_cell(task)
                cells[key[0]][key[1]] = res
                bar.update(1)
    order = (*CONDITIONS, 'random_measured', *(f'random_{c}' for c in CONDITIONS))
    cells = {a: {k: cells[a][k] for k in order if k in cells[a]} for a in anatomies}
    result = {'policy': args.policy, 'driver': 'none (learned insertion)' if learned else args.driver,
              'episodes': args.episodes, 'seed': args.seed,
              'cells': cells,
              'paper': PAPER_TABLE}
    (out / 'table1.json').write_text(json.dumps(result, indent=2))
    (out / 'table1.md').write_text(table_markdown(result))
    _plot_table(result, out / 'table1.png')
    if args.json:
        print(json.dumps({a: {c: cells[a][c]['success_rate'] for c in CONDITIONS} for a in anatomies}
                         | {'out': str(out.resolve())}))
    else:
        print(table_markdown(result))
    return 0


def _table_cell(task):
    """One cell of Table I (runs in a worker process when --jobs > 1)."""
    from .core.evaluation import EvalSpec, RandomPolicy, evaluate
    anatomy, condition, episodes, seed, policy_path, random, centerlines, driver = task
    spec = EvalSpec(anatomy, condition, episodes, seed, centerlines=centerlines)
    trained = load_policy(policy_path)
    env_config = env_config_for(trained, driver)         # random actions of the same interface as the policy
    policy = RandomPolicy(seed, env_config.action_dim) if random else trained
    key = condition if not random else ('random_measured' if condition == 'static' else f'random_{condition}')
    return (anatomy, key), evaluate(policy, spec, env_config)


def table_markdown(result: dict) -> str:
    from .core.evaluation import PAPER_TABLE
    from .core.scenarios import CONDITIONS
    lines = ['| anatomy | condition | ours [%] (95% CI) | paper [%] | random, analytic [%] | random, measured [%] |',
             '|---|---|---|---|---|---|']
    for a, cells in result['cells'].items():
        for cond in CONDITIONS:
            if cond not in cells:
                continue
            c = cells[cond]
            lo, hi = c['success_ci95']
            rnd = cells.get('random_measured' if cond == 'static' else f'random_{cond}')
            meas = f"{100 * rnd['success_rate']:.0f}" if rnd else ''
            label = f"{cond} ({c['centerlines']})" if c.get('centerlines') else cond
            lines.append(f"| {a} | {label} | {100 * c['success_rate']:.0f} ({100 * lo:.0f}-{100 * hi:.0f}) | "
                         f"{PAPER_TABLE[a][cond]:.0f} | {100 * c['random_baseline']:.1f} | {meas} |")
    lines.append('')
    # (result files written before they named their driver were the paper's, then the default)
    lines.append(f"Insertion driver: {result.get('driver', 'paper')}; {result['episodes']} episodes per cell, "
                 f"seed {result['seed']}.")
    return '\n'.join(lines) + '\n'


def _plot_table(result: dict, png: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from .core.evaluation import PAPER_TABLE
    from .core.scenarios import CONDITIONS
    anatomies = list(result['cells'])
    fig, axes = plt.subplots(1, len(anatomies), figsize=(5 * len(anatomies), 3.6), squeeze=False)
    x = np.arange(len(CONDITIONS))
    for ax, a in zip(axes[0], anatomies):
        ours = [100 * result['cells'][a][c]['success_rate'] for c in CONDITIONS]
        err = np.array([[100 * (result['cells'][a][c]['success_rate'] - result['cells'][a][c]['success_ci95'][0]),
                         100 * (result['cells'][a][c]['success_ci95'][1] - result['cells'][a][c]['success_rate'])]
                        for c in CONDITIONS]).T
        ax.bar(x - 0.2, ours, 0.4, yerr=err, capsize=3, label='ours', color='C0')
        ax.bar(x + 0.2, [PAPER_TABLE[a][c] for c in CONDITIONS], 0.4, label='paper', color='0.7')
        ax.axhline(100 * result['cells'][a][CONDITIONS[0]]['random_baseline'], color='C3', ls=':', label='random')
        ax.set_xticks(x, CONDITIONS)
        ax.set_ylim(0, 105)
        ax.set_title(a)
        ax.set_ylabel('success rate [%]')
        ax.legend(fontsize=8, loc='lower left')
    fig.suptitle(f"Table I: navigation success ({result.get('driver', 'paper')} insertion driver)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
