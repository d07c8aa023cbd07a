"""The motion network of paper II-B / Fig. 4: 2D encoder -> back-projection -> 3D decoder -> displacement field.

* **Encoder** (fully convolutional, 2D): one stage per entry of ``encoder_channels``; each stage halves the image
  (3x3 convolution, stride 2, padding 1) and doubles the features (96 -> 192 -> 384 by default: the paper's first
  layer has 96 filters), optionally followed by stride-1 3x3 convolutions; batch norm + ReLU after each. A 1x1 head
  maps to ``depth_bins * features`` channels (depth-major, see :mod:`fluoro_motion.core.backproject`).
  Every convolution is centred (3x3, padding 1), so feature cell ``m`` is centred on image pixel ``stride * m``:
  the back-projection uses ``feature_offset_px = 0``.
* **Back-projection** (Fig. 5) onto the DVF grid coarsened by ``2 ** (len(decoder_channels) - 1)``, with
  ``features = decoder_channels[0]``, zero outside the view frustum.
* **Decoder** (3D, the encoder reversed): each stage doubles the grid (``ConvTranspose3d(kernel 2, stride 2)``, so
  coarse voxel ``i`` becomes fine voxels ``2i, 2i + 1``, matching :meth:`VoxelGrid.coarsened`) and halves the
  features, then 3x3x3 convolutions; the last layer (1x1x1 by default) maps the 12 feature maps to the 3-channel
  displacement field (mm, torch layout (B, 3, nz, ny, nx)), scaled by ``output_scale_mm``.

Default size (128 x 128 image -> 32^3 DVF): the encoder ends at 16 x 16 x 384 = 16 depth bins x 24 features,
back-projected onto the 16^3 half-resolution grid, so the ray-space volume (16 x 16 x 16 cells) is sampled about
once per cell (a coarser back-projection grid, e.g. 8^3 with 48 features, would discard most of it); one decoder
stage (24 -> 12 features) brings it to 32^3. A 32^3 grid over a ~250 mm box (~8 mm voxels) resolves smooth
breathing fields (trilinear error ~ h^2 |u''| / 8, well below 1 mm for kernels of >= 20 mm); 40^3 / 48^3 cost
~1.4x / ~2x the inference CPU time and ~1.7x / ~3x the training time (measured on the project's 2-core machine).

Speed note: for batch-1 inputs whose ``C * D * H`` is at most 20,480 (e.g. 12 channels on a 40^3 grid) PyTorch's
CPU heuristic picks its unvectorised "slow_conv3d" (measured 55 ms instead of 4 ms for 12 -> 12 channels at 40^3 on
one core); :class:`Conv3d` calls the oneDNN (mkldnn) convolution directly on CPU float32 (same result to float
round-off, autograd supported).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fluoro_motion.core.backproject import BackProjection, RaySpace
from fluoro_motion.core.field_sampling import VoxelGrid

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MotionNetConfig:
    """Architecture of :class:`MotionNet` (the geometry, ``P`` and the DVF grid, is given to the model itself).

    ``image_hw`` (H, W) px, divisible by ``2 ** len(encoder_channels)``; ``grid_shape`` (nx, ny, nz) of the DVF,
    divisible by ``2 ** (len(decoder_channels) - 1)``; ``encoder_channels`` per stride-2 stage;
    ``encoder_extra_convs`` stride-1 3x3 convolutions per encoder stage (same length); ``depth_bins`` ray-space
    depth bins; ``decoder_channels``: back-projected features, then one x2 up-sampling stage per further entry,
    the last entry being the feature maps of the final layer (12 in the paper); ``decoder_convs`` 3x3x3
    convolutions per decoder level; ``output_kernel`` (1 or 3) of the last layer (1: the spatial mixing is done by
    the preceding 3x3x3 convolutions; a 3x3x3 layer with 3 outputs costs as much as a 12 -> 12 one);
    ``encoder_width`` / ``decoder_width`` multiply every channel count;
    ``output_scale_mm`` scales the last layer; ``normalize_input``: standardise each image (zero mean, unit std),
    which makes the network indifferent to dose and display scaling.
    """

    image_hw: tuple[int, int] = (128, 128)
    grid_shape: tuple[int, int, int] = (32, 32, 32)
    encoder_channels: tuple[int, ...] = (96, 192, 384)
    encoder_extra_convs: tuple[int, ...] = (0, 0, 1)
    depth_bins: int = 16
    decoder_channels: tuple[int, ...] = (24, 12)
    decoder_convs: int = 1
    output_kernel: int = 1
    encoder_width: float = 1.0
    decoder_width: float = 1.0
    output_scale_mm: float = 10.0
    normalize_input: bool = True
    #: 1: one C-arm view (the paper); 2: biplane, a second C-arm with its own encoder and back-projection, the two
    #: CT-space volumes averaged where both views see a voxel (issue 40)
    views: int = 1

    def __post_init__(self):
        for name in ('image_hw', 'grid_shape', 'encoder_channels', 'encoder_extra_convs', 'decoder_channels'):
            value = getattr(self, name)
            if not all(float(v).is_integer() for v in value):
                raise ValueError(f'{name} must be integers, got {value}')
            object.__setattr__(self, name, tuple(int(v) for v in value))
        if len(self.image_hw) != 2 or len(self.grid_shape) != 3:
            raise ValueError('image_hw needs 2 entries (H, W) and grid_shape 3 (nx, ny, nz)')
        if not self.encoder_channels or min(self.encoder_channels) < 1:
            raise ValueError(f'encoder_channels must be non-empty integers >= 1, got {self.encoder_channels}')
        if len(self.encoder_extra_convs) != len(self.encoder_channels) or min(self.encoder_extra_convs) < 0:
            raise ValueError('encoder_extra_convs needs one integer >= 0 per encoder stage')
        if len(self.decoder_channels) < 1 or min(self.decoder_channels) < 1:
            raise ValueError(f'decoder_channels must be non-empty integers >= 1, got {self.decoder_channels}')
        if int(self.depth_bins) != self.depth_bins or self.depth_bins < 1 or self.decoder_convs < 0:
            raise ValueError('depth_bins must be an integer >= 1 and decoder_convs >= 0')
        if self.views not in (1, 2):
            raise ValueError(f'views must be 1 or 2, got {self.views!r}')
        if self.output_kernel not in (1, 3):
            raise ValueError(f'output_kernel must be 1 or 3, got {self.output_kernel}')
        if not (self.encoder_width > 0 and self.decoder_width > 0 and self.output_scale_mm > 0):
            raise ValueError('encoder_width, decoder_width and output_scale_mm must be > 0')
        if any(v < 1 or v % self.encoder_stride for v in self.image_hw):
            raise ValueError(f'image_hw {self.image_hw} must be divisible by the encoder stride {self.encoder_stride}')
        if any(v < 1 or v % self.decoder_factor for v in self.grid_shape):
            raise ValueError(f'grid_shape {self.grid_shape} must be divisible by the decoder up-sampling factor '
                             f'{self.decoder_factor}')

    @property
    def encoder_stride(self) -> int:
        return 2 ** len(self.encoder_channels)

    @property
    def decoder_factor(self) -> int:
        return 2 ** (len(self.decoder_channels) - 1)

    @property
    def encoder_widths(self) -> tuple[int, ...]:
        return tuple(max(1, round(c * self.encoder_width)) for c in self.encoder_channels)

    @property
    def decoder_widths(self) -> tuple[int, ...]:
        return tuple(max(1, round(c * self.decoder_width)) for c in self.decoder_channels)

    @property
    def backprojected_features(self) -> int:
        return self.decoder_widths[0]

    def ray_space(self) -> RaySpace:
        """Ray-space geometry of the encoder output (centred convolutions: feature offset 0)."""
        return RaySpace(image_hw=self.image_hw, depth_bins=self.depth_bins, feature_stride=self.encoder_stride,
                        feature_offset_px=0.0)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that always uses oneDNN on CPU float32 (see the module docstring's speed note)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (x.device.type == 'cpu' and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()
                and self.padding_mode == 'zeros' and isinstance(self.padding, tuple)):
            return torch.mkldnn_convolution(x.contiguous(), self.weight, self.bias, self.padding, self.stride,
                                            self.dilation, self.groups)
        return super().forward(x)


def prepare_image(config: MotionNetConfig, image: torch.Tensor) -> torch.Tensor:
    """(B, V, H, W) (V = ``config.views``; (B, H, W) for one view) -> (B, V, H, W), each view standardised if
    ``config.normalize_input``; a ``ValueError`` for any other shape."""
    if image.dim() == 3 and config.views == 1:
        image = image.unsqueeze(1)
    if image.dim() != 4 or image.shape[1] != config.views or tuple(image.shape[2:]) != config.image_hw:
        raise ValueError(f'image must be (B, {config.views}, {config.image_hw[0]}, {config.image_hw[1]}), '
                         f'got {tuple(image.shape)}')
    if not config.normalize_input:
        return image
    mean = image.mean(dim=(2, 3), keepdim=True)
    std = image.std(dim=(2, 3), keepdim=True)
    return (image - mean) / (std + 1e-6)


def _conv2d_block(c_in: int, c_out: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True)]


def _conv3d_block(c_in: int, c_out: int) -> list[nn.Module]:
    return [Conv3d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm3d(c_out), nn.ReLU(inplace=True)]


def _encoder(config: MotionNetConfig) -> tuple[nn.Sequential, nn.Conv2d]:
    """One view's 2D encoder and its 1x1 head."""
    layers: list[nn.Module] = []
    c_prev = 1
    for c, extra in zip(config.encoder_widths, config.encoder_extra_convs):
        layers += _conv2d_block(c_prev, c, 2)
        for _ in range(extra):
            layers += _conv2d_block(c, c, 1)
        c_prev = c
    return nn.Sequential(*layers), nn.Conv2d(c_prev, config.depth_bins * config.decoder_widths[0], 1)


def fuse_views(volumes: list[torch.Tensor], frusta: list[torch.Tensor]) -> torch.Tensor:
    """CT-space volumes of the views (each zero outside its frustum) averaged over the views that see a voxel."""
    if len(volumes) == 1:
        return volumes[0]
    seen = torch.clamp(sum(f.to(volumes[0].dtype) for f in frusta), min=1.0)
    return sum(volumes) / seen


class MotionNet(nn.Module):
    """Image (B, V, H, W) (V = ``config.views``; (B, H, W) or (B, 1, H, W) for one view) -> displacement field
    (B, 3, nz, ny, nx) mm on ``grid`` (torch layout). ``P_b``: the second view's projection (biplane only); its
    encoder, head and back-projection are ``encoder_b``, ``head_b``, ``backproject_b`` (the first view's keep the
    single-view names, so single-view weights load into a biplane network's first view)."""

    def __init__(self, config: MotionNetConfig, P: np.ndarray, grid: VoxelGrid, P_b: np.ndarray | None = None):
        super().__init__()
        if tuple(grid.shape) != config.grid_shape:
            raise ValueError(f'grid shape {grid.shape} differs from config.grid_shape {config.grid_shape}')
        if (P_b is not None) != (config.views == 2):
            raise ValueError(f'a {config.views}-view network needs {"a" if config.views == 2 else "no"} second '
                             'projection matrix P_b')
        self.config, self.grid = config, grid
        dec = config.decoder_widths
        coarse = grid.coarsened(config.decoder_factor)
        self.encoder, self.head = _encoder(config)
        self.backproject = BackProjection(P, coarse, config.ray_space(), dec[0])
        if config.views == 2:
            self.encoder_b, self.head_b = _encoder(config)
            self.backproject_b = BackProjection(P_b, coarse, config.ray_space(), dec[0])
        layers = []
        for _ in range(config.decoder_convs):
            layers += _conv3d_block(dec[0], dec[0])
        for c_in, c_out in zip(dec[:-1], dec[1:]):
            layers += [nn.ConvTranspose3d(c_in, c_out, 2, stride=2, bias=False), nn.BatchNorm3d(c_out),
                       nn.ReLU(inplace=True)]
            for _ in range(config.decoder_convs):
                layers += _conv3d_block(c_out, c_out)
        self.decoder = nn.Sequential(*layers)
        # paper Fig. 4: the last layer maps the 12 feature maps to the 3-channel displacement field
        self.output = Conv3d(dec[-1], 3, config.output_kernel, padding=config.output_kernel // 2)

    def view_modules(self) -> list[tuple[nn.Module, nn.Module, BackProjection]]:
        """(encoder, head, back-projection) per view."""
        views = [(self.encoder, self.head, self.backproject)]
        if self.config.views == 2:
            views.append((self.encoder_b, self.head_b, self.backproject_b))
        return views

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = prepare_image(self.config, image)
        views = self.view_modules()
        vols = [bp(head(enc(x[:, v:v + 1]))) for v, (enc, head, bp) in enumerate(views)]
        vol = fuse_views(vols, [bp.frustum for _, _, bp in views])
        return self.output(self.decoder(vol)) * self.config.output_scale_mm


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def weights_bytes(model: nn.Module) -> int:
    """Bytes of the state dict's tensors (parameters and batch-norm statistics), what a checkpoint stores."""
    return sum(t.numel() * t.element_size() for t in model.state_dict().values())


def measure_inference_ms(model: nn.Module, repeats: int = 30, warmup: int = 5, threads: int = 1,
                         batch: int = 1) -> dict[str, float]:
    """Wall time of one eval-mode forward of a random image batch with ``threads`` torch threads (restored after).

    Returns wall times ``{'median_ms', 'min_ms', 'p90_ms'}`` and ``cpu_median_ms``, the calling thread's CPU time
    (with one torch thread all work runs on it), which leaves out time spent waiting for a busy core: on a loaded
    machine the wall median is pessimistic and ``cpu_median_ms`` is close to the time on an idle core."""
    if repeats < 1 or warmup < 0 or threads < 1:
        raise ValueError('repeats and threads must be >= 1, warmup >= 0')
    cfg = model.config
    previous, was_training = torch.get_num_threads(), model.training
    torch.set_num_threads(threads)
    model.eval()
    image = torch.rand(batch, cfg.views, *cfg.image_hw)
    times, cpu_times = [], []
    try:
        with torch.inference_mode():
            for i in range(warmup + repeats):
                t0, c0 = time.perf_counter(), time.thread_time()
                model(image)
                if i >= warmup:
                    times.append((time.perf_counter() - t0) * 1e3)
                    cpu_times.append((time.thread_time() - c0) * 1e3)
    finally:
        torch.set_num_threads(previous)
        model.train(was_training)
    arr = np.asarray(times)
    return {'median_ms': float(np.median(arr)), 'min_ms': float(arr.min()), 'p90_ms': float(np.percentile(arr, 90)),
            'cpu_median_ms': float(np.median(cpu_times))}



def measure_training_ms_per_sample(model: nn.Module, batch: int = 16, steps: int = 5, threads: int = 1) -> float:
    """Median wall time per sample of a forward + backward + Adam step on random data (``threads`` torch threads,
    restored after); the model's weights are changed, so use a throw-away model."""
    if batch < 1 or steps < 1 or threads < 1:
        raise ValueError('batch, steps and threads must be >= 1')
    cfg = model.config
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    image = torch.rand(batch, cfg.views, *cfg.image_hw)
    target = torch.randn(batch, 3, *model.grid.torch_shape)
    times = []
    try:
        for i in range(steps + 1):
            t0 = time.perf_counter()
            opt.zero_grad()
            loss = (model(image) - target).square().mean()
            loss.backward()
            opt.step()
            if i > 0:                                  # the first step allocates the optimiser state
                times.append((time.perf_counter() - t0) * 1e3 / batch)
    finally:
        torch.set_num_threads(previous)
    return float(np.median(times))
