"""The motion network's optimisation settings (:class:`TrainConfig`), without torch: the CLI builds its
``--help`` defaults from it (``gwnav --help`` must not wait for torch). :mod:`.training` uses it."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (``epochs`` may be fractional: the run stops after ``ceil(epochs * steps/epoch)``)."""

    epochs: float = 4.0
    batch_size: int = 8
    lr: float = 5e-4
    lr_final_fraction: float = 0.05
    warmup_steps: int = 200
    weight_decay: float = 0.0
    val_shards: int = 2
    val_samples: int = 250
    eval_every_steps: int = 500
    log_every_steps: int = 25
    checkpoint_every_steps: int = 250
    frustum_only: bool = True
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.epochs) and self.epochs > 0):
            raise ValueError(f'epochs must be > 0, got {self.epochs}')
        for name in ('batch_size', 'val_samples', 'eval_every_steps', 'log_every_steps', 'checkpoint_every_steps',
                     'threads'):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f'{name} must be an integer >= 1, got {getattr(self, name)!r}')
        if not (isinstance(self.val_shards, int) and self.val_shards >= 1):
            raise ValueError('val_shards must be an integer >= 1 (validation needs held-out data)')
        if not (self.lr > 0 and 0 < self.lr_final_fraction <= 1 and self.warmup_steps >= 0
                and self.weight_decay >= 0):
            raise ValueError('lr must be > 0, lr_final_fraction in (0, 1], warmup_steps and weight_decay >= 0')
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError('seed must be a non-negative integer')

    def learning_rate(self, step: int, total_steps: int) -> float:
        """Linear warm-up over ``warmup_steps``, then cosine from ``lr`` to ``lr * lr_final_fraction``."""
        if step < self.warmup_steps:
            return self.lr * (step + 1) / self.warmup_steps
        span = max(1, total_steps - self.warmup_steps)
        x = min(1.0, (step - self.warmup_steps) / span)
        low = self.lr * self.lr_final_fraction
        return low + 0.5 * (self.lr - low) * (1.0 + math.cos(math.pi * x))
