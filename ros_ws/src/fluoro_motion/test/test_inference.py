"""The inference form of the motion network (core/inference.py): batch-norm folding is exact, the source
network is left alone, and the bf16 path stays close to float32."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fluoro_motion.core.field_sampling import VoxelGrid
from fluoro_motion.core.inference import InferenceMotionNet, fold_batch_norm, native_bf16, resolve_precision
from fluoro_motion.core.model_io import MotionPredictor
from fluoro_motion.core.network import MotionNet, MotionNetConfig, measure_inference_ms

TINY_NET = MotionNetConfig(image_hw=(64, 64), encoder_width=0.125, decoder_width=0.5)


def _model_with_trained_statistics(seed=0) -> MotionNet:
    """A tiny network whose batch norms hold non-trivial statistics and affine terms (as after training)."""
    torch.manual_seed(seed)
    from fluoro_motion.core.dataset import MOTION_VIEW, roi_grid
    from guidewire_sim.core.imaging.carm import CArm
    model = MotionNet(TINY_NET, CArm(MOTION_VIEW.binned(4)).P, VoxelGrid.from_dict(roi_grid().to_dict()))
    for mod in model.modules():
        if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
            n = mod.num_features
            mod.running_mean.copy_(torch.randn(n) * 0.5)
            mod.running_var.copy_(torch.rand(n) * 2 + 0.2)
            mod.weight.data.copy_(torch.rand(n) + 0.5)
            mod.bias.data.copy_(torch.randn(n) * 0.3)
    return model.eval()


@pytest.mark.numerical
def test_folded_float32_network_equals_the_trained_one():
    model = _model_with_trained_statistics()
    net = InferenceMotionNet(model, 'fp32')
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in net.modules())
    image = torch.rand(2, 1, 64, 64) * 3 + 1
    with torch.inference_mode():
        ref, out = model(image), net(image)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-4 * float(ref.abs().max()))


@pytest.mark.unit
def test_inference_copy_leaves_the_source_network_alone():
    model = _model_with_trained_statistics().train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    net = InferenceMotionNet(model, 'bf16' if native_bf16() else 'fp32')
    assert model.training and all(p.dtype == torch.float32 and p.requires_grad for p in model.parameters())
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert not net.training and not any(p.requires_grad for p in net.parameters())
    with pytest.raises(RuntimeError, match='inference only'):
        net.train()
    with pytest.raises(ValueError, match='eval-mode'):
        fold_batch_norm(model.encoder)           # still training: its running statistics are not final
    assert measure_inference_ms(net, repeats=2, warmup=0)['median_ms'] > 0


@pytest.mark.unit
def test_precision_choice():
    assert resolve_precision('fp32') == 'fp32'
    assert resolve_precision('auto') == ('bf16' if native_bf16() else 'fp32')
    with pytest.raises(ValueError, match='precision must be one of'):
        resolve_precision('fp16')
    predictor = MotionPredictor(_model_with_trained_statistics(), precision='fp32')
    assert predictor.precision == 'fp32' and predictor.net.dtype == torch.float32


@pytest.mark.numerical
@pytest.mark.skipif(not native_bf16(), reason='this CPU has no native bf16 convolutions')
def test_bf16_network_stays_close_to_float32():
    model = _model_with_trained_statistics(1)
    image = torch.rand(1, 1, 64, 64)
    with torch.inference_mode():
        ref = InferenceMotionNet(model, 'fp32')(image)
        out = InferenceMotionNet(model, 'bf16')(image)
    assert out.dtype == torch.float32
    # 8 significant bits through a few layers: within a few per cent of the field's size, not more
    rel = float((out - ref).pow(2).mean().sqrt() / ref.pow(2).mean().sqrt())
    assert rel < 0.03, rel
    assert np.isfinite(out.numpy()).all()
