"""Warm start of SAC from the fixed Omega rule (an option of ``gwnav policy train``, not the paper's method).

The paper trains SAC from scratch. On the CT trees the policy trained that way reaches far fewer targets than the
fixed rule on the same observation (:class:`~nav_policy.core.policies.OmegaRule`, README "Measured"): it learns
to rotate slowly, which the long training Ys allow and the heart's short, curved branches do not. The warm start
gives SAC the rule's behaviour as its starting point and lets it improve on it with the paper's reward and
settings:

1. **Demonstrations**: ``demo_steps`` environment steps of the rule on the training distribution, each action
   replaced with probability ``explore_probability`` by a uniform random one (so the data also shows what other
   actions do), go into SAC's replay buffer (these steps count in the run's total environment steps).
2. **Behaviour cloning**: the actor's deterministic action ``tanh(mu(s))`` is fitted to the rule's actions on the
   demonstration states (MSE, Adam, ``bc_updates`` batches), and its log-std to ``log(init_std)``.
3. **Critic first**: for the first ``critic_only_steps`` SAC steps the actor's and the entropy coefficient's
   learning rates are held at 0, so the critics learn the value of the cloned policy before its gradient moves
   the actor.
4. **Rule regularisation** (``bc_weight`` > 0): every actor update adds ``bc_weight * mean (tanh(mu(s)) -
   rule(s))^2`` over a replay batch to SAC's actor loss (as TD3+BC does offline), so the actor leaves the rule
   only where the critic's gain outweighs it. Without it (measured: ``--bc-weight 0``, the run of steps 1-3 only)
   the held-out success fell from 16/20 episodes (the cloned policy) to 8/20 within 2,500 actor updates.
   ``bc_hold_weight`` (default: ``bc_weight``) is the weight on the states where the rule holds still
   (omega below its threshold): a smaller one keeps the pull to turn while the tip bends towards the wrong
   branch, and leaves the critic freer to turn further, to a more negative omega, where the rule would stop
   (in the CT trees the wire can take the wrong branch with the tip bent away from it by omega ~ -0.2 to -0.5).
   Measured with ``bc_hold_weight = 1``: 39/50 held-out Y episodes against 41 for the default, and fewer
   successes in the heart and the liver; with 0: 34/50 (nav_policy README, "A freer hold"). So the default
   stays symmetric.

The teacher (``rule``) is the plain Omega rule by default (the shipped policy's);
``rule:THRESHOLD,ZETA[,ZETA_RATE]`` gates it on zeta as well (:class:`~nav_policy.core.policies.OmegaRule`:
keep turning while the distal tip is not yet along the centerline one diameter ahead, which near a bifurcation
lies in the branch towards the target).

The entropy coefficient starts at ``init_ent_coef`` (SB3's ``'auto_<value>'``, still learned): SB3's default start
of 1.0 weighs entropy as much as a whole step's reward and would spread the cloned policy before the critic
knows it.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WarmStartConfig:
    demo_steps: int = 10_000
    explore_probability: float = 0.2
    bc_updates: int = 3_000
    bc_batch: int = 256
    bc_learning_rate: float = 1e-3
    init_std: float = 0.3
    critic_only_steps: int = 10_000
    init_ent_coef: float = 0.05
    bc_weight: float = 6.0       # the shipped policy's; 2.0 for the one shipped before it (nav_policy README)
    bc_hold_weight: float | None = None   # weight where the rule holds still (None: bc_weight)
    demo_seed_offset: int = 7_777
    #: the teacher: ``rule:THRESHOLD[,ZETA[,ZETA_RATE]]`` (:func:`~nav_policy.core.policies.rule_from_spec`);
    #: the shipped policy's is the plain Omega rule
    rule: str = 'rule:-0.15'

    def __post_init__(self) -> None:
        if self.demo_steps < self.bc_batch or self.bc_batch < 1 or self.bc_updates < 0 or self.critic_only_steps < 0:
            raise ValueError('need demo_steps >= bc_batch >= 1, bc_updates >= 0 and critic_only_steps >= 0')
        if not (0.0 <= self.explore_probability <= 1.0):
            raise ValueError(f'explore_probability must be in [0, 1], got {self.explore_probability}')
        if not (0 < self.init_std and 0 < self.bc_learning_rate < 1 and 0 < self.init_ent_coef):
            raise ValueError('need init_std > 0, 0 < bc_learning_rate < 1 and init_ent_coef > 0')
        if not (math.isfinite(self.bc_weight) and self.bc_weight >= 0):
            raise ValueError(f'bc_weight must be >= 0, got {self.bc_weight}')
        if self.bc_hold_weight is not None and not (math.isfinite(self.bc_hold_weight) and self.bc_hold_weight >= 0):
            raise ValueError(f'bc_hold_weight must be >= 0, got {self.bc_hold_weight}')
        self.teacher()      # a malformed rule fails here, before any training

    def teacher(self):
        """The :class:`~nav_policy.core.policies.OmegaRule` that ``rule`` names."""
        from .policies import rule_from_spec
        return rule_from_spec(self.rule)

    @property
    def hold_weight(self) -> float:
        """The regularisation's weight on states where the rule holds still."""
        return self.bc_weight if self.bc_hold_weight is None else self.bc_hold_weight


def collect_demonstrations(env, policy, steps: int, explore_probability: float, seed: int,
                           replay_buffer=None) -> dict[str, np.ndarray]:
    """``steps`` transitions of ``policy(obs) -> action`` on ``env`` (a ``GuidewireNavEnv``), each action replaced
    by a uniform random one with ``explore_probability``; added to ``replay_buffer`` (an SB3 buffer of one env)
    if given. Returns ``obs`` (steps, n), ``actions`` (steps, 1), ``rule_actions`` (steps, 1) and ``outcomes``."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out_obs, out_act, out_rule, outcomes = [], [], [], []
    for _ in range(steps):
        rule = np.asarray(policy(obs), np.float32).reshape(1)
        action = (rng.uniform(-1.0, 1.0, 1).astype(np.float32) if rng.random() < explore_probability else rule)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if replay_buffer is not None:
            # SB3 convention: the stored next_obs is the terminal one; a timeout is not a terminal state
            replay_buffer.add(obs[None], next_obs[None], action[None], np.array([reward], np.float32),
                              np.array([terminated or truncated]),
                              [{'TimeLimit.truncated': bool(truncated and not terminated)}])
        out_obs.append(obs)
        out_act.append(action)
        out_rule.append(rule)
        obs = next_obs
        if terminated or truncated:
            outcomes.append(info['outcome'])
            obs, _ = env.reset(seed=int(rng.integers(0, 2 ** 31)))
    return {'obs': np.asarray(out_obs, np.float32), 'actions': np.asarray(out_act, np.float32),
            'rule_actions': np.asarray(out_rule, np.float32), 'outcomes': np.asarray(outcomes)}


def behaviour_clone(actor, obs: np.ndarray, target_actions: np.ndarray, cfg: WarmStartConfig, seed: int) -> dict:
    """Fit the SB3 SAC ``actor``'s deterministic action to ``target_actions`` (N, 1) on ``obs`` (N, n) and its
    log-std to ``log(cfg.init_std)``. Returns the first and last losses and the fitted actions' error."""
    import torch
    gen = torch.Generator().manual_seed(seed)
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(np.clip(target_actions, -0.98, 0.98), dtype=torch.float32)   # tanh reaches them
    log_std_target = math.log(cfg.init_std)
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.bc_learning_rate)
    losses = []
    actor.train()
    for _ in range(cfg.bc_updates):
        idx = torch.randint(0, len(x), (cfg.bc_batch,), generator=gen)
        mean, log_std, _ = actor.get_action_dist_params(x[idx])
        loss = torch.mean((torch.tanh(mean) - y[idx]) ** 2) + torch.mean((log_std - log_std_target) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    with torch.no_grad():
        mean, log_std, _ = actor.get_action_dist_params(x)
        err = (torch.tanh(mean) - y).abs()
    return {'bc_loss_first': losses[0] if losses else float('nan'), 'bc_loss_last': losses[-1] if losses else
            float('nan'), 'bc_mean_abs_error': float(err.mean()), 'bc_agreement': float((err < 0.5).float().mean()),
            'bc_mean_log_std': float(log_std.mean())}


def add_rule_regularisation(model, rule, weight: float, batch_size: int, hold_weight: float | None = None) -> None:
    """Add ``mean w(s) (tanh(mu(s)) - rule(s))^2`` to ``model``'s actor loss; ``w(s) = weight`` where the rule
    turns and ``hold_weight`` (default ``weight``) where it holds still (rule action 0).

    A model whose update is :mod:`.sac_update`'s (``SacConfig.update = 'fused'``) adds the term's gradient on
    the actor loss's own replay batch. For SB3's ``SAC.train`` every step of the actor optimizer first adds the
    gradient of the term over ``batch_size`` other replay states (SB3 zeroes the actor's gradients,
    backpropagates its actor loss, then steps: the extra gradient joins that loss's)."""
    import torch
    hold = weight if hold_weight is None else float(hold_weight)
    if hasattr(model, 'rule_pull'):                 # the fused update
        model.rule_pull = (rule, float(weight), hold) if (weight > 0 or hold > 0) else None
        return
    optimizer = model.actor.optimizer
    plain_step = optimizer.step

    def step(closure=None):
        if (weight > 0 or hold > 0) and model.replay_buffer.size() > 0:
            obs = model.replay_buffer.sample(batch_size).observations
            mean, _, _ = model.actor.get_action_dist_params(obs)
            target, w = rule_pull_target((rule, weight, hold), obs)
            torch.mean(w * (torch.tanh(mean) - target) ** 2).backward()
        return plain_step(closure)

    optimizer.step = step


def rule_pull_target(rule_pull, obs):
    """The rule's actions on ``obs`` (B, n), a torch tensor, and the pull's weight per state (both (B, 1)):
    ``rule_pull = (rule, weight, hold_weight)``, ``weight`` where the rule turns, ``hold_weight`` where it holds
    still."""
    import torch
    rule, weight, hold = rule_pull
    target = rule.batch_actions(obs)
    return target, torch.where(target != 0, weight, hold)


def make_warm_sac_class():
    """SB3 ``SAC`` whose actor and entropy-coefficient learning rates are 0 for the first ``critic_only_steps``."""
    from stable_baselines3 import SAC

    class WarmStartSAC(SAC):
        critic_only_steps: int = 0

        def _update_learning_rate(self, optimizers) -> None:
            super()._update_learning_rate(optimizers)
            if self.num_timesteps < self.critic_only_steps:
                frozen = [self.actor.optimizer]
                if self.ent_coef_optimizer is not None:
                    frozen.append(self.ent_coef_optimizer)
                for opt in frozen:
                    for group in opt.param_groups:
                        group['lr'] = 0.0

    return WarmStartSAC
