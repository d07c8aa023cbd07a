"""Inference form of a trained :class:`~fluoro_motion.core.network.MotionNet`: same function, less time a frame.

Two changes, neither of which touches the weights on disk or training:

* **Batch norm folded** into the preceding convolution (eval mode: ``y = γ (W x - μ) / σ + β`` is one
  convolution with weights ``γ W / σ`` and bias ``β - γ μ / σ``); exact up to float round-off.
* **bfloat16 convolutions** (``precision='bf16'``) where the CPU computes them natively (oneDNN on AVX512-BF16 /
  AMX, :func:`native_bf16`): the encoder after its first layer (channels-last) and the 3D decoder run in bf16 with
  float32 accumulation. The input standardisation and the first convolution stay float32: the frame's vessel
  contrast is a small fraction of its dynamic range, and rounding the image itself to bf16 moved the shipped
  network's centerlines by 0.08-0.30 mm a frame (mean over points) against 0.03-0.06 mm with a float32 first layer,
  for 1.5 ms. The back-projection (``grid_sample``: its bf16 kernel is slower than float32 on CPU) and the last
  layer (which gives the millimetres) stay float32 as well. bf16 keeps 8 significant bits, a relative
  rounding of 2^-9 per value; what it costs in accuracy is measured on the test sequence by ``gwnav motion eval
  --precision bf16`` (it reports the TRE of the precision it times), and ``test_shipped_model.py`` bounds the
  difference to the float32 network on test frames.

``precision='auto'`` (the default everywhere) picks bf16 when :func:`native_bf16` and float32 otherwise: on a CPU
without native bf16 it is emulated and slower than float32.
"""
from __future__ import annotations

import copy
import logging
from typing import Literal

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .network import MotionNet, fuse_views, prepare_image

log = logging.getLogger(__name__)

Precision = Literal['auto', 'bf16', 'fp32']
PRECISIONS: tuple[str, ...] = ('auto', 'bf16', 'fp32')


def native_bf16() -> bool:
    """Whether oneDNN runs bfloat16 convolutions natively on this CPU."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):        # an older / other torch build: no such query, no bf16 path
        return False


def resolve_precision(precision: str) -> Literal['bf16', 'fp32']:
    """'auto' -> 'bf16' or 'fp32' for this CPU; 'bf16' and 'fp32' as given; anything else a ``ValueError``."""
    if precision not in PRECISIONS:
        raise ValueError(f'precision must be one of {PRECISIONS}, got {precision!r}')
    if precision == 'auto':
        return 'bf16' if native_bf16() else 'fp32'
    if precision == 'bf16' and not native_bf16():
        log.warning('this CPU has no native bfloat16 convolutions: bf16 inference is emulated (slow)')
    return precision


def fold_batch_norm(seq: nn.Sequential) -> nn.Sequential:
    """``seq`` with every (Conv / ConvTranspose, BatchNorm) pair replaced by one new convolution; ``seq`` must be
    in eval mode (the running statistics are folded) and is not modified."""
    if seq.training:
        raise ValueError('fold_batch_norm needs an eval-mode module (call .eval() first)')
    mods, out, i = list(seq), [], 0
    conv_types = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
    while i < len(mods):
        mod = mods[i]
        nxt = mods[i + 1] if i + 1 < len(mods) else None
        if isinstance(mod, conv_types) and isinstance(nxt, nn.modules.batchnorm._BatchNorm):
            transpose = isinstance(mod, (nn.ConvTranspose2d, nn.ConvTranspose3d))
            out.append(fuse_conv_bn_eval(mod, nxt, transpose=transpose))      # a new module
            i += 2
        else:
            out.append(mod)
            i += 1
    return nn.Sequential(*out)


class InferenceMotionNet(nn.Module):
    """Eval-only copy of a :class:`MotionNet`: image (B, V, H, W) (or (B, H, W), one view) -> field
    (B, 3, nz, ny, nx) mm, float32 out whatever the precision inside. The source network is not modified."""

    def __init__(self, model: MotionNet, precision: Precision = 'auto'):
        super().__init__()
        self.precision = resolve_precision(precision)
        model = copy.deepcopy(model).eval()            # the source network stays float32 and trainable
        self.config, self.grid = model.config, model.grid
        self.dtype = torch.bfloat16 if self.precision == 'bf16' else torch.float32
        memory = torch.channels_last if self.precision == 'bf16' else torch.contiguous_format
        self.stems, self.encoders, self.heads = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        self.backprojections = nn.ModuleList()
        for enc, head, bp in model.view_modules():
            encoder = fold_batch_norm(enc)
            first_relu = next(i for i, mod in enumerate(encoder) if isinstance(mod, nn.ReLU))
            self.stems.append(encoder[:first_relu + 1])            # first convolution + ReLU, float32
            self.encoders.append(encoder[first_relu + 1:].to(self.dtype).to(memory_format=memory))
            self.heads.append(head.to(self.dtype).to(memory_format=memory))
            self.backprojections.append(bp)
        self.decoder = fold_batch_norm(model.decoder).to(self.dtype)
        self.output = model.output
        self._memory = memory
        self.eval()
        for p in self.parameters():
            p.requires_grad_(False)

    def train(self, mode: bool = True):
        if mode:
            raise RuntimeError('InferenceMotionNet is for inference only (batch norm is folded)')
        return super().train(False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = prepare_image(self.config, image.float())                # as MotionNet.forward, float32
        vols = []
        for v, (stem, enc, head, bp) in enumerate(zip(self.stems, self.encoders, self.heads, self.backprojections)):
            feats = head(enc(stem(x[:, v:v + 1]).to(self.dtype).contiguous(memory_format=self._memory)))
            vols.append(bp(feats.float().contiguous()))
        vol = fuse_views(vols, [bp.frustum for bp in self.backprojections])
        out = self.decoder(vol.to(self.dtype))
        return self.output(out.float()) * self.config.output_scale_mm
