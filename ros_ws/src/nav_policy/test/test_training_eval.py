"""SAC training smoke test, evaluation statistics, and the gwnav policy commands."""
import json
import subprocess
import sys

import numpy as np
import pytest

from nav_policy.core.evaluation import EvalSpec, OmegaRule, RandomPolicy, evaluate, summarize, wilson_interval
from nav_policy.core.training import SacConfig, TrainConfig, train


@pytest.mark.numerical
def test_wilson_interval_known_values():
    lo, hi = wilson_interval(97, 100)
    assert lo == pytest.approx(0.9154, abs=1e-3) and hi == pytest.approx(0.9897, abs=1e-3)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


@pytest.mark.unit
def test_short_training_run_writes_a_loadable_policy(tmp_path):
    cfg = TrainConfig(sac=SacConfig(total_steps=400, learning_starts=100, eval_every_steps=200, eval_episodes=1,
                                    buffer_size=1000, batch_size=64))
    summary = train(cfg, tmp_path, progress=False, command='test')
    for name in ('policy.zip', 'training.json', 'learning_curve.png', 'episodes.csv', 'evaluations.csv'):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / 'training.json').read_text())
    assert saved['steps'] == 400 and saved['config']['sac']['gamma'] == 0.98
    assert saved['config']['sac']['net_arch'] == [256, 256, 256]
    assert summary['wall_time_s'] >= summary['env_time_s'] > 0
    from stable_baselines3 import SAC
    model = SAC.load(tmp_path / 'policy.zip', device='cpu')
    assert model.gamma == 0.98 and model.batch_size == 64
    obs = np.zeros(model.observation_space.shape, np.float32)
    a, _ = model.predict(obs, deterministic=True)
    assert a.shape == (1,) and -1 <= float(a[0]) <= 1


@pytest.mark.unit
def test_evaluation_counts_and_random_baseline_on_the_y():
    spec = EvalSpec('ybif', 'static', episodes=6, seed=3)
    res = evaluate(RandomPolicy(0), spec)
    assert res['episodes'] == 6 and sum(res['outcomes'].values()) == 6
    assert res['random_baseline'] == pytest.approx(0.5)
    assert sum(t['episodes'] for t in res['per_target'].values()) == 6
    lo, hi = res['success_ci95']
    assert lo <= res['success_rate'] <= hi


@pytest.mark.unit
def test_summary_breaks_down_targets():
    from guidewire_sim.core.anatomy.procedural import ybif_tree
    tree = ybif_tree()
    results = [{'outcome': 'success', 'target': 'T1', 'time_s': 4.0, 'reason': ''},
               {'outcome': 'failure', 'target': 'T2', 'time_s': 3.0, 'reason': 'tip 5 mm into branch 1 (off the path'},
               {'outcome': 'success', 'target': 'T2', 'time_s': 6.0, 'reason': ''}]
    res = summarize(results, tree, EvalSpec('ybif', 'static', 3))
    assert res['success_rate'] == pytest.approx(2 / 3) and res['mean_time_to_target_s'] == pytest.approx(5.0)
    assert res['per_target']['T2'] == {'episodes': 2, 'successes': 1, 'success_rate': 0.5, 'bifurcations': 1}
    assert res['failure_kinds'] == {'wrong branch': 1}


@pytest.mark.unit
def test_omega_rule_turns_only_while_the_tip_bends_towards_the_wrong_branch():
    from nav_policy.core.observation import ObservationConfig
    names = ObservationConfig().names()
    obs = np.zeros(len(names), np.float32)
    rule = OmegaRule(-0.15)
    for omega, expected in ((0.6, 1.0), (-0.1, 1.0), (-0.2, 0.0), (-0.9, 0.0)):
        obs[names.index('omega')] = omega
        a = rule(obs)
        assert a.shape == (1,) and a.dtype == np.float32 and float(a[0]) == expected
    with pytest.raises(ValueError, match='threshold'):
        OmegaRule(1.5)
    # in the static Y it reaches targets that holding still (a = 0 everywhere) misses
    spec = EvalSpec('ybif', 'static', episodes=6, seed=0)
    ours = evaluate(rule, spec)['outcomes'].get('success', 0)
    still = evaluate(lambda o: np.zeros(1, np.float32), spec)['outcomes'].get('success', 0)
    assert ours > still, (ours, still)


@pytest.mark.unit
def test_zeta_gated_rule_also_turns_while_the_distal_tip_is_off_the_path_ahead():
    from nav_policy.core.evaluation import parse_rule
    from nav_policy.core.observation import ObservationConfig
    names = ObservationConfig().names()
    rule = parse_rule('-0.15,0.2')
    assert (rule.threshold, rule.zeta_threshold, rule.spec()) == (-0.15, 0.2, 'rule:-0.15,0.2')
    obs = np.zeros((5, len(names)), np.float32)
    #            omega  zeta_t[0]  -> plain rule, gated rule
    cases = [(0.6, 0.9, 1.0, 1.0),      # towards the wrong branch: both turn
             (-0.5, 0.9, 0.0, 0.0),     # away from it and along the path ahead: both hold
             (-0.5, 0.1, 0.0, 1.0),     # away from it but off the path ahead: only the gated rule turns
             (-0.5, 0.2, 0.0, 0.0),     # at the gate (strict <)
             (-0.9, -0.7, 0.0, 1.0)]
    for i, (omega, zeta, _, _) in enumerate(cases):
        obs[i, names.index('omega')], obs[i, names.index('zeta_t[0]')] = omega, zeta
    plain = parse_rule('')
    assert plain.zeta_threshold is None and plain.spec() == 'rule:-0.15'
    for i, (_, _, want_plain, want_gated) in enumerate(cases):
        assert float(plain(obs[i])[0]) == want_plain and float(rule(obs[i])[0]) == want_gated, cases[i]
    np.testing.assert_array_equal(rule.batch_actions(obs)[:, 0], [c[3] for c in cases])
    assert rule.batch_actions(obs).dtype == np.float32
    import torch
    t = rule.batch_actions(torch.as_tensor(obs))
    assert t.dtype == torch.float32 and t[:, 0].tolist() == [c[3] for c in cases]
    slow = parse_rule('-0.15,0.2,0.25')       # the zeta gate alone turns at a quarter of full speed
    assert slow.spec() == 'rule:-0.15,0.2,0.25'
    np.testing.assert_array_equal(slow.batch_actions(obs)[:, 0], [1.0, 0.0, 0.25, 0.0, 0.25])
    for bad, match in (('x', 'numbers'), ('1,2,3,4', '4 numbers'), ('-0.1,5', 'zeta threshold'), ('2', 'threshold'),
                       ('-0.1,0.2,0', 'zeta rate')):
        with pytest.raises(ValueError, match=match):
            parse_rule(bad)


@pytest.mark.unit
def test_eval_spec_validation():
    with pytest.raises(ValueError, match='condition'):
        EvalSpec('heart', 'moving')
    with pytest.raises(ValueError, match='episodes'):
        EvalSpec('heart', 'static', episodes=0)


@pytest.mark.unit
@pytest.mark.parametrize('argv', [['policy', 'eval', '--anatomy', 'ybif', '--condition', 'dynamic', '--motion', 'none'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', '/nonexistent.zip'],
                                  ['policy', 'eval', '--anatomy', 'nowhere.json'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule:fast'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule:3'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule:-0.1,0.2,3'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule:-0.1,0.2,0.3,1'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule+'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule+/nonexistent.zip'],
                                  ['policy', 'eval', '--anatomy', 'ybif', '--policy', 'rule+rule:fast'],
                                  ['policy', 'train', '--warm-start', '--warm-start-rule', 'omega', '--steps', '10',
                                   '--out', '/tmp/gwnav-x'],
                                  ['policy', 'train', '--inlet-mm', '-5', '--steps', '10', '--out', '/tmp/gwnav-x'],
                                  ['policy', 'train', '--nu-max-deg', '95', '--steps', '10', '--out', '/tmp/gwnav-x'],
                                  ['policy', 'train', '--period-range-s', '3', '1', '--steps', '10',
                                   '--out', '/tmp/gwnav-x'],
                                  ['policy', 'train', '--period-range-s', '0.5', 'nan', '--steps', '10',
                                   '--out', '/tmp/gwnav-x']])
def test_policy_cli_bad_input_is_one_line_exit_2(argv):
    p = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', *argv], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith('gwnav: error:'), p.stderr


@pytest.mark.unit
def test_eval_cli_runs_the_chosen_insertion_driver(tmp_path):
    p = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'policy', 'eval', '--anatomy', 'ybif',
                        '--episodes', '2', '--policy', 'rule', '--driver', 'retry', '--json', '--out', str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res['driver'] == 'retry' and res['episodes'] == 2
    assert json.loads((tmp_path / 'eval.json').read_text())['driver'] == 'retry'
    bad = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'policy', 'eval', '--anatomy', 'ybif',
                          '--driver', 'fast'], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and 'invalid choice' in bad.stderr


@pytest.mark.unit
def test_table_markdown_names_the_insertion_driver():
    from nav_policy.evaluation_cli import table_markdown
    cell = {'success_rate': 0.5, 'success_ci95': [0.3, 0.7], 'random_baseline': 0.125, 'centerlines': None}
    md = table_markdown({'driver': 'retry', 'episodes': 4, 'seed': 3,
                         'cells': {'heart': {'static': cell, 'random_measured': dict(cell, success_rate=0.25)}}})
    assert '| heart | static | 50 (30-70) | 90 | 12.5 | 25 |' in md
    assert 'Insertion driver: retry; 4 episodes per cell, seed 3.' in md
