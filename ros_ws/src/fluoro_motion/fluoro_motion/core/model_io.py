"""Motion-network model files and inference.

A model file (``torch.save`` of a dict, format ``gwnav-motion-net/1``) holds everything needed to rebuild the
network without the dataset: the architecture (:class:`MotionNetConfig`), the C-arm projection matrix ``P`` and
the DVF grid the network was trained for, the weights (float32 ``state_dict``) and a provenance record (command,
seed, configs, validation metrics). It is loaded with ``weights_only=True`` (plain tensors and containers only).

:class:`MotionPredictor` turns a frame into a displacement field, with the network's inference form
(:mod:`fluoro_motion.core.inference`: batch norm folded, bfloat16 convolutions where the CPU has them). The
loss constrains only the components perpendicular to each voxel's projection ray (paper II-B), so the along-ray
output is unconstrained: the predictor drops it (``along_ray='zero'``), which estimates the unobservable
component by zero, the mean of the random training fields; ``'keep'`` returns the raw output. ``'auto'`` (the
default) keeps it for a biplane network (two views see every component) and drops it for one view. Breathing-prior
samples (issue 40) train a single-view network on the whole field, yet its along-ray output stays their
conditional mean, about zero: on the validation shards of the prior dataset, whole-field TRE 2.971 mm kept
against 2.972 mm dropped, and worse kept on random fields (7.39 against 7.04 mm).
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from .backproject import normalize_projection
from .dataset import DatasetConfig, config_from_dict
from .field_sampling import VoxelGrid, sample_field
from .inference import InferenceMotionNet, Precision
from .loss import InPlaneMSELoss
from .network import MotionNet, MotionNetConfig

#: the shipped weights (fluoro_motion/models/README.md has the command that made them)
SHIPPED_MODEL = Path(__file__).resolve().parents[1] / 'models' / 'motion_net.pt'
#: the shipped biplane weights (lateral + frontal C-arms, issue 40)
SHIPPED_BIPLANE_MODEL = Path(__file__).resolve().parents[1] / 'models' / 'motion_net_biplane.pt'

FORMAT = 'gwnav-motion-net/1'


def save_model(path: str | Path, model: MotionNet, provenance: dict) -> Path:
    """Write ``model`` (its config, geometry, weights) and ``provenance`` atomically."""
    path = Path(path)
    obj = {'format': FORMAT, 'config': json.loads(json.dumps(dataclasses.asdict(model.config))),
           'P': model.backproject.P.tolist(), 'grid': model.grid.to_dict(),
           **({'P_b': model.backproject_b.P.tolist()} if model.config.views == 2 else {}),
           'state_dict': {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
           'provenance': json.loads(json.dumps(provenance))}
    tmp = path.with_name(path.name + '.tmp')
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def load_model(path: str | Path) -> tuple[MotionNet, dict]:
    """(eval-mode network, provenance) from a model file; a clear ``ValueError`` for anything else."""
    path = Path(path)
    try:
        obj = torch.load(path, map_location='cpu', weights_only=True)
    except FileNotFoundError:
        raise ValueError(f'{path}: no such model file') from None
    except Exception as exc:                      # pickle / zip errors of a damaged or foreign file
        raise ValueError(f'{path}: not a readable model file ({type(exc).__name__}: {exc})') from None
    if not isinstance(obj, dict) or obj.get('format') != FORMAT:
        raise ValueError(f'{path}: not a {FORMAT} model file')
    cfg = dict(obj['config'])
    config = MotionNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
    P_b = np.asarray(obj['P_b'], float) if 'P_b' in obj else None
    try:
        model = MotionNet(config, np.asarray(obj['P'], float), VoxelGrid.from_dict(obj['grid']), P_b)
    except ValueError as exc:
        raise ValueError(f'{path}: {exc}') from None
    try:
        model.load_state_dict(obj['state_dict'])
    except RuntimeError as exc:
        raise ValueError(f'{path}: weights do not fit the stored architecture ({exc})') from None
    model.eval()
    return model, obj.get('provenance', {})


def training_data_config(provenance: dict) -> DatasetConfig:
    """The :class:`DatasetConfig` (C-arm, binning, renderer) of the data a model was trained on."""
    cfg = provenance.get('dataset', {}).get('config')
    if not cfg or 'carm' not in cfg:
        raise ValueError('the model file does not record the C-arm of its training data')
    return config_from_dict(cfg)


def same_projection(P_a: np.ndarray, P_b: np.ndarray, atol: float = 1e-6) -> bool:
    """Whether two projection matrices are the same C-arm pose (equal up to scale)."""
    return bool(np.allclose(normalize_projection(P_a), normalize_projection(P_b), atol=atol))


AlongRay = Literal['auto', 'zero', 'keep']


class MotionPredictor:
    """Frame (H, W) line integrals -> displacement field (3, nz, ny, nx) mm on ``grid`` (eval mode, no grad).

    ``model`` is the trained network (left unchanged); ``net`` its :class:`InferenceMotionNet` at ``precision``
    ('auto': bf16 where the CPU has native bf16 convolutions, else fp32), which is what :meth:`predict` runs."""

    def __init__(self, model: MotionNet, along_ray: AlongRay = 'auto', precision: Precision = 'auto'):
        if along_ray not in ('auto', 'zero', 'keep'):
            raise ValueError(f"along_ray must be 'auto', 'zero' or 'keep', got {along_ray!r}")
        if along_ray == 'auto':
            along_ray = 'keep' if model.config.views == 2 else 'zero'
        if along_ray == 'zero' and model.config.views == 2:
            raise ValueError("a biplane network sees every component: along_ray must be 'auto' or 'keep'")
        self.model = model.eval()
        self.net = InferenceMotionNet(self.model, precision)
        self.precision = self.net.precision
        self.grid: VoxelGrid = model.grid
        self.P = model.backproject.P
        #: the second view's projection (biplane), else None
        self.P_b = model.backproject_b.P if model.config.views == 2 else None
        self.along_ray = along_ray
        self._in_plane = InPlaneMSELoss(self.P, self.grid)

    @classmethod
    def load(cls, path: str | Path, along_ray: AlongRay = 'auto', precision: Precision = 'auto') -> MotionPredictor:
        return cls(load_model(path)[0], along_ray, precision)

    @property
    def image_hw(self) -> tuple[int, int]:
        return tuple(self.model.config.image_hw)

    def check_image(self, image) -> torch.Tensor:
        img = torch.as_tensor(np.asarray(image, np.float32) if not isinstance(image, torch.Tensor) else image)
        if img.dim() != 2 or tuple(img.shape) != self.image_hw:
            raise ValueError(f'image must be {self.image_hw[0]} x {self.image_hw[1]} line integrals, '
                             f'got shape {tuple(img.shape)}')
        if not torch.all(torch.isfinite(img)):
            raise ValueError('image has non-finite pixels')
        return img.float()

    @property
    def views(self) -> int:
        return int(self.model.config.views)

    @torch.inference_mode()
    def predict(self, image, image_b=None) -> torch.Tensor:
        """(H, W) -> (3, nz, ny, nx) float32 mm; a biplane network takes the second view's frame ``image_b``."""
        if (image_b is not None) != (self.views == 2):
            raise ValueError('a biplane network needs the second view\'s frame' if self.views == 2
                             else 'a single-view network takes one frame')
        frames = [self.check_image(image)] + ([self.check_image(image_b)] if image_b is not None else [])
        field = self.net(torch.stack(frames)[None])
        if self.along_ray == 'zero':
            field = self._in_plane.in_plane(field)
        return field[0]

    def displace(self, field: torch.Tensor, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) preoperative points moved by ``field``. Points outside the network's grid are not moved (blended
        to zero within one voxel of its boundary): it knows nothing there, and its border value is no estimate
        (on the unmoved CT the border moved the Y's centerlines, all outside the liver's grid, by 12-17 mm)."""
        return np.asarray(points_mm, float) + sample_field(field.double().numpy(), self.grid, points_mm, 'zeros')

    def update_tree(self, tree, field: torch.Tensor):
        """The preoperative ``VesselTree`` moved by ``field``: same ids, radii and targets' branches; points,
        insertion point and target points displaced (``guidewire-anatomy/1`` when saved); as :meth:`displace`,
        nothing outside the grid moves."""
        values = field.double().numpy()
        return tree.displaced(lambda p: sample_field(values, self.grid, np.asarray(p, float), 'zeros'))
