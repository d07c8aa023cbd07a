"""Training of the motion network (paper II-B) on a dataset written by :mod:`fluoro_motion.core.dataset`.

* **Data**: every shard is read into memory (float16, 218 KB per 128^2 / 32^3 sample: 3.9 GB for 18,000); the
  last ``val_shards`` shards are held out for validation (never trained on). An epoch visits the training
  samples in the order ``default_rng([seed, epoch]).permutation``, so a resumed run sees exactly the batches an
  uninterrupted one would.
* **Loss**: :class:`~fluoro_motion.core.loss.InPlaneMSELoss` (the paper's MSE on the components parallel to the
  image plane) over the voxels inside the view frustum (``frustum_only``; outside it the network has no input).
* **Optimiser**: Adam, linear warm-up then cosine decay to ``lr_final_fraction * lr`` over the planned steps.
* **Validation** (every ``eval_every_steps`` and at the end): RMS in-plane error over the frustum, and the in-plane
  TRE of the liver's hepatic-vein centerline points (preoperative points moved by the predicted vs the true
  field, the along-ray components dropped from both), the quantity the controller uses. With breathing-prior
  samples in the data (:mod:`.breathing_prior`) the loss takes their whole error, and the validation adds
  ``val_tre_mm`` (whole TRE on prior samples and on every sample of a biplane dataset, in-plane on the others) and
  ``val_tre_prior_mm`` (whole TRE on the prior samples). A biplane dataset (``P_b`` in its manifest, frames
  ``images_b``) trains a two-view network on the whole error of every sample, over the voxels either view sees.
  The checkpoint with the lowest ``val_tre_mm`` (prior samples or two views) or in-plane TRE (neither) is kept as
  ``best.pt``.
* **Files** in ``out_dir``: ``checkpoint.pt`` (model, optimiser, step; written atomically every
  ``checkpoint_every_steps``: an interrupted run resumes from it with the same command), ``best.pt`` and
  ``final.pt`` (model files, :mod:`fluoro_motion.core.model_io`), ``log.csv`` (one row per logged step),
  ``loss.png`` and ``training.json`` (configs, seed, timings, final validation).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from .backproject import frustum_mask, ray_directions
from .dataset import read_manifest, shard_name
from .field_sampling import VoxelGrid, sample_field
from .loss import InPlaneMSELoss
from .model_io import load_model, save_model
from .network import MotionNet, MotionNetConfig
from .train_config import TrainConfig

log = logging.getLogger(__name__)

LOG_FIELDS = ('step', 'epoch', 'samples', 'seconds', 'lr', 'train_loss_mm2', 'val_rms_inplane_mm',
              'val_tre_inplane_mm', 'val_tre_none_inplane_mm', 'val_tre_mm', 'val_tre_prior_mm')


class InMemoryDataset:
    """All shards of a dataset folder in memory: ``images`` (N, H, W), ``dvf`` (N, 3, nz, ny, nx) float16,
    split into the first shards (training) and the last ``val_shards`` (validation)."""

    def __init__(self, folder: str | Path, val_shards: int, progress: bool = False):
        self.folder = Path(folder)
        self.manifest = m = read_manifest(self.folder)
        shards = sorted(m['shards'], key=lambda s: s['index'])
        if not m.get('complete'):
            raise ValueError(f'{self.folder}: dataset is incomplete (run `gwnav motion dataset` again to finish it)')
        if len(shards) <= val_shards:
            raise ValueError(f'{self.folder}: {len(shards)} shard(s), need more than val_shards={val_shards}')
        self.P = np.asarray(m['P'], float)
        #: the second view's projection (biplane datasets), else None
        self.P_b = np.asarray(m['P_b'], float) if 'P_b' in m else None
        self.grid = VoxelGrid.from_dict(m['dvf']['grid'])
        self.image_hw = tuple(m['image']['shape'])
        it = shards
        if progress:
            from tqdm import tqdm
            it = tqdm(shards, desc='load shards', unit='shard', dynamic_ncols=True)
        images, dvf, split, prior = [], [], [], []
        for pos, s in enumerate(it):
            with np.load(self.folder / shard_name(s['index'])) as z:
                images.append(np.stack([z['images'], z['images_b']], axis=1) if self.P_b is not None
                              else z['images'][:, None])
                dvf.append(z['dvf'])
                # datasets before the breathing prior have no 'prior' array: random fields only
                prior.append(z['prior'].astype(bool) if 'prior' in z.files else np.zeros(len(z['images']), bool))
            split.append(np.full(len(images[-1]), pos >= len(shards) - val_shards))
        self.images = np.concatenate(images)
        self.dvf = np.concatenate(dvf)
        #: (N,) bool: samples of the breathing prior, whose whole 3D field is a target (along the rays too)
        self.prior = np.concatenate(prior)
        is_val = np.concatenate(split)
        self.train_index = np.flatnonzero(~is_val)
        self.val_index = np.flatnonzero(is_val)
        if self.images.shape[1:] != (self.views,) + self.image_hw or self.dvf.shape[1:] != (3,) + self.grid.torch_shape:
            raise ValueError(f'{self.folder}: arrays {self.images.shape} / {self.dvf.shape} disagree with the '
                             f'manifest (image {self.image_hw}, grid {self.grid.torch_shape})')
        if not (np.all(np.isfinite(self.images[:64])) and np.all(np.isfinite(self.dvf[:64]))):
            raise ValueError(f'{self.folder}: non-finite values in the first samples')

    @property
    def has_prior(self) -> bool:
        return bool(self.prior.any())

    @property
    def views(self) -> int:
        return 1 if self.P_b is None else 2

    def batch(self, index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, V, H, W) images, (B, 3, nz, ny, nx) fields, float32, and (B,) bool: samples whose whole error is
        a target (breathing-prior samples; every sample of a biplane dataset, which sees all three axes)."""
        idx = np.sort(np.asarray(index))
        full = np.ones(len(idx), bool) if self.views == 2 else self.prior[idx]
        return (torch.from_numpy(self.images[idx].astype(np.float32)),
                torch.from_numpy(self.dvf[idx].astype(np.float32)), torch.from_numpy(full))


def centerline_points(anatomy: str = 'liver') -> np.ndarray:
    """(N, 3) preoperative centerline points of a built-in anatomy (the validation TRE's targets)."""
    from guidewire_sim.core.scenes import build_tree
    return build_tree(anatomy).all_points()


class Validator:
    """Validation metrics of a model on fixed held-out samples (see the module docstring)."""

    def __init__(self, data: InMemoryDataset, loss: InPlaneMSELoss, samples: int, points_mm: np.ndarray,
                 batch_size: int = 16):
        self.data, self.loss, self.batch_size = data, loss, batch_size
        step = max(1, len(data.val_index) // samples)
        self.index = data.val_index[::step][:samples]
        inside = data.grid.contains(points_mm)
        self.points = torch.from_numpy(np.asarray(points_mm, float)[inside])
        rays = ray_directions(data.P, self.points.numpy())
        self.rays = torch.from_numpy(rays).float()          # (N, 3)

    def _in_plane_points(self, u: torch.Tensor) -> torch.Tensor:
        return u - (u * self.rays).sum(-1, keepdim=True) * self.rays

    @torch.no_grad()
    def __call__(self, model: MotionNet) -> dict[str, float]:
        was_training = model.training
        model.eval()
        sq, n, tre, tre0, count = 0.0, 0, 0.0, 0.0, 0
        tre_mixed, tre_prior, n_prior = 0.0, 0.0, 0
        try:
            for i in range(0, len(self.index), self.batch_size):
                index = self.index[i:i + self.batch_size]
                images, target, full = self.data.batch(index)
                prior = torch.from_numpy(self.data.prior[np.sort(index)])
                pred = model(images)
                sq += float(self.loss(pred, target)) * len(images)
                n += len(images)
                pts = self.points.float()[None].expand(len(images), -1, -1)
                u_pred = sample_field(pred, self.data.grid, pts, 'border')
                u_true = sample_field(target, self.data.grid, pts, 'border')
                in_plane = (self._in_plane_points(u_pred) - self._in_plane_points(u_true)).norm(dim=-1).mean(dim=1)
                whole = (u_pred - u_true).norm(dim=-1).mean(dim=1)
                tre += float(in_plane.sum())
                tre0 += float(self._in_plane_points(u_true).norm(dim=-1).mean(dim=1).sum())
                tre_mixed += float(torch.where(full, whole, in_plane).sum())
                tre_prior += float(whole[prior].sum())
                n_prior += int(prior.sum())
                count += len(images)
        finally:
            model.train(was_training)
        # val_tre_mm: what the loss asks for, the whole error on prior samples and the in-plane one on the others
        return {'val_rms_inplane_mm': math.sqrt(sq / n), 'val_tre_inplane_mm': tre / count,
                'val_tre_none_inplane_mm': tre0 / count, 'val_tre_mm': tre_mixed / count,
                'val_tre_prior_mm': tre_prior / n_prior if n_prior else float('nan')}


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + '.tmp')
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(dataset_dir: str | Path, out_dir: str | Path, config: TrainConfig = TrainConfig(),
          net_config: MotionNetConfig = MotionNetConfig(), max_minutes: float | None = None,
          stop_after_steps: int | None = None, progress: bool = True, command: str | None = None,
          init_from: str | Path | None = None) -> dict:
    """Train (or resume) into ``out_dir``; returns the summary also written to ``training.json``.

    ``max_minutes``: stop (with a checkpoint) after this much wall time in this call; running the same command
    again resumes; ``stop_after_steps``: likewise after this many steps in this call. A resume must use the same
    configs (checked against the checkpoint). ``init_from``: a model file whose weights start the run (fine-tuning;
    same architecture; recorded in the provenance)."""
    c = config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(c.threads)
    t_start = time.perf_counter()
    data = InMemoryDataset(dataset_dir, c.val_shards, progress=progress)
    if (tuple(net_config.image_hw) != data.image_hw or tuple(net_config.grid_shape) != data.grid.shape
            or net_config.views != data.views):
        raise ValueError(f'network config (image {net_config.image_hw}, grid {net_config.grid_shape}, '
                         f'{net_config.views} view(s)) does not match the dataset (image {data.image_hw}, grid '
                         f'{data.grid.shape}, {data.views} view(s))')
    load_s = time.perf_counter() - t_start
    torch.manual_seed(c.seed)
    model = MotionNet(net_config, data.P, data.grid, data.P_b)
    mask = None
    if c.frustum_only:      # the voxels some view sees
        mask = frustum_mask(data.P, data.grid, net_config.ray_space())
        if data.P_b is not None:
            mask = mask | frustum_mask(data.P_b, data.grid, net_config.ray_space())
    loss_fn = InPlaneMSELoss(data.P, data.grid, mask)
    validator = Validator(data, loss_fn, c.val_samples, centerline_points())
    opt = torch.optim.Adam(model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    n_train = len(data.train_index)
    steps_per_epoch = n_train // c.batch_size
    total_steps = int(math.ceil(c.epochs * steps_per_epoch))
    config_record = {'train': dataclasses.asdict(c), 'network': dataclasses.asdict(net_config),
                     'dataset': {'folder': str(Path(dataset_dir)), 'samples': int(len(data.images)),
                                 'train_samples': int(n_train), 'val_samples': int(len(data.val_index)),
                                 'seed': data.manifest['seed'], 'config': data.manifest['config'],
                                 'P': data.manifest['P'], 'grid': data.manifest['dvf']['grid']}}
    if init_from is not None:
        init_model, init_prov = load_model(init_from)
        one_to_two = (net_config.views == 2 and init_model.config.views == 1
                      and dataclasses.replace(init_model.config, views=2) == net_config)
        if init_model.config != net_config and not one_to_two:
            raise ValueError(f'{init_from}: its architecture differs from the configured network')
        if one_to_two:
            # a single-view network starts a biplane one: its encoder and head start both views (the second
            # view's back-projection has its own geometry), its decoder the fused volume
            missing, unexpected = model.load_state_dict(init_model.state_dict(), strict=False)
            if unexpected or any(not k.startswith(('encoder_b.', 'head_b.')) for k in missing):
                raise ValueError(f'{init_from}: its weights do not fit the biplane network')
            model.encoder_b.load_state_dict(init_model.encoder.state_dict())
            model.head_b.load_state_dict(init_model.head.state_dict())
        else:
            model.load_state_dict(init_model.state_dict())
        init_data = init_prov.get('dataset', {})
        # the whole chain of provenance: what made the starting weights, and on which data
        config_record['init_from'] = {'path': str(init_from), 'step': init_prov.get('step'),
                                      'views': init_model.config.views,
                                      'dataset': init_data.get('folder'), 'command': init_prov.get('command'),
                                      'dataset_seed': init_data.get('seed'),
                                      'dataset_samples': init_data.get('samples'),
                                      'dataset_config': init_data.get('config'),
                                      'validation': init_prov.get('validation'),
                                      'init_from': init_prov.get('init_from')}
    # the checkpoint kept as best.pt: on the loss's own TRE when the data have prior samples, else in-plane
    select = 'val_tre_mm' if data.has_prior or data.views == 2 else 'val_tre_inplane_mm'
    ckpt_path = out / 'checkpoint.pt'
    step, best, train_seconds = 0, math.inf, 0.0
    if ckpt_path.exists():
        ckpt = torch.load(ckpt_path, weights_only=False)
        if ckpt['config'] != json.loads(json.dumps(config_record)):
            raise ValueError(f'{ckpt_path} was written with a different configuration; use another --out or '
                             'the same options')
        model.load_state_dict(ckpt['model'])
        opt.load_state_dict(ckpt['optimizer'])
        step, best, train_seconds = ckpt['step'], ckpt['best'], ckpt['train_seconds']
        torch.set_rng_state(ckpt['torch_rng'])
        log.info('resumed from %s at step %d', ckpt_path, step)
    log_path = out / 'log.csv'
    if step == 0 or not log_path.exists():
        with open(log_path, 'w', newline='') as fh:
            csv.writer(fh).writerow(LOG_FIELDS)

    def checkpoint() -> None:
        _save_atomic({'model': model.state_dict(), 'optimizer': opt.state_dict(), 'step': step, 'best': best,
                      'train_seconds': train_seconds, 'torch_rng': torch.get_rng_state(),
                      'config': json.loads(json.dumps(config_record))}, ckpt_path)

    def provenance(kind: str, metrics: dict) -> dict:
        return {'kind': kind, 'step': step, 'epochs': step / steps_per_epoch, 'command': command,
                'seed': c.seed, 'train_seconds': train_seconds, 'validation': metrics, **config_record}

    def log_row(values: dict) -> None:
        with open(log_path, 'a', newline='') as fh:
            csv.writer(fh).writerow([values.get(k, '') for k in LOG_FIELDS])

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total_steps, initial=step, desc='motion train', unit='step', dynamic_ncols=True)
    model.train()
    running, running_n, stopped_early = 0.0, 0, False
    t_call, first_step = time.perf_counter(), step
    metrics: dict = {}
    while step < total_steps:
        if ((max_minutes is not None and (time.perf_counter() - t_call) / 60.0 >= max_minutes)
                or (stop_after_steps is not None and step - first_step >= stop_after_steps)):
            stopped_early = True
            break
        epoch, pos = divmod(step, steps_per_epoch)
        order = np.random.default_rng([c.seed, epoch]).permutation(data.train_index)
        images, target, full = data.batch(order[pos * c.batch_size:(pos + 1) * c.batch_size])
        lr = c.learning_rate(step, total_steps)
        for g in opt.param_groups:
            g['lr'] = lr
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(model(images), target, full=full if data.has_prior or data.views == 2 else None)
        if not torch.isfinite(loss):
            raise FloatingPointError(f'non-finite loss at step {step}; lower --lr')
        loss.backward()
        opt.step()
        train_seconds += time.perf_counter() - t0
        step += 1
        running += loss.item()
        running_n += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f'{float(loss):.2f}', **({'val_tre': f'{metrics["val_tre_inplane_mm"]:.2f}'}
                                                          if metrics else {}))
        row = {}
        if step % c.eval_every_steps == 0 or step == total_steps:
            metrics = validator(model)
            row.update(metrics)
            if metrics[select] < best:
                best = metrics[select]
                save_model(out / 'best.pt', model, provenance('best', metrics))
        if step % c.log_every_steps == 0 or row:
            row.update({'step': step, 'epoch': f'{step / steps_per_epoch:.4f}', 'samples': step * c.batch_size,
                        'seconds': f'{train_seconds:.1f}', 'lr': f'{lr:.3e}',
                        'train_loss_mm2': f'{running / max(1, running_n):.4f}'})
            running, running_n = 0.0, 0
            log_row(row)
        if step % c.checkpoint_every_steps == 0:
            checkpoint()
    if bar is not None:
        bar.close()
    checkpoint()
    if not stopped_early:
        metrics = validator(model)
        save_model(out / 'final.pt', model, provenance('final', metrics))
    plot_training_log(log_path, out / 'loss.png')
    summary = {'out': str(out), 'step': step, 'total_steps': total_steps, 'complete': not stopped_early,
               'epochs': step / steps_per_epoch, 'train_seconds': train_seconds,
               'seconds_per_step': train_seconds / max(1, step), 'load_seconds': load_s,
               'best_validation': best, 'selected_on': select, 'final_validation': metrics, 'command': command,
               **config_record}
    (out / 'training.json').write_text(json.dumps(summary, indent=1))
    return summary


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of ``log.csv`` as float arrays (empty cells are NaN)."""
    with open(path, newline='') as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) if r.get(k) not in (None, '') else np.nan for r in rows]) for k in LOG_FIELDS}


def plot_training_log(log_path: str | Path, png_path: str | Path) -> Path:
    """Training loss and validation TRE against epochs."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    cols = read_log(log_path)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    ok = np.isfinite(cols['train_loss_mm2'])
    a.semilogy(cols['epoch'][ok], cols['train_loss_mm2'][ok], lw=1)
    a.set_xlabel('epoch')
    a.set_ylabel('in-plane MSE (mm$^2$ per voxel)')
    a.set_title('training loss')
    a.grid(alpha=0.3)
    v = np.isfinite(cols['val_tre_inplane_mm'])
    b.plot(cols['epoch'][v], cols['val_tre_inplane_mm'][v], 'o-', label='network')
    b.plot(cols['epoch'][v], cols['val_tre_none_inplane_mm'][v], '--', color='grey', label='no correction')
    b.plot(cols['epoch'][v], cols['val_rms_inplane_mm'][v], 's-', ms=3, label='RMS in-plane error (frustum)')
    b.set_xlabel('epoch')
    b.set_ylabel('mm')
    b.set_title('validation (held-out random fields)')
    b.legend()
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)
