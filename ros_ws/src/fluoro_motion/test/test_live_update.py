"""Closed-loop centerline update: frames rendered in the loop match the test sequence's, the provider's rate."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fluoro_motion.core.dataset import MOTION_VIEW, roi_grid
from fluoro_motion.core.field_sampling import VoxelGrid
from fluoro_motion.core.live_update import FrameRenderer, PredictedCenterlines, carm_of_model
from fluoro_motion.core.model_io import MotionPredictor
from fluoro_motion.core.network import MotionNet, MotionNetConfig
from fluoro_motion.core.testseq import BreathingSequenceConfig, build_test_sequence, load_test_sequence
from guidewire_sim.core.anatomy.motion_models import BreathingField
from guidewire_sim.core.imaging.carm import CArm
from guidewire_sim.core.imaging.drr import DRRConfig
from guidewire_sim.core.scenes import build_tree

CARM = CArm(MOTION_VIEW.binned(4))
NET = MotionNetConfig(image_hw=(64, 64), encoder_width=0.125, decoder_width=0.5)


@pytest.fixture(scope='module')
def field():
    return BreathingField.from_ct()


class _ConstantShift(MotionPredictor):
    def predict(self, image):
        self.images = getattr(self, 'images', 0) + 1
        return torch.tensor([0.0, 0.0, 2.0]).view(3, 1, 1, 1).expand(3, *self.grid.torch_shape).clone()


class _Sim:
    def __init__(self, positions):
        self.time_s = 0.0
        self.state = type('S', (), {'positions_mm': positions})()


def _predictor(cls=MotionPredictor):
    torch.manual_seed(0)
    return cls(MotionNet(NET, CARM.P, VoxelGrid.from_dict(roi_grid().to_dict())))


@pytest.mark.numerical
def test_renderer_reproduces_the_test_sequence_frames(field, tmp_path):
    build_test_sequence(tmp_path, BreathingSequenceConfig(frames=3, cycles=0.5, image_binning=4), progress=False)
    _, arr = load_test_sequence(tmp_path)
    renderer = FrameRenderer(CARM, field, DRRConfig(oversample=2), wire=None)
    for i in (1, 2):
        img = renderer.render(float(arr['times_s'][i]), noise=False)
        np.testing.assert_allclose(img, arr['images_clean'][i], rtol=1e-5, atol=1e-5)
    assert np.abs(renderer.render(float(arr['times_s'][1]), noise=False)
                  - renderer.render(float(arr['times_s'][0]), noise=False)).max() > 0.05


def _liver_provider(field):
    """A 10 Hz provider on the liver tree with a constant-shift predictor, and a fake simulator."""
    tree = build_tree('liver')
    renderer = FrameRenderer(CARM, field, DRRConfig(oversample=1))
    predictor = _predictor(_ConstantShift)
    provider = PredictedCenterlines(predictor, tree, renderer, update_hz=10.0)
    return tree, renderer, predictor, provider, _Sim(tree.branch(0).points[:10])


@pytest.mark.unit
def test_provider_updates_at_its_frame_rate(field):
    tree, _, predictor, provider, sim = _liver_provider(field)
    for k in range(25):                      # 0.25 s of 10 ms steps -> frames at 0, 0.1, 0.2 s
        sim.time_s = 0.01 * k
        pts = provider(sim)
    assert provider.frames == 3 and predictor.images == 3
    np.testing.assert_allclose(pts, tree.all_points() + [0.0, 0.0, 2.0], atol=1e-9)
    sim.time_s = 0.0                         # a new episode starts earlier in time: update at once
    provider(sim)
    assert provider.frames == 4


@pytest.mark.unit
def test_provider_rejects_a_renderer_of_another_pose(field):
    from guidewire_sim.core.imaging.carm import CArmConfig
    renderer = FrameRenderer(CArm(CArmConfig().binned(4)), field, DRRConfig(oversample=1))
    with pytest.raises(ValueError, match='differs'):
        PredictedCenterlines(_predictor(), build_tree('liver'), renderer)


@pytest.mark.unit
def test_carm_of_model_needs_the_training_geometry():
    with pytest.raises(ValueError, match='C-arm'):
        carm_of_model({})
    cfg = {'dataset': {'config': {'carm': {'lao_deg': 90.0}, 'image_binning': 4}}}
    np.testing.assert_allclose(carm_of_model(cfg).P, CARM.P)


@pytest.mark.unit
def test_provider_reset_restarts_the_frame_noise_and_forgets_the_last_prediction(field):
    _, renderer, _, provider, sim = _liver_provider(field)
    sim.time_s = 0.30
    provider(sim)
    sim.time_s = 0.35                        # within the frame period: the last prediction is reused ...
    provider(sim)
    assert provider.frames == 1
    provider.reset(7)                        # ... but not across an episode boundary
    provider(sim)
    assert provider.frames == 2
    frames = []
    for seed in (7, 7, 8):
        renderer.reseed(seed)
        frames.append(renderer.render(0.2))
    np.testing.assert_array_equal(frames[0], frames[1])
    assert np.abs(frames[0] - frames[2]).max() > 0
