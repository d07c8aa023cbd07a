"""Warm start of SAC from the Omega rule (core/warm_start.py): demonstrations, behaviour cloning, critic first."""
import json

import numpy as np
import pytest
import torch

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import OmegaRule
from nav_policy.core.scenarios import ProceduralConfig, ProceduralScenarios
from nav_policy.core.training import SacConfig, TrainConfig, train
from nav_policy.core.warm_start import (
    WarmStartConfig,
    add_rule_regularisation,
    behaviour_clone,
    collect_demonstrations,
    make_warm_sac_class,
)


def _env() -> GuidewireNavEnv:
    return GuidewireNavEnv(ProceduralScenarios(ProceduralConfig()), EnvConfig())


def _flat(params) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1).clone() for p in params])


@pytest.mark.unit
def test_warm_start_config_validation():
    with pytest.raises(ValueError):
        WarmStartConfig(demo_steps=10, bc_batch=256)
    with pytest.raises(ValueError):
        WarmStartConfig(explore_probability=1.5)
    with pytest.raises(ValueError):
        WarmStartConfig(init_std=0.0)
    with pytest.raises(ValueError, match='bc_weight'):
        WarmStartConfig(bc_weight=-1.0)
    with pytest.raises(ValueError, match='fewer than'):
        TrainConfig(sac=SacConfig(total_steps=1000), warm_start=WarmStartConfig(demo_steps=1000))


@pytest.mark.unit
def test_demonstrations_fill_the_buffer_and_cloning_fits_the_rule():
    env = _env()
    model = make_warm_sac_class()('MlpPolicy', env, buffer_size=1000, batch_size=64, learning_starts=0,
                                  policy_kwargs={'net_arch': [64, 64]}, seed=0, device='cpu')
    rule = OmegaRule()
    demos = collect_demonstrations(env, rule, 400, 0.25, seed=3, replay_buffer=model.replay_buffer)
    assert model.replay_buffer.size() == 400 and demos['obs'].shape == (400, env.observation_space.shape[0])
    # the stored actions are the executed ones: the rule's, or a random one about a quarter of the time
    replaced = np.mean(demos['actions'][:, 0] != demos['rule_actions'][:, 0])
    assert 0.1 < replaced < 0.4
    np.testing.assert_array_equal(model.replay_buffer.actions[:400, 0], demos['actions'])
    # the rule's actions are a function of the stored observation, in numpy and in torch
    np.testing.assert_array_equal(demos['rule_actions'][:, 0], [rule(o)[0] for o in demos['obs']])
    torch_rule = rule.batch_actions(torch.as_tensor(demos['obs']))
    assert torch_rule.dtype == torch.float32
    np.testing.assert_array_equal(torch_rule.numpy(), demos['rule_actions'])
    np.testing.assert_array_equal(rule.batch_actions(demos['obs']), demos['rule_actions'])
    assert 0 < demos['rule_actions'].mean() < 1            # both of the rule's actions occur
    cfg = WarmStartConfig(demo_steps=400, bc_updates=600, bc_batch=64, init_std=0.3)
    stats = behaviour_clone(model.actor, demos['obs'], demos['rule_actions'], cfg, seed=0)
    assert stats['bc_loss_last'] < 0.2 * stats['bc_loss_first']
    assert stats['bc_agreement'] > 0.9
    assert abs(stats['bc_mean_log_std'] - np.log(0.3)) < 0.2
    acts = np.array([model.predict(o, deterministic=True)[0][0] for o in demos['obs'][:100]])
    assert np.mean(np.abs(acts - demos['rule_actions'][:100, 0]) < 0.5) > 0.9


@pytest.mark.unit
def test_actor_is_held_still_during_the_critic_only_steps():
    env = _env()
    model = make_warm_sac_class()('MlpPolicy', env, buffer_size=1000, batch_size=32, learning_starts=0,
                                  ent_coef='auto_0.05', policy_kwargs={'net_arch': [32, 32]}, seed=0, device='cpu')
    collect_demonstrations(env, OmegaRule(), 100, 0.2, seed=1, replay_buffer=model.replay_buffer)
    model.critic_only_steps = 60
    actor0, critic0 = _flat(model.actor.parameters()), _flat(model.critic.parameters())
    ent0 = model.log_ent_coef.item()
    model.learn(40)
    assert torch.equal(_flat(model.actor.parameters()), actor0)
    assert model.log_ent_coef.item() == ent0
    assert not torch.equal(_flat(model.critic.parameters()), critic0)
    model.learn(40, reset_num_timesteps=False)       # steps 40..80: the actor learns from step 60 on
    assert not torch.equal(_flat(model.actor.parameters()), actor0)


@pytest.mark.unit
def test_short_warm_started_run(tmp_path):
    cfg = TrainConfig(sac=SacConfig(total_steps=700, eval_every_steps=400, eval_episodes=1, buffer_size=1000,
                                    batch_size=64),
                      warm_start=WarmStartConfig(demo_steps=300, bc_updates=50, bc_batch=64, critic_only_steps=200))
    summary = train(cfg, tmp_path, progress=False, command='test')
    assert summary['steps'] == 700 and summary['sac_steps'] == 400
    ws = summary['warm_start']
    assert ws['demo_episodes'] >= 0 and ws['bc_time_s'] > 0 and summary['warm_start_time_s'] > 0
    assert summary['wall_time_s'] >= summary['warm_start_time_s'] + summary['env_time_s']
    for name in ('policy.zip', 'policy_warm_start.zip', 'checkpoints/policy_400.zip'):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / 'training.json').read_text())
    assert saved['config']['warm_start']['critic_only_steps'] == 200
    assert saved['config']['warm_start']['rule'] == 'rule:-0.15'


@pytest.mark.unit
def test_rule_regularisation_pulls_the_actor_towards_the_rule():
    """With only the regularisation's gradient (SAC's own actor loss replaced by zero), actor steps bring the
    deterministic action to the rule's."""
    env = _env()
    model = make_warm_sac_class()('MlpPolicy', env, buffer_size=1000, batch_size=64, learning_starts=0,
                                  learning_rate=1e-3, policy_kwargs={'net_arch': [32, 32]}, seed=0, device='cpu')
    rule = OmegaRule()
    demos = collect_demonstrations(env, rule, 300, 0.5, seed=2, replay_buffer=model.replay_buffer)
    add_rule_regularisation(model, rule, weight=1.0, batch_size=64)
    obs = torch.as_tensor(demos['obs'])
    target = rule.batch_actions(obs)

    def error() -> float:
        with torch.no_grad():
            return float(torch.mean((torch.tanh(model.actor.get_action_dist_params(obs)[0]) - target) ** 2))

    before = error()
    for _ in range(300):
        model.actor.optimizer.zero_grad()
        model.actor.optimizer.step()
    assert error() < 0.3 * before


@pytest.mark.unit
def test_hold_weight_scales_the_pull_only_where_the_rule_holds_still():
    """States where the rule holds still (omega below its threshold) feel ``hold_weight``, the others ``weight``:
    with hold_weight 0 an actor step on holding states alone leaves the actor as it is, with turning states it
    moves it; with hold_weight > 0 the holding states move it too."""
    env = _env()
    rule = OmegaRule()
    names = env.config.observation.names()
    rng = np.random.default_rng(0)

    def model_with(omega: float, hold_weight: float):
        model = make_warm_sac_class()('MlpPolicy', env, buffer_size=200, batch_size=32, learning_starts=0,
                                      learning_rate=1e-3, policy_kwargs={'net_arch': [16]}, seed=0, device='cpu')
        for _ in range(64):
            obs = env.observation_space.sample().astype(np.float32)
            obs[names.index('omega')] = omega + 0.05 * rng.standard_normal()
            model.replay_buffer.add(obs[None], obs[None], np.zeros((1, 1), np.float32), np.zeros(1, np.float32),
                                    np.array([False]), [{}])
        add_rule_regularisation(model, rule, weight=6.0, batch_size=32, hold_weight=hold_weight)
        return model

    def moved(model) -> float:
        before = _flat(model.actor.parameters())
        model.actor.optimizer.zero_grad()
        model.actor.optimizer.step()
        return float((_flat(model.actor.parameters()) - before).abs().max())

    assert moved(model_with(-0.9, hold_weight=0.0)) == 0.0          # holding states, no pull
    assert moved(model_with(-0.9, hold_weight=1.0)) > 1e-5          # holding states, pulled towards 0
    assert moved(model_with(0.8, hold_weight=0.0)) > 1e-5           # turning states keep the full pull
    assert WarmStartConfig().hold_weight == WarmStartConfig().bc_weight
    assert WarmStartConfig(bc_hold_weight=1.0).hold_weight == 1.0
    with pytest.raises(ValueError, match='bc_hold_weight'):
        WarmStartConfig(bc_hold_weight=-1.0)


@pytest.mark.unit
def test_warm_start_teacher_is_the_rule_it_names():
    assert WarmStartConfig().teacher().spec() == 'rule:-0.15'        # the shipped policy's teacher
    gated = WarmStartConfig(rule='rule:-0.2,0.3').teacher()
    assert (gated.threshold, gated.zeta_threshold) == (-0.2, 0.3)
    for bad in ('omega', 'rule:a', 'rule:0,0,0,0'):
        with pytest.raises(ValueError, match='rule'):
            WarmStartConfig(rule=bad)
