"""PNG figures of the FBG evaluation: error vs arc length, and a reconstructed shape over the true one."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _label(d: dict, keys: tuple[str, ...]) -> str:
    names = {'noise_pm': '{:g} pm', 'distal_spacing_mm': '{:g} mm', 'proximal_spacing_mm': 'then {:g} mm',
             'twist_coupling': 'twist {:g}'}
    return ', '.join(names[k].format(d[k]) for k in keys)


def plot_error_profiles(results: list[dict], headline: dict, path: Path) -> Path:
    """Mean (solid) and 95th percentile (dashed) position error vs arc length from the reference (from
    ``evaluate_designs``): left the noise levels of the headline layout, right the layouts at the headline
    noise."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), dpi=120, sharey=True)
    layout_keys = ('distal_spacing_mm', 'proximal_spacing_mm', 'twist_coupling')
    panels = [
        ([r for r in results if all(r['design'][k] == headline[k] for k in layout_keys)], ('noise_pm',),
         f'noise, {_label(headline, ("distal_spacing_mm", "proximal_spacing_mm"))} gratings'),
        ([r for r in results if r['design']['noise_pm'] == headline['noise_pm']], layout_keys,
         f'grating layout, {headline["noise_pm"]:g} pm'),
    ]
    for ax, (sel, keys, title) in zip(axes, panels):
        colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(sel))))
        for res, col in zip(sel, colours):
            prof = res['profile']
            ax.plot(prof['arc_mm'], prof['mean_mm'], '-', color=col, label=_label(res['design'], keys))
            ax.plot(prof['arc_mm'], prof['p95_mm'], '--', color=col, lw=0.8)
        ax.axhline(0.5, color='0.4', lw=0.8, ls=':')
        ax.set_yscale('log')
        ax.set_xlabel('arc length from the insertion point (mm)')
        ax.set_title(f'{title} (solid: mean, dashed: 95th pct.)', fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, which='both')
    axes[0].set_ylabel('position error vs simulator nodes (mm)')
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _design_name(d: dict) -> str:
    unit = d.get('noise_unit', 'pm')
    return f"{d['sensor']} {d['distal_spacing_mm']:g} mm {d['noise']:g} {unit}, {d['reconstruction']}"


def plot_error_vs_spacing_noise(results: list[dict], headlines: dict, path: Path) -> Path:
    """Tip error (95th percentile solid, max dashed) per sensor (rows) against the grating spacing / gauge pitch at
    the headline noise (left) and against the noise at the headline spacing (right), one colour per
    reconstruction. ``headlines``: sensor -> (spacing, noise)."""
    plt = _pyplot()
    sensors = [s for s in headlines if any(r['design']['sensor'] == s for r in results)]
    fig, axes = plt.subplots(max(1, len(sensors)), 2, figsize=(11, 3.8 * max(1, len(sensors))), dpi=110,
                             squeeze=False)
    methods = sorted({r['design']['reconstruction'] for r in results})
    colours = dict(zip(methods, plt.cm.tab10(np.arange(len(methods)))))
    for row, sensor in zip(axes, sensors):
        spacing0, noise0 = headlines[sensor]
        sel = [r for r in results if r['design']['sensor'] == sensor]
        unit = sel[0]['design'].get('noise_unit', 'pm')
        for ax, (key, fixed_key, fixed, label) in zip(row, (
                ('distal_spacing_mm', 'noise', noise0, 'grating spacing / gauge pitch (mm)'),
                ('noise', 'distal_spacing_mm', spacing0, f'noise ({unit})'))):
            for m in methods:
                pts = sorted((r['design'][key], r['summary']['all']['tip_error_mm']) for r in sel
                             if r['design']['reconstruction'] == m and abs(r['design'][fixed_key] - fixed) < 1e-9)
                if not pts:
                    continue
                x = [p[0] for p in pts]
                ax.plot(x, [p[1]['p95'] for p in pts], 'o-', color=colours[m], label=f'{m} p95')
                ax.plot(x, [p[1]['max'] for p in pts], 's--', color=colours[m], lw=0.9, label=f'{m} max')
            ax.axhline(0.5, color='0.4', lw=0.8, ls=':')
            ax.axhline(1.0, color='0.6', lw=0.8, ls=':')
            ax.set_yscale('log')
            ax.set_xlabel(label)
            ax.set_title(f'{sensor}: tip error at {fixed:g} {"mm" if fixed_key != "noise" else unit}', fontsize=9)
            ax.grid(alpha=0.3, which='both')
            ax.legend(fontsize=7)
        row[0].set_ylabel('tip error vs simulator (mm)')
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_profiles(results: list[dict], path: Path) -> Path:
    """Position error along the whole inserted length (mean solid, 95th percentile dashed) of each given
    ``evaluate_designs`` result."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(results))))
    for res, col in zip(results, colours):
        prof = res['profile']
        ax.plot(prof['arc_mm'], prof['mean_mm'], '-', color=col, label=_design_name(res['design']))
        ax.plot(prof['arc_mm'], prof['p95_mm'], '--', color=col, lw=0.8)
    ax.axhline(0.5, color='0.4', lw=0.8, ls=':')
    ax.set_yscale('log')
    ax.set_xlabel('arc length from the insertion point (mm)')
    ax.set_ylabel('position error vs simulator nodes (mm)')
    ax.set_title('shape error along the inserted wire (solid: mean, dashed: 95th pct.)', fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which='both')
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_shape_overlay(true_nodes_mm: np.ndarray, estimates: dict[str, np.ndarray], path: Path,
                       title: str = '') -> Path:
    """The true node polyline (black) and reconstructed curves (``label -> (M, 3)`` positions), projected on the
    plane of the true shape's two main directions; left whole, right the distal 20 mm (along the wire)."""
    plt = _pyplot()
    x = np.asarray(true_nodes_mm, float)
    centre = x.mean(0)
    _, _, vt = np.linalg.svd(x - centre)
    basis = vt[:2].T

    def project(p):
        return (np.asarray(p, float) - centre) @ basis

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), dpi=120)
    styles = ['r--', 'b:', 'g-.', 'm--']
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    near = along >= along[-1] - 20.0
    for ax, zoom in zip(axes, (False, True)):
        t = project(x)
        ax.plot(t[:, 0], t[:, 1], 'k.-', lw=1.5, ms=3, label='simulator nodes (truth)')
        for (label, est), style in zip(estimates.items(), styles):
            e = project(est)
            ax.plot(e[:, 0], e[:, 1], style, lw=1.2, label=label)
        ax.plot(*t[0], 'ks', ms=6, label='reference (insertion point)')
        if zoom:
            lim = t[near]
            pad = 1.0
            ax.set_xlim(lim[:, 0].min() - pad, lim[:, 0].max() + pad)
            ax.set_ylim(lim[:, 1].min() - pad, lim[:, 1].max() + pad)
            ax.set_title('distal 20 mm', fontsize=9)
        else:
            ax.set_title(title or 'reconstructed shape over the true one', fontsize=9)
            ax.legend(fontsize=7)
        ax.set_aspect('equal', adjustable='datalim' if not zoom else 'box')
        ax.set_xlabel('mm (main plane of the wire)')
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
