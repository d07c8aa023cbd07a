"""The fused SAC update (core/sac_update.py) against Stable-Baselines3's own ``SAC.train`` and autograd."""
import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

from nav_policy.core.evaluation import OmegaRule
from nav_policy.core.sac_update import FusedSacUpdate, make_fused_sac_class
from nav_policy.core.warm_start import add_rule_regularisation

OBS_DIM = 11          # the paper's Omega


class _Box(gym.Env):
    """Spaces only: the tests fill the replay buffer themselves."""

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = 1) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def _model(cls, ent_coef='auto', net_arch=(48, 40), env=None, activation=None, **kw):
    """A SAC of ``cls`` with a replay buffer of 500 random transitions (the same for every call)."""
    env = env or _Box()
    policy_kwargs = {'net_arch': list(net_arch), 'optimizer_kwargs': {'fused': True}}
    if activation is not None:
        policy_kwargs['activation_fn'] = activation
    model = cls('MlpPolicy', env, learning_rate=1e-3, buffer_size=1000, batch_size=64, gamma=0.98,
                ent_coef=ent_coef, learning_starts=0, seed=0, device='cpu', policy_kwargs=policy_kwargs, **kw)
    model.set_logger(Logger(folder=None, output_formats=[]))
    rng = np.random.default_rng(0)
    n = env.observation_space.shape[0]
    for _ in range(500):
        model.replay_buffer.add(rng.normal(size=(1, n)).astype(np.float32),
                                rng.normal(size=(1, n)).astype(np.float32),
                                rng.uniform(-1, 1, (1, env.action_space.shape[0])).astype(np.float32),
                                np.array([rng.normal()], np.float32), np.array([rng.random() < 0.1]), [{}])
    return model


def _train_seeded(model, steps: int, seed: int = 1) -> None:
    torch.manual_seed(seed)         # the actor's noise
    np.random.seed(seed)            # the replay buffer's batch indices
    model.train(gradient_steps=steps, batch_size=model.batch_size)


@pytest.mark.numerical
@pytest.mark.parametrize('ent_coef', ['auto', 0.1])
def test_fused_update_is_sb3s_update(ent_coef):
    """Five gradient steps from the same state, batches and noise: every weight of the actor, the critics and
    the target critics, the entropy coefficient, Adam's moments and the logged losses agree with SB3's to
    float32 rounding (a wrong sign, factor or transposition moves them by ~1e-3 at this learning rate)."""
    sb3, fused = _model(SAC, ent_coef), _model(make_fused_sac_class(), ent_coef)
    start = {k: v.clone() for k, v in sb3.policy.state_dict().items()}
    _train_seeded(sb3, 5)
    _train_seeded(fused, 5)
    ref, got = sb3.policy.state_dict(), fused.policy.state_dict()
    assert ref.keys() == got.keys()
    for key in ref:
        np.testing.assert_allclose(got[key].numpy(), ref[key].numpy(), rtol=0, atol=2e-6, err_msg=key)
        if 'critic_target' not in key:
            assert not torch.equal(ref[key], start[key]), f'{key} did not move: the test would not see a bug'
    for opt in ('actor', 'critic'):
        ref_state = getattr(sb3, opt).optimizer.state_dict()['state']
        got_state = getattr(fused, opt).optimizer.state_dict()['state']
        for i in ref_state:
            for moment in ('exp_avg', 'exp_avg_sq'):
                want = ref_state[i][moment].numpy()     # rounding shows where a sum nearly cancels
                np.testing.assert_allclose(got_state[i][moment].numpy(), want, rtol=0,
                                           atol=1e-4 * np.abs(want).max(), err_msg=f'{opt} {i} {moment}')
    if ent_coef == 'auto':
        assert fused.log_ent_coef.item() == pytest.approx(sb3.log_ent_coef.item(), abs=1e-7)
        assert sb3.log_ent_coef.item() != 0.0
    for key in ('train/ent_coef', 'train/actor_loss', 'train/critic_loss', 'train/ent_coef_loss', 'train/n_updates'):
        if key in sb3.logger.name_to_value:
            assert fused.logger.name_to_value[key] == pytest.approx(sb3.logger.name_to_value[key], rel=1e-5,
                                                                    abs=1e-7), key


@pytest.mark.numerical
def test_rule_pull_joins_the_actor_gradient_on_its_batch():
    """With the warm start's pull (weights 6 where the rule turns, 1 where it holds), the actor's gradient is the
    plain update's plus autograd's gradient of ``mean w (tanh(mu) - rule)^2`` on the same batch."""
    rule = OmegaRule()
    plain, pulled = _model(make_fused_sac_class()), _model(make_fused_sac_class())
    add_rule_regularisation(pulled, rule, weight=6.0, batch_size=64, hold_weight=1.0)
    assert pulled.rule_pull == (rule, 6.0, 1.0)
    actor_before = copy.deepcopy(plain.actor)
    _train_seeded(plain, 1, seed=4)
    _train_seeded(pulled, 1, seed=4)
    np.random.seed(4)
    obs = plain.replay_buffer.sample(64).observations          # the batch both steps drew
    target = rule.batch_actions(obs)
    assert 0 < float(target.mean()) < 1                        # both weights are exercised
    mean = actor_before.get_action_dist_params(obs)[0]
    w = torch.where(target != 0, 6.0, 1.0)
    torch.mean(w * (torch.tanh(mean) - target) ** 2).backward()
    for (name, p_plain), p_pulled, p_ref in zip(plain.actor.named_parameters(), pulled.actor.parameters(),
                                                actor_before.parameters()):
        expected = p_ref.grad if p_ref.grad is not None else torch.zeros_like(p_plain)
        np.testing.assert_allclose((p_pulled.grad - p_plain.grad).numpy(), expected.numpy(), rtol=1e-4,
                                   atol=1e-7, err_msg=name)
    add_rule_regularisation(pulled, rule, weight=0.0, batch_size=64)
    assert pulled.rule_pull is None


@pytest.mark.unit
def test_fused_update_refuses_what_it_does_not_compute():
    with pytest.raises(ValueError, match='gSDE'):
        FusedSacUpdate(_model(SAC, use_sde=True))
    with pytest.raises(ValueError, match='one action dimension'):
        FusedSacUpdate(_model(SAC, env=_Box(act_dim=2)))


@pytest.mark.unit
def test_a_fused_model_saves_and_loads_as_plain_sac(tmp_path):
    """The shipped policy is loaded with ``SAC.load``: a model trained with the fused update (and the rule pull)
    saves as an ordinary SB3 SAC, without the update's buffers or the rule."""
    model = _model(make_fused_sac_class())
    add_rule_regularisation(model, OmegaRule(), weight=6.0, batch_size=64)
    _train_seeded(model, 3)
    model.save(tmp_path / 'fused.zip')
    loaded = SAC.load(tmp_path / 'fused.zip', device='cpu')
    obs = np.random.default_rng(2).normal(size=(20, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert not hasattr(loaded, '_fused_update') and getattr(loaded, 'rule_pull', None) is None


@pytest.mark.unit
def test_the_update_is_chosen_by_the_config():
    """``SacConfig.update`` picks the learner: 'fused' (the default) trains with :class:`FusedSacUpdate`, 'sb3'
    with SB3's own ``SAC.train``; anything else is refused, in the training and the bench configs."""
    from nav_policy.core.bench import PolicyBenchConfig
    from nav_policy.core.training import SacConfig, make_sac
    env = _Box()
    fused = make_sac(SacConfig(net_arch=(8,)), env)
    plain = make_sac(SacConfig(net_arch=(8,), update='sb3'), env)
    assert SacConfig().update == 'fused' and PolicyBenchConfig().update == 'fused'
    assert type(fused).train is not SAC.train and hasattr(fused, 'rule_pull')
    assert type(plain).train is SAC.train and not hasattr(plain, 'rule_pull')
    for make in (lambda: SacConfig(update='autograd'), lambda: PolicyBenchConfig(update='autograd')):
        with pytest.raises(ValueError, match='update'):
            make()


@pytest.mark.unit
def test_only_relu_mlps_are_taken_apart():
    from torch import nn

    from nav_policy.core.sac_update import mlp_layers
    layers, relu_last = mlp_layers(nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 1)))
    assert [m.out_features for m in layers] == [4, 1] and not relu_last
    assert mlp_layers(nn.Sequential(nn.Linear(3, 4), nn.ReLU()))[1]
    for bad in (nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 1)),
                nn.Sequential(nn.Linear(3, 4), nn.Linear(4, 1)), nn.Sequential()):
        with pytest.raises(ValueError, match='ReLU MLPs'):
            mlp_layers(bad)
    with pytest.raises(ValueError, match='ReLU MLPs'):
        FusedSacUpdate(_model(SAC, net_arch=(8,), activation=nn.Tanh))
