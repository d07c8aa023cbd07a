"""``gwnav fbg`` commands: ``eval`` (FBG shape reconstruction over simulated navigation runs, JSON + PNGs).
Heavy imports stay inside the command function so ``gwnav --help`` stays fast."""
from __future__ import annotations

import itertools
import json
import math
import sys
import time
from pathlib import Path

#: the fibre design this package documents (README): 1 mm gratings over the distal 150 mm, 10 mm beyond
DEFAULT_SPACING_MM = 1.0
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


def _pick(values: list[float], preferred: float) -> float:
    return min(values, key=lambda v: abs(v - preferred))


def _headline_index(designs, noise: list[float], spacing: list[float], proximal: list[float]) -> int:
    from .core.evaluation import BAR_NOISE_PM
    want = (_pick(noise, BAR_NOISE_PM), _pick(spacing, DEFAULT_SPACING_MM),
            _pick(proximal, DEFAULT_PROXIMAL_SPACING_MM))
    for k, d in enumerate(designs):
        if (d.noise_pm, d.distal_spacing_mm, d.proximal_spacing_mm) == want:
            return k
    return 0


def _shape_figure(samples, designs, headline: int, noise: list[float], seed: int, path: Path) -> Path:
    """The sample with the longest inserted length, reconstructed at the headline design and its noise extremes."""
    import dataclasses

    import numpy as np

    from .core.evaluation import reconstruct_sample
    from .core.plots import plot_shape_overlay
    best = max(samples, key=lambda s: float(np.asarray(s.state.arc_length_mm)[-1]
                                            - np.asarray(s.state.arc_length_mm)[s.state.first_free_node]))
    st = best.state
    base = designs[headline]
    estimates = {}
    for nz in sorted({base.noise_pm, max(noise)}):
        est = reconstruct_sample(best, dataclasses.replace(base, noise_pm=nz), seed)
        estimates[f'FBG, {nz:g} pm'] = est.positions_mm
    ins = float(np.asarray(st.arc_length_mm)[-1] - np.asarray(st.arc_length_mm)[st.first_free_node])
    return plot_shape_overlay(np.asarray(st.positions_mm)[st.first_free_node - 1:], estimates, path,
                              title=f'{best.scene}, t = {st.time_s:.2f} s, {ins:.0f} mm inserted: '
                                    f'{base.distal_spacing_mm:g} mm gratings')


def cmd_eval(args) -> int:
    try:
        noise = _floats(args.noise_pm, '--noise-pm', positive=False)
        spacing = _floats(args.spacing_mm, '--spacing-mm', positive=True)
        proximal = _floats(args.proximal_spacing_mm, '--proximal-spacing-mm', positive=True)
        coupling = _floats(args.twist_coupling, '--twist-coupling', positive=False)
        if any(c > 1 for c in coupling):
            raise ValueError('--twist-coupling values must lie in [0, 1]')
        scenes = tuple(s.strip() for s in args.scenes.split(',') if s.strip())
        from .core.evaluation import FibreDesign, RunConfig
        run_cfg = RunConfig(scenes=scenes, moving=not args.static, episodes_per_target=args.episodes,
                            max_steps=args.max_steps, sample_every=args.sample_every, seed=args.seed)
        designs = [FibreDesign(noise_pm=nz, distal_spacing_mm=sp, proximal_spacing_mm=pr,
                               distal_length_mm=args.dense_length_mm, sensed_length_mm=args.sensed_length_mm,
                               twist_coupling=tc, spin_rad_per_mm=args.spin_rad_per_mm,
                               fit_twist=args.spin_rad_per_mm > 0, interpolation=args.interpolation)
                   for tc, sp, pr, nz in itertools.product(coupling, spacing, proximal, noise)]
        for d in designs:
            d.layout()                      # validates the layout (spacings, lengths) before the long part
            d.reconstruction_config()
    except ValueError as exc:
        return _error(str(exc))
    from tqdm import tqdm

    from .core.evaluation import bar_check, collect_samples, evaluate_designs, evaluate_floor
    from .core.plots import plot_error_profiles
    t0 = time.perf_counter()
    from guidewire_sim.core.anatomy.tree import AnatomyError
    try:
        with tqdm(desc='simulating runs', unit='step', file=sys.stderr, disable=args.no_progress) as bar:
            samples = collect_samples(run_cfg, progress=bar)
    except (AnatomyError, KeyError) as exc:
        return _error(f'cannot build the scene: {exc}')
    if not samples:
        return _error('the runs produced no converged sample; raise --max-steps or lower --sample-every')
    t_sim = time.perf_counter() - t0
    with tqdm(total=len(samples) * len(designs), desc='reconstructing', unit='shape', file=sys.stderr,
              disable=args.no_progress) as bar:
        results = evaluate_designs(samples, designs, seed=args.seed, progress=bar)
    floor = evaluate_floor(samples, twist_coupling=coupling[0])
    head = _headline_index(designs, noise, spacing, proximal)
    summary_all = results[head]['summary']['all']
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    png_profile = plot_error_profiles(results, results[head]['design'], out_dir / 'fbg_error_vs_arc.png')
    png_shape = _shape_figure(samples, designs, head, noise, args.seed, out_dir / 'fbg_shape.png')
    inserted = [float(s.state.arc_length_mm[-1] - s.state.arc_length_mm[s.state.first_free_node]) for s in samples]
    res = {
        'tip_error_mm': summary_all['tip_error_mm']['max'],
        'tip_error_mm_mean': summary_all['tip_error_mm']['mean'],
        'tip_error_mm_p95': summary_all['tip_error_mm']['p95'],
        'tangent_error_deg': summary_all['tangent_error_deg']['max'],
        'tangent_error_deg_mean': summary_all['tangent_error_deg']['mean'],
        'tangent_error_deg_p95': summary_all['tangent_error_deg']['p95'],
        'rms_shape_error_mm': summary_all['rms_shape_error_mm']['max'],
        'rms_shape_error_mm_mean': summary_all['rms_shape_error_mm']['mean'],
        'tip_error_vs_curve_mm': summary_all['tip_error_vs_curve_mm']['max'],
        'statistic': 'max over samples (the *_mean, *_p95 keys give the rest)',
        'headline_design': results[head]['design'],
        'bar': bar_check(results[head]),
        'floor': floor,
        'table': [{k: r[k] for k in ('design', 'gratings', 'summary', 'summary_resolved', 'resolved_states',
                                     'max_strain', 'dropped_gratings')} for r in results],
        'profiles': [{'design': r['design'], **r['profile']} for r in results],
        'samples': len(samples),
        'samples_per_scene': {s: sum(x.scene == s for x in samples) for s in scenes},
        'inserted_mm': {'mean': sum(inserted) / len(inserted), 'max': max(inserted)},
        'runs': {'scenes': list(scenes), 'moving': run_cfg.moving, 'episodes_per_target': run_cfg.episodes_per_target,
                 'max_steps': run_cfg.max_steps, 'sample_every': run_cfg.sample_every, 'seed': run_cfg.seed},
        'simulation_s': t_sim,
        'seconds': time.perf_counter() - t0,
        'png': [str(png_profile), str(png_shape)],
    }
    json_path = out_dir / 'fbg_eval.json'
    res['json'] = str(json_path)
    clean = _jsonable(res)
    json_path.write_text(json.dumps(clean, indent=1, allow_nan=False))
    if args.json:
        print(json.dumps(clean, allow_nan=False))
        return 0
    print(f'{len(samples)} states from {", ".join(scenes)} runs ({"moving" if run_cfg.moving else "static"}), '
          f'inserted up to {max(inserted):.0f} mm; floor (ideal sensor vs nodes): tip max '
          f'{floor["all"]["tip_error_mm"]["max"]:.3f} mm; sharpest single-node turn '
          f'{floor["all"]["max_node_turn_deg"]["max"]:.0f} deg')
    print(f'{"noise pm":>8} {"spacing":>8} {"prox.":>6} {"twist":>5} | {"tip mm mean/p95/max":>21} | '
          f'{"tangent deg mean/p95/max":>25} | {"rms mm":>6} | {"vs curve tip max":>16}')
    for r in results:
        d, a = r['design'], r['summary']['all']
        tip, tan = a['tip_error_mm'], a['tangent_error_deg']
        print(f'{d["noise_pm"]:8g} {d["distal_spacing_mm"]:8g} {d["proximal_spacing_mm"]:6g} '
              f'{d["twist_coupling"]:5g} | {tip["mean"]:6.3f} {tip["p95"]:6.3f} {tip["max"]:6.3f} | '
              f'{tan["mean"]:7.3f} {tan["p95"]:7.3f} {tan["max"]:7.3f} | {a["rms_shape_error_mm"]["mean"]:6.3f} | '
              f'{a["tip_error_vs_curve_mm"]["max"]:16.3f}')
    b = res['bar']
    verdict = {True: 'PASS', False: 'FAIL'}
    print(f'bar at {b["noise_pm"]:g} pm ({b["statistic"]}: tip <= {b["limits"]["tip_error_mm"]} mm, tangent <= '
          f'{b["limits"]["tangent_error_deg"]} deg): {verdict[b["pass"]]} vs the simulator nodes; '
          f'{verdict[b["pass_vs_curve"]]} vs the fibre curve; {verdict[b["pass_resolved"]]} over the '
          f'{b["resolved_states"]} states without a node turning over {b["resolved_node_turn_deg"]:g} deg')
    print(f'wrote {json_path}, {png_profile}, {png_shape}')
    return 0


def register_fbg(subparsers) -> None:
    p = subparsers.add_parser('fbg', help='FBG shape sensing: reconstruction accuracy',
                              description='Fibre Bragg grating shape sensing of the guidewire.')
    sub = p.add_subparsers(dest='fbg_command', metavar='COMMAND')
    e = sub.add_parser('eval', help='reconstruction error over simulated heart and liver runs',
                       description='Simulate oracle navigation runs, measure every kept wire state with the '
                                   'simulated multi-core FBG fibre and reconstruct it: tip, tangent and shape '
                                   'errors per noise level and grating spacing; JSON + PNGs.')
    e.add_argument('--noise-pm', default='0,1,5,10', help='interrogator noise levels, pm (default 0,1,5,10)')
    e.add_argument('--spacing-mm', default='1,2,3,5',
                   help='grating spacings over the dense distal part, mm (default 1,2,3,5)')
    e.add_argument('--proximal-spacing-mm', default=str(DEFAULT_PROXIMAL_SPACING_MM),
                   help='grating spacings beyond the dense part, mm (default 10)')
    e.add_argument('--dense-length-mm', type=float, default=150.0,
                   help='length of the dense part from the tip, mm (default 150)')
    e.add_argument('--sensed-length-mm', type=float, default=250.0,
                   help='last grating this far from the tip, mm (default 250)')
    e.add_argument('--twist-coupling', default='0',
                   help='fraction of the wire twist the fibre follows: 0 free in its lumen, 1 bonded (default 0)')
    e.add_argument('--spin-rad-per-mm', type=float, default=0.0,
                   help='helically spun outer cores (> 0: the twist is measured and integrated; default 0)')
    e.add_argument('--interpolation', default='linear', choices=('linear', 'cubic', 'nearest'),
                   help='curvature between gratings (default linear)')
    e.add_argument('--scenes', default='heart,liver', help='comma-separated scenes (default heart,liver)')
    e.add_argument('--static', action='store_true', help='no vessel motion (default: beating heart, breathing liver)')
    e.add_argument('--episodes', type=int, default=1, help='oracle runs per target (default 1)')
    e.add_argument('--max-steps', type=int, default=800, help='control steps per run at most (default 800)')
    e.add_argument('--sample-every', type=int, default=20, help='keep a state every N steps (default 20)')
    e.add_argument('--seed', type=int, default=0, help='seed of the oracle runs and the sensor noise (default 0)')
    e.add_argument('--out', default='out/fbg', help='output folder for fbg_eval.json and the PNGs')
    e.add_argument('--no-progress', action='store_true', help='no progress bars')
    e.add_argument('--json', action='store_true', help='print one JSON object')
    e.set_defaults(func=cmd_eval)
