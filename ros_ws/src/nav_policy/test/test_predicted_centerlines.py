"""dynamic-update with the motion network's centerlines: spec validation and a short closed-loop episode."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fluoro_motion.core.dataset import MOTION_VIEW, DatasetConfig, roi_grid
from fluoro_motion.core.field_sampling import VoxelGrid
from fluoro_motion.core.model_io import save_model
from fluoro_motion.core.network import MotionNet, MotionNetConfig
from guidewire_sim.core.imaging.carm import CArm
from nav_policy.core.env import GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios


@pytest.mark.unit
def test_predicted_centerlines_need_dynamic_update():
    with pytest.raises(ValueError, match='dynamic-update'):
        EvalSpec('liver', 'dynamic', centerlines='predicted')
    with pytest.raises(ValueError, match='centerline source'):
        EvalSpec('liver', 'dynamic-update', centerlines='guess')
    with pytest.raises(ValueError, match='update_hz'):
        EvalSpec('liver', 'dynamic-update', centerlines='predicted', update_hz=0.0)


def _liver_with_tiny_network(tmp_path):
    """Liver dynamic-update scenarios whose predicted centerlines come from an untrained tiny network (20 Hz)."""
    torch.manual_seed(0)
    net = MotionNet(MotionNetConfig(image_hw=(64, 64), encoder_width=0.125, decoder_width=0.5),
                    CArm(MOTION_VIEW.binned(4)).P, VoxelGrid.from_dict(roi_grid().to_dict()))
    config = DatasetConfig(image_binning=4).to_dict()
    path = save_model(tmp_path / 'tiny.pt', net, {'dataset': {'config': config}})
    spec = EvalSpec('liver', 'dynamic-update', episodes=1, centerlines='predicted', motion_model=str(path),
                    update_hz=20.0)
    return build_scenarios(spec)


@pytest.mark.unit
def test_liver_episode_with_predicted_centerlines(tmp_path):
    scen = _liver_with_tiny_network(tmp_path)
    env = GuidewireNavEnv(scen)
    obs, _ = env.reset(seed=0)
    provider = scen._provider
    rest = scen.tree.all_points()
    for _ in range(12):
        obs, *_ = env.step(np.zeros(1, np.float32))
    assert np.all(np.isfinite(obs))
    assert provider.frames == 3                      # t = 0, 0.05, 0.10 s at 20 Hz (a reset frame included)
    moved = provider(env.episode.sim)
    assert moved.shape == rest.shape and not np.allclose(moved, rest)


@pytest.mark.unit
def test_an_episode_with_predicted_centerlines_depends_on_its_own_seed_only(tmp_path):
    """The frame noise restarts with every episode: episode 5 sees the same centerlines whether it runs first or
    after another episode (Table I's cells are then reproducible episode by episode)."""
    scen = _liver_with_tiny_network(tmp_path)
    env = GuidewireNavEnv(scen)

    def centerlines_seen(seed, steps):
        env.reset(seed=seed)
        out = []
        for _ in range(steps):
            env.step(np.zeros(1, np.float32))
            out.append(scen._provider(env.episode.sim).copy())
        return np.stack(out)

    alone = centerlines_seen(5, 8)
    centerlines_seen(3, 13)                 # another episode first, of another length
    again = centerlines_seen(5, 8)
    np.testing.assert_array_equal(alone, again)
