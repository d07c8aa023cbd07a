"""The deterministic fast path gives SB3's ``predict(deterministic=True)`` action exactly, and falls back."""
from pathlib import Path

import numpy as np
import pytest

from nav_policy.core.controller import policy_action
from nav_policy.core.inference import deterministic_action, supports_fast_path
from nav_policy.core.policies import load_policy

MODELS = Path(__file__).resolve().parents[1] / 'nav_policy' / 'models'


@pytest.fixture(scope='module', params=['sac_policy.zip', 'learned_policy.zip'])
def model(request):
    return load_policy(str(MODELS / request.param))


def test_bit_identical_to_predict(model):
    rng = np.random.default_rng(3)
    shape = model.observation_space.shape
    assert supports_fast_path(model)
    for scale in (0.1, 1.0, 10.0):           # near zero, typical, saturating the tanh
        for _ in range(200):
            obs = rng.normal(size=shape) * scale
            expected = model.predict(obs, deterministic=True)[0]
            got = deterministic_action(model, obs)
            assert got.dtype == expected.dtype and got.shape == expected.shape == model.action_space.shape
            assert np.array_equal(got, expected)
            assert np.array_equal(policy_action(model, obs, True), expected)


def test_batch_and_float32_observations(model):
    rng = np.random.default_rng(4)
    batch = rng.normal(size=(5, *model.observation_space.shape))
    assert np.array_equal(deterministic_action(model, batch), model.predict(batch, deterministic=True)[0])
    one = batch[0].astype(np.float32)
    assert np.array_equal(deterministic_action(model, one), model.predict(one, deterministic=True)[0])


def test_other_models_go_through_predict():
    class Model:
        calls = 0

        def predict(self, obs, deterministic=False):
            Model.calls += 1
            return np.array([0.25]), None
    m = Model()
    assert not supports_fast_path(m)
    assert deterministic_action(m, np.zeros(3))[0] == 0.25 and Model.calls == 1


def test_stochastic_actions_still_sample(model):
    obs = np.zeros(model.observation_space.shape)
    model.set_random_seed(0)
    draws = {float(policy_action(model, obs, False)[0]) for _ in range(5)}
    assert len(draws) > 1
