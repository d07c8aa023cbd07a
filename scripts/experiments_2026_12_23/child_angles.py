"""Angle between each parent's last 3 mm and its child's first 3 mm, for the CT trees of growth seeds 0-4."""
import numpy as np
from guidewire_sim.core.scenes import build_tree

for name in ('heart', 'liver'):
    for seed in range(5):
        t = build_tree(name, seed)
        by_id = {b.id: b for b in t.branches}
        angs = []
        for b in t.branches:
            if b.parent is None:
                continue
            pp, cp = by_id[b.parent].points, b.points
            dp = (pp[-1] - pp[-4]) / np.linalg.norm(pp[-1] - pp[-4])
            dc = (cp[3] - cp[0]) / np.linalg.norm(cp[3] - cp[0])
            angs.append(np.degrees(np.arccos(np.clip(dp @ dc, -1, 1))))
        angs = np.array(angs)
        print(f'{name}:{seed} children {len(angs)} min/median/max {angs.min():.0f}/{np.median(angs):.0f}/'
              f'{angs.max():.0f} deg, >= 45 deg: {int((angs >= 45).sum())}')
