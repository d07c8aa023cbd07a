"""``gwnav policy bench`` (core/bench.py): the timing of a training step, and the learner's matmul precision."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from nav_policy.core.bench import (
    PAPER_STEPS,
    PolicyBenchConfig,
    bench_training_step,
    matmul_precision,
    native_bf16,
    resolve_matmul_precision,
)
from nav_policy.core.training import SacConfig


@pytest.mark.unit
def test_bench_times_both_parts_and_projects_the_paper_run():
    res = bench_training_step(PolicyBenchConfig(env_steps=300, updates=6, blocks=2, warmup_updates=1))
    assert res['sac_updates'] == 6 and res['env_steps'] == 300
    assert 0 < res['env_step_ms'] < 1e3 and 0 < res['sac_update_ms_fastest_block'] <= res['sac_update_ms'] < 1e4
    assert res['step_ms'] == pytest.approx(res['env_step_ms'] + res['sac_update_ms'])
    assert res['projected_175k_steps_min'] == pytest.approx(PAPER_STEPS * res['step_ms'] / 60e3)
    assert res['projected_within_bar'] == (res['projected_175k_steps_min'] <= 60.0)
    assert torch.get_num_threads() >= 1 and torch.backends.mkldnn.matmul.fp32_precision != 'bf16'


@pytest.mark.unit
def test_matmul_precision_is_scoped_and_checked():
    before = torch.backends.mkldnn.matmul.fp32_precision
    with pytest.raises(ValueError, match='matmul precision'):
        with matmul_precision('tf32'):
            pass
    if native_bf16():
        x = torch.randn(64, 256, dtype=torch.float32)
        w = torch.randn(256, 256, dtype=torch.float32)
        exact = x @ w
        with matmul_precision('bf16'):
            assert torch.backends.mkldnn.matmul.fp32_precision == 'bf16'
            reduced = torch.nn.functional.linear(x, w.T)
        assert reduced.dtype == torch.float32
        # bfloat16 products (8 significant bits), float32 sums: close to float32, but not equal to it
        rel = float((reduced - exact).abs().max() / exact.abs().max())
        assert 0 < rel < 2e-2
    else:
        with pytest.raises(ValueError, match='native bfloat16'):
            with matmul_precision('bf16'):
                pass
    assert torch.backends.mkldnn.matmul.fp32_precision == before
    with pytest.raises(ValueError, match='matmul_precision'):
        SacConfig(matmul_precision='fp16')


@pytest.mark.unit
def test_auto_precision_is_bf16_only_where_the_cpu_runs_it_natively():
    assert resolve_matmul_precision('auto') == ('bf16' if native_bf16() else 'ieee')
    assert resolve_matmul_precision('ieee') == 'ieee' and resolve_matmul_precision('bf16') == 'bf16'
    before = torch.backends.mkldnn.matmul.fp32_precision
    with matmul_precision('auto'):
        assert torch.backends.mkldnn.matmul.fp32_precision == resolve_matmul_precision('auto')
    assert torch.backends.mkldnn.matmul.fp32_precision == before
    # the defaults are the fast learner: auto precision and fused Adam
    assert (SacConfig().matmul_precision, SacConfig().fused_adam) == ('auto', True)


@pytest.mark.unit
@pytest.mark.parametrize('argv', [['--updates', '0'], ['--threads', '0'], ['--matmul-precision', 'fp8'],
                                  ['--env-steps', '10']])
def test_bench_cli_rejects_bad_arguments_in_one_line(argv):
    proc = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'policy', 'bench', *argv],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr and proc.stderr.strip().count('\n') <= 2


@pytest.mark.slow
def test_bench_cli_prints_json():
    proc = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'policy', 'bench', '--env-steps', '300',
                           '--updates', '12', '--json'], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res['matmul_precision'] == resolve_matmul_precision('auto') and res['sac_updates'] == 12
    assert res['matmul_precision_requested'] == 'auto' and res['fused_adam'] is True


@pytest.mark.unit
def test_fused_adam_is_wired_to_both_optimizers_and_keeps_the_update_rule():
    """SacConfig.fused_adam swaps torch's per-tensor Adam for the fused one: same SAC update to float32 rounding."""
    import gymnasium as gym
    from stable_baselines3.common.logger import Logger

    from nav_policy.core.training import make_sac

    models = []
    for fused in (False, True):
        env = gym.make('Pendulum-v1')
        model = make_sac(SacConfig(seed=3, fused_adam=fused, net_arch=(64, 64)), env, learning_starts=0)
        model.set_logger(Logger(folder=None, output_formats=[]))
        for opt in (model.actor.optimizer, model.critic.optimizer):
            assert bool(opt.defaults.get('fused')) is fused
        models.append(model)
    plain, fused = models
    fused.policy.load_state_dict(plain.policy.state_dict())
    rng = np.random.default_rng(0)
    for _ in range(300):                        # one shared buffer of random transitions
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        act = rng.uniform(-1, 1, size=(1, 1)).astype(np.float32)
        args = (obs, obs + 0.1, act, rng.normal(size=1).astype(np.float32), np.array([False]), [{}])
        plain.replay_buffer.add(*args)
        fused.replay_buffer.add(*args)
    start = {k: v.clone() for k, v in plain.policy.state_dict().items()}
    for model in models:
        torch.manual_seed(0)                    # the same batches and reparameterisation noise
        np.random.seed(0)
        model.train(gradient_steps=5, batch_size=64)
    moved = 0.0
    for k, v in plain.policy.state_dict().items():
        w = fused.policy.state_dict()[k]
        step = (v - start[k]).abs().max()
        moved = max(moved, float(step))
        assert torch.allclose(v, w, rtol=0, atol=1e-5 + 1e-3 * float(step)), k
    assert moved > 1e-5                         # the update did move the networks
