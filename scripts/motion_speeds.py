"""Speed of the vessel centerline points: the test anatomies' motion against the training Ys' shape variation at
several periods; prints one JSON line.

    .venv/bin/python scripts/motion_speeds.py --periods 1 2 4 6 --subsets 50

Speeds are finite differences of every centerline point; ``rms_mm_s`` is over all points and times, ``max_mm_s``
the largest. The anatomies are sampled over ``--duration-s`` at ``--step-s`` (4 s: four heart beats, one breath).
Each training Y is sampled over one period in ``--samples-per-period`` steps. The same ``--subsets`` random
subsets and variation seeds are used at every period, and a variation's path is a function of t / period, so the
rows differ only by the period: speeds scale as 1 / period. The training rows give the mean and the median of
the subsets' rms (subsets differ widely) and the largest speed of all.
"""
import argparse
import json
import sys

import numpy as np

from guidewire_sim.core.anatomy.procedural import ShapeVariation, ShapeVariationConfig
from guidewire_sim.core.scenes import SCENE_MOTION, build_tree, make_motion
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
    p.add_argument('--duration-s', type=float, default=4.0, help='anatomy motion time sampled (default %(default)s)')
    p.add_argument('--step-s', type=float, default=0.005, help='anatomy sampling step (default %(default)s)')
    p.add_argument('--samples-per-period', type=int, default=400,
                   help='steps over one period of a training Y (default %(default)s)')
    p.add_argument('--seed', type=int, default=0, help='seed of the subsets (default %(default)s)')
    a = p.parse_args(argv)
    if a.subsets < 1 or not 0 < a.step_s < a.duration_s or min(a.periods) <= 0 or a.samples_per_period < 2:
        p.error('need --subsets >= 1, 0 < --step-s < --duration-s, periods > 0 and --samples-per-period >= 2')
    out = {}
    for anatomy in ('heart', 'liver'):
        motion = make_motion(build_tree(anatomy, 0), SCENE_MOTION[anatomy])     # Table I's trees and motions
        v = point_speeds_mm_s(motion, a.duration_s, a.step_s)
        out[anatomy] = {'rms_mm_s': float(np.sqrt((v ** 2).mean())), 'max_mm_s': float(v.max())}
    scenarios, rng = ProceduralScenarios(), np.random.default_rng(a.seed)
    drawn = [(scenarios.shapes.sample_subset(rng), int(rng.integers(2 ** 31))) for _ in range(a.subsets)]
    for period in a.periods:
        rms, top = [], 0.0
        for subset, seed in drawn:
            var = ShapeVariation(subset, ShapeVariationConfig(period_s=period, seed=seed))
            v = point_speeds_mm_s(var, period, period / a.samples_per_period)
            rms.append(float(np.sqrt((v ** 2).mean())))
            top = max(top, float(v.max()))
        out[f'training_period_{period:g}s'] = {'rms_mm_s': float(np.mean(rms)),
                                               'median_rms_mm_s': float(np.median(rms)), 'max_mm_s': top}
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
