"""PolicyEnsemble: the mean of its members' actions, and its spec in load_policy."""
import shutil

import numpy as np
import pytest

from nav_policy.cli import DEFAULT_POLICY
from nav_policy.core.ensemble import PolicyEnsemble
from nav_policy.core.evaluation import OmegaRule
from nav_policy.core.observation import ObservationConfig
from nav_policy.core.policies import split_ensemble_spec
from nav_policy.evaluation_cli import load_policy


def _constant(value, size=1):
    return lambda obs: np.full(size, value, dtype=np.float32)


@pytest.mark.unit
def test_mean_of_members_actions():
    ens = PolicyEnsemble([_constant(0.2), _constant(0.6), _constant(-1.0)])
    action, state = ens.predict(np.zeros(5, np.float32))
    assert state is None and action.dtype == np.float32 and action.shape == (1,)
    assert float(action[0]) == pytest.approx((0.2 + 0.6 - 1.0) / 3, abs=1e-7)
    np.testing.assert_allclose(ens.actions(np.zeros(5))[:, 0], [0.2, 0.6, -1.0], atol=1e-7)
    assert float(PolicyEnsemble([_constant(1.0), _constant(1.0)]).predict(np.zeros(5))[0][0]) == 1.0


@pytest.mark.unit
def test_bad_members_are_rejected():
    with pytest.raises(ValueError, match='two or more'):
        PolicyEnsemble([_constant(0.1)])
    with pytest.raises(ValueError, match='shapes'):
        PolicyEnsemble([_constant(0.1), _constant(0.2, size=2)]).predict(np.zeros(5))
    with pytest.raises(ValueError, match='non-finite'):
        PolicyEnsemble([_constant(0.1), _constant(np.nan)]).predict(np.zeros(5))


@pytest.mark.unit
@pytest.mark.parametrize('text', ['a', 'a+', '+b', 'a++b', ' + '])
def test_bad_ensemble_specs(text):
    with pytest.raises(ValueError, match='ensemble'):
        split_ensemble_spec(text)


@pytest.mark.unit
def test_load_policy_builds_an_ensemble_of_rules():
    """Two omega rules with different thresholds: with omega between them one turns and the other holds."""
    ens = load_policy('rule + rule:-0.5')
    assert isinstance(ens, PolicyEnsemble) and all(isinstance(m, OmegaRule) for m in ens.members)
    assert [m.threshold for m in ens.members] == [-0.15, -0.5]
    names = ObservationConfig().names()
    obs = np.zeros(len(names), np.float32)
    obs[names.index('omega')] = -0.3
    assert float(ens.predict(obs)[0][0]) == pytest.approx(0.5)
    obs[names.index('omega')] = 0.3
    assert float(ens.predict(obs)[0][0]) == pytest.approx(1.0)
    with pytest.raises(FileNotFoundError):
        load_policy('rule+/nonexistent/policy.zip')


@pytest.mark.unit
def test_ensemble_of_one_policy_twice_acts_as_that_policy(tmp_path):
    single = load_policy(str(DEFAULT_POLICY))
    twice = load_policy(f'{DEFAULT_POLICY}+{DEFAULT_POLICY}')
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = rng.uniform(-1, 1, single.observation_space.shape).astype(np.float32)
        np.testing.assert_allclose(twice.predict(obs)[0], single.predict(obs, deterministic=True)[0], atol=1e-6)
    plus_named = tmp_path / 'seed0+bc6.zip'          # a file whose name has a '+' is that file, not an ensemble
    shutil.copyfile(DEFAULT_POLICY, plus_named)
    assert not isinstance(load_policy(str(plus_named)), PolicyEnsemble)
