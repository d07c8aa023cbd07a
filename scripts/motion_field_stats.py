"""Displacement of the liver's centerline points under random-field configurations (no rendering; prints JSON).

    .venv/bin/python scripts/motion_field_stats.py 60 35,25,80,3,10 35,25,150,3,10

Each spec is ``AMPLITUDE_MM,SIGMA_LO_MM,SIGMA_HI_MM,POINTS_LO,POINTS_HI``; the fields are those of
``gwnav motion dataset`` (focus box, static bones), seed 0.
"""
import dataclasses
import json
import sys

import numpy as np
import torch

from fluoro_motion.core.dataset import DatasetConfig, field_generator, field_grid, roi_grid
from guidewire_sim.core.imaging.drr import ct_attenuation
from guidewire_sim.core.scenes import build_tree


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    torch.set_num_threads(2)
    c = DatasetConfig()
    roi = roi_grid(c.carm.isocenter_mm)
    fg = field_grid(ct_attenuation(c.drr).corners_mm(), roi)
    pts = torch.tensor(build_tree('liver').all_points(), dtype=torch.float32)
    n = int(argv[0])
    for spec in argv[1:]:
        a, slo, shi, clo, chi = spec.split(',')
        field = dataclasses.replace(c.field, max_amplitude_mm=float(a), sigma_mm=(float(slo), float(shi)),
                                    control_points=(int(clo), int(chi)))
        gen = field_generator(dataclasses.replace(c, field=field), fg, roi)
        rng = np.random.default_rng(0)
        per_axis, mags, redraws, halvings = [], [], 0, 0
        for _ in range(n):
            f = gen.sample(rng)
            u = f.dvf.sample(pts).numpy()
            per_axis.append(np.abs(u).mean(0))
            mags.append(np.linalg.norm(u, axis=1).mean())
            redraws += f.redraws
            halvings += f.halvings
        per_axis, mags = np.array(per_axis), np.array(mags)
        print(json.dumps({'spec': spec, 'fields': n, 'mean_abs_LR_AP_IS_mm': per_axis.mean(0).round(2).tolist(),
                          'mean_mm': round(float(mags.mean()), 2), 'median_mm': round(float(np.median(mags)), 2),
                          'p90_mm': round(float(np.percentile(mags, 90)), 2), 'redraws': redraws,
                          'halvings': halvings}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
