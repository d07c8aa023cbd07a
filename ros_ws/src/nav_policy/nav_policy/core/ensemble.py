"""Several policies as one controller: the mean of their actions.

Seeds of one training recipe differ tree by tree (nav_policy README, "Seeds of the shipped recipe"); averaging
their deterministic actions is the plain way to use several of them at once. Named ``A.zip+B.zip+...`` in a policy
name (:mod:`.policies`: ``gwnav policy eval|table --policy``, the node's ``policy`` parameter); a member may be
anything a policy name names but another ensemble.
"""
from __future__ import annotations

import numpy as np

from .controller import policy_action


class PolicyEnsemble:
    """The mean action of ``members`` (SB3 models, via ``predict``, or callables ``obs -> action``).

    Each member's action is its own (deterministic when asked), in [-1, 1]; the mean of actions in [-1, 1] is in
    [-1, 1] again (the clip only absorbs rounding), so nothing is rescaled. It has SB3's ``predict`` signature,
    so it goes wherever a policy goes (the env's evaluation, ``NavigationController``)."""

    def __init__(self, members: list) -> None:
        if len(members) < 2:
            raise ValueError(f'an ensemble needs two or more policies, got {len(members)}')
        self.members = list(members)

    def actions(self, obs, deterministic: bool = True) -> np.ndarray:
        """Every member's action for ``obs``: (M, action_dim); ValueError when their shapes differ or one is
        not finite."""
        acts = [np.asarray(policy_action(m, obs, deterministic), dtype=np.float64).reshape(-1)
                for m in self.members]
        shapes = {a.shape for a in acts}
        if len(shapes) != 1:
            raise ValueError(f'ensemble members give actions of different shapes: {sorted(shapes)}')
        stacked = np.stack(acts)
        if not np.all(np.isfinite(stacked)):
            raise ValueError(f'an ensemble member gave a non-finite action: {stacked.tolist()}')
        return stacked

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's signature: (mean action as float32 (action_dim,), None)."""
        mean = self.actions(observation, deterministic).mean(axis=0)
        return np.clip(mean, -1.0, 1.0).astype(np.float32), None
