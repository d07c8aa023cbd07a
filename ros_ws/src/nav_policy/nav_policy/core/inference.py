"""Deterministic actions of an SB3 SAC model for one observation, without ``predict``'s per-call overhead.

``BaseAlgorithm.predict`` re-enters ``set_training_mode`` (a walk over every module), builds the squashed
Gaussian distribution and evaluates the log-std head, all to return ``tanh(mu(latent_pi(obs)))`` in the
deterministic case. The controller asks once per 10 ms control step; on this project's 2-core VM ``predict``
took about a fifth of ``nav_policy_node``'s CPU. :func:`deterministic_action` runs the same torch operations
on the same float32 tensors (so the action is bit-identical: tested on the shipped models) and the same
``unscale_action``; a model it does not know how to shortcut (not SAC, gSDE, non-Box spaces) goes through
``predict``.
"""
from __future__ import annotations

import weakref

import numpy as np

_FAST_PATH: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()   # model -> bool (shortcut applies)


def supports_fast_path(model) -> bool:
    """Whether :func:`deterministic_action` can take ``model``'s actor directly (cached per model)."""
    known = _FAST_PATH.get(model)
    if known is None:
        known = _supports(model)
        _FAST_PATH[model] = known
        if known:
            model.policy.set_training_mode(False)    # what predict does on every call; once is enough
    return known


def _supports(model) -> bool:
    try:
        from gymnasium import spaces
        from stable_baselines3 import SAC
    except ImportError:
        return False
    if not isinstance(model, SAC):
        return False
    policy = model.policy
    actor = getattr(policy, 'actor', None)
    return (actor is not None and not getattr(actor, 'use_sde', False) and policy.squash_output
            and isinstance(policy.observation_space, spaces.Box) and isinstance(policy.action_space, spaces.Box))


def deterministic_action(model, obs: np.ndarray) -> np.ndarray:
    """``model.predict(obs, deterministic=True)[0]``: for one observation ``obs`` (the observation space's
    shape) the action, shape of the action space; anything else (a batch, another model) goes to ``predict``."""
    x = np.asarray(obs)
    if not supports_fast_path(model) or x.shape != model.policy.observation_space.shape:
        return model.predict(obs, deterministic=True)[0]
    import torch as th
    policy = model.policy
    actor = policy.actor
    with th.no_grad():
        # predict: obs_as_tensor (dtype kept), preprocess_obs (Box -> .float()), features, latent, mu, tanh
        t = th.as_tensor(x.reshape(1, *x.shape), device=policy.device).float()
        features = actor.features_extractor(t)
        action = th.tanh(actor.mu(actor.latent_pi(features)))
    a = action.cpu().numpy().reshape((-1, *policy.action_space.shape))
    return policy.unscale_action(a)[0]
