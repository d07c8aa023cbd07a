"""Resumable SAC training of the learned-insertion controller (issue 38), in chunks that can span sessions.

One run lives in one folder. ``train_learned(config, out)`` starts it; ``resume_learned(out)`` continues it with the
config saved there, until the run's ``sac.total_steps`` or the chunk's limits (``chunk_steps``, ``max_hours``).
At the end of every chunk, and every ``save_every_steps``, the whole learner state is saved under ``out/state``
(written to ``state.tmp`` first, then renamed: a run killed while saving keeps the previous state):

* ``model.zip``: the policy, both critics, their targets, the optimisers' moments and the entropy coefficient
  (SB3's ``save``), the step count;
* ``replay_buffer.pkl`` (SB3's ``save_replay_buffer``);
* ``rng.pkl``: numpy's, Python's and torch's generator states of the learner (its exploration noise);
* ``progress.json``: steps, episodes, chunks with their wall times.

The environments (``n_envs`` of them, :class:`~stable_baselines3.common.vec_env.SubprocVecEnv` when more than one)
are seeded ``seed + 1000 * chunk + rank`` at the start of each chunk, so a chunk's episodes are reproducible; an
episode running when a chunk ends is cut there (its transitions stay in the buffer).

Logs appended across chunks: ``episodes.csv`` (every training episode: outcome, return, reward terms),
``evaluations.csv`` (deterministic episodes on the validation trees every ``sac.eval_every_steps``, the policy of
each kept in ``checkpoints/``), SB3's ``sb3/progress.csv``; ``training.json`` and ``learning_curve.png`` after
every chunk. SIGINT (Ctrl-C) or SIGTERM ends a chunk early, saved as at its end.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import pickle
import random
import shutil
import signal
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config_io import config_from_dict, config_to_dict
from .env import EnvConfig, GuidewireNavEnv
from .learned_insertion import REWARD_TERMS, LearnedInsertion, RewardConfig, TeacherWarmup
from .policies import LEARNED_INTERFACE_ATTRIBUTE
from .precision import matmul_precision, resolve_matmul_precision
from .rollout import run_policy_episode
from .training import SacConfig, make_sac, plot_learning_curve
from .tree_scenarios import TrainingMix, build_mix, validation_scenarios

log = logging.getLogger(__name__)

#: validation episode i during training is seeded this + i
VALIDATION_SEED_OFFSET = 20_000


def _learned_sac() -> SacConfig:
    # the paper's networks and learning rate; a longer memory and horizon for the longer task (insertion too)
    return SacConfig(total_steps=1_000_000, buffer_size=300_000, gamma=0.99, learning_starts=20_000,
                     eval_every_steps=25_000, eval_episodes=20, update='sb3')


@dataclass(frozen=True)
class LearnedTrainConfig:
    sac: SacConfig = field(default_factory=_learned_sac)
    env: EnvConfig = field(default_factory=lambda: EnvConfig(learned=LearnedInsertion(),
                                                             reward=RewardConfig.navigation()))
    mix: TrainingMix = field(default_factory=TrainingMix)
    n_envs: int = 2
    save_every_steps: int = 50_000
    #: SAC's entropy coefficient is learned from this start ('auto_<x>'): SB3's default 1.0 outweighs this
    #: reward (about 0.2 per decision of progress) for tens of thousands of updates (measured: 0.35 after 10,000,
    #: every episode still a timeout of aimless actions)
    init_ent_coef: float = 0.02
    #: None: SB3's uniform random actions before learning starts; else the teacher's demonstrations
    warmup: TeacherWarmup | None = field(default_factory=TeacherWarmup)

    def __post_init__(self) -> None:
        if self.env.learned is None:
            raise ValueError('LearnedTrainConfig.env needs a learned-insertion interface (EnvConfig.learned)')
        if not 1 <= self.n_envs <= 16:
            raise ValueError(f'n_envs must be in [1, 16], got {self.n_envs}')
        if self.save_every_steps < 1:
            raise ValueError('save_every_steps must be >= 1')
        if not 0 < self.init_ent_coef <= 10:
            raise ValueError(f'init_ent_coef must be in (0, 10], got {self.init_ent_coef}')
        if self.sac.update != 'sb3':
            raise ValueError("the learned interface trains with SacConfig.update='sb3' (the fused update handles "
                             'one action dimension)')

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> LearnedTrainConfig:
        """The config saved in a run folder (``config.json``)."""
        return config_from_dict(cls, data)


class _EnvFactory:
    """Picklable maker of one training environment (for SubprocVecEnv)."""

    def __init__(self, config: LearnedTrainConfig) -> None:
        self.config = config

    def __call__(self) -> GuidewireNavEnv:
        import multiprocessing
        if multiprocessing.current_process().name != 'MainProcess':
            # a Ctrl-C reaches the whole process group: the learner saves and stops, its workers must not die first
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        return GuidewireNavEnv(build_mix(self.config.mix), self.config.env)


def _vec_env(cfg: LearnedTrainConfig):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    makers = [_EnvFactory(cfg) for _ in range(cfg.n_envs)]
    return DummyVecEnv(makers) if cfg.n_envs == 1 else SubprocVecEnv(makers, start_method='forkserver')


def _warmup_sac_class(warmup: TeacherWarmup | None, seed: int):
    """SB3's SAC, or a subclass whose steps before ``learning_starts`` take the teacher's noisy actions."""
    from stable_baselines3 import SAC
    if warmup is None:
        return SAC
    rng = np.random.default_rng(seed + 7_919)

    class WarmupSAC(SAC):
        def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
            if self.num_timesteps >= learning_starts:
                return super()._sample_action(learning_starts, action_noise, n_envs)
            acts = np.stack([warmup.action(o) for o in self._last_obs])
            acts = acts + warmup.noise * rng.normal(size=acts.shape)
            uniform = rng.random(len(acts)) < warmup.random_probability
            acts[uniform] = rng.uniform(-1.0, 1.0, size=(int(uniform.sum()), acts.shape[1]))
            acts = np.clip(acts, -1.0, 1.0).astype(np.float32)
            return acts, acts           # the action space is [-1, 1]^2: scaled and unscaled are the same

    return WarmupSAC


def _save_state(model, out: Path, progress: dict) -> None:
    import torch
    tmp, final = out / 'state.tmp', out / 'state'
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    model.save(tmp / 'model.zip')
    model.save_replay_buffer(tmp / 'replay_buffer.pkl')
    with open(tmp / 'rng.pkl', 'wb') as f:
        pickle.dump({'numpy': np.random.get_state(), 'python': random.getstate(),
                     'torch': torch.get_rng_state()}, f)
    (tmp / 'progress.json').write_text(json.dumps(progress, indent=2))
    old = out / 'state.old'
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old)


def _load_state(out: Path, env, sac_class):
    import torch
    state = out / 'state'
    model = sac_class.load(state / 'model.zip', env=env, device='cpu')
    model.load_replay_buffer(state / 'replay_buffer.pkl')
    with open(state / 'rng.pkl', 'rb') as f:
        rng = pickle.load(f)
    np.random.set_state(rng['numpy'])
    random.setstate(rng['python'])
    torch.set_rng_state(rng['torch'])
    progress = json.loads((state / 'progress.json').read_text())
    return model, progress


def _git_commit() -> str | None:
    """The commit of the code that runs (provenance of a run), when it runs from a git checkout."""
    import subprocess
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def train_learned(cfg: LearnedTrainConfig, out_dir: str | Path, chunk_steps: int | None = None,
                  max_hours: float = 2.5, progress_bar: bool = True, command: str = '') -> dict:
    """Start a run in ``out_dir`` (it must not hold one) and train its first chunk."""
    out = Path(out_dir)
    if (out / 'state').exists() or (out / 'config.json').exists():
        raise FileExistsError(f'{out} already holds a run: continue it with --resume {out}')
    out.mkdir(parents=True, exist_ok=True)
    (out / 'config.json').write_text(json.dumps({'command': command, 'commit': _git_commit(), **cfg.to_dict()},
                                                indent=2))
    return _run_chunk(cfg, out, None, chunk_steps, max_hours, progress_bar, command)


def resume_learned(out_dir: str | Path, chunk_steps: int | None = None, max_hours: float = 2.5,
                   progress_bar: bool = True, command: str = '', total_steps: int | None = None) -> dict:
    """Continue the run in ``out_dir`` for one more chunk (``total_steps`` raises the run's target)."""
    out = Path(out_dir)
    if not (out / 'config.json').is_file():
        raise FileNotFoundError(f'{out} holds no run (config.json missing)')
    data = json.loads((out / 'config.json').read_text())
    data.pop('command', None)
    data.pop('commit', None)
    cfg = LearnedTrainConfig.from_dict(data)
    if total_steps is not None:
        cfg = replace(cfg, sac=replace(cfg.sac, total_steps=total_steps))
    if not (out / 'state' / 'model.zip').is_file():
        return _run_chunk(cfg, out, None, chunk_steps, max_hours, progress_bar, command)   # killed before a save
    return _run_chunk(cfg, out, out, chunk_steps, max_hours, progress_bar, command)


def _run_chunk(cfg: LearnedTrainConfig, out: Path, resume_from: Path | None, chunk_steps: int | None,
               max_hours: float, progress_bar: bool, command: str) -> dict:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    if not (max_hours > 0):
        raise ValueError(f'max_hours must be > 0, got {max_hours}')
    sac = cfg.sac
    torch.set_num_threads(sac.torch_threads)
    (out / 'checkpoints').mkdir(exist_ok=True)
    env = _vec_env(cfg)
    try:
        if resume_from is None:
            model = make_sac(sac, env, _warmup_sac_class(cfg.warmup, sac.seed), ent_coef=f'auto_{cfg.init_ent_coef}')
            # who loads the model knows how its actions are meant (policies.policy_interface)
            setattr(model, LEARNED_INTERFACE_ATTRIBUTE, cfg.env.learned.to_dict())
            progress = {'steps': 0, 'episodes': 0, 'chunks': []}
            for name, header in (('episodes.csv', ['step', 'outcome', 'target', 'tree', 'return', 'length',
                                                   *REWARD_TERMS, 'time_s']),
                                 ('evaluations.csv', ['step', 'success_rate', 'failure_rate', 'timeout_rate',
                                                      'mean_return', 'episodes'])):
                with open(out / name, 'w', newline='') as f:
                    csv.writer(f).writerow(header)
        else:
            model, progress = _load_state(resume_from, env, SAC)
        chunk = len(progress['chunks'])
        env.seed(sac.seed + 1000 * chunk)
        model._last_obs = None                 # fresh episodes in fresh environments
        start = int(model.num_timesteps)
        remaining = sac.total_steps - start
        if chunk_steps is not None:
            remaining = min(remaining, chunk_steps)
        if remaining <= 0:
            return {'steps': start, 'done': True, 'message': f'the run has reached its {sac.total_steps} steps'}
        model.set_logger(configure(str(out / 'sb3'), ['csv']))
        validation = GuidewireNavEnv(validation_scenarios(cfg.mix), cfg.env)
        deadline = time.perf_counter() + max_hours * 3600.0
        stop = {'signal': None}

        def on_signal(signum, frame):            # SIGINT / SIGTERM: end the chunk at the next step, saved
            stop['signal'] = signum
        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        t_chunk = time.perf_counter()
        timing = {'eval_s': 0.0}
        stats = {'episodes': 0, 'outcomes': []}

        class Monitor(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.ep_file = open(out / 'episodes.csv', 'a', newline='')
                self.ep = csv.writer(self.ep_file)
                self.ev_file = open(out / 'evaluations.csv', 'a', newline='')
                self.ev = csv.writer(self.ev_file)
                n = cfg.n_envs
                self.ret, self.len = np.zeros(n), np.zeros(n, int)
                self.terms = np.zeros((n, len(REWARD_TERMS)))
                self.bar = None
                self.last_save = start
                if progress_bar:
                    from tqdm import tqdm
                    self.bar = tqdm(total=remaining, desc=f'SAC chunk {chunk}', unit='step', smoothing=0.05)

            def _on_step(self) -> bool:
                infos, rewards, dones = self.locals['infos'], self.locals['rewards'], self.locals['dones']
                for i, info in enumerate(infos):
                    self.ret[i] += float(rewards[i])
                    self.len[i] += 1
                    self.terms[i] += [info.get(k, 0.0) for k in REWARD_TERMS]
                    if dones[i]:
                        stats['outcomes'].append(info['outcome'])
                        stats['episodes'] += 1
                        self.ep.writerow([self.num_timesteps, info['outcome'], info['target'],
                                          info.get('tree', ''), f'{self.ret[i]:.4f}', int(self.len[i]),
                                          *[f'{v:.4f}' for v in self.terms[i]], f"{info['elapsed_s']:.3f}"])
                        self.ret[i], self.len[i] = 0.0, 0
                        self.terms[i] = 0.0
                steps = self.num_timesteps
                every = sac.eval_every_steps
                if sac.eval_episodes and steps // every > (steps - cfg.n_envs) // every:
                    self.ep_file.flush()
                    t0 = time.perf_counter()
                    res = [run_policy_episode(validation, self.model, seed=VALIDATION_SEED_OFFSET + i)
                           for i in range(sac.eval_episodes)]
                    timing['eval_s'] += time.perf_counter() - t0
                    oc = [r['outcome'] for r in res]
                    self.ev.writerow([steps, oc.count('success') / len(oc), oc.count('failure') / len(oc),
                                      oc.count('timeout') / len(oc), f"{np.mean([r['return'] for r in res]):.3f}",
                                      len(oc)])
                    self.ev_file.flush()
                    self.model.save(out / 'checkpoints' / f'policy_{steps}.zip')
                if steps - self.last_save >= cfg.save_every_steps:
                    self.last_save = steps
                    self.ep_file.flush()
                    _save_state(self.model, out, _progress(progress, steps, stats, t_chunk, chunk, False))
                if self.bar is not None:
                    self.bar.update(cfg.n_envs)
                    if stats['outcomes'] and steps % 1000 < cfg.n_envs:
                        last = stats['outcomes'][-50:]
                        self.bar.set_postfix(episodes=stats['episodes'],
                                             success=f"{last.count('success') / len(last):.2f}")
                return time.perf_counter() < deadline and stop['signal'] is None

            def _on_training_end(self) -> None:
                self.ep_file.close()
                self.ev_file.close()
                if self.bar is not None:
                    self.bar.close()

        try:
            with matmul_precision(sac.matmul_precision):
                model.learn(total_timesteps=remaining, callback=Monitor(), reset_num_timesteps=False,
                            progress_bar=False)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        steps = int(model.num_timesteps)
        progress = _progress(progress, steps, stats, t_chunk, chunk, True, timing['eval_s'])
        _save_state(model, out, progress)
        model.save(out / 'policy.zip')
    finally:
        env.close()
    summary = {'command': command, 'seed': sac.seed, 'steps': steps, 'total_steps': sac.total_steps,
               'done': steps >= sac.total_steps, 'chunks': progress['chunks'],
               'wall_time_s': sum(c['wall_time_s'] for c in progress['chunks']),
               'episodes': progress['episodes'], 'torch_threads': sac.torch_threads,
               'matmul_precision_used': resolve_matmul_precision(sac.matmul_precision), 'n_envs': cfg.n_envs}
    summary.update(_curves(out))
    (out / 'training.json').write_text(json.dumps(summary, indent=2))
    plot_learning_curve(out, out / 'learning_curve.png', 'SAC, learned insertion, on procedural vessel trees',
                        'validation trees (deterministic)')
    return summary


def _progress(progress: dict, steps: int, stats: dict, t_chunk: float, chunk: int, final: bool,
              eval_s: float = 0.0) -> dict:
    """``progress`` with this chunk's entry (replaced while it runs, final at its end)."""
    chunks = [c for c in progress['chunks'] if c['chunk'] != chunk]
    start = chunks[-1]['end_step'] if chunks else 0
    chunks.append({'chunk': chunk, 'start_step': start, 'end_step': steps,
                   'wall_time_s': time.perf_counter() - t_chunk, 'eval_time_s': eval_s,
                   'episodes': stats['episodes'], 'finished': final})
    base = sum(c['episodes'] for c in chunks[:-1])
    return {'steps': steps, 'episodes': base + stats['episodes'], 'chunks': chunks}


def _curves(out: Path) -> dict:
    eps = list(csv.DictReader(open(out / 'episodes.csv')))
    evs = list(csv.DictReader(open(out / 'evaluations.csv')))
    last = eps[-200:]
    res = {'last_200_success_rate': (sum(e['outcome'] == 'success' for e in last) / len(last)) if last else None}
    if evs:
        res['last_validation_success_rate'] = float(evs[-1]['success_rate'])
        best = max(evs, key=lambda e: float(e['success_rate']))
        res['best_validation'] = {'step': int(best['step']), 'success_rate': float(best['success_rate'])}
    return res
