"""Issue 38's training pieces: the tree scenarios, configs through JSON, a policy's action interface, the
resumable training (a chunk, then another from the saved state) and the tree evaluation."""
import csv
import json
import pickle

import numpy as np
import pytest

from nav_policy.core.config_io import config_from_dict, config_to_dict
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import OmegaRule, RandomPolicy
from nav_policy.core.learned_insertion import LearnedInsertion, RewardConfig
from nav_policy.core.learned_training import LearnedTrainConfig, resume_learned, train_learned
from nav_policy.core.policies import LEARNED_INTERFACE_ATTRIBUTE, env_config_for, policy_interface
from nav_policy.core.training import SacConfig, make_sac
from nav_policy.core.tree_scenarios import (
    MixedScenarios,
    RandomTreeScenarios,
    RandomTreeSource,
    TrainingMix,
    validation_scenarios,
)


@pytest.mark.unit
def test_tree_scenarios_are_seeded_and_choose_the_wire_by_diameter():
    from guidewire_sim.core.scenes import WIRES, root_diameter_mm, wire_for_diameter
    scen = RandomTreeScenarios(RandomTreeSource(count=50, motion_probability=0.5))
    a = [scen.sample(np.random.default_rng(s)) for s in range(16)]
    b = [scen.sample(np.random.default_rng(s)) for s in range(16)]
    assert [e.tree.name for e in a] == [e.tree.name for e in b]
    assert [(e.target, e.initial_rotation_rad, e.moving) for e in a] == [(e.target, e.initial_rotation_rad,
                                                                          e.moving) for e in b]
    assert 3 <= sum(e.moving for e in a) <= 13
    for e in a:
        assert e.tree.name.startswith('random-train-')
        assert e.sim.wire == WIRES[wire_for_diameter(root_diameter_mm(e.tree))]
        assert e.target in [t.name for t in e.tree.targets]
        if not e.moving:                             # the controller of a static tree sees its rest centerlines
            np.testing.assert_array_equal(e.centerlines(e.sim), e.tree.all_points())
    val = validation_scenarios(TrainingMix(validation_trees=3))
    names = {val.sample(np.random.default_rng(s)).tree.name for s in range(12)}
    assert names <= {f'random-validation-{i}' for i in range(3)} and len(names) >= 2
    with pytest.raises(IndexError):
        scen.tree(50)


@pytest.mark.unit
def test_mixture_and_source_validation():
    with pytest.raises(ValueError):
        MixedScenarios([object()], [0.0])
    with pytest.raises(ValueError):
        MixedScenarios([object(), object()], [1.0])
    with pytest.raises(ValueError):
        RandomTreeSource(split='nope')
    with pytest.raises(ValueError):
        TrainingMix(random_trees=RandomTreeSource(split='test'))      # never train on the test trees

    class Source:
        def __init__(self, k):
            self.k = k

        def sample(self, rng):
            return self.k
    mix = MixedScenarios([Source(0), Source(1)], [1.0, 3.0])
    draws = [mix.sample(np.random.default_rng(s)) for s in range(400)]
    assert 0.65 < np.mean(draws) < 0.85


@pytest.mark.unit
def test_configs_round_trip_through_json():
    cfg = LearnedTrainConfig()
    again = LearnedTrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    data = cfg.to_dict()
    data['n_envs'] = 3
    del data['save_every_steps']                    # a run saved before a field existed: its default
    assert LearnedTrainConfig.from_dict(data).n_envs == 3
    data['no_such_field'] = 1
    with pytest.raises(ValueError, match='unknown'):
        LearnedTrainConfig.from_dict(data)
    assert config_from_dict(LearnedInsertion, config_to_dict(LearnedInsertion(action_repeat=2))).action_repeat == 2
    with pytest.raises(ValueError):
        LearnedTrainConfig(env=EnvConfig())          # the learned trainer needs the learned interface


def _tiny_model(env_config):
    env = GuidewireNavEnv(config=env_config)
    return make_sac(SacConfig(net_arch=(16, 16), update='sb3', buffer_size=256, batch_size=32), env)


@pytest.mark.unit
def test_policy_interface_from_the_saved_model(tmp_path):
    from stable_baselines3 import SAC
    assert policy_interface(OmegaRule()) is None
    assert env_config_for(OmegaRule(), 'paper').learned is None
    learned = LearnedInsertion(action_repeat=3, max_retraction_mm_s=10.0)
    model = _tiny_model(EnvConfig(learned=learned))
    with pytest.raises(ValueError, match='interface'):
        policy_interface(model)                      # two actions, nothing saying how they are meant
    setattr(model, LEARNED_INTERFACE_ATTRIBUTE, learned.to_dict())
    model.save(tmp_path / 'p.zip')
    loaded = SAC.load(tmp_path / 'p.zip', device='cpu')
    assert policy_interface(loaded) == learned
    cfg = env_config_for(loaded)
    assert cfg.learned == learned and cfg.action_dim == 2
    assert policy_interface(_tiny_model(EnvConfig())) is None          # one action: rotation only
    assert RandomPolicy(0, 2)(None).shape == (2,)
    with pytest.raises(ValueError):
        RandomPolicy(0, 3)


def _tiny_run() -> LearnedTrainConfig:
    sac = SacConfig(total_steps=160, buffer_size=1_000, batch_size=32, net_arch=(16, 16), learning_starts=40,
                    eval_every_steps=80, eval_episodes=1, update='sb3', gamma=0.99)
    env = EnvConfig(learned=LearnedInsertion(action_repeat=8), reward=RewardConfig.navigation())
    return LearnedTrainConfig(sac=sac, env=env, mix=TrainingMix(validation_trees=2), n_envs=1,
                              save_every_steps=1_000)


@pytest.mark.unit
def test_training_resumes_from_its_saved_state(tmp_path):
    import torch
    out = tmp_path / 'run'
    first = train_learned(_tiny_run(), out, chunk_steps=100, progress_bar=False)
    assert first['steps'] == 100 and not first['done']
    for name in ('model.zip', 'replay_buffer.pkl', 'rng.pkl', 'progress.json'):
        assert (out / 'state' / name).is_file()
    with pytest.raises(FileExistsError):
        train_learned(_tiny_run(), out, chunk_steps=10, progress_bar=False)
    saved_rng = pickle.load(open(out / 'state' / 'rng.pkl', 'rb'))
    # what a resume loads: the learner's generators as saved, the buffer with the first chunk's transitions
    from stable_baselines3 import SAC

    from nav_policy.core.learned_training import _load_state, _vec_env
    env = _vec_env(_tiny_run())
    try:
        model, progress = _load_state(out, env, SAC)
        assert torch.equal(torch.get_rng_state(), saved_rng['torch'])
        assert model.replay_buffer.size() == 100 and model.num_timesteps == 100
        assert progress['steps'] == 100 and len(progress['chunks']) == 1
    finally:
        env.close()
    second = resume_learned(out, progress_bar=False)
    assert second['steps'] == 160 and second['done'] and len(second['chunks']) == 2
    assert second['chunks'][1]['start_step'] == 100 and second['chunks'][1]['end_step'] == 160
    rows = list(csv.DictReader(open(out / 'evaluations.csv')))
    assert [int(r['step']) for r in rows] == [80, 160]                # one log across both chunks
    assert (out / 'checkpoints' / 'policy_160.zip').is_file() and (out / 'policy.zip').is_file()
    assert resume_learned(out, progress_bar=False)['done']            # nothing left to do
    more = resume_learned(out, progress_bar=False, total_steps=180)
    assert more['steps'] == 180
    saved = json.loads((out / 'config.json').read_text())
    assert saved['env']['learned']['action_repeat'] == 8


@pytest.mark.unit
def test_tree_evaluation_of_both_interfaces():
    from nav_policy.core.tree_evaluation import evaluate_trees
    res = evaluate_trees(OmegaRule(), 'validation', trees=2, episodes=2, seed=0, driver='paper',
                         random_episodes=1)
    assert res['episodes'] == 2 and res['interface'] == 'driver paper' and res['random']['episodes'] == 1
    assert sum(t['episodes'] for t in res['per_tree'].values()) == 2
    with pytest.raises(ValueError):
        evaluate_trees(OmegaRule(), 'train', trees=2, episodes=1)


@pytest.mark.unit
def test_warmup_takes_the_teachers_actions_before_learning_starts():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from nav_policy.core.learned_insertion import TeacherWarmup
    from nav_policy.core.learned_training import _warmup_sac_class
    teacher = TeacherWarmup(noise=0.0, random_probability=0.0)
    cfg = EnvConfig(learned=LearnedInsertion())
    env = DummyVecEnv([lambda: GuidewireNavEnv(config=cfg)] * 2)
    model = make_sac(SacConfig(net_arch=(16, 16), update='sb3', buffer_size=256, batch_size=32),
                     env, _warmup_sac_class(teacher, 0))
    obs = env.reset()
    obs[0, 9], obs[0, 13] = 0.5, 0.0          # tip towards the wrong branch: turn, advance
    obs[1, 9], obs[1, 13] = -0.5, 0.8         # in the wrong branch: back off, no turn
    model._last_obs = obs
    acts, buffer_acts = model._sample_action(learning_starts=10, n_envs=2)
    np.testing.assert_array_equal(acts, [[0.5, 1.0], [-1.0, 0.0]])
    np.testing.assert_array_equal(acts, buffer_acts)
    model.num_timesteps = 10                  # learning has started: the policy's own actions
    acts, _ = model._sample_action(learning_starts=10, n_envs=2)
    assert acts.shape == (2, 2) and not np.array_equal(acts, [[0.5, 1.0], [-1.0, 0.0]])
    with pytest.raises(ValueError):
        TeacherWarmup(insertion=0.0)


@pytest.mark.unit
def test_sigterm_ends_a_chunk_saved(tmp_path):
    import dataclasses
    import os
    import signal
    import threading
    import time
    cfg = _tiny_run()
    cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, total_steps=100_000, eval_episodes=0))
    original = signal.getsignal(signal.SIGTERM)
    done = threading.Event()

    def terminate_once_learning():            # the chunk's handler in place, some steps taken: SIGTERM
        while not done.is_set() and signal.getsignal(signal.SIGTERM) is original:
            time.sleep(0.05)
        if not done.wait(1.0):
            os.kill(os.getpid(), signal.SIGTERM)
    thread = threading.Thread(target=terminate_once_learning, daemon=True)
    thread.start()
    try:
        res = train_learned(cfg, tmp_path / 'run', progress_bar=False)
    finally:
        done.set()
        thread.join(5)
    assert 0 < res['steps'] < 100_000 and not res['done']
    progress = json.loads((tmp_path / 'run' / 'state' / 'progress.json').read_text())
    assert progress['steps'] == res['steps'] and progress['chunks'][-1]['finished']
    assert signal.getsignal(signal.SIGTERM) is original            # the handler is the caller's again
