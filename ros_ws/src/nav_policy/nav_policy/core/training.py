"""SAC training of the navigation policy with the paper's settings (section III), on the procedural shapes.

Stable-Baselines3 SAC: learning rate 1e-4, buffer 10,000, batch 256, gamma 0.98, learned entropy coefficient,
actor and critic 3 x 256, one gradient update per environment step, 175,000 steps of dt = 0.01 s. Logs: SB3's
CSV (``progress.csv``), our per-episode CSV (``episodes.csv``: outcome, return, length, reward terms) and periodic
deterministic evaluations on held-out bifurcations (another seed of the shape set, ``evaluations.csv``); at the end
``policy.zip``, ``training.json`` (config, seed, command, wall time and where it went) and ``learning_curve.png``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .env import EnvConfig, GuidewireNavEnv
from .precision import SAC_UPDATES, check_matmul_precision, matmul_precision, resolve_matmul_precision
from .rollout import run_policy_episode
from .scenarios import ProceduralConfig, ProceduralScenarios
from .warm_start import (
    WarmStartConfig,
    add_rule_regularisation,
    behaviour_clone,
    collect_demonstrations,
    make_warm_sac_class,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SacConfig:
    total_steps: int = 175_000
    learning_rate: float = 1e-4
    buffer_size: int = 10_000
    batch_size: int = 256
    gamma: float = 0.98
    net_arch: tuple[int, ...] = (256, 256, 256)
    learning_starts: int = 1_000
    train_freq: int = 1
    gradient_steps: int = 1
    torch_threads: int = 2
    eval_every_steps: int = 12_500
    eval_episodes: int = 10
    heldout_shape_seed: int = 1
    seed: int = 0
    #: torch's fp32 matmul mode on the CPU: 'ieee' (float32), 'bf16' (bfloat16 products with float32
    #: accumulation) or 'auto' (bf16 where the CPU runs it natively, ieee elsewhere); core/bench.py measures what
    #: bf16 saves: on this 2-core machine the 175,000-step run needs it to stay within 60 min on slow days
    matmul_precision: str = 'auto'
    #: torch's fused (one-kernel) CPU Adam for the actor and critics instead of its per-tensor loop: the same
    #: update rule, about 1 ms less per SAC update (core/bench.py)
    fused_adam: bool = True
    #: the gradient step: 'fused' (:mod:`.sac_update`, SB3's SAC update computed layer by layer without
    #: autograd: the same update, 24-28 % less time a step here with 2 threads) or 'sb3' (``SAC.train`` itself)
    update: str = 'fused'

    def __post_init__(self) -> None:
        if self.update not in SAC_UPDATES:
            raise ValueError(f'SacConfig.update must be one of {SAC_UPDATES}, got {self.update!r}')
        if self.total_steps < 1 or self.buffer_size < self.batch_size or self.batch_size < 1:
            raise ValueError('need total_steps >= 1 and buffer_size >= batch_size >= 1')
        if not (0 < self.learning_rate < 1 and 0 < self.gamma < 1):
            raise ValueError('need 0 < learning_rate < 1 and 0 < gamma < 1')
        if self.eval_every_steps < 1 or self.eval_episodes < 0 or self.torch_threads < 1:
            raise ValueError('need eval_every_steps >= 1, eval_episodes >= 0, torch_threads >= 1')
        check_matmul_precision(self.matmul_precision, 'SacConfig.matmul_precision')


@dataclass(frozen=True)
class TrainConfig:
    sac: SacConfig = field(default_factory=SacConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    procedural: ProceduralConfig = field(default_factory=ProceduralConfig)
    #: None: SAC from scratch (the paper); else the warm start from the Omega rule of :mod:`.warm_start`
    warm_start: WarmStartConfig | None = None

    def __post_init__(self) -> None:
        if self.warm_start is not None and self.warm_start.demo_steps >= self.sac.total_steps:
            raise ValueError('the warm start\'s demo_steps must be fewer than the run\'s total steps')


def config_to_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=float))


def make_sac(sac: SacConfig, env, sac_class=None, ent_coef: str = 'auto', learning_starts: int | None = None):
    """SB3 SAC (or ``sac_class``) with the paper's settings of ``sac`` on ``env``, on the CPU; its ``train``
    is :mod:`.sac_update`'s when ``sac.update`` is 'fused'."""
    if sac_class is None:
        from stable_baselines3 import SAC as sac_class
    if sac.update == 'fused':
        from .sac_update import make_fused_sac_class
        sac_class = make_fused_sac_class(sac_class)
    return sac_class('MlpPolicy', env, learning_rate=sac.learning_rate, buffer_size=sac.buffer_size,
                     batch_size=sac.batch_size, gamma=sac.gamma, ent_coef=ent_coef, train_freq=sac.train_freq,
                     gradient_steps=sac.gradient_steps,
                     learning_starts=sac.learning_starts if learning_starts is None else learning_starts,
                     policy_kwargs={'net_arch': list(sac.net_arch),
                                    'optimizer_kwargs': {'fused': True} if sac.fused_adam else {}},
                     seed=sac.seed, verbose=0, device='cpu')


#: held-out evaluation episode i is seeded HELDOUT_SEED_OFFSET + i
HELDOUT_SEED_OFFSET = 10_000


def heldout_env(cfg: TrainConfig) -> GuidewireNavEnv:
    """The environment of the run's held-out evaluations: the procedural Ys of another shape seed
    (``SacConfig.heldout_shape_seed``), episodes seeded ``HELDOUT_SEED_OFFSET + i``."""
    shapes = dataclasses.replace(cfg.procedural.shapes, seed=cfg.sac.heldout_shape_seed)
    return GuidewireNavEnv(ProceduralScenarios(dataclasses.replace(cfg.procedural, shapes=shapes)), cfg.env)


def train(cfg: TrainConfig, out_dir: str | Path, progress: bool = True, command: str = '') -> dict:
    """Train SAC; write the policy, logs and plot under ``out_dir``; return the summary dict."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    out = Path(out_dir)
    (out / 'checkpoints').mkdir(parents=True, exist_ok=True)    # the policy at every held-out evaluation
    sac = cfg.sac
    torch.set_num_threads(sac.torch_threads)
    env = GuidewireNavEnv(ProceduralScenarios(cfg.procedural), cfg.env)
    env.reset(seed=sac.seed)
    env.action_space.seed(sac.seed)
    heldout = heldout_env(cfg)
    ws = cfg.warm_start
    sac_class, ent_coef, learning_starts, learn_steps = SAC, 'auto', sac.learning_starts, sac.total_steps
    if ws is not None:
        # the demonstrations fill the buffer and count in the run's environment steps
        sac_class, ent_coef, learning_starts = make_warm_sac_class(), f'auto_{ws.init_ent_coef}', 0
        learn_steps = sac.total_steps - ws.demo_steps
    model = make_sac(sac, env, sac_class, ent_coef, learning_starts)
    warm_summary = None
    if ws is not None:
        teacher = ws.teacher()
        t_ws = time.perf_counter()
        model.critic_only_steps = ws.critic_only_steps
        demo_env = GuidewireNavEnv(ProceduralScenarios(cfg.procedural), cfg.env)
        demos = collect_demonstrations(demo_env, teacher, ws.demo_steps, ws.explore_probability,
                                       seed=sac.seed + ws.demo_seed_offset, replay_buffer=model.replay_buffer)
        t_bc = time.perf_counter()
        bc = behaviour_clone(model.actor, demos['obs'], demos['rule_actions'], ws, seed=sac.seed)
        add_rule_regularisation(model, teacher, ws.bc_weight, sac.batch_size, ws.hold_weight)
        oc = list(demos['outcomes'])
        warm_summary = {'config': config_to_dict(ws), 'demo_episodes': len(oc),
                        'demo_success_rate': oc.count('success') / len(oc) if oc else float('nan'),
                        'demo_time_s': t_bc - t_ws, 'bc_time_s': time.perf_counter() - t_bc, **bc}
        model.save(out / 'policy_warm_start.zip')     # the cloned policy, before any SAC update
        log.info('warm start: %d demonstration episodes (%.0f %% success), behaviour cloning %s', len(oc),
                 100 * warm_summary['demo_success_rate'], bc)
    model.set_logger(configure(str(out / 'sb3'), ['csv']))
    timing = {'env_s': 0.0, 'eval_s': 0.0}

    class Monitor(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.ep_file = open(out / 'episodes.csv', 'w', newline='')
            self.ep = csv.writer(self.ep_file)
            self.ep.writerow(['step', 'outcome', 'target', 'return', 'length', 'r_direction', 'r_progress',
                              'r_action', 'time_s'])
            self.ev_file = open(out / 'evaluations.csv', 'w', newline='')
            self.ev = csv.writer(self.ev_file)
            self.ev.writerow(['step', 'success_rate', 'failure_rate', 'timeout_rate', 'mean_return'])
            self.ret, self.len = 0.0, 0
            self.terms = np.zeros(3)
            self.outcomes: list[str] = []
            self.bar = None
            if progress:
                from tqdm import tqdm
                self.bar = tqdm(total=learn_steps, desc='SAC', unit='step', smoothing=0.05)

        def _on_step(self) -> bool:
            info = self.locals['infos'][0]
            self.ret += float(self.locals['rewards'][0])
            self.len += 1
            self.terms += [info['r_direction'], info['r_progress'], info['r_action']]
            if self.locals['dones'][0]:
                self.outcomes.append(info['outcome'])
                self.ep.writerow([self.num_timesteps, info['outcome'], info['target'], f'{self.ret:.4f}', self.len,
                                  *[f'{v:.4f}' for v in self.terms], f"{info['elapsed_s']:.3f}"])
                self.ep_file.flush()
                self.ret, self.len = 0.0, 0
                self.terms[:] = 0
            if self.num_timesteps % sac.eval_every_steps == 0 and sac.eval_episodes:
                t0 = time.perf_counter()
                res = [run_policy_episode(heldout, self.model, seed=HELDOUT_SEED_OFFSET + i)
                       for i in range(sac.eval_episodes)]
                timing['eval_s'] += time.perf_counter() - t0
                oc = [r['outcome'] for r in res]
                self.ev.writerow([self.num_timesteps, oc.count('success') / len(oc), oc.count('failure') / len(oc),
                                  oc.count('timeout') / len(oc), f"{np.mean([r['return'] for r in res]):.3f}"])
                self.ev_file.flush()
                self.model.save(out / 'checkpoints' / f'policy_{self.num_timesteps}.zip')
            if self.bar is not None:
                self.bar.update(1)
                if self.num_timesteps % 500 == 0 and self.outcomes:
                    last = self.outcomes[-50:]
                    rate = last.count('success') / len(last)
                    self.bar.set_postfix(episodes=len(self.outcomes), success=f'{rate:.2f}')
            return True

        def _on_training_end(self) -> None:
            self.ep_file.close()
            self.ev_file.close()
            if self.bar is not None:
                self.bar.close()

    # time spent in the environment (simulator + observation) vs the learner
    orig_step = env.step

    def timed_step(action):
        t0 = time.perf_counter()
        r = orig_step(action)
        timing['env_s'] += time.perf_counter() - t0
        return r

    env.step = timed_step
    t0 = time.perf_counter()
    with matmul_precision(sac.matmul_precision):
        model.learn(total_timesteps=learn_steps, callback=Monitor(), progress_bar=False)
    wall = time.perf_counter() - t0
    warm_s = 0.0 if warm_summary is None else warm_summary['demo_time_s'] + warm_summary['bc_time_s']
    wall += warm_s                                # the warm start is part of the run's wall time
    model.save(out / 'policy.zip')
    summary = {
        'command': command, 'seed': sac.seed, 'config': config_to_dict(cfg),
        'wall_time_s': wall, 'env_time_s': timing['env_s'], 'eval_time_s': timing['eval_s'],
        'warm_start_time_s': warm_s, 'learner_time_s': wall - timing['env_s'] - timing['eval_s'] - warm_s,
        'steps': sac.total_steps,
        'torch_threads': sac.torch_threads, 'matmul_precision_used': resolve_matmul_precision(sac.matmul_precision),
        'sac_steps': learn_steps, 'warm_start': warm_summary,
    }
    summary.update(training_curves(out))
    (out / 'training.json').write_text(json.dumps(summary, indent=2))
    plot_learning_curve(out, out / 'learning_curve.png')
    return summary


def training_curves(out: Path) -> dict:
    """Summary numbers of the logged episodes and evaluations."""
    eps = list(csv.DictReader(open(out / 'episodes.csv')))
    evs = list(csv.DictReader(open(out / 'evaluations.csv')))
    last = eps[-100:]
    res = {'episodes': len(eps),
           'last_100_success_rate': (sum(e['outcome'] == 'success' for e in last) / len(last)) if last else None}
    if evs:
        res['final_heldout_success_rate'] = float(evs[-1]['success_rate'])
    return res


def plot_learning_curve(out: Path, png: Path, title: str = 'SAC training on procedural bifurcations',
                        eval_label: str = 'held-out bifurcations (deterministic)') -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    eps = list(csv.DictReader(open(out / 'episodes.csv')))
    evs = list(csv.DictReader(open(out / 'evaluations.csv')))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if eps:
        steps = np.array([int(e['step']) for e in eps])
        succ = np.array([e['outcome'] == 'success' for e in eps], float)
        ret = np.array([float(e['return']) / max(int(e['length']), 1) for e in eps])
        k = min(30, len(eps))
        kern = np.ones(k) / k
        ax[0].plot(steps, ret, '.', ms=2, alpha=0.3, color='C0')
        if len(eps) >= k:
            ax[0].plot(steps[k - 1:], np.convolve(ret, kern, 'valid'), color='C0', label=f'mean reward/step ({k} ep.)')
            ax[1].plot(steps[k - 1:], np.convolve(succ, kern, 'valid'), color='C0', label=f'training success ({k} ep.)')
    if evs:
        ax[1].plot([int(e['step']) for e in evs], [float(e['success_rate']) for e in evs], 'o-', color='C3',
                   label=eval_label)
    ax[0].set_xlabel('environment step')
    ax[0].set_ylabel('reward per step')
    ax[1].set_xlabel('environment step')
    ax[1].set_ylabel('success rate')
    ax[1].set_ylim(-0.02, 1.02)
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc='lower right', fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
