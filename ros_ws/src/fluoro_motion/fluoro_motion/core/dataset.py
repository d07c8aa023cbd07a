"""Training pairs (deformed non-contrast DRR, displacement field) for the motion network (paper II-B.2).

Every sample: a random diffeomorphic field (:mod:`fluoro_motion.core.random_fields`) on the *field grid* (8 mm,
covering the CT and the ROI), the non-contrast CT deformed by it and rendered for the fixed C-arm pose
(:data:`MOTION_VIEW`, lateral by default; :class:`guidewire_sim.core.imaging.drr.SlabProjector`), optionally a
guidewire along a random hepatic-vein path moved with the tissue, optionally quantum noise at a random dose;
the target is the field on the *ROI grid* (a sub-block of the field grid, so its values are exactly those the
renderer used).

Resolution, chosen for a 2-core CPU (issue 5 trains on it within a session): images 128 x 128 (the default
256 x 256 C-arm binned 2 x 2: 2.4 mm pixels, ~1.6 mm at the isocenter, rendered with 2 x 2 sub-rays per pixel),
DVF 32^3 at 8 mm: a 248 mm cube centred on the C-arm isocenter ((-84, -104, -359) to (164, 144, -111) mm), about
the field of view (205 mm wide at the isocenter), holding the liver but for the tip of its left lobe, and the
hepatic vein tree (92 x 68 x 70 mm) well inside. A sample is 32 KB of image and 192 KB of DVF (float16), 18,000 samples
4.0 GB. The random fields are smooth (kernel sigma >= 25 mm = 3 grid steps), so 8 mm loses little of them.

Files in the output folder: ``manifest.json`` (format ``fluoro-motion-dataset/1``: seed, the whole
configuration, C-arm geometry with ``P``, both grids, ranges, per-shard sample counts) and ``shard_NNNNN.npz``
(uncompressed): ``images`` (n, H, W) float16 line integrals ``-log(I / I0)``, ``dvf`` (n, 3, nz, ny, nx) float16 mm
(components x, y, z; ``dvf[s, c, k, j, i]`` at ``origin + (i, j, k) * spacing``), ``index`` (n,) global sample
numbers, and per-sample ``scale``, ``control_points``, ``max_displacement_mm`` and ``mean_displacement_mm`` (over
the ROI), ``min_jacobian``, ``redraws``, ``halvings``, ``dose_per_mm2`` (0: noise-free), ``wire`` (bool), ``prior``
(bool: drawn from the breathing prior, :mod:`fluoro_motion.core.breathing_prior`, whose whole 3D field is a
target) and ``perturbed`` (the scale of the random field added to a prior sample, 0: none).
Displacement convention: Lagrangian, the preoperative tissue at ``x`` moves to ``x + u(x)``.

Reproducible: shard ``i`` draws from ``SeedSequence([seed, i])`` whatever the number of workers; resumable:
finished shards (file present with the right count) are skipped; files are written to a temporary name and renamed.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from guidewire_sim.core.imaging.carm import CArm, CArmConfig
from guidewire_sim.core.imaging.drr import DRRConfig, GridSpec, SlabProjector, ct_attenuation
from guidewire_sim.core.imaging.fluoro_image import (
    WireImageConfig,
    photons_per_pixel,
    quantum_noise,
    wire_line_integral,
)
from guidewire_sim.core.imaging.frames import ROI_SPACING_MM, field_grid, roi_grid

from .breathing_prior import BreathingPrior, BreathingPriorConfig
from .random_fields import RandomFieldConfig, RandomFieldGenerator

log = logging.getLogger(__name__)

FORMAT = 'fluoro-motion-dataset/1'
#: C-arm pose of the motion network: lateral (LAO 90 deg, the beam along the patient's left-right axis). A single
#: frame cannot see motion along its rays; breathing moves the liver mostly inferior-superior and antero-posterior
#: (the test sequence: mean |IS| 9.8 mm, |AP| 4.3 mm, |LR| 1.0 mm), so a frontal (AP) view would leave 4.3 mm of
#: unobservable motion on the table, a lateral view only the 1.0 mm of LR motion.
MOTION_VIEW = CArmConfig(lao_deg=90.0)
#: box (lo, hi) mm where the random fields' control points lie and over which their velocity is normalised to
#: ``|s| A``: the liver's hepatic-vein tree (bounds (-11, -28, -273) to (88, 47, -196) mm) with ~30 mm of margin.
#: Normalising over the whole 248 mm ROI instead left the veins with a mean |u| of ~1.8 mm per axis (p90 ~4.5 mm,
#: 1 % of samples above 8 mm IS), far below the breathing test motion (9.8 mm IS on average).
FOCUS_BOX_MM = ((-40.0, -60.0, -305.0), (120.0, 80.0, -165.0))


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines the samples (recorded in the manifest; a resume must match it)."""

    seed: int = 0
    shard_size: int = 250
    image_binning: int = 2                      #: of the default 256 x 256 detector: 2 -> 128 x 128
    carm: CArmConfig = MOTION_VIEW
    drr: DRRConfig = DRRConfig(oversample=2)
    field: RandomFieldConfig = RandomFieldConfig()
    wire_probability: float = 0.5
    noise_probability: float = 0.9
    dose_range_per_mm2: tuple[float, float] = (1.0e5, 1.6e6)   #: log-uniform (default frame dose 4e5)
    wire: WireImageConfig = WireImageConfig()
    wire_min_length_mm: float = 20.0            #: inserted length beyond the insertion point, uniform up to a leaf
    wire_proximal_mm: float = 200.0             #: wire drawn back along the insertion direction (IVC, heart)
    focus_box_mm: tuple | None = FOCUS_BOX_MM   #: control points and normalisation box (None: the whole ROI)
    #: multiply the random velocity by the sliding weight map of the CT (guidewire_sim.core.anatomy.motion_models:
    #: 0 at the bones and under the skin, 1 deep in the body): the skeleton and body wall do not deform
    static_bones: bool = True
    #: share of samples from the physiological breathing prior (issue 40), the rest random fields; 0: the paper's
    #: random fields only (stages 1-3 of the shipped weights). Prior samples carry ``prior = True``: their whole 3D
    #: field is a training target, along the rays too
    prior: BreathingPriorConfig = BreathingPriorConfig()
    #: a second C-arm (biplane, issue 40; None: one view): every sample is rendered in it too (``images_b``), with
    #: the same field, wire and dose and its own noise
    carm_b: CArmConfig | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f'seed must be a non-negative integer, got {self.seed!r}')
        if not (isinstance(self.shard_size, int) and 1 <= self.shard_size <= 100_000):
            raise ValueError(f'shard_size must be an integer in [1, 100000], got {self.shard_size!r}')
        self.carm.binned(self.image_binning)     # validates the binning
        if self.carm_b is not None:
            self.carm_b.binned(self.image_binning)
        for name in ('wire_probability', 'noise_probability'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'{name} must be in [0, 1]')
        lo, hi = self.dose_range_per_mm2
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f'dose_range_per_mm2 must satisfy 0 < lo <= hi, got {self.dose_range_per_mm2}')
        if not (self.wire_min_length_mm > 0 and self.wire_proximal_mm >= 0):
            raise ValueError('wire_min_length_mm must be > 0 and wire_proximal_mm >= 0')
        if self.focus_box_mm is not None:
            box = np.asarray(self.focus_box_mm, float)
            if box.shape != (2, 3) or not np.all(np.isfinite(box)) or not np.all(box[1] > box[0]):
                raise ValueError(f'focus_box_mm must be ((lo x, y, z), (hi x, y, z)) with lo < hi, got '
                                 f'{self.focus_box_mm}')

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def config_from_dict(d: dict) -> DatasetConfig:
    """Inverse of :meth:`DatasetConfig.to_dict` (sections or fields absent from ``d`` take their defaults)."""
    def tup(v):
        return tuple(tup(x) for x in v) if isinstance(v, list) else v
    d = dict(d)
    sub = {'carm': CArmConfig, 'drr': DRRConfig, 'field': RandomFieldConfig, 'wire': WireImageConfig,
           'prior': BreathingPriorConfig}
    for key, cls in sub.items():
        if key in d:
            d[key] = cls(**{k: tup(v) for k, v in d[key].items()})
    if d.get('carm_b') is not None:
        d['carm_b'] = CArmConfig(**{k: tup(v) for k, v in d['carm_b'].items()})
    return DatasetConfig(**{k: tup(v) for k, v in d.items()})


# ============================================================================================ wire paths
def wire_paths(tree, proximal_mm: float) -> list[tuple[np.ndarray, float]]:
    """Root-to-leaf polylines of a ``VesselTree`` along which a wire may lie: ``(points (M, 3), s0)`` with the
    wire coming ``proximal_mm`` from outside along the insertion direction; ``s0`` is the arc length of the
    insertion point on the polyline."""
    ins, d = np.asarray(tree.insertion.point, float), np.asarray(tree.insertion.direction, float)
    parents = {b.parent for b in tree.branches}
    out = []
    for leaf in (b.id for b in tree.branches if b.id not in parents):
        path = tree.branch_path(leaf)
        root = tree.branch(path[0]).points
        k = int(np.argmin(np.linalg.norm(root - ins, axis=1)))
        pieces = [ins - np.linspace(proximal_mm, 0.0, max(2, int(proximal_mm // 2) + 1))[:, None] * d]
        start = k + 1
        for pos, bid in enumerate(path):
            pts = tree.branch(bid).points
            if pos + 1 < len(path):
                j = tree.junction_of(path[pos + 1])
                pieces.append(pts[start:j.index + 1])
                pieces.append(j.point[None])
            else:
                pieces.append(pts[start:])
            start = 1
        poly = np.concatenate([p for p in pieces if len(p)])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-6])
        out.append((poly[keep], float(proximal_mm)))
    return out


def truncate_polyline(points: np.ndarray, length_mm: float) -> np.ndarray:
    """The first ``length_mm`` of a polyline (N, 3)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if length_mm >= s[-1]:
        return points.copy()
    k = int(np.searchsorted(s, length_mm))
    t = (length_mm - s[k - 1]) / seg[k - 1]
    return np.vstack([points[:k], points[k - 1] + t * (points[k] - points[k - 1])])


# ============================================================================================ sample generation
def field_generator(config: DatasetConfig, fgrid: GridSpec, roi: GridSpec) -> RandomFieldGenerator:
    """The random-field generator of the dataset: ``config.field`` on ``fgrid``, kernels placed and normalised in
    the focus box clipped to the ROI (the whole ROI if ``focus_box_mm`` is None), with the CT's sliding weight map
    ``w`` when ``static_bones``."""
    lo = np.asarray(roi.origin_mm)
    hi = lo + (np.array(roi.shape_xyz) - 1) * ROI_SPACING_MM
    weight = None
    if config.static_bones:
        from guidewire_sim.core.anatomy.motion_models import sliding_weight_map
        from guidewire_sim.core.imaging.ct import load_ct
        wmap = sliding_weight_map(load_ct())
        weight = np.clip(wmap(fgrid.points_mm().reshape(-1, 3)), 0.0, 1.0).reshape(fgrid.shape_zyx)
    region_lo, region_hi = lo, hi
    if config.focus_box_mm is not None:
        box = np.asarray(config.focus_box_mm, float)
        region_lo, region_hi = np.maximum(box[0], lo), np.minimum(box[1], hi)
    return RandomFieldGenerator(fgrid, region_lo, region_hi, config.field, velocity_weight=weight)


class SampleMaker:
    """Everything a worker needs (renderer, field generator, wire paths), built once."""

    def __init__(self, config: DatasetConfig, paths: list[tuple[np.ndarray, float]] | None = None) -> None:
        self.config = c = config
        self.carm = CArm(c.carm.binned(c.image_binning))
        vol = ct_attenuation(c.drr)
        self.projector = SlabProjector(self.carm, vol, c.drr)
        self.carm_b = self.projector_b = None
        if c.carm_b is not None:
            self.carm_b = CArm(c.carm_b.binned(c.image_binning))
            self.projector_b = SlabProjector(self.carm_b, vol, c.drr)
        #: photons per pixel at a dose of 1 /mm^2, per view (the noise scales with the dose)
        self._photons_scale = [photons_per_pixel(carm, 1.0) for carm in (self.carm, self.carm_b) if carm is not None]
        self.roi = roi_grid(c.carm.isocenter_mm)
        self.field_grid = field_grid(vol.corners_mm(), self.roi)
        self.fields = field_generator(c, self.field_grid, self.roi)
        lo = np.asarray(self.roi.origin_mm)
        off = np.rint((lo - np.asarray(self.field_grid.origin_mm)) / ROI_SPACING_MM).astype(int)
        nx, ny, nz = self.roi.shape_xyz
        self._crop = (slice(None), slice(off[2], off[2] + nz), slice(off[1], off[1] + ny), slice(off[0], off[0] + nx))
        self.paths = paths if paths is not None else []
        self.prior = None
        if c.prior.probability > 0:
            flow = self.fields.flow
            self.prior = BreathingPrior(self.field_grid, c.prior, c.seed, perturb=lambda r: self.fields.sample(r).dvf,
                                        jacobian=lambda u: float(flow.jacobian_determinant(u).min()))

    def _field(self, rng: np.random.Generator) -> tuple[object, dict]:
        """(DisplacementGrid, per-sample record) from the prior or the random fields; with no prior the draws are
        exactly those of the datasets before it (no extra random number)."""
        if self.prior is not None and rng.random() < self.config.prior.probability:
            dvf, rec = self.prior.sample(rng)
            return dvf, {'scale': 0.0, 'control_points': 0, 'min_jacobian': rec['min_jacobian'], 'redraws': 0,
                         'halvings': 0, 'prior': True, 'perturbed': rec['perturbed']}
        f = self.fields.sample(rng)
        return f.dvf, {'scale': f.params.scale, 'control_points': len(f.params.centers_mm),
                       'min_jacobian': f.min_jacobian, 'redraws': f.redraws, 'halvings': f.halvings,
                       'prior': False, 'perturbed': 0.0}

    def sample(self, rng: np.random.Generator, gen: torch.Generator, gen_b: torch.Generator | None = None) -> dict:
        """One sample; ``gen`` draws the first view's noise, ``gen_b`` the second's (biplane; its own stream, so
        the first view's frames are those of a single-view dataset of the same seed)."""
        c = self.config
        dvf, record = self._field(rng)
        views = [(self.carm, self.projector)] + ([(self.carm_b, self.projector_b)] if self.carm_b else [])
        imgs = [projector.render(dvf) for _, projector in views]
        wire = bool(self.paths) and rng.random() < c.wire_probability
        if wire:
            poly, s0 = self.paths[int(rng.integers(len(self.paths)))]
            total = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
            length = s0 + rng.uniform(min(c.wire_min_length_mm, total - s0), total - s0)
            pts = torch.tensor(truncate_polyline(poly, length), dtype=torch.float32)
            moved = (pts + dvf.sample(pts)).numpy()
            imgs = [img + wire_line_integral(carm, moved, c.wire) for img, (carm, _) in zip(imgs, views)]
        dose = 0.0
        if rng.random() < c.noise_probability:
            lo, hi = c.dose_range_per_mm2
            dose = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
            gens = [gen, gen_b if gen_b is not None else gen]
            imgs = [quantum_noise(img, dose * scale, g) for img, scale, g in zip(imgs, self._photons_scale, gens)]
        roi = dvf.values[self._crop]
        mag = roi.norm(dim=0)
        out = {'images': imgs[0].numpy().astype(np.float16), 'dvf': roi.numpy().astype(np.float16),
               'max_displacement_mm': float(mag.max()), 'mean_displacement_mm': float(mag.mean()),
               'dose_per_mm2': dose, 'wire': wire, **record}
        if len(imgs) == 2:
            out['images_b'] = imgs[1].numpy().astype(np.float16)
        return out

    def shard(self, index: int, first: int, count: int, progress=None) -> dict[str, np.ndarray]:
        """Samples ``first .. first + count - 1`` of shard ``index`` (seeded by ``[seed, index]``)."""
        ss = np.random.SeedSequence([self.config.seed, index])
        rng = np.random.default_rng(ss)
        gen = torch.Generator().manual_seed(int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))
        ss_b = np.random.SeedSequence([self.config.seed, index, 2])
        gen_b = torch.Generator().manual_seed(int(ss_b.generate_state(1, np.uint64)[0] >> np.uint64(1)))
        rows = []
        for _ in range(count):
            rows.append(self.sample(rng, gen, gen_b))
            if progress is not None:
                progress(1)
        out = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
        out['index'] = np.arange(first, first + count, dtype=np.int64)
        return out


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'wb') as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


# ============================================================================================ the dataset
def shard_name(index: int) -> str:
    return f'shard_{index:05d}.npz'


def shard_plan(samples: int, shard_size: int) -> list[tuple[int, int, int]]:
    """(index, first sample, count) of every shard."""
    return [(i, f, min(shard_size, samples - f)) for i, f in enumerate(range(0, samples, shard_size))]


def shard_is_complete(path: Path, count: int) -> bool:
    try:
        with np.load(path) as z:
            return z['index'].shape == (count,) and z['images'].shape[0] == count and z['dvf'].shape[0] == count
    except (OSError, ValueError, KeyError, EOFError):
        return False


def base_manifest(config: DatasetConfig, samples: int) -> dict:
    c = config
    carm = CArm(c.carm.binned(c.image_binning))
    roi = roi_grid(c.carm.isocenter_mm)
    return {'format': FORMAT, 'samples': samples, 'seed': c.seed, 'shard_size': c.shard_size,
            'config': c.to_dict(), 'geometry': carm.to_dict(), 'P': carm.P.tolist(),
            **({'geometry_b': CArm(c.carm_b.binned(c.image_binning)).to_dict(),
                'P_b': CArm(c.carm_b.binned(c.image_binning)).P.tolist()} if c.carm_b is not None else {}),
            'image': {'shape': list(carm.shape), 'dtype': 'float16', 'quantity': 'line integral -log(I / I0)',
                      'mode': 'contrast' if c.drr.contrast else 'non-contrast', 'renderer': 'SlabProjector'},
            'dvf': {'grid': roi.to_dict(), 'dtype': 'float16', 'units': 'mm',
                    'convention': 'Lagrangian: the preoperative tissue at x moves to x + u(x)'},
            'ranges': {'max_amplitude_mm': c.field.max_amplitude_mm, 'focus_box_mm': c.focus_box_mm,
                       'static_bones': c.static_bones,
                       'sigma_mm': list(c.field.sigma_mm),
                       'control_points': list(c.field.control_points), 'global_scale': [-1.0, 1.0],
                       'dose_per_mm2': list(c.dose_range_per_mm2), 'wire_probability': c.wire_probability,
                       'noise_probability': c.noise_probability, 'prior_probability': c.prior.probability},
            'shards': []}


def read_manifest(out_dir: str | Path) -> dict:
    path = Path(out_dir) / 'manifest.json'
    try:
        m = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f'{path} not found: not a dataset folder') from None
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path} is not valid JSON: {exc}') from None
    if m.get('format') != FORMAT:
        raise ValueError(f'{path}: format {m.get("format")!r}, expected {FORMAT!r}')
    return m


def load_shard(out_dir: str | Path, index: int) -> dict[str, np.ndarray]:
    """All arrays of one shard."""
    with np.load(Path(out_dir) / shard_name(index)) as z:
        return {k: z[k] for k in z.files}


_WORKER: dict = {}


def _init_worker(config_dict: dict, paths, queue) -> None:
    torch.set_num_threads(1)
    _WORKER['maker'] = SampleMaker(config_from_dict(config_dict), paths)
    _WORKER['queue'] = queue


def _run_shard(task: tuple[int, int, int, str]) -> dict:
    index, first, count, out_dir = task
    maker: SampleMaker = _WORKER['maker']
    q = _WORKER['queue']
    t0 = time.perf_counter()
    arrays = maker.shard(index, first, count, progress=(lambda n: q.put(n)) if q is not None else None)
    save_npz_atomic(Path(out_dir) / shard_name(index), arrays)
    return {'index': index, 'file': shard_name(index), 'first': first, 'samples': count,
            'seconds': time.perf_counter() - t0, 'redraws': int(arrays['redraws'].sum()),
            'halvings': int(arrays['halvings'].sum())}


def generate_dataset(out_dir: str | Path, samples: int, config: DatasetConfig = DatasetConfig(), workers: int = 2,
                     progress: bool = True) -> dict:
    """Write (or complete) the dataset in ``out_dir``; returns a summary. ``workers`` = 0 runs in this process."""
    if not (isinstance(samples, int) and samples >= 1):
        raise ValueError(f'samples must be a positive integer, got {samples!r}')
    if not (isinstance(workers, int) and 0 <= workers <= 64):
        raise ValueError('workers must be an integer in [0, 64]')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = base_manifest(config, samples)
    mpath = out / 'manifest.json'
    if mpath.exists():
        old = read_manifest(out)
        if old.get('config') != manifest['config'] or old.get('samples') != samples:
            raise ValueError(f'{out} holds a dataset with another configuration or size; choose a new --out')
        done = {s['index']: s for s in old.get('shards', [])}
    else:
        done = {}
    plan = shard_plan(samples, config.shard_size)
    finished, todo = [], []
    for index, first, count in plan:
        if shard_is_complete(out / shard_name(index), count):
            finished.append(done.get(index, {'index': index, 'file': shard_name(index), 'first': first,
                                             'samples': count}))
        else:
            todo.append((index, first, count, str(out)))
    skipped = len(finished)

    def save_manifest() -> None:
        manifest['shards'] = sorted(finished, key=lambda s: s['index'])
        manifest['complete'] = len(finished) == len(plan)
        manifest['samples_written'] = int(sum(s['samples'] for s in finished))
        write_json_atomic(mpath, manifest)

    save_manifest()
    t0 = time.perf_counter()
    n_todo = int(sum(t[2] for t in todo))
    bar = None
    if progress and n_todo:
        from tqdm import tqdm
        bar = tqdm(total=n_todo, unit='sample', desc='motion dataset', dynamic_ncols=True)
    try:
        if todo:
            paths = _wire_paths_for(config)
            if workers == 0:
                _init_worker(config.to_dict(), paths, None)
                for task in todo:
                    info = _run_shard(task)
                    finished.append(info)
                    save_manifest()
                    if bar is not None:
                        bar.update(info['samples'])
            else:
                _run_pool(todo, config, paths, workers, finished, save_manifest, bar)
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    return {'out': str(out), 'samples': samples, 'shards': len(plan), 'shards_written': len(plan) - skipped,
            'shards_skipped': skipped, 'samples_generated': n_todo, 'seconds': seconds,
            'samples_per_s': n_todo / seconds if n_todo and seconds > 0 else None,
            'redraws': int(sum(s.get('redraws', 0) for s in finished)),
            'halvings': int(sum(s.get('halvings', 0) for s in finished)), 'workers': workers,
            'manifest': str(mpath)}


def _wire_paths_for(config: DatasetConfig):
    if config.wire_probability <= 0:
        return []
    from guidewire_sim.core.scenes import build_tree
    return wire_paths(build_tree('liver'), config.wire_proximal_mm)


def _run_pool(todo, config, paths, workers, finished, save_manifest, bar) -> None:
    import multiprocessing as mp
    import queue as queue_mod
    ctx = mp.get_context('spawn')
    q = ctx.Queue()
    with ctx.Pool(min(workers, len(todo)), initializer=_init_worker, initargs=(config.to_dict(), paths, q)) as pool:
        pending = pool.imap_unordered(_run_shard, todo)
        remaining = len(todo)
        while remaining:
            try:
                info = pending.next(timeout=0.2)
            except mp.TimeoutError:
                info = None
            while True:
                try:
                    n = q.get_nowait()
                except queue_mod.Empty:
                    break
                if bar is not None:
                    bar.update(n)
            if info is not None:
                finished.append(info)
                save_manifest()
                remaining -= 1
