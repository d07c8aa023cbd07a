"""The run script's results: ``summary.json`` (figures of the run) and ``run.png`` (frames with the vessels).

Everything here is computed from what the graph monitor recorded (no ROS here): outcomes with the success rate
and its 95 % Wilson interval, the real-time factor, per-topic rates (messages per sim second), loss on the
reliable per-step streams, the frame -> centerlines latency, the commands' shape freshness, CPU and memory per
node, and the predicted centerlines' error against the true vessels.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _pct(values, q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def summarize_run(stats, *, options: dict, rtf: float | None, wall_s: float, usage: dict[str, dict],
                  episodes_wanted: int) -> dict:
    """The ``summary.json`` object of a run (``stats``: the monitor's :class:`GraphStats`)."""
    from nav_policy.core.evaluation import wilson_interval
    eps = stats.episodes
    outcomes = {k: sum(e['outcome'] == k for e in eps) for k in ('success', 'failure', 'timeout')}
    n = len(eps)
    lo, hi = wilson_interval(outcomes['success'], n) if n else (math.nan, math.nan)
    topic_hz, loss = {}, {}
    for name, st in sorted(stats.topics.items()):
        span = st.last_stamp - st.first_stamp if st.count > 1 and not math.isnan(st.first_stamp) else math.nan
        topic_hz[name] = round((st.count - 1) / span, 2) if span and span > 0 else None
        if st.period_s:
            loss[name] = {'received': st.count, 'lost': st.lost, 'out_of_order': st.out_of_order}
    per_target: dict[str, dict] = {}
    for e in eps:
        t = per_target.setdefault(e.get('target', ''), {'episodes': 0, 'success': 0})
        t['episodes'] += 1
        t['success'] += e['outcome'] == 'success'
    return {
        'options': options,
        'episodes': n,
        'episodes_wanted': episodes_wanted,
        'success_rate': round(outcomes['success'] / n, 4) if n else None,
        'success_ci95': [round(lo, 4), round(hi, 4)] if n else None,
        'outcomes': outcomes,
        'per_target': per_target,
        'misses': [{k: e.get(k) for k in ('episode', 'target', 'outcome', 'reason', 'time_s')}
                   for e in eps if e['outcome'] != 'success'],
        'real_time_factor': round(rtf, 4) if rtf is not None else None,
        'wall_s': round(wall_s, 1),
        'frame_to_centerlines_ms_p50': _pct(stats.latency_ms, 50),
        'frame_to_centerlines_ms_p99': _pct(stats.latency_ms, 99),
        'frame_to_centerlines_ms_max': round(max(stats.latency_ms), 3) if stats.latency_ms else None,
        'frames_matched': len(stats.latency_ms),
        'command_shape_age_ms_p50': _pct(stats.command_age_ms, 50),
        'command_shape_age_ms_p99': _pct(stats.command_age_ms, 99),
        'command_shape_age_ms_max': round(max(stats.command_age_ms), 3) if stats.command_age_ms else None,
        'commands': len(stats.command_age_ms),
        # about 1 over a long run: one command a device step (none before the first target; with --catch-up-steps
        # a late tick's steps share one command)
        'commands_per_step': (round(len(stats.command_age_ms) / loss['/joint_states']['received'], 4)
                              if loss.get('/joint_states', {}).get('received') else None),
        'centerline_tre_mm_mean': round(float(np.mean(stats.tre_mm)), 3) if stats.tre_mm else None,
        'centerline_tre_mm_p95': _pct(stats.tre_mm, 95),
        'topic_hz': topic_hz,
        'loss': loss,
        'nodes': usage,
    }


def _project(camera, points_mm: np.ndarray) -> np.ndarray:
    K, R, t = camera
    cam = np.asarray(points_mm, float) @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3]


def plot_run(frames, camera, slices, path: Path, title: str) -> Path | None:
    """``run.png``: the captured frames (line integrals, grey), the wire (yellow), the true centerlines (red) and
    the predicted ones (cyan) projected with the C-arm's camera. ``slices``: (branch id, slice of all_points)."""
    if not frames:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    n = len(frames)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.8), squeeze=False)
    for ax, fr in zip(axes[0], frames):
        ax.imshow(fr.image, cmap='gray_r', interpolation='nearest')
        if camera is not None:
            for pts, color, label in ((fr.truth_mm, '#e03030', 'true centerlines'),
                                      (fr.predicted_mm, '#20b0f0', 'predicted')):
                if pts is None:
                    continue
                for k, (_, sl) in enumerate(slices):
                    uv = _project(camera, pts[sl])
                    ax.plot(uv[:, 0], uv[:, 1], color=color, lw=0.9, label=label if k == 0 else None)
            if fr.wire_mm is not None and len(fr.wire_mm) > 1:
                uv = _project(camera, fr.wire_mm)
                ax.plot(uv[:, 0], uv[:, 1], color='#f0c020', lw=1.4, label='wire')
        ax.set_title(f't = {fr.stamp:.2f} s', fontsize=9)
        ax.set_xlim(0, fr.image.shape[1])
        ax.set_ylim(fr.image.shape[0], 0)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(loc='lower left', fontsize=7, framealpha=0.7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_soak(soak: dict, path: Path, title: str) -> Path | None:
    """Resident memory of every node over a soak run (``summary['soak']``: ``rss_samples`` as (s, {node: MiB}))
    relative to its first sample, with the latency p99 of the first and last fifth in the title. None when there
    are fewer than two samples."""
    samples = soak.get('rss_samples') or []
    if len(samples) < 2:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    t_min = np.array([s for s, _ in samples]) / 60.0
    for name in samples[0][1]:
        mb = np.array([u.get(name, np.nan) for _, u in samples], float)
        ax.plot(t_min, 100.0 * (mb / mb[0] - 1.0), marker='.', lw=1.2,
                label=f'{name} ({mb[0]:.0f} MiB at start, {soak["rss_growth_percent"].get(name, math.nan):+.1f} %)')
    ax.axhline(10.0, color='0.5', ls='--', lw=0.8)
    ax.text(t_min[0], 10.3, 'target: < 10 % growth', fontsize=7, color='0.4')
    ax.set_xlabel('minutes since the first episode')
    ax.set_ylabel('resident memory vs first sample (%)')
    ax.legend(fontsize=7, loc='center right')
    p99 = (soak.get('latency_p99_first_ms'), soak.get('latency_p99_last_ms'))
    sub = (f'\nframe -> centerlines latency p99 {p99[0]:.0f} ms (first fifth of the frames), '
           f'{p99[1]:.0f} ms (last fifth)' if None not in p99 else '')
    ax.set_title(f'{title}: {soak.get("episodes", 0)} episodes in {soak.get("wall_s", 0) / 60:.0f} min{sub}',
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
