"""Success of policies on validation anatomies: CT trees grown with other seeds than Table I's (one JSON line each).

    .venv/bin/python scripts/validation_eval.py --driver retry --episodes 20 \
        ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip rule

Table I's heart and liver are the trees of growth seed 0 (``gwnav anatomy build heart|liver``); the same
builders with seeds 1 and 2 (``--anatomy-seed``) give other trees in the same CT vessels, with the same sizes
and wire, so that policies and drivers can be chosen without looking at Table I's episodes. Each cell is
``gwnav policy eval --anatomy A --anatomy-seed S --condition C --episodes N --seed 0``; the line gives
successes, failures and timeouts per cell and in all.
"""
import argparse
import json
import sys
import time

from nav_policy.core.driver import DRIVER_HELP, DRIVERS
from nav_policy.core.env import EnvConfig
from nav_policy.core.evaluation import EvalSpec, evaluate
from nav_policy.evaluation_cli import load_policy

#: the validation trees: ANATOMY:GROWTH_SEED; Table I's are seed 0
VALIDATION_CELLS = 'heart:1,heart:2,liver:1,liver:2'


def parse_cells(text: str) -> list[tuple[str, int]]:
    """'heart:1,liver:2' -> [('heart', 1), ('liver', 2)]; ValueError on anything else, or on seed 0 (Table I's)."""
    cells = []
    for item in text.split(','):
        anatomy, _, seed = item.strip().partition(':')
        if anatomy not in ('heart', 'liver') or not seed.isdigit():
            raise ValueError(f'bad cell {item!r}: want heart:SEED or liver:SEED')
        if int(seed) == 0:
            raise ValueError(f"cell {item!r} is Table I's tree (seed 0), not a validation tree")
        cells.append((anatomy, int(seed)))
    return cells


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('policies', nargs='+', help="SB3 policy .zip files, or 'rule[:THRESHOLD]'")
    parser.add_argument('--episodes', type=int, default=20, help='episodes per tree (default %(default)s)')
    parser.add_argument('--condition', choices=('static', 'dynamic-update'), default='static',
                        help='static, or dynamic-update with the true current centerlines (default %(default)s)')
    parser.add_argument('--driver', choices=DRIVERS, default='paper', help=DRIVER_HELP)
    parser.add_argument('--cells', default=VALIDATION_CELLS,
                        help='ANATOMY:GROWTH_SEED trees, comma-separated (default %(default)s)')
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    try:
        cells = parse_cells(args.cells)
    except ValueError as exc:
        parser.error(str(exc))
    env_config = EnvConfig.with_driver(args.driver)
    for name in args.policies:
        try:
            policy = load_policy(name)
        except (ValueError, FileNotFoundError) as exc:
            parser.error(str(exc))
        t0 = time.perf_counter()
        line = {'policy': name, 'driver': args.driver, 'condition': args.condition, 'episodes': args.episodes}
        total = 0
        for anatomy, seed in cells:
            res = evaluate(policy, EvalSpec(anatomy, args.condition, args.episodes, 0, anatomy_seed=seed),
                           env_config)
            o = res['outcomes']
            line[f'{anatomy}:{seed}'] = {'success': o['success'], 'failure': o['failure'], 'timeout': o['timeout']}
            total += o['success']
        line['successes'] = total
        line['of'] = args.episodes * len(cells)
        line['wall_s'] = round(time.perf_counter() - t0, 1)
        print(json.dumps(line), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
