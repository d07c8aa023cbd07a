"""Stable-Baselines3's SAC gradient step, computed layer by layer without autograd (the training's learner).

SB3's ``SAC.train`` spends about 40 % of an update outside the matrix products on this 2-core machine: torch's
autograd engine and ``torch.distributions`` bookkeeping, fresh 256 KB activations on every pass, a ReLU
backward through a boolean mask, and weight gradients of the critics in the actor's loss that are thrown
away. For the paper's small networks (3 x 256, batch 256) this computes the same step in 13.0-13.3 ms against
SB3's 17.2-18.3 ms with two threads (interleaved ``gwnav policy bench --threads 2 --update fused|sb3`` pairs,
2026-12-17, an AMD EPYC without native bf16), and the full 175,000-step warm-started run took 58.7 min,
inside the issue's 60.

:class:`FusedSacUpdate` computes the same update as ``SAC.train`` (``stable_baselines3==2.9.2``), in the same
order and with the same random draws, for the networks ``make_sac`` builds (ReLU MLPs, squashed diagonal
Gaussian actor without gSDE, twin critics on ``cat(obs, action)``):

1. a replay batch; the actor's action ``a = tanh(mu + sigma eps)`` and log-probability on its observations;
2. the entropy coefficient's step on ``-log(alpha) (log pi + target_entropy)`` (when it is learned);
3. the soft target ``y = r + (1 - done) gamma (min_i Q'_i(s', a') - alpha log pi(a'|s'))``, ``a'`` drawn anew;
4. the critics' step on ``0.5 sum_i mean (Q_i(s, a_buffer) - y)^2``;
5. the actor's step on ``mean (alpha log pi - min_i Q_i(s, a))`` with the critics just updated (only the
   gradient with respect to the action is propagated through them: their weights are not the actor's);
6. the Polyak update of the target critics.

Activations and gradients live in buffers allocated once per batch size; gradients are written into the
parameters' ``.grad`` and the models' own Adam optimizers step on them, so learning-rate schedules (the warm
start's frozen actor) and saved models are unchanged. The warm start's pull towards the rule
(:mod:`.warm_start`) joins the actor's gradient on the same batch (the model's ``rule_pull``).

Derivatives used in step 5 (per sample, action dimension 1, ``g = mu + sigma eps``, ``a = tanh g``):
``log pi = -eps^2/2 - log sigma - log sqrt(2 pi) - log(1 - a^2 + 1e-6)`` (SB3's squashing correction), so
``d log pi / d g = 2 a (1 - a^2) / (1 - a^2 + 1e-6)``, ``d a / d g = 1 - a^2``, ``d g / d mu = 1``,
``d g / d log sigma = sigma eps`` and ``d log pi / d log sigma = -1`` besides; ``log sigma`` is clamped to
[-20, 2] (no gradient outside). A test checks the whole step against ``SAC.train`` and the pull against autograd.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from .warm_start import rule_pull_target

#: SB3's squashing correction epsilon (``SquashedDiagGaussianDistribution``) and log-std clamp (``sac.policies``)
SQUASH_EPS = 1e-6
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: below this many input features, a first layer's weight gradient is computed as (x^T d)^T: MKL's product for
#: d^T x with 11 columns took 154 us against 45 us on this machine (12 columns: 55 against 42)
NARROW_INPUT = 32


def mlp_layers(module: nn.Sequential) -> tuple[list[nn.Linear], bool]:
    """The Linear layers of an SB3 MLP (``nn.Sequential`` of Linear layers, each but perhaps the last followed
    by a ReLU) and whether the last one is followed by a ReLU too; ValueError for any other structure."""
    children = list(module.children())
    layers = [m for m in children if isinstance(m, nn.Linear)]
    expected = [kind for _ in layers for kind in (nn.Linear, nn.ReLU)]
    relu_last = bool(children) and isinstance(children[-1], nn.ReLU)
    if not relu_last:
        expected = expected[:-1]
    if not layers or [type(m) for m in children] != expected:
        raise ValueError('the fused SAC update handles ReLU MLPs only (Linear, ReLU, ..., Linear[, ReLU]), got '
                         + ', '.join(type(m).__name__ for m in children))
    return layers, relu_last


class _Mlp:
    """Forward and backward passes of an SB3 ReLU MLP (:func:`mlp_layers`), into preallocated buffers; a ReLU
    after the last layer too where the MLP has one (the actor's latent network)."""

    def __init__(self, module: nn.Sequential) -> None:
        self.layers, self.relu_last = mlp_layers(module)
        #: per pass key: its input and the buffers of its activations and input gradients
        self._passes: dict[int, tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]] = {}
        self._out_grads: dict[int, torch.Tensor] = {}

    def output_grad_buffer(self, key: int) -> torch.Tensor:
        """A buffer shaped like the output of the last :meth:`forward` of ``key``, for its gradient."""
        acts = self._passes[key][1]
        if key not in self._out_grads or self._out_grads[key].shape != acts[-1].shape:
            self._out_grads[key] = torch.empty_like(acts[-1])
        return self._out_grads[key]

    def activations(self, key: int) -> list[torch.Tensor]:
        """The activations of the last :meth:`forward` of ``key`` (after their ReLU), one per layer."""
        return self._passes[key][1]

    def forward(self, x: torch.Tensor, key: int = 0) -> torch.Tensor:
        """x (B, in) -> output (B, out), a buffer of this pass; the activations are kept for :meth:`backward`
        (one set per ``key``: passes whose backward is still to come need their own keys)."""
        held = self._passes.get(key)
        if held is None or held[1][0].shape[0] != x.shape[0]:
            acts = [torch.empty(x.shape[0], layer.out_features) for layer in self.layers]
            grads_in = [torch.empty(x.shape[0], layer.in_features) for layer in self.layers]
        else:
            acts, grads_in = held[1], held[2]
        self._passes[key] = (x, acts, grads_in)
        h = x
        last = len(self.layers) - 1
        with torch.no_grad():
            for i, layer in enumerate(self.layers):
                torch.addmm(layer.bias, h, layer.weight.t(), out=acts[i])
                if i < last or self.relu_last:
                    acts[i].clamp_min_(0.0)
                h = acts[i]
        return h

    def backward(self, d_out: torch.Tensor, key: int = 0, weight_grads: bool = True,
                 input_grad: bool = False) -> torch.Tensor | None:
        """Backpropagate ``d_out`` (B, out) = dL/d output of the last :meth:`forward` of ``key``; writes
        dL/dW, dL/db into the layers' ``.grad`` when ``weight_grads``; returns dL/d input when ``input_grad``.
        ``d_out`` is overwritten."""
        x, acts, grads_in = self._passes[key]
        last = len(self.layers) - 1
        d = d_out
        with torch.no_grad():
            if self.relu_last:
                _relu_backward_(d, acts[last])
            for i in range(last, -1, -1):
                layer = self.layers[i]
                a_in = x if i == 0 else acts[i - 1]
                if weight_grads:
                    gw, gb = _grad(layer.weight), _grad(layer.bias)
                    if layer.in_features < NARROW_INPUT:
                        gw.copy_(torch.mm(a_in.t(), d).t())
                    else:
                        torch.mm(d.t(), a_in, out=gw)
                    torch.sum(d, 0, out=gb)
                if i == 0 and not input_grad:
                    return None
                torch.mm(d, layer.weight, out=grads_in[i])
                d = grads_in[i]
                if i > 0:
                    _relu_backward_(d, acts[i - 1])
        return d


def _relu_backward_(d: torch.Tensor, relu_out: torch.Tensor) -> None:
    """``d`` zeroed where the ReLU's output is not positive, in place (autograd's ReLU backward; one kernel,
    where a multiplication by a boolean mask first converts the mask to floats, 5x slower here)."""
    torch.ops.aten.threshold_backward.grad_input(d, relu_out, 0.0, grad_input=d)


def _grad(p: torch.Tensor) -> torch.Tensor:
    if p.grad is None:
        p.grad = torch.zeros_like(p)
    return p.grad


class _ActorPass(NamedTuple):
    """What the actor's backward needs of its forward pass, each (B, 1) but ``heads_weight`` (2, latent)."""
    action: torch.Tensor
    log_prob: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    eps: torch.Tensor
    raw_log_std: torch.Tensor       # before the clamp
    heads_weight: torch.Tensor      # the mean and log-std heads' weights, stacked


class FusedSacUpdate:
    """SB3 SAC's gradient step for ``model`` (an SB3 ``SAC`` with an MLP policy), without autograd.

    The model's ``rule_pull`` (None, or ``(rule, weight, hold_weight)``, set by
    :func:`~nav_policy.core.warm_start.add_rule_regularisation`) adds the warm start's ``mean w(s)
    (tanh(mu(s)) - rule(s))^2`` to the actor's loss on its batch."""

    def __init__(self, model) -> None:
        policy = model.policy
        if model.use_sde:
            raise ValueError('the fused SAC update does not handle gSDE (use_sde)')
        if policy.share_features_extractor:
            raise ValueError('the fused SAC update needs separate actor and critic feature extractors')
        for extractor in (model.actor.features_extractor, model.critic.features_extractor):
            if not isinstance(extractor, nn.Flatten) and type(extractor).__name__ != 'FlattenExtractor':
                raise ValueError(f'the fused SAC update handles flat observations only, got {type(extractor).__name__}')
        if model.batch_norm_stats:
            raise ValueError('the fused SAC update does not handle batch normalisation')
        if int(np.prod(model.action_space.shape)) != 1:
            raise ValueError('the fused SAC update handles one action dimension (the rotation)')
        self.model = model
        self.latent = _Mlp(model.actor.latent_pi)
        self.mu, self.log_std = model.actor.mu, model.actor.log_std
        self.critics = [_Mlp(q) for q in model.critic.q_networks]
        self.targets = [_Mlp(q) for q in model.critic_target.q_networks]
        if not self.latent.relu_last or any(net.relu_last for net in self.critics + self.targets):
            raise ValueError("the fused SAC update needs SB3's SAC networks: a ReLU after the actor's latent "
                             'layers, none after the critics\' outputs')
        self.critic_params = list(model.critic.parameters())
        self.target_params = list(model.critic_target.parameters())

    # --- actor --------------------------------------------------------------------------------------------
    def _actor(self, obs: torch.Tensor, key: int) -> _ActorPass:
        """The actor's squashed Gaussian sample on ``obs``; the noise is drawn as
        ``torch.distributions.Normal.rsample`` draws it."""
        lat = self.latent.forward(obs, key)
        with torch.no_grad():
            # the two heads (mean, log-std) as one product
            heads_w = torch.cat([self.mu.weight, self.log_std.weight])
            heads = torch.addmm(torch.cat([self.mu.bias, self.log_std.bias]), lat, heads_w.t())
            mean, raw = heads[:, :1], heads[:, 1:]
            log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
            std = log_std.exp()
            eps = torch.empty_like(mean).normal_()
            g = mean + std * eps
            action = torch.tanh(g)
            # Normal(mean, std).log_prob(g) as SB3 evaluates it, then the squashing correction
            log_prob = (-((g - mean) ** 2) / (2 * std ** 2) - log_std - math.log(math.sqrt(2 * math.pi)))
            log_prob = log_prob.sum(1, keepdim=True) - torch.log(1 - action ** 2 + SQUASH_EPS).sum(1, keepdim=True)
        return _ActorPass(action, log_prob, mean, std, eps, raw, heads_w)

    def _actor_backward(self, obs, d_action, d_log_prob, fwd: _ActorPass, key: int) -> None:
        with torch.no_grad():
            one_minus = 1 - fwd.action ** 2
            d_g = d_action * one_minus + d_log_prob * (2 * fwd.action * one_minus / (one_minus + SQUASH_EPS))
            in_range = (fwd.raw_log_std >= LOG_STD_MIN) & (fwd.raw_log_std <= LOG_STD_MAX)
            d_log_std = (d_g * fwd.std * fwd.eps - d_log_prob) * in_range
            d_mean = d_g
            if self.model.rule_pull is not None:
                d_mean = d_mean + self._rule_pull_grad(obs, fwd.mean)
            lat = self.latent.activations(key)[-1]
            d_heads = torch.cat([d_mean, d_log_std], 1)                    # (B, 2)
            heads_grad = torch.mm(d_heads.t(), lat)                         # (2, 256)
            heads_bias_grad = d_heads.sum(0)
            for i, head in enumerate((self.mu, self.log_std)):
                _grad(head.weight).copy_(heads_grad[i:i + 1])
                _grad(head.bias).copy_(heads_bias_grad[i:i + 1])
            d_lat = self.latent.output_grad_buffer(key)
            torch.mm(d_heads, fwd.heads_weight, out=d_lat)
        self.latent.backward(d_lat, key)

    def _rule_pull_grad(self, obs, mean) -> torch.Tensor:
        """d/d mean of ``mean_b w_b (tanh(mean_b) - rule_b)^2`` (B, 1)."""
        target, w = rule_pull_target(self.model.rule_pull, obs)
        t = torch.tanh(mean)
        return (2.0 / mean.shape[0]) * w * (t - target) * (1 - t ** 2)

    # --- critics ------------------------------------------------------------------------------------------
    @staticmethod
    def _twin(nets, x, key: int) -> list[torch.Tensor]:
        return [net.forward(x, key) for net in nets]

    # --- the step -----------------------------------------------------------------------------------------
    def step(self, batch_size: int) -> dict[str, float]:
        """One gradient step (SB3's ``SAC.train`` loop body); returns the logged values."""
        m = self.model
        rd = m.replay_buffer.sample(batch_size, env=m._vec_normalize_env)
        discounts = rd.discounts if rd.discounts is not None else m.gamma
        obs = rd.observations
        b = obs.shape[0]
        out: dict[str, float] = {}
        # 1. the actor on the batch
        actor_out = self._actor(obs, key=0)
        action_pi, log_prob = actor_out.action, actor_out.log_prob
        # 2. the entropy coefficient
        if m.ent_coef_optimizer is not None and m.log_ent_coef is not None:
            ent_coef = torch.exp(m.log_ent_coef.detach())
            ent_term = log_prob + m.target_entropy
            out['ent_coef_loss'] = float(-(m.log_ent_coef.detach() * ent_term).mean())
            m.ent_coef_optimizer.zero_grad()
            m.log_ent_coef.grad = -ent_term.mean().reshape(m.log_ent_coef.shape)
            m.ent_coef_optimizer.step()
        else:
            ent_coef = m.ent_coef_tensor
        out['ent_coef'] = float(ent_coef)
        with torch.no_grad():
            # 3. the soft target
            next_obs = rd.next_observations
            next_pass = self._actor(next_obs, key=1)
            next_action, next_log_prob = next_pass.action, next_pass.log_prob
            q_next = self._twin(self.targets, torch.cat([next_obs, next_action], 1), key=1)
            q_next = torch.minimum(q_next[0], q_next[1]) - ent_coef * next_log_prob
            target_q = rd.rewards + (1 - rd.dones) * discounts * q_next
            # 4. the critics
            q = self._twin(self.critics, torch.cat([obs, rd.actions], 1), key=0)
            out['critic_loss'] = float(sum(0.5 * torch.mean((qi - target_q) ** 2) for qi in q))
            for net, qi in zip(self.critics, q):
                net.backward((qi - target_q) / b, key=0)
            m.critic.optimizer.step()
            # 5. the actor, through the updated critics (their action gradient only)
            q_pi = self._twin(self.critics, torch.cat([obs, action_pi], 1), key=2)
            first = q_pi[0] <= q_pi[1]         # torch.min's choice (the first on a tie)
            out['actor_loss'] = float((ent_coef * log_prob - torch.where(first, q_pi[0], q_pi[1])).mean())
            n_obs = obs.shape[1]
            d_action = torch.zeros_like(action_pi)
            for net, chosen in zip(self.critics, (first, ~first)):
                d_in = net.backward(-chosen.to(obs.dtype) / b, key=2, weight_grads=False, input_grad=True)
                d_action += d_in[:, n_obs:]
            d_log_prob = (ent_coef / b).expand_as(log_prob)
        self._actor_backward(obs, d_action, d_log_prob, actor_out, key=0)
        m.actor.optimizer.step()
        return out

    def polyak(self, tau: float) -> None:
        """target <- (1 - tau) target + tau critic, as SB3's ``polyak_update`` rounds it."""
        with torch.no_grad():
            torch._foreach_mul_(self.target_params, 1 - tau)
            torch._foreach_add_(self.target_params, self.critic_params, alpha=tau)


def make_fused_sac_class(base=None):
    """SB3 ``SAC`` (or the subclass ``base``) whose ``train`` runs :class:`FusedSacUpdate`, with the model's
    ``rule_pull`` (None by default)."""
    if base is None:
        from stable_baselines3 import SAC as base

    class FusedSAC(base):
        rule_pull = None

        def train(self, gradient_steps: int, batch_size: int = 64) -> None:
            self.policy.set_training_mode(True)
            optimizers = [self.actor.optimizer, self.critic.optimizer]
            if self.ent_coef_optimizer is not None:
                optimizers += [self.ent_coef_optimizer]
            self._update_learning_rate(optimizers)
            update = getattr(self, '_fused_update', None)
            if update is None:
                update = self._fused_update = FusedSacUpdate(self)
            logged: dict[str, list[float]] = {}
            for gradient_step in range(gradient_steps):
                for k, v in update.step(batch_size).items():
                    logged.setdefault(k, []).append(v)
                if gradient_step % self.target_update_interval == 0:
                    update.polyak(self.tau)
            self._n_updates += gradient_steps
            self.logger.record('train/n_updates', self._n_updates, exclude='tensorboard')
            for k in ('ent_coef', 'actor_loss', 'critic_loss', 'ent_coef_loss'):
                if k in logged:
                    self.logger.record(f'train/{k}', float(np.mean(logged[k])))

        def _excluded_save_params(self) -> list[str]:
            return [*super()._excluded_save_params(), '_fused_update', 'rule_pull']

    return FusedSAC
