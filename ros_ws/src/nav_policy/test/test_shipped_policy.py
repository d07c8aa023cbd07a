"""The shipped SAC policy: provenance, and a regression check of its success on a few fixed-seed episodes."""
import json

import pytest

from nav_policy.cli import DEFAULT_POLICY
from nav_policy.core.env import EnvConfig
from nav_policy.core.evaluation import EvalSpec, RandomPolicy, evaluate
from nav_policy.evaluation_cli import load_policy

MODELS = DEFAULT_POLICY.parent
#: successes out of EPISODES (static, seed 0): the shipped policy (warm start, --bc-weight 6) Y 7, heart 7,
#: liver 3; uniformly random actions on the same episodes 5, 1, 0; the warm-started policy shipped before it
#: (--bc-weight 2) 7, 6, 4; the one before that (SAC from scratch) 8, 3, 3 (all with the simulator's retry budget,
#: SimConfig.retry_max_iterations). The thresholds leave a margin for numerics on other CPUs; they fail for
#: random actions in the heart and the liver and for the from-scratch policy in the heart.
EPISODES = 8
MIN_SUCCESSES = {'ybif': 6, 'heart': 4, 'liver': 2}


@pytest.fixture(scope='module')
def policy():
    return load_policy(str(DEFAULT_POLICY))


@pytest.mark.unit
def test_policy_ships_with_its_command_seed_config_and_curve():
    assert DEFAULT_POLICY.is_file() and DEFAULT_POLICY.stat().st_size < 20e6
    info = json.loads((MODELS / 'training.json').read_text())
    assert info['command'].startswith('gwnav policy train') and info['seed'] == 0 and info['steps'] == 175_000
    assert '--warm-start' in info['command'] and info['config']['warm_start']['bc_weight'] == 6.0
    sac = info['config']['sac']
    assert (sac['learning_rate'], sac['buffer_size'], sac['batch_size'], sac['gamma']) == (1e-4, 10_000, 256, 0.98)
    assert sac['net_arch'] == [256, 256, 256]
    assert (MODELS / 'learning_curve.png').is_file()


@pytest.mark.slow
@pytest.mark.parametrize('anatomy', ['ybif', 'heart', 'liver'])
def test_shipped_policy_success_does_not_regress(policy, anatomy):
    res = evaluate(policy, EvalSpec(anatomy, 'static', EPISODES, seed=0))
    assert res['outcomes']['success'] >= MIN_SUCCESSES[anatomy], res['per_target']


@pytest.mark.slow
def test_shipped_policy_beats_random_actions_in_the_y(policy):
    spec = EvalSpec('ybif', 'static', EPISODES, seed=1)
    ours = evaluate(policy, spec)['outcomes']['success']
    rnd = evaluate(RandomPolicy(1), spec)['outcomes']['success']
    assert ours > rnd


@pytest.mark.slow
def test_retrying_driver_lifts_the_shipped_policy_in_the_liver(policy):
    """The same 8 static liver episodes (seed 0) with the retrying insertion driver: 8 successes measured on
    2026-12-18 (the paper's driver: 4, all others wrong branches), so a broken retry falls below 6."""
    res = evaluate(policy, EvalSpec('liver', 'static', EPISODES, seed=0), EnvConfig.with_driver('retry'))
    assert res['outcomes']['success'] >= 6, res['per_target']
