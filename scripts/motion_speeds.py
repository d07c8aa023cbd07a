"""Speed of the vessel centerline points: the test anatomies' motion against the training Ys' shape variation at
several periods; prints one JSON line.

    .venv/bin/python scripts/motion_speeds.py --periods 1 2 4 --subsets 10

Speeds are finite differences of every centerline point over ``--duration-s`` of motion at ``--step-s`` steps;
``rms_mm_s`` is over all points and times, ``max_mm_s`` the largest. The training rows average the rms over
``--subsets`` random subsets (seeded; ``median_rms_mm_s`` is their median, as subsets differ widely) and take the
largest maximum.
"""
import argparse
import json
import sys

import numpy as np

from guidewire_sim.core.procedural import ShapeVariation, ShapeVariationConfig
from nav_policy.core.evaluation import EvalSpec, build_scenarios
from nav_policy.core.scenarios import ProceduralScenarios


def point_speeds_mm_s(motion, duration_s: float, step_s: float) -> np.ndarray:
    """(T-1, P) speeds of the P centerline points of ``motion`` between consecutive samples."""
    times = np.arange(0.0, duration_s + 0.5 * step_s, step_s)
    points = np.stack([np.asarray(motion.points_at(float(t)), float) for t in times])
    return np.linalg.norm(np.diff(points, axis=0), axis=-1) / step_s


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--periods', type=float, nargs='+', default=[1.0, 2.0, 4.0],
                   help='periods of the training shape variation, s (default %(default)s)')
    p.add_argument('--subsets', type=int, default=10, help='random training subsets per period (default %(default)s)')
    p.add_argument('--duration-s', type=float, default=4.0, help='motion time sampled (default %(default)s)')
    p.add_argument('--step-s', type=float, default=0.005, help='sampling step (default %(default)s)')
    p.add_argument('--seed', type=int, default=0, help='seed of the subsets (default %(default)s)')
    a = p.parse_args(argv)
    if a.subsets < 1 or not 0 < a.step_s < a.duration_s or min(a.periods) <= 0:
        p.error('need --subsets >= 1, 0 < --step-s < --duration-s and periods > 0')
    out = {}
    for anatomy in ('heart', 'liver'):
        sim = build_scenarios(EvalSpec(anatomy, 'dynamic-update')).sim
        v = point_speeds_mm_s(sim.motion, a.duration_s, a.step_s)
        out[anatomy] = {'rms_mm_s': float(np.sqrt((v ** 2).mean())), 'max_mm_s': float(v.max())}
    scenarios, rng = ProceduralScenarios(), np.random.default_rng(a.seed)
    for period in a.periods:
        rms, top = [], 0.0
        for _ in range(a.subsets):
            var = ShapeVariation(scenarios.shapes.sample_subset(rng),
                                 ShapeVariationConfig(period_s=period, seed=int(rng.integers(2 ** 31))))
            v = point_speeds_mm_s(var, a.duration_s, a.step_s)
            rms.append(float(np.sqrt((v ** 2).mean())))
            top = max(top, float(v.max()))
        out[f'training_period_{period:g}s'] = {'rms_mm_s': float(np.mean(rms)),
                                               'median_rms_mm_s': float(np.median(rms)), 'max_mm_s': top}
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
