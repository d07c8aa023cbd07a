"""``gwnav sim`` commands: ``verify`` (physics vs analytic results), ``bench`` (steps/s), ``run`` (an oracle
navigation run rendered to PNG + JSON). Heavy imports stay inside the command functions so ``gwnav --help``
is fast."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


def _error(msg: str) -> int:
    print(f'gwnav: error: {msg}', file=sys.stderr)
    return 2


def _to_jsonable(obj):
    import numpy as np
    if isinstance(obj, dict):
        return {k: _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj


def cmd_verify(args) -> int:
    from guidewire_sim.core.harness.verify import TOLERANCES, run_all
    t0 = time.perf_counter()
    res = run_all()
    res['seconds'] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(_to_jsonable(res)))
    else:
        for key, tol in TOLERANCES.items():
            mark = 'ok  ' if res['pass'][key] else 'FAIL'
            print(f'{mark} {key:24s} {res[key]:.3e}  (tolerance {tol:g})')
        print(f'{"all pass" if res["all_pass"] else "FAILED"} in {res["seconds"]:.1f} s')
    return 0 if res['all_pass'] else 1


def cmd_bench(args) -> int:
    from guidewire_sim.core.harness.bench import run_bench
    scenes = args.scenes.split(',')
    bad = [s for s in scenes if s not in ('ybif', 'heart', 'liver')]
    if bad:
        return _error(f'unknown scene(s) {bad}; choose from ybif, heart, liver')
    if args.steps < 10:
        return _error('--steps must be >= 10')
    res = run_bench(tuple(scenes), steps=args.steps, moving=not args.static, seed=args.seed)
    if args.json:
        print(json.dumps(_to_jsonable(res)))
    else:
        for name, r in res['scenes'].items():
            print(f'{name:6s} {r["steps_per_s"]:8.0f} steps/s  ({r["nodes"]} free nodes, '
                  f'{r["newton_iterations_mean"]:.1f} Newton iterations/step, '
                  f'{r["non_converged_steps"]} non-converged of {r["steps"]})')
    return 0


def cmd_run(args) -> int:
    if args.rotation is not None and not math.isfinite(args.rotation):
        return _error(f'--rotation must be a finite number, got {args.rotation}')
    import numpy as np

    from guidewire_sim.core.anatomy.tree import AnatomyError, VesselTree
    from guidewire_sim.core.harness.oracle import run_episode
    from guidewire_sim.core.harness.render import render_run_png
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import SCENES, build_scene, choose_wire
    try:
        if args.anatomy in SCENES:
            scene = build_scene(args.anatomy, moving=args.moving, seed=args.seed, wire=args.wire)
            label = args.anatomy
        else:
            if args.moving:
                return _error('--moving needs a named scene (ybif, heart, liver)')
            tree = VesselTree.load(args.anatomy)
            scene = build_scene(args.anatomy, moving=False, tree=tree, wire=args.wire)
            label = Path(args.anatomy).name
        _, wire_why = choose_wire(args.anatomy, scene.tree, args.wire)
    except (AnatomyError, KeyError, OSError) as exc:
        return _error(str(exc))
    out = Path(args.out)
    if args.anatomy not in SCENES and out.with_suffix('.json').resolve() == Path(args.anatomy).resolve():
        return _error(f'--out {out} would write its JSON over the anatomy file {args.anatomy}')
    targets = [t.name for t in scene.tree.targets]
    if not targets:
        return _error('anatomy has no targets')
    target = args.target or targets[0]
    if target not in targets:
        return _error(f'no target {target!r}; targets are {targets}')
    sim = Simulator(scene.motion, scene.wire)
    rng = np.random.default_rng(args.seed)
    rot = args.rotation if args.rotation is not None else float(rng.uniform(-math.pi, math.pi))
    t0 = time.perf_counter()
    res = run_episode(sim, target, rot, record=True)
    wall = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    render_run_png(sim, res['tip_path_mm'], out, title=f'{label} -> {target}: {res["outcome"]} '
                   f'in {res["time_s"]:.2f} s (oracle, {scene.wire_name} wire)')
    summary = {'anatomy': args.anatomy, 'anatomy_name': scene.tree.name, 'moving': scene.moving,
               'wire': scene.wire_name, 'wire_reason': wire_why, 'target': target, 'initial_rotation_rad': rot,
               'outcome': res['outcome'], 'time_s': res['time_s'], 'steps': res['steps'],
               'max_penetration_mm': res['max_penetration_mm'], 'non_converged_steps': res['failed_steps'],
               'wall_s': wall, 'png': str(out)}
    out.with_suffix('.json').write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f'{label} -> {target} with the {scene.wire_name} wire ({wire_why}): {summary["outcome"]} after '
              f'{summary["time_s"]:.2f} s simulated ({summary["steps"]} steps, {wall:.1f} s wall); '
              f'max penetration {summary["max_penetration_mm"]:.2e} mm; wrote {out}')
    return 0


def register_sim(subparsers) -> None:
    p = subparsers.add_parser('sim', help='guidewire physics: verification, speed, navigation runs',
                              description='Guidewire physics: verification, speed, navigation runs.')
    sub = p.add_subparsers(dest='sim_command', metavar='COMMAND')
    v = sub.add_parser('verify', help='physics vs analytic and independent results',
                       description='Cantilever, elastica, pre-curved tip, torsion, gradient and penetration checks.')
    v.add_argument('--json', action='store_true', help='print one JSON object')
    v.set_defaults(func=cmd_verify)
    b = sub.add_parser('bench', help='control steps per second on one core',
                       description='Steps of dt=0.01 s per second, oracle-driven episodes with friction and motion.')
    b.add_argument('--scenes', default='ybif,heart,liver', help='comma-separated scenes (default: all three)')
    b.add_argument('--steps', type=int, default=2000, help='timed steps per scene (default 2000)')
    b.add_argument('--static', action='store_true', help='no vessel motion')
    b.add_argument('--seed', type=int, default=0, help='seed of the CT tree and the initial rotations (default 0)')
    b.add_argument('--json', action='store_true', help='print one JSON object')
    b.set_defaults(func=cmd_bench)
    r = sub.add_parser('run', help='one oracle navigation run, rendered to PNG + JSON',
                       description='Push and turn the wire with the oracle controller to a target; render it.')
    r.add_argument('--anatomy', default='ybif', help='ybif, heart, liver or a guidewire-anatomy/1 JSON file')
    r.add_argument('--target', default=None, help='target name (default: the first)')
    r.add_argument('--moving', action='store_true', help='anatomy moves (Y sway, beating heart, breathing liver)')
    r.add_argument('--wire', choices=('auto', 'heart', 'liver'), default='auto',
                   help="guidewire (default auto: the scene's own; for a file, by the root vessel's diameter: "
                        'the liver wire above 4.3 mm, its tip\'s reach)')
    r.add_argument('--rotation', type=float, default=None, help='initial rotation rad (default: random)')
    r.add_argument('--seed', type=int, default=0, help='seed of the CT tree and the initial rotation (default 0)')
    r.add_argument('--out', default='out/sim_run.png', help='PNG path (JSON written beside it)')
    r.add_argument('--json', action='store_true', help='print one JSON object')
    r.set_defaults(func=cmd_run)


def register_anatomy(subparsers) -> None:
    from .anatomy_cli import register_anatomy as _register
    _register(subparsers)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='gwnav')
    sub = parser.add_subparsers(dest='group')
    register_sim(sub)
    args = parser.parse_args(argv)
    if not hasattr(args, 'func'):
        parser.print_help(sys.stderr)
        return 2
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
