"""``gwnav fbg`` commands: ``eval`` (FBG shape reconstruction over simulated navigation runs, JSON + PNGs) and
``bench`` (reconstruction time per sample on one core, JSON).
Heavy imports stay inside the command function so ``gwnav --help`` stays fast."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

#: graded layouts: the spacing beyond the dense part
DEFAULT_PROXIMAL_SPACING_MM = 10.0


def _error(msg: str) -> int:
    print(f'gwnav: error: {msg}', file=sys.stderr)
    return 2


def _floats(text: str, name: str, positive: bool) -> list[float]:
    try:
        vals = [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise ValueError(f'{name} must be comma-separated numbers, got {text!r}') from None
    if not vals or not all(math.isfinite(v) and (v > 0 if positive else v >= 0) for v in vals):
        raise ValueError(f'{name} must be {"> 0" if positive else ">= 0"} numbers, got {text!r}')
    return vals


def _jsonable(obj):
    """NaN (an undefined statistic) as null: strict JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _designs(args):
    """The evaluated designs: per sensor its spacings x noise levels x reconstructions (ValueError on bad input)."""
    from .core.evaluation import FibreDesign
    sensors = [s.strip() for s in args.sensor.split(',') if s.strip()]
    methods = [m.strip() for m in args.reconstruction.split(',') if m.strip()]
    from .core.evaluation import DESIGN_SENSORS
    from .core.reconstruct import METHODS
    if not sensors or any(s not in DESIGN_SENSORS for s in sensors):
        raise ValueError(f'--sensor must be comma-separated names from {", ".join(DESIGN_SENSORS)}, '
                         f'got {args.sensor!r}')
    if not methods or any(m not in METHODS for m in methods):
        raise ValueError(f'--reconstruction must be comma-separated names from {", ".join(METHODS)}, '
                         f'got {args.reconstruction!r}')
    noise_pm = _floats(args.noise_pm, '--noise-pm', positive=False)
    noise_ue = _floats(args.noise_ue, '--noise-ue', positive=False)
    spacing = _floats(args.spacing_mm, '--spacing-mm', positive=True)
    gauge = _floats(args.gauge_mm, '--gauge-mm', positive=True)
    proximal = _floats(args.proximal_spacing_mm, '--proximal-spacing-mm', positive=True)
    coupling = _floats(args.twist_coupling, '--twist-coupling', positive=False)
    if any(c > 1 for c in coupling):
        raise ValueError('--twist-coupling values must lie in [0, 1]')
    for flag, v in (('--dense-length-mm', args.dense_length_mm), ('--sensed-length-mm', args.sensed_length_mm)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'{flag} must be a finite number > 0, got {v}')
    if args.dense_length_mm > args.sensed_length_mm:
        raise ValueError('--dense-length-mm must not exceed --sensed-length-mm')
    if not (math.isfinite(args.spin_rad_per_mm) and args.spin_rad_per_mm >= 0):
        raise ValueError(f'--spin-rad-per-mm must be a finite number >= 0, got {args.spin_rad_per_mm}')
    designs = []
    for sensor in sensors:
        if sensor == 'ofdr':
            grid = [dict(distal_spacing_mm=g, noise_ue=n) for g in gauge for n in noise_ue]
        elif sensor == 'graded':
            grid = [dict(distal_spacing_mm=sp, proximal_spacing_mm=pr, noise_pm=n,
                         distal_length_mm=args.dense_length_mm, sensed_length_mm=args.sensed_length_mm,
                         spin_rad_per_mm=args.spin_rad_per_mm,
                         fit_twist=args.spin_rad_per_mm > 0) for sp in spacing for pr in proximal for n in noise_pm]
        else:
            grid = [dict(distal_spacing_mm=sp, noise_pm=n) for sp in spacing for n in noise_pm]
        # the lumen refines 'mechanics' between sparse gratings (dense OFDR gauges leave nothing to refine)
        lumen = {'none': (False,), 'truth': (True,), 'both': (False, True)}[args.lumen]
        for tc in coupling:
            for g in grid:
                for m in methods:
                    for with_lumen in (lumen if m == 'mechanics' and sensor != 'ofdr' else (False,)):
                        designs.append(FibreDesign(sensor=sensor, reconstruction=m, twist_coupling=tc,
                                                   interpolation=args.interpolation, lumen=with_lumen, **g))
    for d in designs:
        d.layout()                      # validates the layout (spacings, lengths) before the long part
        d.reconstruction_config(_any_wire())
    return designs


def _any_wire():
    from guidewire_sim.core.physics.wire import HEART_WIRE
    return HEART_WIRE


#: the design the JSON's top-level numbers describe, first found: sensor, spacing, noise, reconstruction
HEADLINES = (('fbg-array', 5.0, 1.0, 'mechanics'), ('fbg-array', 5.0, 1.0, 'interpolation'),
             ('ofdr', 0.65, 2.0, 'mechanics'), ('graded', 1.0, 1.0, 'interpolation'))


def _headline_index(results) -> int:
    for sensor, sp, nz, m in HEADLINES:
        for k, r in enumerate(results):
            d = r['design']
            if (d['sensor'], d['reconstruction']) == (sensor, m) and abs(d['distal_spacing_mm'] - sp) < 1e-9 \
                    and abs(d['noise'] - nz) < 1e-9:
                return k
    return 0


def _headline_points(results) -> dict:
    """sensor -> (spacing, noise) of its figure's fixed values: the bar's design where evaluated."""
    from .core.evaluation import SENSOR_BARS
    out = {}
    for sensor in dict.fromkeys(r['design']['sensor'] for r in results):
        sel = [r['design'] for r in results if r['design']['sensor'] == sensor]
        bar = SENSOR_BARS.get(sensor, {}).get('design', {})
        sp = bar.get('distal_spacing_mm', sel[0]['distal_spacing_mm'])
        nz = bar.get('noise_ue' if sensor == 'ofdr' else 'noise_pm', sel[0]['noise'])
        spacings = sorted({d['distal_spacing_mm'] for d in sel})
        noises = sorted({d['noise'] for d in sel})
        out[sensor] = (min(spacings, key=lambda v: abs(v - sp)), min(noises, key=lambda v: abs(v - nz)))
    return out


def _shape_figure(samples, results, designs, seed: int, path: Path) -> Path:
    """The sample with the longest inserted length, reconstructed by each sensor's figure design."""
    import numpy as np

    from .core.evaluation import reconstruct_sample
    from .core.plots import plot_shape_overlay
    best = max(samples, key=lambda s: float(np.asarray(s.state.arc_length_mm)[-1]
                                            - np.asarray(s.state.arc_length_mm)[s.state.first_free_node]))
    st = best.state
    points = _headline_points(results)
    estimates = {}
    for k, r in enumerate(results):
        d = r['design']
        sp, nz = points[d['sensor']]
        if abs(d['distal_spacing_mm'] - sp) < 1e-9 and abs(d['noise'] - nz) < 1e-9 and len(estimates) < 4:
            est = reconstruct_sample(best, designs[k], seed)
            estimates[f'{d["sensor"]} {sp:g} mm {nz:g} {d["noise_unit"]}, {d["reconstruction"]}'] = est.positions_mm
    ins = float(np.asarray(st.arc_length_mm)[-1] - np.asarray(st.arc_length_mm)[st.first_free_node])
    return plot_shape_overlay(np.asarray(st.positions_mm)[st.first_free_node - 1:], estimates, path,
                              title=f'{best.scene}, t = {st.time_s:.2f} s, {ins:.0f} mm inserted')


def cmd_eval(args) -> int:
    try:
        designs = _designs(args)
        scenes = tuple(s.strip() for s in args.scenes.split(',') if s.strip())
        from .core.evaluation import RunConfig
        run_cfg = RunConfig(scenes=scenes, moving=not args.static, episodes_per_target=args.episodes,
                            max_steps=args.max_steps, sample_every=args.sample_every, seed=args.seed)
        if args.policy_episodes < 0 or args.policy_sample_every < 1:
            raise ValueError('--policy-episodes must be >= 0 and --policy-sample-every >= 1')
    except ValueError as exc:
        return _error(str(exc))
    from tqdm import tqdm

    from .core.evaluation import (
        bar_check,
        collect_policy_samples,
        collect_samples,
        evaluate_designs,
        evaluate_floor,
        sensor_bar_check,
    )
    from .core.plots import plot_error_vs_spacing_noise, plot_profiles
    t0 = time.perf_counter()
    from guidewire_sim.core.anatomy.tree import AnatomyError
    try:
        with tqdm(desc='simulating oracle runs', unit='step', file=sys.stderr, disable=args.no_progress) as bar:
            samples = collect_samples(run_cfg, progress=bar)
        if args.policy_episodes:
            with tqdm(total=args.policy_episodes, desc='policy runs', unit='ep', file=sys.stderr,
                      disable=args.no_progress) as bar:
                samples += collect_policy_samples(args.policy_episodes, args.policy_sample_every,
                                                  seed=args.policy_seed, progress=bar)
    except (AnatomyError, KeyError) as exc:
        return _error(f'cannot build the scene: {exc}')
    if not samples:
        return _error('the runs produced no converged sample; raise --max-steps or lower --sample-every')
    t_sim = time.perf_counter() - t0
    with tqdm(total=len(samples) * len(designs), desc='reconstructing', unit='shape', file=sys.stderr,
              disable=args.no_progress) as bar:
        results = evaluate_designs(samples, designs, seed=args.seed, progress=bar)
    floor = evaluate_floor(samples, twist_coupling=designs[0].twist_coupling)
    head = _headline_index(results)
    summary_all = results[head]['summary']['all']
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    points = _headline_points(results)
    png_sweep = plot_error_vs_spacing_noise(results, points, out_dir / 'fbg_error_vs_spacing_noise.png')
    chosen = [r for r in results if (r['design']['distal_spacing_mm'], r['design']['noise'])
              == points[r['design']['sensor']]]
    png_profile = plot_profiles(chosen, out_dir / 'fbg_error_vs_arc.png')
    png_shape = _shape_figure(samples, results, designs, args.seed, out_dir / 'fbg_shape.png')
    inserted = [float(s.state.arc_length_mm[-1] - s.state.arc_length_mm[s.state.first_free_node]) for s in samples]
    scene_names = list(dict.fromkeys(s.scene for s in samples))
    bars = [b for b in (sensor_bar_check(r) for r in results) if b is not None]
    res = {
        'tip_error_mm': summary_all['tip_error_mm']['max'],
        'tip_error_mm_mean': summary_all['tip_error_mm']['mean'],
        'tip_error_mm_p95': summary_all['tip_error_mm']['p95'],
        'tangent_error_deg': summary_all['tangent_error_deg']['max'],
        'tangent_error_deg_mean': summary_all['tangent_error_deg']['mean'],
        'tangent_error_deg_p95': summary_all['tangent_error_deg']['p95'],
        'rms_shape_error_mm': summary_all['rms_shape_error_mm']['max'],
        'rms_shape_error_mm_mean': summary_all['rms_shape_error_mm']['mean'],
        'max_shape_error_mm': summary_all['max_shape_error_mm']['max'],
        'tip_error_vs_curve_mm': summary_all['tip_error_vs_curve_mm']['max'],
        'reconstruct_ms': results[head]['reconstruct_ms'],
        'statistic': 'max over samples (the *_mean, *_p95 keys give the rest)',
        'headline_design': results[head]['design'],
        'bars': bars,
        'bar': bar_check(results[head]),
        'floor': floor,
        'table': [{k: r[k] for k in ('design', 'gratings', 'summary', 'summary_resolved', 'resolved_states',
                                     'max_strain', 'dropped_gratings', 'reconstruct_ms')} for r in results],
        'profiles': [{'design': r['design'], **r['profile']} for r in results],
        'samples': len(samples),
        'samples_per_scene': {s: sum(x.scene == s for x in samples) for s in scene_names},
        'inserted_mm': {'mean': sum(inserted) / len(inserted), 'max': max(inserted)},
        'runs': {'scenes': list(scenes), 'moving': run_cfg.moving, 'episodes_per_target': run_cfg.episodes_per_target,
                 'max_steps': run_cfg.max_steps, 'sample_every': run_cfg.sample_every, 'seed': run_cfg.seed,
                 'policy_episodes': args.policy_episodes, 'policy_sample_every': args.policy_sample_every,
                 'policy_seed': args.policy_seed, 'lumen': args.lumen},
        'simulation_s': t_sim,
        'seconds': time.perf_counter() - t0,
        'png': [str(png_sweep), str(png_profile), str(png_shape)],
    }
    json_path = out_dir / 'fbg_eval.json'
    res['json'] = str(json_path)
    clean = _jsonable(res)
    json_path.write_text(json.dumps(clean, indent=1, allow_nan=False))
    if args.json:
        print(json.dumps(clean, allow_nan=False))
        return 0
    print(f'{len(samples)} states ({", ".join(f"{k} {v}" for k, v in res["samples_per_scene"].items())}), '
          f'inserted up to {max(inserted):.0f} mm; floor (ideal sensor vs nodes): tip max '
          f'{floor["all"]["tip_error_mm"]["max"]:.3f} mm')
    print(f'{"sensor":>12} {"spacing":>7} {"noise":>9} {"reconstruction":>14} | {"tip mm mean/p95/max":>21} | '
          f'{"tangent deg mean/p95/max":>24} | {"shape max":>9} | {"ms":>5}')
    for r in results:
        d, a = r['design'], r['summary']['all']
        tip, tan = a['tip_error_mm'], a['tangent_error_deg']
        print(f'{d["sensor"]:>12} {d["distal_spacing_mm"]:7g} {d["noise"]:6g} {d["noise_unit"]:>2} '
              f'{d["reconstruction"]:>14} | {tip["mean"]:6.3f} {tip["p95"]:6.3f} {tip["max"]:6.3f} | '
              f'{tan["mean"]:7.2f} {tan["p95"]:7.2f} {tan["max"]:7.2f} | {a["max_shape_error_mm"]["max"]:9.3f} | '
              f'{r["reconstruct_ms"]["p50"]:5.2f}')
    for b in bars:
        items = '; '.join(f'{k}: {v["value"]:.3g} {"ok" if v["pass"] else "FAIL"}' for k, v in b['checks'].items())
        print(f'bar {b["sensor"]} ({b["reconstruction"]}): {"PASS" if b["pass"] else "FAIL"} ({items})')
    print(f'wrote {json_path}, {png_sweep}, {png_profile}, {png_shape}')
    return 0


def cmd_bench(args) -> int:
    try:
        from .core.bench import BENCH_DESIGNS, BenchConfig, pin_to_cpu
        from .core.evaluation import RunConfig
        cfg = BenchConfig(repeats=args.repeats, cpu=None if args.cpu < 0 else args.cpu)
        scenes = tuple(s.strip() for s in args.scenes.split(',') if s.strip())
        run_cfg = RunConfig(scenes=scenes, sample_every=args.sample_every, seed=args.seed, max_steps=args.max_steps)
        cpu = pin_to_cpu(cfg.cpu)
    except ValueError as exc:
        return _error(str(exc))
    from tqdm import tqdm

    from .core.bench import time_design
    from .core.evaluation import collect_samples
    t0 = time.perf_counter()
    with tqdm(desc='simulating oracle runs', unit='step', file=sys.stderr, disable=args.no_progress) as bar:
        samples = collect_samples(run_cfg, progress=bar)
    if not samples:
        return _error('the runs produced no converged sample; lower --sample-every')
    results = []
    with tqdm(total=len(samples) * len(BENCH_DESIGNS), desc='timing', unit='state', file=sys.stderr,
              disable=args.no_progress) as bar:
        for design in BENCH_DESIGNS:
            results.append(time_design(samples, design, cfg, seed=args.seed, progress=bar))
    res = {'cpu': cpu, 'states': len(samples), 'scenes': list(scenes), 'seed': args.seed, 'repeats': cfg.repeats,
           'results': results, 'seconds': time.perf_counter() - t0}
    if args.json:
        print(json.dumps(_jsonable(res), allow_nan=False))
        return 0
    print(f'{len(samples)} states ({", ".join(scenes)}, seed {args.seed}), {cfg.repeats} calls each, '
          f'CPU {cpu if cpu is not None else "any"}: median of the per-state medians (p95, max), ms')
    for r in results:
        d, ms = r['design'], r['reconstruct_ms']
        lumen = (f'  lumen refined {r["lumen"]["refined_states"]}, {r["lumen"]["mean_iterations"]:.2f} iterations'
                 if 'lumen' in r else '')
        print(f'{d["sensor"]:>10} {d["distal_spacing_mm"]:5g} mm {d["reconstruction"]:>15}: {ms["p50"]:5.2f} '
              f'({ms["p95"]:.2f}, {ms["max"]:.2f}) {"ok" if r["bar"]["pass"] else "over 2 ms"}{lumen}')
    return 0


def register_fbg(subparsers) -> None:
    p = subparsers.add_parser('fbg', help='FBG shape sensing: reconstruction accuracy',
                              description='Fibre Bragg grating shape sensing of the guidewire.')
    sub = p.add_subparsers(dest='fbg_command', metavar='COMMAND')
    e = sub.add_parser('eval', help='reconstruction error over simulated heart and liver runs',
                       description='Simulate oracle navigation runs (and runs of the shipped policy), measure '
                                   'every kept wire state with each simulated sensor and reconstruct it: tip, '
                                   'tangent and shape errors (along the whole inserted length) per sensor, '
                                   'spacing, noise and reconstruction, the bars, timing; JSON + PNGs.')
    e.add_argument('--sensor', default='fbg-array,ofdr',
                   help='comma-separated sensors: fbg-array (multi-core FBG array), ofdr (distributed Rayleigh '
                        'sensing), legacy-dense (1 mm gratings, the first design), graded (the layout of '
                        '--spacing-mm, --proximal-spacing-mm, --dense-length-mm, --sensed-length-mm) '
                        '(default fbg-array,ofdr)')
    e.add_argument('--reconstruction', default='interpolation,mechanics',
                   help='comma-separated reconstructions: interpolation (curvature interpolated), mechanics '
                        '(rest tip, stiffness profile, moment linear between gratings) (default both)')
    e.add_argument('--spacing-mm', default='2,3,5,10',
                   help='grating spacings of fbg-array / legacy-dense / graded, mm (default 2,3,5,10)')
    e.add_argument('--noise-pm', default='0,1,5,10',
                   help='interrogator noise of the FBG sensors, pm (default 0,1,5,10)')
    e.add_argument('--gauge-mm', default='0.65,1.3,2.6', help='OFDR gauge pitches, mm (default 0.65,1.3,2.6)')
    e.add_argument('--noise-ue', default='0,1,2,5', help='OFDR strain noise per gauge, microstrain (default 0,1,2,5)')
    e.add_argument('--proximal-spacing-mm', default=str(DEFAULT_PROXIMAL_SPACING_MM),
                   help='graded: grating spacings beyond the dense part, mm (default 10)')
    e.add_argument('--dense-length-mm', type=float, default=150.0,
                   help='graded: length of the dense part from the tip, mm (default 150)')
    e.add_argument('--sensed-length-mm', type=float, default=250.0,
                   help='graded: last grating this far from the tip, mm (default 250)')
    e.add_argument('--twist-coupling', default='0',
                   help='fraction of the wire twist the fibre follows: 0 free in its lumen, 1 bonded (default 0)')
    e.add_argument('--spin-rad-per-mm', type=float, default=0.0,
                   help='graded: helically spun outer cores (> 0: the twist is measured and integrated; default 0)')
    e.add_argument('--interpolation', default='linear', choices=('linear', 'cubic', 'nearest'),
                   help='curvature (interpolation) or moment (mechanics) between gratings (default linear)')
    e.add_argument('--scenes', default='heart,liver', help='comma-separated scenes (default heart,liver)')
    e.add_argument('--static', action='store_true', help='no vessel motion (default: beating heart, breathing liver)')
    e.add_argument('--episodes', type=int, default=1, help='oracle runs per target (default 1)')
    e.add_argument('--max-steps', type=int, default=800, help='control steps per run at most (default 800)')
    e.add_argument('--sample-every', type=int, default=20, help='keep a state every N steps (default 20)')
    e.add_argument('--seed', type=int, default=0, help='seed of the oracle runs and the sensor noise (default 0)')
    e.add_argument('--policy-episodes', type=int, default=6,
                   help='also keep wire states of this many runs of the shipped policy (heart, dynamic-update, '
                        'driver retry-search-short-transit, seed 1000; 0: none; default 6)')
    e.add_argument('--policy-seed', type=int, default=1000,
                   help="seed of the policy runs (default 1000; Table I's is 0)")
    e.add_argument('--lumen', default='both', choices=('none', 'truth', 'both'),
                   help="'mechanics' also (both) or only (truth) kept inside the simulator's vessels at each "
                        "state (the true lumen), for the FBG sensors (default both)")
    e.add_argument('--policy-sample-every', type=int, default=40,
                   help='keep a policy-run state every N control steps (default 40)')
    e.add_argument('--out', default='out/fbg', help='output folder for fbg_eval.json and the PNGs')
    e.add_argument('--no-progress', action='store_true', help='no progress bars')
    e.add_argument('--json', action='store_true', help='print one JSON object')
    e.set_defaults(func=cmd_eval)
    b = sub.add_parser('bench', help='reconstruction time per sample on one core',
                       description="Time the reconstruction fbg_shape_node runs per sample (the FBG array at 5 mm "
                                   "with each reconstruction, the lumen included, and OFDR) on the wire states of "
                                   "oracle runs: every state REPEATS times on one CPU, the per-state median, "
                                   "summarised over the states; the bar is 2 ms on that median.")
    b.add_argument('--scenes', default='heart,liver', help='comma-separated scenes (default heart,liver)')
    b.add_argument('--sample-every', type=int, default=20, help='keep a state every N steps (default 20)')
    b.add_argument('--max-steps', type=int, default=800, help='control steps per run at most (default 800)')
    b.add_argument('--seed', type=int, default=1,
                   help="seed of the oracle runs and the sensor noise (default 1; the evaluation's is 0)")
    b.add_argument('--repeats', type=int, default=5, help='calls per state (default 5)')
    b.add_argument('--cpu', type=int, default=0, help='the CPU to run on (default 0; -1: do not pin)')
    b.add_argument('--no-progress', action='store_true', help='no progress bars')
    b.add_argument('--json', action='store_true', help='print one JSON object')
    b.set_defaults(func=cmd_bench)
