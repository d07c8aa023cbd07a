"""The shipped SAC policy: provenance, and a regression check of its success on a few fixed-seed episodes."""
import json

import pytest

from nav_policy.cli import DEFAULT_POLICY
from nav_policy.core.env import EnvConfig
from nav_policy.core.evaluation import EvalSpec, RandomPolicy, evaluate
from nav_policy.evaluation_cli import load_policy

MODELS = DEFAULT_POLICY.parent
#: successes out of EPISODES (static, seed 0), measured 2026-12-18 for the shipped policy (trained with the
#: retrying driver): with the paper's driver Y 8, heart 5, liver 7; with the retrying driver Y 8, heart 7,
#: liver 7. Uniformly random actions on the same episodes: Y 5, heart 1, liver 0 with the paper's driver, heart 1,
#: liver 3 with the retrying one. The policy shipped before it (trained with the paper's driver) reached Y 7,
#: heart 7, liver 3 with the paper's driver. With the main job's driver (``retry-search-short``, measured
#: 2026-12-22): Y 8, heart 7, liver 8; random actions Y 5, heart 4, liver 3. With the main job's driver since
#: 2026-12-24 (``retry-search-short-transit``, measured then): Y 8, heart 8, liver 8; random actions
#: (``RandomPolicy(0)``) Y 6, heart 6, liver 3. The thresholds leave a margin for numerics on other CPUs and fail
#: for random actions in the heart and the liver (and, for the main job's driver, in the Y). The retrying
#: driver's thresholds (Y 6, heart 5, liver 5) were checked until 2026-12-22, ``retry-search-short``'s (Y 7,
#: heart 6, liver 6) until 2026-12-24.
EPISODES = 8
MIN_SUCCESSES = {'paper': {'ybif': 6, 'heart': 3, 'liver': 4},
                 'retry-search-short-transit': {'ybif': 7, 'heart': 7, 'liver': 6}}


@pytest.fixture(scope='module')
def policy():
    return load_policy(str(DEFAULT_POLICY))


@pytest.mark.unit
def test_policy_ships_with_its_command_seed_config_and_curve():
    assert DEFAULT_POLICY.is_file() and DEFAULT_POLICY.stat().st_size < 20e6
    info = json.loads((MODELS / 'training.json').read_text())
    assert info['command'].startswith('gwnav policy train') and info['seed'] == 0 and info['steps'] == 175_000
    assert '--warm-start' in info['command'] and info['config']['warm_start']['bc_weight'] == 6.0
    assert '--driver retry' in info['command'] and info['config']['env']['driver']['retry'] is True
    sac = info['config']['sac']
    assert (sac['learning_rate'], sac['buffer_size'], sac['batch_size'], sac['gamma']) == (1e-4, 10_000, 256, 0.98)
    assert sac['net_arch'] == [256, 256, 256]
    assert (MODELS / 'learning_curve.png').is_file()


@pytest.mark.slow
@pytest.mark.parametrize('driver', ['paper', 'retry-search-short-transit'])
@pytest.mark.parametrize('anatomy', ['ybif', 'heart', 'liver'])
def test_shipped_policy_success_does_not_regress(policy, anatomy, driver):
    res = evaluate(policy, EvalSpec(anatomy, 'static', EPISODES, seed=0), EnvConfig.with_driver(driver))
    assert res['outcomes']['success'] >= MIN_SUCCESSES[driver][anatomy], res['per_target']


@pytest.mark.slow
def test_shipped_policy_beats_random_actions_in_the_y(policy):
    # with the paper's driver (with the main job's, random actions too reach the Y's targets in all 8 episodes)
    spec, paper = EvalSpec('ybif', 'static', EPISODES, seed=1), EnvConfig.with_driver('paper')
    ours = evaluate(policy, spec, paper)['outcomes']['success']
    rnd = evaluate(RandomPolicy(1), spec, paper)['outcomes']['success']
    assert ours > rnd


LEARNED_POLICY = MODELS / 'learned_policy.zip'


@pytest.mark.unit
def test_learned_policy_ships_with_its_interface_run_and_choice():
    from nav_policy.core.learned_insertion import LearnedInsertion
    from nav_policy.core.policies import policy_interface
    assert LEARNED_POLICY.is_file() and LEARNED_POLICY.stat().st_size < 20e6
    learned = load_policy(str(LEARNED_POLICY))
    assert policy_interface(learned) == LearnedInsertion(action_repeat=4)
    config = json.loads((MODELS / 'learned_config.json').read_text())
    assert config['command'].startswith('gwnav policy learn') and config['sac']['seed'] == 0
    info = json.loads((MODELS / 'learned_training.json').read_text())
    assert info['chunks'][0]['end_step'] == info['steps'] and info['shipped']['checkpoint_step'] == 200_000
    assert (MODELS / 'learned_learning_curve.png').is_file() and (MODELS / 'learned_evaluations.csv').is_file()
