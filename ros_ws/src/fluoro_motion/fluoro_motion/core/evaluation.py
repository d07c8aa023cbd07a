"""Evaluation of a motion network on the breathing test sequence (paper III-B, Fig. 8).

For every frame of the sequence (:mod:`fluoro_motion.core.testseq`, never used in training) the network predicts
the displacement field from the noisy frame alone; the preoperative hepatic-vein centerline points and vessel-mesh
vertices are moved by it (trilinear, ``p -> p + u(p)``) and compared with their true positions:

* **TRE** (target registration error) per point, mean +- std over all points of all frames, and the mean absolute
  error per patient axis (LR = x, AP = y, IS = z);
* the same with no correction (the preoperative points): the **displacement** the network has to recover;
* inference time of one frame on one core (:func:`fluoro_motion.core.network.measure_inference_ms`) of the
  network :meth:`MotionPredictor.predict` runs, at the precision whose TRE is reported (``precision``).

:func:`evaluate_patients` does the same on held-out breathing patients' sequences (:mod:`fluoro_motion.core.patients`),
per patient and pooled over all their points; :func:`plot_patients` draws TRE and displacement per axis.

Keys (ARCHITECTURE.md): ``tre_centerline_mm``, ``tre_mesh_mm``, ``tre_axis_mm``, ``mean_displacement_mm``,
``inference_ms``.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .backproject import project_points
from .loss import AXIS_NAMES, point_errors
from .model_io import MotionPredictor, same_projection
from .network import measure_inference_ms
from .testseq import load_test_sequence

log = logging.getLogger(__name__)


def _summary(errors) -> dict:
    return {'mean': errors.mean_mm, 'std': errors.std_mm, 'axis': errors.axis_mean_mm}


def evaluate_sequence(predictor: MotionPredictor, sequence_dir: str | Path, frames: list[int] | None = None,
                      timing_repeats: int = 30, progress: bool = False) -> dict:
    """Metrics (JSON-ready) plus ``'per_frame'`` arrays (for :func:`plot_sequence`) under ``'_arrays'``."""
    manifest, arr = load_test_sequence(sequence_dir)
    P = np.asarray(manifest['P'], float)
    if not same_projection(P, predictor.P):
        raise ValueError('the test sequence was rendered for another C-arm pose than the network was trained for '
                         '(regenerate it with `gwnav motion testseq` and the same --lao / --cranial)')
    if predictor.views == 2 and ('P_b' not in manifest or not same_projection(np.asarray(manifest['P_b'], float),
                                                                              predictor.P_b)):
        raise ValueError('a biplane network needs a sequence rendered in its second view too')
    if tuple(manifest['image']['shape']) != predictor.image_hw:
        raise ValueError(f'test frames are {manifest["image"]["shape"]}, the network takes {predictor.image_hw}')
    n = len(arr['images'])
    idx = list(range(n)) if frames is None else [int(i) for i in frames]
    if not idx or min(idx) < 0 or max(idx) >= n:
        raise ValueError(f'frames must be indices in [0, {n - 1}]')
    cl_rest, mesh_rest = arr['centerlines_rest_mm'], arr['mesh_rest_mm']
    cl_pred, mesh_pred = [], []
    it = idx
    if progress:
        from tqdm import tqdm
        it = tqdm(idx, desc='motion eval', unit='frame', dynamic_ncols=True)
    for i in it:
        frames = (arr['images'][i],) + ((arr['images_b'][i],) if predictor.views == 2 else ())
        field = predictor.predict(*frames)
        cl_pred.append(predictor.displace(field, cl_rest))
        mesh_pred.append(predictor.displace(field, mesh_rest))
    cl_pred, mesh_pred = np.stack(cl_pred), np.stack(mesh_pred)
    cl_true, mesh_true = arr['centerlines_mm'][idx], arr['mesh_vertices_mm'][idx]
    cl_err = point_errors(cl_pred.reshape(-1, 3), cl_true.reshape(-1, 3))
    mesh_err = point_errors(mesh_pred.reshape(-1, 3), mesh_true.reshape(-1, 3))
    cl_none = point_errors(np.broadcast_to(cl_rest, cl_true.shape).reshape(-1, 3), cl_true.reshape(-1, 3))
    mesh_none = point_errors(np.broadcast_to(mesh_rest, mesh_true.shape).reshape(-1, 3), mesh_true.reshape(-1, 3))
    timing = (measure_inference_ms(predictor.net, repeats=timing_repeats, threads=1) if timing_repeats > 0
              else {'median_ms': float('nan'), 'cpu_median_ms': float('nan')})
    per_frame_tre = np.linalg.norm(cl_pred - cl_true, axis=-1).mean(axis=1)
    per_frame_disp = np.linalg.norm(cl_true - cl_rest[None], axis=-1).mean(axis=1)
    result = {
        'frames': len(idx), 'sequence': str(sequence_dir),
        'tre_centerline_mm': _summary(cl_err), 'tre_mesh_mm': _summary(mesh_err),
        'tre_axis_mm': cl_err.axis_mean_mm,
        'mean_displacement_mm': {'centerline': _summary(cl_none), 'mesh': _summary(mesh_none)},
        'inference_ms': timing['median_ms'], 'inference_cpu_ms': timing['cpu_median_ms'],
        'inference_threads': 1, 'precision': predictor.precision, 'along_ray': predictor.along_ray,
        'per_frame': {'tre_centerline_mm': per_frame_tre.tolist(), 'displacement_mm': per_frame_disp.tolist()},
    }
    result['_arrays'] = {'frames': np.asarray(idx), 'images': arr['images'][idx], 'cl_rest': cl_rest,
                         'cl_pred': cl_pred, 'cl_true': cl_true, 'times_s': arr['times_s'][idx], 'P': P}
    return result


def plot_sequence(result: dict, png_path: str | Path) -> Path:
    """Fig. 8-like figure: the frame of largest displacement with the preoperative, predicted and true
    centerlines projected on it; the predicted vs true IS / AP motion of the centerlines over time; TRE per frame."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    a = result['_arrays']
    disp = np.asarray(result['per_frame']['displacement_mm'])
    k = int(np.argmax(disp))
    P = a['P']
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2), gridspec_kw={'width_ratios': [1.15, 1, 1]})
    ax = axes[0]
    img = a['images'][k]
    ax.imshow(img, cmap='gray_r', vmin=np.percentile(img, 1), vmax=np.percentile(img, 99.5))
    for pts, style, label in ((a['cl_rest'], dict(color='tab:orange', s=2), 'preoperative'),
                              (a['cl_true'][k], dict(color='tab:green', s=5), 'true'),
                              (a['cl_pred'][k], dict(color='tab:blue', s=2), 'predicted')):
        uv, _ = project_points(P, pts)
        ax.scatter(uv[:, 0], uv[:, 1], label=label, **style)
    ax.set_title(f'frame {int(a["frames"][k])} (t = {a["times_s"][k]:.1f} s): displacement {disp[k]:.1f} mm, '
                 f'TRE {result["per_frame"]["tre_centerline_mm"][k]:.2f} mm', fontsize=9)
    ax.legend(loc='lower right', fontsize=8, markerscale=3)
    ax.set_axis_off()
    ax = axes[1]
    t = a['times_s']
    for axis, color in ((2, 'tab:red'), (1, 'tab:purple'), (0, 'tab:grey')):
        name = AXIS_NAMES[axis]
        ax.plot(t, (a['cl_true'][..., axis] - a['cl_rest'][None, :, axis]).mean(1), '-', color=color,
                label=f'{name} true')
        ax.plot(t, (a['cl_pred'][..., axis] - a['cl_rest'][None, :, axis]).mean(1), 'o', ms=3, color=color,
                label=f'{name} predicted')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('mean centerline displacement (mm)')
    ax.set_title('motion of the hepatic-vein centerlines')
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t, disp, '--', color='grey', label='no correction (displacement)')
    ax.plot(t, result['per_frame']['tre_centerline_mm'], 'o-', ms=3, label='network TRE')
    tre = result['tre_centerline_mm']
    ax.axhline(tre['mean'], color='tab:blue', lw=0.8)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('mean centerline error (mm)')
    ax.set_title(f'TRE {tre["mean"]:.2f} +- {tre["std"]:.2f} mm (displacement '
                 f'{result["mean_displacement_mm"]["centerline"]["mean"]:.2f} mm)', fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)


# ------------------------------------------------------------------------------------- held-out patients
def _axis_summary(diff: np.ndarray) -> dict:
    """``{'mean', 'std', 'axis', 'ap_is'}`` of (N, 3) point differences (mm); ``ap_is``: the error without its
    LR component (the lateral view's rays run nearly along LR)."""
    e = point_errors(diff, np.zeros_like(diff))
    return {**_summary(e), 'ap_is_mean': float(np.linalg.norm(diff[:, 1:], axis=1).mean())}


def evaluate_patients(predictor: MotionPredictor, sequence_dirs: list, progress: bool = False) -> dict:
    """The network on each held-out patient's sequence (:func:`fluoro_motion.core.testseq.build_patient_sequence`):
    per patient and pooled over all their points and frames, the centerline TRE (mean, std, per axis, and without
    the LR component: ``ap_is_mean``), the mesh TRE and the uncorrected displacement (JSON-ready)."""
    per, pooled = [], {'tre': [], 'mesh': [], 'disp': []}
    it = list(sequence_dirs)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc='patients eval', unit='patient', dynamic_ncols=True)
    for d in it:
        manifest, _ = load_test_sequence(d)
        res = evaluate_sequence(predictor, d, timing_repeats=0, progress=False)
        a = res['_arrays']
        diff = (a['cl_pred'] - a['cl_true']).reshape(-1, 3)
        disp = (a['cl_true'] - a['cl_rest'][None]).reshape(-1, 3)
        pooled['tre'].append(diff)
        pooled['disp'].append(disp)
        mesh = res['tre_mesh_mm']
        pooled['mesh'].append((mesh['mean'], mesh['std'], a['cl_true'].shape[0]))
        motion = manifest['motion']
        p = motion.get('patient', {})
        per.append({
            'index': p.get('index'), 'seed': p.get('seed'), 'sequence': str(d), 'frames': res['frames'],
            'breathing': {k: p.get(k) for k in ('amplitude_mm', 'period_s', 'axis_lag_s', 'drift_mm_per_min')},
            'cycle_periods_s': motion.get('cycle_periods_s'), 'inhale_depths': motion.get('inhale_depths'),
            'jacobian_min': motion.get('jacobian', {}).get('min'),
            'tre_centerline_mm': _axis_summary(diff), 'tre_mesh_mm': mesh,
            'displacement_mm': _axis_summary(disp)})
    if not per:
        raise ValueError('no patient sequences to evaluate')
    tre, disp = np.concatenate(pooled['tre']), np.concatenate(pooled['disp'])
    means = np.array([x['tre_centerline_mm']['mean'] for x in per])
    return {'patients': len(per), 'frames_per_patient': [x['frames'] for x in per],
            'pooled': {'tre_centerline_mm': _axis_summary(tre), 'displacement_mm': _axis_summary(disp),
                       'tre_centerline_patient_means_mm': {'min': float(means.min()), 'max': float(means.max()),
                                                           'std': float(means.std())}},
            'per_patient': per}


def plot_patients(patients: dict, single: dict | None, png_path: str | Path) -> Path:
    """Per patient (and the single test sequence, and pooled): bars of the mean uncorrected displacement per axis
    (light) and the network's TRE per axis (dark)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = []
    if single is not None:
        rows.append(('test seq.', single['mean_displacement_mm']['centerline'], single['tre_centerline_mm']))
    for p in patients['per_patient']:
        rows.append((f'P{p["index"]}', p['displacement_mm'], p['tre_centerline_mm']))
    pool = patients['pooled']
    rows.append(('pooled', pool['displacement_mm'], pool['tre_centerline_mm']))
    colors = {'LR': 'tab:grey', 'AP': 'tab:purple', 'IS': 'tab:red'}
    x = np.arange(len(rows))
    fig, axes = plt.subplots(2, 1, figsize=(max(7.0, 0.62 * len(rows) + 2), 6.2), sharex=True)
    for ax, which, title in ((axes[0], 1, 'mean displacement per axis (no correction)'),
                             (axes[1], 2, 'network TRE per axis (centerlines)')):
        for j, name in enumerate(('LR', 'AP', 'IS')):
            vals = [r[which]['axis'][name] for r in rows]
            ax.bar(x + (j - 1) * 0.27, vals, 0.27, color=colors[name], alpha=1.0 if which == 2 else 0.55,
                   label=name)
        tot = [r[which]['mean'] for r in rows]
        ax.plot(x, tot, 'k_', ms=14, mew=2, label='|3D| mean')
        ax.set_ylim(0, 1.25 * max(tot + [v for r in rows for v in r[which]['axis'].values()]))
        ax.set_ylabel('mm')
        ax.set_title(title, fontsize=10)
        ax.grid(axis='y', alpha=0.3)
        ax.legend(fontsize=8, ncol=4, loc='upper left')
    axes[1].set_xticks(x, [r[0] for r in rows], fontsize=8)
    t = pool['tre_centerline_mm']
    fig.suptitle(f'{patients["patients"]} held-out breathing patients: pooled TRE {t["mean"]:.2f} +- {t["std"]:.2f}'
                 f' mm (LR {t["axis"]["LR"]:.2f}, AP {t["axis"]["AP"]:.2f}, IS {t["axis"]["IS"]:.2f})', fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return Path(png_path)
