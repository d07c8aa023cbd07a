"""PNG render of a navigation run: vessels, the wire and the tip path, seen from the C-arm (AP) view and
from the side. Matplotlib with the Agg backend (no screen)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def render_run_png(sim, tip_path_mm: np.ndarray, path: str | Path, title: str = '') -> Path:
    """Draw the current tree, the final wire shape and the tip path; AP (x-z) and lateral (y-z) views."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    tree = sim.vessels_now()
    st = sim.state
    wire = st.positions_mm[st.first_free_node:]
    fig, axes = plt.subplots(1, 2, figsize=(11, 6))
    for ax, (i, j, name) in zip(axes, ((0, 2, 'AP view (x right of patient, z superior)'),
                                       (1, 2, 'lateral view (y anterior, z superior)'))):
        for b in tree.branches:
            ax.plot(b.points[:, i], b.points[:, j], '-', color='#c9a0a0', lw=max(1.0, 2.5 * float(b.radius.mean())),
                    solid_capstyle='round', zorder=1)
            ax.plot(b.points[:, i], b.points[:, j], '-', color='#8b4a4a', lw=0.6, zorder=2)
        if len(tip_path_mm):
            ax.plot(tip_path_mm[:, i], tip_path_mm[:, j], ':', color='tab:blue', lw=1.0, label='tip path', zorder=3)
        ax.plot(wire[:, i], wire[:, j], '-', color='black', lw=1.6, label='guidewire', zorder=4)
        ins = tree.insertion.point
        ax.plot(ins[i], ins[j], 'o', color='tab:orange', ms=8, label='insertion', zorder=5)
        for t in tree.targets:
            ax.plot(t.point[i], t.point[j], '*', color='tab:green', ms=12, zorder=5)
            ax.annotate(t.name, (t.point[i], t.point[j]), textcoords='offset points', xytext=(5, 5), fontsize=8)
        ax.set_aspect('equal')
        ax.set_title(name, fontsize=9)
        ax.set_xlabel('mm')
    axes[0].legend(loc='best', fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
