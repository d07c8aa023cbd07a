"""Motion network (paper Fig. 4): architecture, shapes, feature alignment, the oneDNN Conv3d, a tiny overfit."""
import dataclasses
import json
import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from fluoro_motion.core.field_sampling import VoxelGrid
from fluoro_motion.core.loss import InPlaneMSELoss
from fluoro_motion.core.network import (
    Conv3d,
    MotionNet,
    MotionNetConfig,
    measure_inference_ms,
    parameter_count,
    weights_bytes,
)

torch.set_num_threads(1)

# Tolerances and bars (one place)
CONV_RTOL = 1e-4                 # oneDNN vs reference convolution (float32 summation order)
CENTROID_ATOL_PX = 1e-4          # receptive-field centroid of a feature cell vs stride * index
WEIGHTS_LIMIT_BYTES = 20e6       # issue 5: shipped weights < 20 MB
OVERFIT_FACTOR = 10.0            # issue 5: loss drops by more than 10x on a few pairs


def pinhole(f_px, cx, cy, R, source_mm):
    K = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    return K @ R @ np.hstack([np.eye(3), -np.asarray(source_mm, float)[:, None]])


def ap_view(image_px, grid_mm=200.0):
    """AP view (camera looking anterior, rows towards -z), source 750 mm from the isocentre, the grid's box seen
    whole; returns P and a cubic grid of ``grid_mm`` around the isocentre."""
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    f_px = image_px * 750.0 / 300.0                        # 300 mm field of view at the isocentre
    P = pinhole(f_px, (image_px - 1) / 2, (image_px - 1) / 2, R, [0.0, -750.0, 0.0])
    return P, grid_mm


def tiny_config(**kw):
    base = dict(image_hw=(32, 32), grid_shape=(8, 8, 8), encoder_channels=(16, 32), encoder_extra_convs=(0, 1),
                depth_bins=4, decoder_channels=(24, 12), decoder_convs=1)
    base.update(kw)
    return MotionNetConfig(**base)


def make_model(cfg):
    P, size = ap_view(cfg.image_hw[0])
    grid = VoxelGrid.from_bounds([-size / 2] * 3, [size / 2] * 3, cfg.grid_shape)
    return MotionNet(cfg, P, grid), P, grid


@pytest.mark.unit
def test_default_architecture():
    cfg = MotionNetConfig()
    model, _, _ = make_model(cfg)
    convs = [m for m in model.encoder if isinstance(m, torch.nn.Conv2d)]
    assert convs[0].out_channels == 96                     # paper: first layer has 96 filters
    strided = [m for m in convs if m.stride == (2, 2)]
    assert [m.out_channels for m in strided] == [96, 192, 384]   # each block halves the size, doubles features
    assert model.output.in_channels == 12 and model.output.out_channels == 3   # last layer: 12 maps -> 3 channels
    # 384 encoder channels = 16 depth bins x 24 features, back-projected onto the 16^3 half-resolution grid
    assert model.backproject.grid.shape == (16, 16, 16) and model.backproject.features == 24
    assert model.backproject.ray_space.feature_hw == (16, 16) and model.head.out_channels == 384
    assert weights_bytes(model) < WEIGHTS_LIMIT_BYTES
    assert parameter_count(model) * 4 <= weights_bytes(model)
    model.eval()
    with torch.inference_mode():
        out = model(torch.rand(2, 1, 128, 128))
    assert out.shape == (2, 3, 32, 32, 32) and torch.isfinite(out).all()


@pytest.mark.unit
def test_config_and_input_validation():
    with pytest.raises(ValueError, match='divisible by the encoder stride'):
        tiny_config(image_hw=(30, 32))
    with pytest.raises(ValueError, match='divisible by the decoder'):
        tiny_config(grid_shape=(8, 8, 9))
    with pytest.raises(ValueError, match='encoder_extra_convs'):
        tiny_config(encoder_extra_convs=(0,))
    with pytest.raises(ValueError, match='output_kernel'):
        tiny_config(output_kernel=2)
    cfg = tiny_config()
    model, P, grid = make_model(cfg)
    with pytest.raises(ValueError, match='image must be'):
        model(torch.zeros(1, 1, 32, 16))
    with pytest.raises(ValueError, match='grid shape'):
        MotionNet(cfg, P, VoxelGrid.from_bounds([-100] * 3, [100] * 3, (16, 8, 8)))
    out = model(torch.rand(3, 32, 32))                     # (B, H, W) accepted
    assert out.shape == (3, 3, 8, 8, 8)
    # a checkpoint can store the config as JSON and rebuild it
    assert MotionNetConfig(**json.loads(json.dumps(dataclasses.asdict(cfg)))) == cfg
    wide = MotionNetConfig(encoder_width=0.5, decoder_width=2.0)
    assert wide.encoder_widths == (48, 96, 192) and wide.decoder_widths == (48, 24)


@pytest.mark.numerical
def test_encoder_cells_are_centred_on_stride_times_index():
    """The back-projection assumes feature cell m is centred on pixel stride * m (offset 0): check the centroid of
    the receptive field of a cell with all-positive symmetric weights."""
    cfg = tiny_config(image_hw=(64, 64), encoder_channels=(4, 8, 8), encoder_extra_convs=(0, 1, 0))
    model, _, _ = make_model(cfg)
    model.eval()
    with torch.no_grad():
        for m in model.encoder:
            if isinstance(m, torch.nn.Conv2d):
                m.weight.fill_(1.0 / m.weight[0].numel())
    image = torch.zeros(1, 1, 64, 64, requires_grad=True)
    feats = model.encoder(image + 1.0)
    row, col = 3, 4
    feats[0, 0, row, col].backward()
    g = image.grad[0, 0].numpy()
    ys, xs = np.mgrid[0:64, 0:64]
    stride = cfg.encoder_stride
    assert abs((g * ys).sum() / g.sum() - stride * row) < CENTROID_ATOL_PX
    assert abs((g * xs).sum() / g.sum() - stride * col) < CENTROID_ATOL_PX
    assert cfg.ray_space().feature_offset_px == 0.0


@pytest.mark.numerical
@pytest.mark.parametrize('c_in, c_out, size, kernel', [(12, 12, 10, 3), (12, 3, 9, 1), (5, 7, 6, 3)])
def test_onednn_conv3d_matches_reference(c_in, c_out, size, kernel):
    torch.manual_seed(0)
    conv = Conv3d(c_in, c_out, kernel, padding=kernel // 2)
    x = torch.randn(1, c_in, size, size + 1, size + 2, requires_grad=True)
    out = conv(x)
    ref = F.conv3d(x, conv.weight, conv.bias, padding=kernel // 2)
    assert torch.allclose(out, ref, rtol=CONV_RTOL, atol=CONV_RTOL * float(ref.detach().abs().max()))
    g_out, = torch.autograd.grad(out.square().sum(), x)
    g_ref, = torch.autograd.grad(ref.square().sum(), x)
    assert torch.allclose(g_out, g_ref, rtol=CONV_RTOL, atol=CONV_RTOL * float(g_ref.abs().max()))


@pytest.mark.unit
def test_state_dict_round_trip_and_timing_helper():
    cfg = tiny_config()
    model, P, grid = make_model(cfg)
    model.eval()
    assert not any('sampling_grid' in k or 'frustum' in k for k in model.state_dict())
    clone = MotionNet(cfg, P, grid)
    clone.load_state_dict(model.state_dict())
    clone.eval()
    x = torch.rand(2, 1, 32, 32)
    with torch.inference_mode():
        assert torch.equal(model(x), clone(x))
    threads = torch.get_num_threads()
    t = measure_inference_ms(model, repeats=3, warmup=1)
    assert 0 < t['min_ms'] <= t['median_ms'] <= t['p90_ms'] and t['cpu_median_ms'] > 0
    assert torch.get_num_threads() == threads


def smooth_pairs(grid, n, image_px, seed=0):
    """n (image, field) pairs: images = sums of Gaussian blobs, fields = random affine fields (mm)."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:image_px, 0:image_px] / image_px
    images, fields = [], []
    X = grid.centers_mm() / 100.0
    for _ in range(n):
        img = np.zeros((image_px, image_px))
        for _ in range(4):
            cx, cy, s = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), rng.uniform(0.05, 0.2)
            img += np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * s * s))
        A, c = rng.normal(0, 3, (3, 3)), rng.normal(0, 5, 3)
        images.append(img)
        fields.append((X @ A.T + c).transpose(3, 0, 1, 2))
    return (torch.tensor(np.array(images), dtype=torch.float32)[:, None],
            torch.tensor(np.array(fields), dtype=torch.float32))


@pytest.mark.numerical
def test_tiny_overfit():
    torch.manual_seed(0)
    cfg = tiny_config()
    model, P, grid = make_model(cfg)
    images, fields = smooth_pairs(grid, 4, 32)
    loss_fn = InPlaneMSELoss(P, grid)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    t0 = time.perf_counter()
    with torch.no_grad():
        first = float(loss_fn(model(images), fields))
    for _ in range(300):
        opt.zero_grad()
        loss = loss_fn(model(images), fields)
        loss.backward()
        opt.step()
    final = float(loss.detach())
    elapsed = time.perf_counter() - t0
    assert final < first / OVERFIT_FACTOR, f'loss {first:.3g} -> {final:.3g} mm^2 in 300 steps ({elapsed:.1f} s)'
