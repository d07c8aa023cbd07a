"""Where a training step's time goes (``gwnav policy bench``): the environment and SAC's gradient update.

The issue's bar is the whole 175,000-step run in 60 minutes on this 2-core machine, i.e. 20.6 ms per step for
the simulator, the observation and one SAC update together. This measures the two parts separately:

* **environment**: ``GuidewireNavEnv.step`` on the training distribution (procedural Ys, the paper's settings),
  driven by the fixed Omega rule with a fifth of its actions random (so the wire turns into branches and
  episodes end and reset as in training); the transitions fill SAC's replay buffer;
* **SAC update**: ``SAC.train`` with the paper's settings (3 x 256 networks, batch 256, learned entropy
  coefficient), computed by :mod:`.sac_update` (``update='fused'``, the training's default) or by SB3 itself
  (``'sb3'``), one gradient step per call as in training, on that buffer, with ``torch_threads`` threads
  and fp32 matmuls at ``matmul_precision`` (:func:`matmul_precision`), with torch's per-tensor or (``fused_adam``)
  fused Adam.

The projection is steps x (env + update); it leaves out the held-out evaluations (about 2 % of a run) and
SB3's per-step bookkeeping, so a real run is somewhat slower. The update time is the median over ``blocks``
blocks; the fastest block is reported too (a second job on the machine shows as a gap between the two).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .precision import (  # noqa: F401  (MATMUL_PRECISIONS, SAC_UPDATES, check_matmul_precision re-exported)
    MATMUL_PRECISIONS,
    SAC_UPDATES,
    check_matmul_precision,
    matmul_precision,
    native_bf16,
    resolve_matmul_precision,
)

PAPER_STEPS = 175_000
BAR_MINUTES = 60.0


@dataclass(frozen=True)
class PolicyBenchConfig:
    env_steps: int = 2_000          # environment steps timed (and put in the replay buffer)
    updates: int = 300              # SAC updates timed, in ``blocks`` blocks
    blocks: int = 6
    warmup_updates: int = 20
    torch_threads: int = 1
    matmul_precision: str = 'auto'
    fused_adam: bool = True         # SacConfig.fused_adam
    update: str = 'fused'           # SacConfig.update: 'fused' (core/sac_update.py) or 'sb3' (SAC.train)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.env_steps < 300 or self.updates < self.blocks or self.blocks < 1 or self.warmup_updates < 0:
            raise ValueError('need env_steps >= 300 (the SAC batch is 256), updates >= blocks >= 1, warmup >= 0')
        if self.torch_threads < 1:
            raise ValueError('torch_threads must be >= 1')
        check_matmul_precision(self.matmul_precision)
        if self.update not in SAC_UPDATES:
            raise ValueError(f'update must be one of {SAC_UPDATES}, got {self.update!r}')


def bench_training_step(cfg: PolicyBenchConfig = PolicyBenchConfig(), progress=None) -> dict:
    """Time the environment step and the SAC update as :func:`~nav_policy.core.training.train` runs them."""
    import torch
    from stable_baselines3.common.logger import Logger

    from .env import EnvConfig, GuidewireNavEnv
    from .policies import OmegaRule
    from .scenarios import ProceduralConfig, ProceduralScenarios
    from .training import SacConfig, make_sac
    from .warm_start import collect_demonstrations

    threads_before = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        env = GuidewireNavEnv(ProceduralScenarios(ProceduralConfig()), EnvConfig())
        model = make_sac(SacConfig(seed=cfg.seed, torch_threads=cfg.torch_threads, fused_adam=cfg.fused_adam,
                                   update=cfg.update), env)
        model.set_logger(Logger(folder=None, output_formats=[]))
        t0 = time.perf_counter()
        demos = collect_demonstrations(env, OmegaRule(), cfg.env_steps, 0.2, seed=cfg.seed,
                                       replay_buffer=model.replay_buffer)
        env_s = time.perf_counter() - t0
        if progress is not None:
            progress.update(1)
        per_block = cfg.updates // cfg.blocks
        blocks_ms = []
        with matmul_precision(cfg.matmul_precision):
            model.train(gradient_steps=cfg.warmup_updates, batch_size=model.batch_size)
            for _ in range(cfg.blocks):
                t0 = time.perf_counter()
                for _ in range(per_block):       # one update per call, as SB3 does with train_freq = 1
                    model.train(gradient_steps=1, batch_size=model.batch_size)
                blocks_ms.append(1e3 * (time.perf_counter() - t0) / per_block)
                if progress is not None:
                    progress.update(1)
    finally:
        torch.set_num_threads(threads_before)
    env_ms = 1e3 * env_s / cfg.env_steps
    update_ms = float(np.median(blocks_ms))
    step_ms = env_ms + update_ms
    projected_min = PAPER_STEPS * step_ms / 60e3
    return {
        'torch_threads': cfg.torch_threads, 'matmul_precision': resolve_matmul_precision(cfg.matmul_precision),
        'matmul_precision_requested': cfg.matmul_precision, 'fused_adam': cfg.fused_adam, 'update': cfg.update,
        'native_bf16': native_bf16(),
        'env_steps': cfg.env_steps, 'env_episodes': int(len(demos['outcomes'])),
        'env_step_ms': env_ms,
        'sac_update_ms': update_ms, 'sac_update_ms_fastest_block': float(min(blocks_ms)),
        'sac_updates': per_block * cfg.blocks,
        'step_ms': step_ms,
        'projected_175k_steps_min': projected_min,
        'bar_min': BAR_MINUTES, 'projected_within_bar': bool(projected_min <= BAR_MINUTES),
        'bar_step_ms': BAR_MINUTES * 60e3 / PAPER_STEPS,
        'cpu_threads_available': _cpu_count(),
    }


def _cpu_count() -> int:
    import os
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                      # not on Linux
        return int(os.cpu_count() or 1)


def format_bench(res: dict) -> str:
    """One human-readable line of :func:`bench_training_step`'s result."""
    verdict = 'within' if res['projected_within_bar'] else 'over'
    return (f"env {res['env_step_ms']:.2f} ms/step + SAC update {res['sac_update_ms']:.2f} ms "
            f"({res['torch_threads']} thread(s), matmul {res['matmul_precision']}"
            f"{', fused Adam' if res['fused_adam'] else ''}, {res['update']} update) = {res['step_ms']:.2f} ms/step "
            f"-> {PAPER_STEPS:,} steps in ~{res['projected_175k_steps_min']:.0f} min ({verdict} the "
            f"{BAR_MINUTES:.0f} min bar; {res['bar_step_ms']:.1f} ms/step)")
