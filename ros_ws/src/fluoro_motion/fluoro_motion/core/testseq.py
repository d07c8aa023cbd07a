"""The breathing test sequence for the motion network's evaluation (paper III-B): never used in training.

5 breathing cycles sampled by 50 frames of :class:`guidewire_sim.core.anatomy.motion_models.BreathingField` (the first
issue's respiratory model, not the random training fields), rendered with the dataset's C-arm and renderer
(:mod:`fluoro_motion.core.dataset`), with the ground truth: the displacement on the ROI grid, the displaced hepatic
vein centerlines of the ``liver`` anatomy and its displaced vessel mesh (``VesselTree.to_mesh``).

Ground truth is the analytic field at the points (``p -> p + u(p, t)``), the image is rendered with the field on
the 8 mm field grid (trilinear), as every training image is.

Files: ``testseq.npz`` with ``images`` (F, H, W) float32 noisy line integrals, ``images_clean`` (F, H, W),
``times_s`` (F,), ``breathing_level`` (F,) (0 exhale, 1 inhale), ``dvf`` (F, 3, nz, ny, nx) float32 mm on the ROI
grid, ``centerlines_rest_mm`` (P, 3), ``centerlines_mm`` (F, P, 3), ``centerline_branch`` (P,) branch id of each
point (``VesselTree.all_points`` order), ``mesh_rest_mm`` (V, 3), ``mesh_vertices_mm`` (F, V, 3), ``mesh_faces``
(M, 3); ``anatomy.json`` (the rest tree, ``guidewire-anatomy/1``) and ``manifest.json`` (format
``fluoro-motion-testseq/1``: geometry with ``P``, grid, configuration, displacement statistics).

:func:`build_patient_sequence` renders a held-out breathing patient (:mod:`fluoro_motion.core.patients`) the same
way into the same files; :func:`ensure_patient_sequences` keeps one folder per patient, reused while its manifest
records the same configuration and patient.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from guidewire_sim.core.imaging.carm import CArm, CArmConfig
from guidewire_sim.core.imaging.drr import DisplacementGrid, DRRConfig, SlabProjector, ct_attenuation
from guidewire_sim.core.imaging.fluoro_image import DEFAULT_DOSE_PER_MM2, photons_per_pixel, quantum_noise

from .dataset import MOTION_VIEW, field_grid, roi_grid, save_npz_atomic, write_json_atomic

FORMAT = 'fluoro-motion-testseq/1'


@dataclass(frozen=True)
class BreathingSequenceConfig:
    """Frames at ``t_i = i * cycles * period / frames``; the C-arm, binning and renderer of the dataset."""

    frames: int = 50
    cycles: float = 5.0
    seed: int = 0
    image_binning: int = 2
    dose_per_mm2: float = DEFAULT_DOSE_PER_MM2
    carm: CArmConfig = MOTION_VIEW
    drr: DRRConfig = DRRConfig(oversample=2)
    mesh_sections: int = 16
    #: a second C-arm (biplane): every frame is rendered in it too (``images_b``, its own noise)
    carm_b: CArmConfig | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.frames, int) and 1 <= self.frames <= 10_000):
            raise ValueError(f'frames must be an integer in [1, 10000], got {self.frames!r}')
        if not (math.isfinite(self.cycles) and self.cycles > 0):
            raise ValueError(f'cycles must be > 0, got {self.cycles}')
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError('seed must be a non-negative integer')
        if not (math.isfinite(self.dose_per_mm2) and self.dose_per_mm2 > 0):
            raise ValueError('dose_per_mm2 must be > 0')
        if not (isinstance(self.mesh_sections, int) and self.mesh_sections >= 3):
            raise ValueError('mesh_sections must be an integer >= 3')
        self.carm.binned(self.image_binning)
        if self.carm_b is not None:
            self.carm_b.binned(self.image_binning)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def _stats(mags: np.ndarray) -> dict:
    return {'mean_mm': float(mags.mean()), 'std_mm': float(mags.std()), 'max_mm': float(mags.max())}


def build_test_sequence(out_dir: str | Path, config: BreathingSequenceConfig = BreathingSequenceConfig(),
                        progress: bool = True) -> dict:
    """Render and write the sequence; returns the manifest."""
    from guidewire_sim.core.anatomy.motion_models import BreathingField
    field = BreathingField.from_ct()
    period = field.config.period_s
    times = np.arange(config.frames) * (config.cycles * period / config.frames)
    motion = {'model': 'BreathingField', 'config': json.loads(json.dumps(dataclasses.asdict(field.config)))}
    return _render_sequence(out_dir, config, field, times, period, motion, 'test sequence', progress)


def build_patient_sequence(out_dir: str | Path, patient, config: BreathingSequenceConfig = BreathingSequenceConfig(),
                           progress: bool = True, base_field=None) -> dict:
    """The test sequence of a held-out breathing patient (:func:`fluoro_motion.core.patients.held_out_patient`):
    the same C-arm, renderer and noise as :func:`build_test_sequence`, frames at ``t_i = i * cycles * T / frames``
    with ``T`` the patient's nominal period (its cycles vary around it). The manifest's ``motion`` records the
    patient, the periods and inhale depths of the cycles the frames cover, and ``jacobian``: det(I + grad u) of
    the true field over the ROI grid and all frames (min, share < 0). ``base_field``: a
    ``BreathingField.from_ct()`` to reuse (its weight map). Noise seed: ``config.seed``."""
    from .patients import PatientBreathingField
    field = PatientBreathingField.from_patient(patient, base_field)
    period = patient.period_s
    times = np.arange(config.frames) * (config.cycles * period / config.frames)
    theta = field.phase(times)
    k0, k1 = int(np.floor(theta.min())), int(np.floor(theta.max()))
    n = len(field.cycle_periods_s)
    motion = {'model': 'PatientBreathingField', 'patient': patient.to_dict(),
              'config': json.loads(json.dumps(dataclasses.asdict(field.config))),
              'cycle_periods_s': [float(field.cycle_periods_s[k % n]) for k in range(k0, k1 + 1)],
              'inhale_depths': [float(field.cycle_depths[k % n]) for k in range(k0, k1 + 1)],
              'drift_mm': [float(field.patient.drift_mm(times[0])), float(field.patient.drift_mm(times[-1]))]}
    return _render_sequence(out_dir, config, field, times, period, motion, f'patient {patient.index}', progress,
                            jacobian=True)


def _jacobian_stats(field, points: np.ndarray, times: np.ndarray, h_mm: float = 0.5) -> dict:
    """det(I + grad u) of a separable field over ``points`` and ``times`` (central differences of the modes)."""
    grads = []
    for j in range(3):
        off = np.zeros(3)
        off[j] = h_mm
        grads.append((field.modes(points + off) - field.modes(points - off)) / (2 * h_mm))   # (K, N, 3)
    g = np.stack(grads, axis=-1)                                  # (K, N, 3 comp, 3 deriv)
    dets = np.stack([np.linalg.det(np.eye(3) + np.einsum('k,knij->nij', field.weights(float(t)), g))
                     for t in times])
    return {'min': float(dets.min()), 'fraction_below_0': float((dets <= 0).mean()), 'points': 'ROI grid'}


def _render_sequence(out_dir, c: BreathingSequenceConfig, field, times: np.ndarray, period: float, motion: dict,
                     desc: str, progress: bool, jacobian: bool = False) -> dict:
    """Render ``field`` (a SeparableField) at ``times`` with ``c``'s C-arm, renderer and noise; write the files."""
    from guidewire_sim.core.scenes import build_tree
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    carm = CArm(c.carm.binned(c.image_binning))
    vol = ct_attenuation(c.drr)
    projector = SlabProjector(carm, vol, c.drr)
    carm_b = CArm(c.carm_b.binned(c.image_binning)) if c.carm_b is not None else None
    projector_b = SlabProjector(carm_b, vol, c.drr) if carm_b is not None else None
    roi = roi_grid(c.carm.isocenter_mm)
    fgrid = field_grid(vol.corners_mm(), roi)
    tree = build_tree('liver')
    mesh = tree.to_mesh(c.mesh_sections)
    cl_rest = tree.all_points()
    cl_branch = np.concatenate([np.full(len(b.points), b.id) for b in tree.branches]).astype(np.int32)
    mesh_rest = np.asarray(mesh.vertices, float)
    # separable field: spatial modes once per point set, one (K,) x (K, N, 3) product per frame
    modes = {name: field.modes(p.reshape(-1, 3)) for name, p in
             (('grid', fgrid.points_mm()), ('roi', roi.points_mm()), ('cl', cl_rest), ('mesh', mesh_rest))}
    gen = torch.Generator().manual_seed(c.seed)
    photons = photons_per_pixel(carm, c.dose_per_mm2)
    h, w = carm.shape
    images = np.empty((c.frames, h, w), np.float32)
    clean = np.empty_like(images)
    images_b = np.empty_like(images) if carm_b is not None else None
    # the second view's noise has its own stream, so the first view's frames are those of a single-view sequence
    gen_b = torch.Generator().manual_seed(c.seed + 1_000_003)
    photons_b = photons_per_pixel(carm_b, c.dose_per_mm2) if carm_b is not None else None
    dvf = np.empty((c.frames, 3, *roi.shape_zyx), np.float32)
    cls = np.empty((c.frames, *cl_rest.shape))
    verts = np.empty((c.frames, *mesh_rest.shape))
    frames = range(c.frames)
    if progress:
        from tqdm import tqdm
        frames = tqdm(frames, desc=desc, unit='frame', dynamic_ncols=True)
    for i in frames:
        disp = {name: np.einsum('k,knj->nj', field.weights(float(times[i])), m) for name, m in modes.items()}
        u_grid = disp['grid'].astype(np.float32).reshape(*fgrid.shape_zyx, 3)
        grid_dvf = DisplacementGrid(torch.from_numpy(np.ascontiguousarray(np.moveaxis(u_grid, -1, 0))), fgrid)
        img = projector.render(grid_dvf)
        clean[i] = img.numpy()
        images[i] = quantum_noise(img, photons, gen).numpy()
        if projector_b is not None:
            images_b[i] = quantum_noise(projector_b.render(grid_dvf), photons_b, gen_b).numpy()
        dvf[i] = np.moveaxis(disp['roi'].reshape(*roi.shape_zyx, 3), -1, 0)
        cls[i] = cl_rest + disp['cl']
        verts[i] = mesh_rest + disp['mesh']
    if jacobian:
        motion = {**motion, 'jacobian': _jacobian_stats(field, roi.points_mm().reshape(-1, 3), times)}
    save_npz_atomic(out / 'testseq.npz', {
        'images': images, 'images_clean': clean, 'times_s': times, 'breathing_level': field.level(times),
        'dvf': dvf, 'centerlines_rest_mm': cl_rest, 'centerlines_mm': cls, 'centerline_branch': cl_branch,
        'mesh_rest_mm': mesh_rest, 'mesh_vertices_mm': verts, 'mesh_faces': np.asarray(mesh.faces, np.int32),
        **({'images_b': images_b} if images_b is not None else {})})
    tree.save(out / 'anatomy.json')
    manifest = {
        'format': FORMAT, 'frames': c.frames, 'cycles': c.cycles, 'period_s': period, 'seed': c.seed,
        'config': c.to_dict(), 'geometry': carm.to_dict(), 'P': carm.P.tolist(),
        **({'geometry_b': carm_b.to_dict(), 'P_b': carm_b.P.tolist()} if carm_b is not None else {}),
        'image': {'shape': [h, w], 'quantity': 'line integral -log(I / I0)',
                  'mode': 'contrast' if c.drr.contrast else 'non-contrast', 'photons_per_pixel': photons},
        'dvf': {'grid': roi.to_dict(), 'units': 'mm',
                'convention': 'Lagrangian: the preoperative tissue at x moves to x + u(x)'},
        'motion': motion,
        'displacement': {'centerlines': _stats(np.linalg.norm(cls - cl_rest, axis=-1)),
                         'mesh': _stats(np.linalg.norm(verts - mesh_rest, axis=-1))},
        'anatomy': 'anatomy.json', 'arrays': 'testseq.npz', 'seconds': time.perf_counter() - t0}
    write_json_atomic(out / 'manifest.json', manifest)
    return manifest


def load_test_sequence(out_dir: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(manifest, arrays) of a sequence written by :func:`build_test_sequence`."""
    d = Path(out_dir)
    try:
        manifest = json.loads((d / 'manifest.json').read_text())
    except FileNotFoundError:
        raise ValueError(f'{d / "manifest.json"} not found: not a test-sequence folder') from None
    if manifest.get('format') != FORMAT:
        raise ValueError(f'{d}: format {manifest.get("format")!r}, expected {FORMAT!r}')
    with np.load(d / 'testseq.npz') as z:
        arrays = {k: z[k] for k in z.files}
    return manifest, arrays


def patient_sequence_config(base: BreathingSequenceConfig, patient) -> BreathingSequenceConfig:
    """``base`` with the noise seed of ``patient`` (its reserved test seed)."""
    return dataclasses.replace(base, seed=patient.seed)


def patient_sequence_is_current(seq_dir: str | Path, patient, config: BreathingSequenceConfig) -> bool:
    """Whether ``seq_dir`` holds the sequence :func:`build_patient_sequence` would write for these inputs."""
    d = Path(seq_dir)
    try:
        manifest = json.loads((d / 'manifest.json').read_text())
    except (OSError, ValueError):
        return False
    return (manifest.get('format') == FORMAT and (d / 'testseq.npz').is_file()
            and manifest.get('config') == config.to_dict()
            and manifest.get('motion', {}).get('patient') == patient.to_dict())


def ensure_patient_sequences(root: str | Path, patients: list, base: BreathingSequenceConfig,
                             progress: bool = True) -> list[tuple[Path, bool]]:
    """``root/<index>/`` for each patient, rendered unless already there with the same configuration and patient
    (the manifest records both); returns (folder, rendered now) per patient."""
    from guidewire_sim.core.anatomy.motion_models import BreathingField
    base_field, out = None, []
    for p in patients:
        d = Path(root) / str(p.index)
        config = patient_sequence_config(base, p)
        if patient_sequence_is_current(d, p, config):
            out.append((d, False))
            continue
        if base_field is None:
            base_field = BreathingField.from_ct()
        build_patient_sequence(d, p, config, progress=progress, base_field=base_field)
        out.append((d, True))
    return out
