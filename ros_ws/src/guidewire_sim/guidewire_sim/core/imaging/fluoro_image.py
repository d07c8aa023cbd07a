"""Fluoroscopy frames from DRRs: the radio-opaque guidewire, quantum noise, display (paper II-B, eq. 4).

Units: line integrals are dimensionless (``p = int mu dl``, detector intensity ``I0 exp(-p)``), lengths in mm,
pixels as in :mod:`guidewire_sim.core.imaging.carm` (centre of the top-left pixel at (0, 0)).

Guidewire (:class:`WireImageConfig`): a cylinder of radius ``R`` and attenuation ``mu`` (nitinol; a denser
radio-opaque coil over the distal ``tip_length_mm``) crossed by a ray at distance ``t`` from its axis adds
``2 mu sqrt(R^2 - t^2)``; integrated across the projected wire (detector coordinate ``t_d = M t`` with the
magnification ``M = SDD / depth``) that is ``mu pi R^2 M`` mm, i.e. ``mu pi R^2 M / pitch`` per pixel of wire
length. The wire is drawn as samples every ``sample_px`` along its projection, each carrying that integral times
its length, spread by a normalised Gaussian of variance ``blur_px^2 + (M R / pitch)^2 / 4`` (detector blur plus the
variance of the chord profile). So the image's integral across the wire is exact whatever the blur.

Quantum noise: ``counts ~ Poisson(N0 exp(-p))`` with ``N0 = dose_per_mm2 * pixel area`` photons per pixel on the
unattenuated detector, and the noisy line integral ``-log(max(counts, 0.5) / N0)``. The default dose
(400,000 photons/mm^2 unattenuated) leaves ~1,800 photons/mm^2 behind a line integral of 5.4 (the thickest
abdomen of this CT in the AP view), the order of a fluoroscopy frame at ~50 nGy detector dose at 60 keV.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from guidewire_sim.core.imaging.carm import CArm


@dataclass(frozen=True)
class WireImageConfig:
    """Radio-opaque wire: 0.014-inch (0.36 mm) nitinol with a platinum-tungsten tip coil by default (the polyline's
    last point is the distal tip)."""

    radius_mm: float = 0.18
    mu_per_mm: float = 0.65        #: nitinol (6.45 g/cm^3, ~1.0 cm^2/g at 60 keV)
    tip_length_mm: float = 30.0    #: radio-opaque distal coil (0: none)
    tip_mu_per_mm: float = 4.0     #: Pt-W coil, about half filled (solid Pt ~7.5 / mm at 60 keV)
    blur_px: float = 0.5           #: detector point-spread sigma, pixels
    sample_px: float = 0.25        #: spacing of the drawn samples along the projection

    def __post_init__(self) -> None:
        for name in ('radius_mm', 'mu_per_mm', 'tip_mu_per_mm', 'blur_px', 'sample_px'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v}')
        if not (math.isfinite(self.tip_length_mm) and self.tip_length_mm >= 0):
            raise ValueError('tip_length_mm must be >= 0')


def wire_line_integral(carm: CArm, polyline_mm: np.ndarray, config: WireImageConfig = WireImageConfig()
                       ) -> torch.Tensor:
    """(H, W) float32 line integral of the wire along the polyline (N, 3) patient mm (N >= 2)."""
    pts = np.asarray(polyline_mm, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise ValueError('wire polyline must be a finite (N >= 2, 3) array')
    h, w = carm.shape
    c = carm.config
    pitch = math.sqrt(c.pixel_spacing_mm[0] * c.pixel_spacing_mm[1])
    q, depth = carm.project(pts)
    seg_px = np.linalg.norm(np.diff(q, axis=0), axis=1)
    n_sub = np.maximum(1, np.ceil(seg_px / config.sample_px)).astype(int)
    # samples at the middles of equal sub-segments of every segment (3-D interpolation, then projection)
    seg = np.repeat(np.arange(len(seg_px)), n_sub)
    frac = (np.concatenate([np.arange(n) for n in n_sub]) + 0.5) / np.repeat(n_sub, n_sub)
    xs = pts[seg] + frac[:, None] * (pts[seg + 1] - pts[seg])
    qs, zs = carm.project(xs)
    length_px = np.repeat(seg_px / n_sub, n_sub)
    mag = c.source_to_detector_mm / zs
    # arc length (mm) of each sample from the distal end: the tip coil is denser
    seg_mm = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_end = np.concatenate([np.cumsum(seg_mm[::-1])[::-1][1:], [0.0]])     # from each segment's far end
    from_tip = s_end[seg] + (1.0 - frac) * seg_mm[seg]
    mu = np.where(from_tip <= config.tip_length_mm, config.tip_mu_per_mm, config.mu_per_mm)
    mass = length_px * mu * math.pi * config.radius_mm ** 2 * mag / pitch                   # px^2
    sigma = np.sqrt(config.blur_px ** 2 + (mag * config.radius_mm / pitch) ** 2 / 4.0)
    r = int(math.ceil(3.0 * sigma.max()))
    keep = ((qs[:, 0] > -r - 1) & (qs[:, 0] < w + r) & (qs[:, 1] > -r - 1) & (qs[:, 1] < h + r))
    qs, mass, sigma = qs[keep], mass[keep], sigma[keep]
    img = np.zeros(h * w)
    if len(qs):
        off = np.arange(-r, r + 1)
        cu = np.rint(qs[:, 0]).astype(int)[:, None, None] + off[None, None, :]
        cv = np.rint(qs[:, 1]).astype(int)[:, None, None] + off[None, :, None]
        d2 = (cu - qs[:, 0, None, None]) ** 2 + (cv - qs[:, 1, None, None]) ** 2
        g = np.exp(-0.5 * d2 / sigma[:, None, None] ** 2)
        g *= (mass / g.sum(axis=(1, 2)))[:, None, None]
        cu, cv = np.broadcast_arrays(cu, cv)
        inside = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
        np.add.at(img, (cv[inside] * w + cu[inside]), g[inside])
    return torch.from_numpy(img.reshape(h, w).astype(np.float32))


def photons_per_pixel(carm: CArm, dose_per_mm2: float) -> float:
    """Unattenuated photons per pixel for a detector dose in photons/mm^2."""
    if not (math.isfinite(dose_per_mm2) and dose_per_mm2 > 0):
        raise ValueError(f'dose must be > 0 photons/mm^2, got {dose_per_mm2}')
    sx, sy = carm.config.pixel_spacing_mm
    return float(dose_per_mm2 * sx * sy)


def quantum_noise(line_integral: torch.Tensor, photons: float, generator: torch.Generator) -> torch.Tensor:
    """Noisy line integral: ``counts ~ Poisson(photons exp(-p))``, ``-log(max(counts, 0.5) / photons)``."""
    if not (math.isfinite(photons) and photons > 0):
        raise ValueError(f'photons per pixel must be > 0, got {photons}')
    rate = photons * torch.exp(-line_integral.to(torch.float64))
    counts = torch.poisson(rate, generator=generator)
    return (-torch.log(counts.clamp(min=0.5) / photons)).to(torch.float32)


DEFAULT_DOSE_PER_MM2 = 4.0e5   #: photons/mm^2 on the unattenuated detector


def display_window(line_integral: torch.Tensor | np.ndarray, low_pct: float = 5.0,
                   high_pct: float = 99.9) -> tuple[float, float]:
    """Display window (lo, hi) of line integrals from percentiles (the thinnest parts, lungs and air, saturate
    white); keep it fixed over a sequence."""
    a = np.asarray(line_integral, float)
    lo, hi = np.percentile(a, [low_pct, high_pct])
    if not hi > lo:
        hi = lo + 1.0
    return float(lo), float(hi)


def to_uint8(line_integral: torch.Tensor | np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """(H, W) uint8 fluoroscopy display: high attenuation dark (bone, contrast, wire), as on a fluoroscopy screen."""
    lo, hi = window
    a = (hi - np.asarray(line_integral, float)) / (hi - lo)
    return (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# ============================================================================================ sequences
def simulated_wire_shapes(times_s: np.ndarray, target: str = 'T1', insert_until_s: float = 3.0) -> list[np.ndarray]:
    """Guidewire shapes (n+1, 3) mm in the breathing liver at the given times (ascending, s): the oracle of
    :mod:`guidewire_sim.core.harness.oracle` steers the liver wire towards ``target`` until ``insert_until_s``, then the
    wire is held (no insertion, no rotation) and moves with the breathing vessels."""
    from guidewire_sim.core.harness.oracle import OracleController
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    times = np.asarray(times_s, float)
    if times.ndim != 1 or not len(times) or np.any(np.diff(times) < 0) or times[0] < 0:
        raise ValueError('times_s must be a non-empty ascending array of times >= 0')
    scene = build_scene('liver', moving=True)
    sim = Simulator(scene.motion, scene.wire)
    sim.reset(initial_rotation_rad=0.0)
    oracle = OracleController(target, dt_s=sim.config.dt_s)
    shapes = []
    for t in times:
        while sim.time_s < t - 1e-9:
            cmd = oracle.command(sim, sim.vessels_now()) if sim.time_s < insert_until_s else (0.0, 0.0)
            sim.step(*cmd)
        shapes.append(sim.state.positions_mm.copy())
    return shapes


def contact_sheet_png(path, panels: list[list[np.ndarray]], row_titles: list[str], col_titles: list[str],
                      title: str = '', hlines: list[tuple[float, str, str]] = ()) -> None:
    """Grid of uint8 frames (rows x cols) to a PNG, with optional horizontal reference lines (v px, colour,
    label) drawn on every panel."""
    import matplotlib
    matplotlib.use('Agg')
    from pathlib import Path

    import matplotlib.pyplot as plt
    rows, cols = len(panels), len(panels[0])
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.8 * rows), squeeze=False)
    for r in range(rows):
        for c in range(cols):
            ax = axes[r][c]
            ax.imshow(panels[r][c], cmap='gray', vmin=0, vmax=255, interpolation='nearest')
            for v, colour, label in hlines:
                ax.axhline(v, color=colour, lw=0.8, ls='--', label=label)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(col_titles[c], fontsize=10)
            if c == 0:
                ax.set_ylabel(row_titles[r], fontsize=10)
    if hlines:
        axes[0][0].legend(loc='lower left', fontsize=7, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
