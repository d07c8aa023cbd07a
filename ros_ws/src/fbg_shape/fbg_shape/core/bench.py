"""Reconstruction time per sample (``gwnav fbg bench``): the call ``fbg_shape_node`` makes per FBG sample
(``reconstruct_shape``, with the lumen where the design has it), timed on simulated wire states.

The evaluation (:mod:`.evaluation`) times each state with a few calls, beside its other work; this times each
state ``repeats`` times in a row on one pinned CPU and keeps the per-state median: the bar
(:data:`.evaluation.RECONSTRUCTION_MS_BAR`, 2 ms) is on the median over the states.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .evaluation import RECONSTRUCTION_MS_BAR, FibreDesign, WireSample, node_call, summarize, time_reconstruction

#: the timed designs: the FBG array of the bar (5 mm, 1 pm) with each reconstruction, and OFDR (0.65 mm, 2 ue)
BENCH_DESIGNS = (
    FibreDesign(sensor='fbg-array', distal_spacing_mm=5.0, noise_pm=1.0, reconstruction='interpolation'),
    FibreDesign(sensor='fbg-array', distal_spacing_mm=5.0, noise_pm=1.0, reconstruction='mechanics'),
    FibreDesign(sensor='fbg-array', distal_spacing_mm=5.0, noise_pm=1.0, reconstruction='mechanics', lumen=True),
    FibreDesign(sensor='ofdr', distal_spacing_mm=0.65, noise_ue=2.0, reconstruction='mechanics'),
)


@dataclass(frozen=True)
class BenchConfig:
    """How the reconstruction is timed: ``repeats`` calls per state (>= 1), on CPU ``cpu`` (None: wherever the
    process runs)."""

    repeats: int = 5
    cpu: int | None = 0

    def __post_init__(self) -> None:
        if not 1 <= self.repeats <= 1000:
            raise ValueError(f'BenchConfig.repeats must be in [1, 1000], got {self.repeats}')
        if self.cpu is not None and self.cpu < 0:
            raise ValueError(f'BenchConfig.cpu must be >= 0, got {self.cpu}')


def pin_to_cpu(cpu: int | None) -> int | None:
    """Run this process on one CPU (Linux); returns the CPU, or None where affinity cannot be set."""
    if cpu is None or not hasattr(os, 'sched_setaffinity'):
        return None
    available = sorted(os.sched_getaffinity(0))
    if cpu not in available:
        raise ValueError(f'CPU {cpu} is not available to this process (available: {available})')
    os.sched_setaffinity(0, {cpu})
    return cpu


def _calls(samples: list[WireSample], design: FibreDesign, seed: int) -> list[tuple]:
    """(arguments, lumen) of the node's call for every state, measured with the design's sensor."""
    sensors: dict = {}
    calls = []
    for smp in samples:
        if smp.scene not in sensors:
            sensors[smp.scene] = design.make_sensor(smp.wire, seed)
        _, args, lumen = node_call(smp, sensors[smp.scene], design)
        calls.append((args, lumen))
    return calls


def time_design(samples: list[WireSample], design: FibreDesign, config: BenchConfig = BenchConfig(),
                seed: int = 0, progress=None) -> dict:
    """Per-state median time (ms) over ``config.repeats`` calls, summarised over the states; how many states the
    lumen refined and with how many Gauss-Newton iterations on average."""
    calls = _calls(samples, design, seed)
    if not calls:
        raise ValueError('no wire states to time')
    time_reconstruction(*calls[0], 1)               # compiled kernels loaded before the clock runs
    per_state, iterations = [], []
    for args, lumen in calls:
        times, est = time_reconstruction(args, lumen, config.repeats)
        per_state.append(float(np.median(times)))
        if est.lumen_fit is not None:
            iterations.append(est.lumen_fit.iterations)
        if progress is not None:
            progress.update(1)
    refined = [k for k in iterations if k > 0]
    out = {'design': design.label(), 'states': len(calls), 'repeats': config.repeats,
           'reconstruct_ms': summarize(per_state)}
    if design.lumen:
        out['lumen'] = {'refined_states': len(refined),
                        'mean_iterations': float(np.mean(refined)) if refined else 0.0}
    out['bar'] = {'limit_ms': RECONSTRUCTION_MS_BAR, 'statistic': 'median over states',
                  'pass': bool(out['reconstruct_ms']['p50'] <= RECONSTRUCTION_MS_BAR)}
    return out
