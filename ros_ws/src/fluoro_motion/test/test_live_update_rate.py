"""PredictedCenterlines' frame timing and bookkeeping, with a stand-in renderer and predictor (no CT, no network).

A fluoroscopy rate of ``update_hz``: a frame at the first call and then at every multiple of ``1 / update_hz`` of
simulated time that a control step reaches (not one step later), the prediction always applied to the
preoperative centerlines, and a new episode (reset, or an earlier time) starting with a frame.
"""
import numpy as np
import pytest

from fluoro_motion.core.live_update import PredictedCenterlines
from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.imaging.carm import CArm, CArmConfig

CARM = CArm(CArmConfig().binned(4))
SHIFT = np.array([0.0, 0.0, 2.0])


class _Renderer:
    carm = CARM

    def __init__(self):
        self.times, self.seeds = [], []

    def render(self, t_s, positions_mm=None):
        self.times.append(round(t_s, 9))
        return np.zeros(CARM.shape, np.float32)

    def reseed(self, seed):
        self.seeds.append(seed)


class _Predictor:
    P = CARM.P

    def predict(self, image):
        return 'field'

    def displace(self, field, points_mm):
        return np.asarray(points_mm) + SHIFT


class _Sim:
    def __init__(self):
        self.time_s = 0.0
        self.state = type('S', (), {'positions_mm': np.zeros((3, 3))})()


def _run(update_hz, steps, dt=0.01):
    tree = ybif_tree()
    renderer = _Renderer()
    provider = PredictedCenterlines(_Predictor(), tree, renderer, update_hz=update_hz)
    sim = _Sim()
    points = []
    for k in range(steps):
        sim.time_s = k * dt
        points.append(provider(sim))
    return tree, renderer, provider, sim, points


@pytest.mark.unit
@pytest.mark.parametrize('update_hz,frames', [(10.0, [0.0, 0.1, 0.2, 0.3]), (25.0, [0.0, 0.04, 0.08, 0.12])])
def test_frames_come_at_the_first_step_of_each_period(update_hz, frames):
    _, renderer, provider, _, _ = _run(update_hz, int(round(frames[-1] / 0.01)) + 1)
    assert renderer.times == pytest.approx(frames, abs=1e-9)
    assert provider.frames == len(frames)


@pytest.mark.unit
def test_the_prediction_moves_the_preoperative_tree_every_frame():
    tree, _, provider, _, points = _run(10.0, 35)
    assert provider.frames == 4
    for p in points:                          # never the last prediction moved again
        np.testing.assert_array_equal(p, tree.all_points() + SHIFT)


@pytest.mark.unit
def test_a_new_episode_starts_with_a_frame():
    tree, renderer, provider, sim, _ = _run(10.0, 5)            # frame at 0; 0.04 s is within the period
    assert renderer.times == [0.0]
    provider.reset(11)
    assert renderer.seeds == [11]
    np.testing.assert_array_equal(provider(sim), tree.all_points() + SHIFT)
    assert renderer.times == [0.0, 0.04]
    sim.time_s = 0.02                                            # earlier in time: a new episode too
    provider(sim)
    assert renderer.times == [0.0, 0.04, 0.02]
