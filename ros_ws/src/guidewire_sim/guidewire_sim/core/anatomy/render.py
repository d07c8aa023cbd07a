"""PNG overview of a vessel tree: C-arm-like AP (coronal), lateral (sagittal) and axial views.

Centerlines are drawn with a line width proportional to the radius, the insertion point in orange,
the targets in green with their name and bifurcation count, the path from the insertion to each
target in its own colour, and (optionally) the outline of a CT organ mask projected on each view.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from guidewire_sim.core.anatomy.tree import VesselTree

log = logging.getLogger(__name__)

#: (title, horizontal axis, vertical axis, flip horizontal) per view in the patient frame (RAS+, mm).
#: AP view as seen from the front: the patient's right (+x) appears on the image left.
VIEWS = (('AP (coronal)', 0, 2, True), ('lateral (sagittal)', 1, 2, False), ('axial', 0, 1, True))
_AXIS = ('x', 'y', 'z')
_PATH_COLOURS = ('tab:red', 'tab:purple', 'tab:blue', 'tab:brown', 'tab:pink', 'tab:olive', 'tab:cyan')


def _organ_outline(organ: str):
    """(patient points of a projection grid per view) of the organ label: list of (X, Y, mask2d)."""
    from guidewire_sim.core.imaging.ct import load_ct
    ct = load_ct()
    mask = ct.mask(organ)
    out = []
    shape = np.array(mask.shape)
    for _, h, v, _ in VIEWS:
        drop = ({0, 1, 2} - {h, v}).pop()
        proj = mask.any(axis=drop)
        # voxel axis a maps to patient axis a (the affine is diagonal for this CT)
        ih = np.arange(shape[h])
        iv = np.arange(shape[v])
        hh = ct.affine[h, h] * ih + ct.affine[h, 3]
        vv = ct.affine[v, v] * iv + ct.affine[v, 3]
        out.append((hh, vv, proj.T.astype(float)))   # contour wants [vertical, horizontal]
    return out


def render_tree_png(tree: VesselTree, path: str | Path, organ: str | None = None, title: str | None = None) -> Path:
    """Write a PNG with orthogonal views of ``tree`` (organ outline if ``organ`` names a CT label)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    outlines = _organ_outline(organ) if organ else None
    lo, hi = tree.bounds()
    pad = 25.0 if organ else 10.0
    fig, axes = plt.subplots(1, len(VIEWS), figsize=(6 * len(VIEWS), 6.4))
    r_max = max(float(b.radius.max()) for b in tree.branches)
    for vi, (ax, (vname, h, v, flip)) in enumerate(zip(axes, VIEWS)):
        if outlines is not None:
            hh, vv, grid = outlines[vi]
            ax.contour(hh, vv, grid, levels=[0.5], colors='0.55', linewidths=1.0)
        for b in tree.branches:
            width = 1.0 + 5.0 * float(np.mean(b.radius)) / r_max
            ax.plot(b.points[:, h], b.points[:, v], color='0.25', lw=width, solid_capstyle='round', zorder=2)
        for i, t in enumerate(tree.targets):
            col = _PATH_COLOURS[i % len(_PATH_COLOURS)]
            for bid in tree.target_path(t.name):
                b = tree.branch(bid)
                pts = b.points
                if bid == t.branch:   # only up to the target
                    c = tree.closest(t.point, branches=[bid])
                    pts = np.vstack([pts[:c.index + 1], c.point[None]])
                ax.plot(pts[:, h], pts[:, v], color=col, lw=1.2, ls=':', zorder=3)
            ax.scatter([t.point[h]], [t.point[v]], s=60, color='tab:green', edgecolor='k', zorder=5)
            ax.annotate(f'{t.name} ({tree.bifurcations_to(t.name)})', (t.point[h], t.point[v]),
                        xytext=(5, 5), textcoords='offset points', color='darkgreen', fontsize=9, zorder=6)
        ip, idir = tree.insertion.point, tree.insertion.direction
        ax.scatter([ip[h]], [ip[v]], s=80, color='orange', edgecolor='k', zorder=6)
        ax.annotate('', xy=(ip[h] + 10 * idir[h], ip[v] + 10 * idir[v]), xytext=(ip[h], ip[v]),
                    arrowprops={'arrowstyle': '->', 'color': 'orange', 'lw': 2}, zorder=6)
        ax.set_xlim(lo[h] - pad, hi[h] + pad)
        ax.set_ylim(lo[v] - pad, hi[v] + pad)
        if flip:
            ax.invert_xaxis()
        ax.set_aspect('equal')
        ax.set_title(vname)
        ax.set_xlabel(f'{_AXIS[h]} (mm)')
        ax.set_ylabel(f'{_AXIS[v]} (mm)')
        ax.grid(alpha=0.2)
    base = tree.random_baseline() if tree.targets else float('nan')
    fig.suptitle(title or f'{tree.name}: {len(tree.branches)} branches, {len(tree.targets)} targets, '
                 f'random baseline {base:.3f}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    log.info('rendered %s', path)
    return path
